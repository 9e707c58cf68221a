"""Bad input, end to end through the command line: refused before any process starts.

Every case: exit code 2, exactly one line on stderr naming the file (or the
option), the key and the problem, never a traceback, and for `cosim run`
nothing written into --out (no trace.mcap, no logs/).

Each case runs under both ways of starting the command line: the `cosim`
console script, and `python -m orchestrator.cli` (how tests/cosim_helpers.py
and the launcher start it). The function-level messages of the scenario loader
are tests/unit/test_scenario.py's business; here only the end-to-end behaviour.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers.cosim import REPO, write_scenario
from tests.helpers.fmus import scheduled_only_copy

COSIM_SCRIPT = str(Path(sys.executable).parent / "cosim")
ENTRIES = {"script": [COSIM_SCRIPT], "module": [sys.executable, "-m", "orchestrator.cli"]}

@pytest.fixture(params=list(ENTRIES))
def entry(request: pytest.FixtureRequest) -> str:
    return request.param


def refused(entry: str, *args: str, out: Path | None = None) -> str:
    """Run the command; assert it was refused as bad input; return its one stderr line."""
    argv = [*ENTRIES[entry], *args]
    if out is not None:
        argv += ["--out", str(out)]
    proc = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    if out is not None:
        assert not (out / "trace.mcap").exists()
        assert not (out / "logs").exists()
    return lines[0]


def scenario_with_plant(tmp_path: Path, fmu: Path, mapping: str | None = None) -> Path:
    text = f'name = "bad"\n[plants.default]\nfmu = "{fmu}"\n'
    if mapping is not None:
        text += f"map = {mapping}\n"
    return write_scenario(tmp_path / "bad.toml", text)


def commands(tmp_path: Path, scenario: Path) -> Iterator[tuple[list[str], Path | None]]:
    yield ["validate", str(scenario)], None
    yield ["run", str(scenario), "--duration", "0.05"], tmp_path / "out"


# --------------------------------------------------------------------------- FMUs


def test_missing_fmu(tmp_path: Path, entry: str) -> None:
    fmu = tmp_path / "nope.fmu"
    scenario = scenario_with_plant(tmp_path, fmu)
    for args, out in commands(tmp_path, scenario):
        line = refused(entry, *args, out=out)
        assert str(scenario) in line and "plants.1" in line
        assert f"{fmu}: FMU file not found" in line


def test_corrupt_fmu(tmp_path: Path, entry: str) -> None:
    fmu = tmp_path / "garbage.fmu"
    fmu.write_bytes(bytes(range(256)) * 20)
    scenario = scenario_with_plant(tmp_path, fmu)
    for args, out in commands(tmp_path, scenario):
        line = refused(entry, *args, out=out)
        assert str(scenario) in line and "plants.1" in line
        assert f"{fmu}: not an FMU" in line


def test_fmu_neither_co_simulation_nor_model_exchange(tmp_path: Path, entry: str) -> None:
    fmu = scheduled_only_copy(tmp_path)
    scenario = scenario_with_plant(tmp_path, fmu)
    for args, out in commands(tmp_path, scenario):
        line = refused(entry, *args, out=out)
        assert str(scenario) in line and "plants.1" in line
        assert re.search(r"scheduled_only\.fmu: not a co-simulation or model-exchange FMU",
                         line), line


def test_fmu_lacking_a_mapped_variable(tmp_path: Path, entry: str) -> None:
    fmu = REPO / "build" / "fmus" / "fmi2" / "Pendulum.fmu"
    # `map` is replaced whole when given, so the scenario file spells out every role
    scenario = scenario_with_plant(tmp_path, fmu, '{ torque = "u", position = "qq", velocity = "qd" }')
    for args, out in commands(tmp_path, scenario):
        line = refused(entry, *args, out=out)
        assert str(scenario) in line and "plants.1" in line
        assert "variable 'qq' (role position) not found" in line


# --------------------------------------------------------------------------- options and folders


def test_output_folder_already_holding_a_trace(tmp_path: Path, entry: str) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "trace.mcap").write_bytes(b"an earlier run")
    proc = subprocess.run([*ENTRIES[entry], "run", "default", "--duration", "0.05", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out) in lines[0] and "already holds a trace" in lines[0]
    assert "--force" in lines[0]
    assert (out / "trace.mcap").read_bytes() == b"an earlier run"  # untouched
    assert not (out / "logs").exists()


def test_output_folder_with_a_trace_and_force_proceeds(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "trace.mcap").write_bytes(b"an earlier run")
    proc = subprocess.run([COSIM_SCRIPT, "run", "default", "--duration", "0.05", "--out", str(out),
                           "--force"], cwd=REPO, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    assert (out / "trace.mcap").read_bytes() != b"an earlier run"
    assert (out / "summary.json").exists() and (out / "logs").is_dir()


def test_port_already_in_use(tmp_path: Path, entry: str) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        line = refused(entry, "run", "default", "--duration", "0.05", "--port", str(port),
                       out=tmp_path / "out")
    assert f"--port {port}" in line and "in use" in line


def test_loss_outside_zero_one(tmp_path: Path, entry: str) -> None:
    line = refused(entry, "run", "default", "--duration", "0.05", "--loss", "1.5", out=tmp_path / "out")
    assert "--loss 1.5" in line and "probability outside [0, 1]" in line


# --------------------------------------------------------------------------- scenario keys via --set


def run_and_validate(tmp_path: Path, entry: str, override: str) -> list[str]:
    return [refused(entry, "validate", "default", "--set", override),
            refused(entry, "run", "default", "--set", override, out=tmp_path / "out")]


def test_unknown_key_with_did_you_mean(tmp_path: Path, entry: str) -> None:
    for line in run_and_validate(tmp_path, entry, "control.cc=1"):
        assert "--set control.cc=1" in line and "control.cc: unknown key" in line
        assert "did you mean 'c'?" in line


@pytest.mark.parametrize("period", ["0", "-0.001"])
def test_control_period_not_positive(tmp_path: Path, entry: str, period: str) -> None:
    for line in run_and_validate(tmp_path, entry, f"simulation.step={period}"):
        assert "scenarios/default.toml" in line and "simulation.step" in line
        assert "must be finite and > 0" in line


def test_duration_not_a_whole_number_of_periods(tmp_path: Path, entry: str) -> None:
    for line in run_and_validate(tmp_path, entry, "simulation.duration=0.0015"):
        assert "scenarios/default.toml" in line and "simulation.duration" in line
        assert "not a whole number of 0.001 s periods" in line


def test_unreachable_follower_is_named(tmp_path: Path, entry: str) -> None:
    # leader pinned to 3; 4 and 5 only talk to each other
    for line in run_and_validate(tmp_path, entry, "graph.edges=[[1, 2], [2, 3], [3, 1], [4, 5], [5, 4]]"):
        assert "scenarios/default.toml" in line and "graph" in line
        assert "4, 5 cannot be reached from the leader" in line


# ------------------------------------------------ FMU parameter values (issue 13)


def test_parameter_of_the_wrong_type_is_refused_not_coerced(tmp_path: Path, entry: str) -> None:
    fmu = REPO / "build" / "fmus" / "fmi2" / "Pendulum.fmu"
    # NaN, lists and every other type: tests/unit/test_fmu_parameters.py, through check_fmu
    for value, given in (("true", r"true \(a boolean\)"), ('"1.5"', r"'1\.5' \(a string\)")):
        scenario = write_scenario(tmp_path / "bad.toml", f'name = "bad"\n[plants.default]\n'
                                  f'fmu = "{fmu}"\n[plants.2.parameters]\nJ = {value}\n')
        line = refused(entry, "validate", str(scenario))
        assert re.search(rf"^cosim validate: {re.escape(str(scenario))}: plants\.2: "
                         rf"{re.escape(str(fmu))}: parameter 'J' \(Real\): got {given}", line), line
