"""Bringing one's own plant: FMUs that other tools built, and model exchange, end to end.

The three-follower team with every plant swapped: follower 1 is PyPendulum
(pythonfmu, FMI 2.0, reporting degrees: mapped with a scale), follower 2 is
PendulumME (arm.c as model exchange only, integrated by fmpy's CVode),
follower 3 is PyStateSpace (pythonfmu3, FMI 3.0, its model set by array
parameters).  The team must synchronise, and the distributed run must equal
the reference bit for bit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from orchestrator.trace.metrics import trace_metrics
from tests.helpers.cosim import REPO, cosim, plant_states, write_scenario

FMUS = REPO / "build" / "fmus"
ME_FMU = FMUS / "fmi3" / "PendulumME.fmu"
DEG = math.pi / 180

SWAPPED = f"""
name = "swapped"
[simulation]
step = 0.001
duration = 1.5
seed = 7
[graph]
followers = 3
edges = [[1, 2], [2, 3], [3, 1]]
pinned = {{ 1 = 1.0 }}
[plants.1]
fmu = "{FMUS / "pythonfmu" / "PyPendulum.fmu"}"
[plants.1.map]
torque = "tau"
position = {{ name = "phi", scale = {DEG!r} }}
velocity = {{ name = "omega", scale = {DEG!r} }}
[plants.1.parameters]
J = 1.0
damping = 0.5
m = 1.0
l = 0.5
phi_start = 17.0
substeps = 10
gravity = true
integrator = "rk4"
[plants.2]
fmu = "{ME_FMU}"
parameters = {{ J = 0.8, damping = 0.3, m = 1.2, l = 0.4, q_start = -0.2 }}
solver = {{ method = "cvode", relative_tolerance = 1e-9 }}
[plants.3]
fmu = "{FMUS / "pythonfmu3" / "PyStateSpace.fmu"}"
map = {{ torque = "u", position = "y[1]", velocity = "y[2]" }}
parameters = {{ A = [[0.0, 1.0], [-4.905, -0.5]], B = [0.0, 1.0], x0 = [0.1, 0.0] }}
"""


def test_foreign_and_model_exchange_plants_synchronise_and_equal_the_reference(
        tmp_path: Path, fmus: Path) -> None:
    scenario = write_scenario(tmp_path / "swapped.toml", SWAPPED)
    assert cosim("validate", str(scenario)).stdout.startswith(f"{scenario}: ok")
    cosim("reference", str(scenario), "--out", str(tmp_path / "ref"))
    cosim("run", str(scenario), "--out", str(tmp_path / "run"))
    reference = plant_states(tmp_path / "ref" / "trace.mcap")
    assert len(reference) == 3 * 1500
    assert abs(reference[(1, 0)][0] - 17.0 * DEG) < 1e-15  # the trace holds SI: radians
    assert plant_states(tmp_path / "run" / "trace.mcap") == reference  # exact
    metrics, _ = trace_metrics(tmp_path / "run" / "trace.mcap", t_from=1.0)
    # the targets of test_distributed, here over [1, 1.5] s (measured: synchronised by 1 s)
    assert metrics["last_5s"]["max_abs_q_error"] < 0.01
    assert metrics["last_5s"]["max_abs_qd_error"] < 0.02


def test_fmu_info_lists_variables_and_proposes_the_map(fmus: Path) -> None:
    # the text form is tests/unit/test_fmu_info.py's (format_info); one process start here
    info = json.loads(cosim("fmu", "info", "--json", str(ME_FMU)).stdout)
    assert info["interfaces"] == {"model exchange": "PendulumME"}
    assert info["proposed_map"] == {"torque": "u", "position": "q", "velocity": "qd",
                                    "truth": "f"}
    by_name = {v["name"]: v for v in info["variables"]}
    assert by_name["J"] == {"name": "J", "causality": "parameter", "variability": "fixed",
                            "type": "Float64", "shape": [], "unit": "kg.m2", "start": "1.0",
                            "min": None, "max": None, "declared_type": None,
                            "description": "Moment of inertia about the joint (must be > 0)"}
    assert info["default_experiment"]["step_size"] == "0.001"
