"""Bringing one's own plant: a model-exchange FMU as one follower's plant, end to end.

Follower 2 of the three-follower team gets PendulumME (arm.c as model exchange
only, integrated by fmpy's CVode in the orchestrator); the team must still
synchronise, and the distributed run must equal the reference bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path

from orchestrator.trace.metrics import trace_metrics
from tests.helpers.cosim import REPO, THREE_FOLLOWERS, cosim, plant_states, write_scenario

ME_FMU = REPO / "build" / "fmus" / "fmi3" / "PendulumME.fmu"
SCALED = '{ torque = { name = "u", scale = 1.0 }, position = { name = "q", scale = 1.0 }, ' \
         'velocity = "qd", truth = "f" }'


def test_model_exchange_follower_synchronises_and_equals_the_reference(tmp_path: Path,
                                                                        fmus: Path) -> None:
    text = THREE_FOLLOWERS.replace(
        "[plants.2]\n",
        f'[plants.2]\nfmu = "{ME_FMU}"\nmap = {SCALED}\nsolver = {{ relative_tolerance = 1e-9 }}\n')
    scenario = write_scenario(tmp_path / "me.toml", text)
    assert "ok" in cosim("validate", str(scenario)).stdout
    cosim("reference", str(scenario), "--out", str(tmp_path / "ref"))
    cosim("run", str(scenario), "--out", str(tmp_path / "run"))
    reference = plant_states(tmp_path / "ref" / "trace.mcap")
    assert len(reference) == 3 * 3000
    assert plant_states(tmp_path / "run" / "trace.mcap") == reference  # exact
    metrics, _ = trace_metrics(tmp_path / "run" / "trace.mcap", t_from=2.0)
    assert metrics["last_5s"]["max_abs_q_error"] < 0.01  # the targets of test_distributed
    assert metrics["last_5s"]["max_abs_qd_error"] < 0.02


def test_fmu_info_lists_variables_and_proposes_the_map(fmus: Path) -> None:
    out = cosim("fmu", "info", str(ME_FMU)).stdout
    assert "interfaces: model exchange (PendulumME)" in out
    assert 'map = { torque = "u", position = "q", velocity = "qd", truth = "f" }' in out
    info = json.loads(cosim("fmu", "info", "--json", str(ME_FMU)).stdout)
    by_name = {v["name"]: v for v in info["variables"]}
    assert by_name["J"] == {"name": "J", "causality": "parameter", "variability": "fixed",
                            "type": "Float64", "shape": [], "unit": "kg.m2", "start": "1.0",
                            "min": None, "max": None, "declared_type": None,
                            "description": "Moment of inertia about the joint (must be > 0)"}
    assert info["default_experiment"]["step_size"] == "0.001"
