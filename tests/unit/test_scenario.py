"""Scenario loading (orchestrator/scenario/): shipped files, --set, one-line errors."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from orchestrator.scenario import SCENARIO_DIR, ScenarioError, load

REPO = Path(__file__).resolve().parents[2]
COSIM = REPO / ".venv" / "bin" / "cosim"


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", ["default", "paper"])
def test_shipped_scenarios_load(name: str) -> None:
    scenario = load(name)
    assert scenario.name == name
    assert scenario.source == str(SCENARIO_DIR / f"{name}.toml")
    assert scenario.graph.followers == 5
    assert scenario.graph.pinning == (0.0, 0.0, 1.0, 0.0, 0.0)
    assert scenario.steps * scenario.h == pytest.approx(20.0)
    assert scenario.plant(3).parameters["J"] == 1.2
    assert scenario.plant(3).fmu.name == "Pendulum.fmu"
    assert len(scenario.lyapunov_weights()) == 5


def test_paper_scenario_is_the_chapters() -> None:
    control = load("paper").control
    assert (control.c, control.neurons, control.kappa) == (1000.0, 3, 1.5)
    assert load("paper").h == 0.0002


def test_overrides() -> None:
    scenario = load("default", ["control.c=200", "plants.3.parameters.J=1.5"])
    assert scenario.control.c == 200
    assert scenario.document["control"]["c"] == 200  # what the trace's metadata records
    assert scenario.gains() == (10.0, 200.0)
    parameters = scenario.plant(3).parameters
    assert parameters["J"] == 1.5
    assert parameters["damping"] == 0.7  # the other parameters of plant 3 stay
    assert load("default").plant(3).parameters["J"] == 1.2  # the file is untouched


def test_duration_seed_loss_arguments() -> None:
    scenario = load("default", duration=5.0, seed=7, loss=0.25)
    assert scenario.steps == 5000 and scenario.seed == 7
    assert scenario.link(1, 2).p == 0.25


def test_theorem_gains_and_local_weights() -> None:
    scenario = load("default", ["control.gains=theorem", "control.lyapunov_weights=local"])
    lam, c = scenario.gains()
    assert lam == pytest.approx(0.33108963683030085)
    assert c == pytest.approx(14.381038916592784)
    np.testing.assert_array_equal(scenario.lyapunov_weights(), np.ones(5))


BAD: dict[str, tuple[str, list[str]]] = {
    # case: (file text, fragments the message must hold besides the file name)
    "unknown key": ("[control]\nkapa = 1.0\n", ["control.kapa", "did you mean 'kappa'"]),
    "wrong type": ('[control]\nc = "big"\n', ["control.c", "expected float"]),
    "step zero": ("[simulation]\nstep = 0.0\n", ["simulation.step", "> 0"]),
    "step negative": ("[simulation]\nstep = -0.001\n", ["simulation.step"]),
    "not whole periods": (
        "[simulation]\nstep = 0.001\nduration = 0.0015\n", ["simulation.duration", "whole number"]
    ),
    "unreachable": (
        "[graph]\nfollowers = 3\nedges = [[1, 2]]\npinned = { 1 = 1.0, 3 = 0.0 }\n",
        ["graph", "follower(s) 3 cannot be reached"],
    ),
    "no pinned node": ("[graph]\npinned = { 3 = 0.0 }\n", ["graph", "no follower is pinned"]),
    "missing node": (
        "[graph]\nfollowers = 3\nedges = [[1, 2], [2, 3], [3, 7]]\npinned = { 1 = 1.0 }\n",
        ["graph.edges", "node 7", "1..3"],
    ),
    "self loop": (
        "[graph]\nedges = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1], [2, 2]]\n",
        ["graph.edges", "self loop [2, 2]"],
    ),
    "duplicate edge": (
        "[graph]\nedges = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1], [1, 2]]\n",
        ["graph.edges", "duplicate edge [1, 2]"],
    ),
    "probability": ("[links.default]\np = 1.5\n", ["links.default.p", "outside [0, 1]"]),
    "edge probability": ('[links."1->2"]\np_good_bad = -0.1\n', ["links.1->2.p_good_bad"]),
    "negative delay": ("[links.default]\ndelay = -1\n", ["links.default.delay", "≥ 0"]),
    "bad toml": ("[control\n", ["not valid TOML"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_file_and_key(tmp_path: Path, case: str) -> None:
    text, fragments = BAD[case]
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load(str(path))
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message


def test_bad_override_names_it() -> None:
    with pytest.raises(ScenarioError, match=r"--set control\.kapa=1: control\.kapa: unknown key"):
        load("default", ["control.kapa=1"])
    with pytest.raises(ScenarioError, match="expected key=value"):
        load("default", ["control.c"])


def test_unknown_scenario_name() -> None:
    with pytest.raises(ScenarioError, match=r"no such scenario \(known: .*default.*paper"):
        load("nonesuch")


def test_pinned_table_replaces_the_default(tmp_path: Path) -> None:
    path = _write(tmp_path, "[graph]\npinned = { 1 = 1.0 }\n", "pin1.toml")
    assert load(str(path)).graph.pinning == (1.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("command", ["validate", "reference"])
def test_cli_bad_scenario_one_line_exit_2(tmp_path: Path, command: str) -> None:
    path = _write(tmp_path, "[control]\nkapa = 1.0\n")
    argv = [str(COSIM), command, str(path)]
    if command == "reference":
        argv += ["--out", str(tmp_path / "run")]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert lines[0] == (
        f"cosim {command}: {path}: control.kapa: unknown key (did you mean 'kappa'?)"
    )
    assert not (tmp_path / "run" / "trace.mcap").exists()
