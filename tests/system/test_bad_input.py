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

import json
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

# --------------------------------------------------------------------------- issue 16, item 2
#
# Each of these crashed with a traceback, or passed validation and failed only once the
# processes had started. Most run in this process, through `main` (what both entries call):
# a subprocess per case would cost seconds each. `cosim validate` and `cosim run` must
# refuse with the same line, and `run` must not even make its --out folder.


def in_process(argv: list[str]) -> tuple[int, list[str]]:
    """`cosim ARGV` in this process: the exit code and the lines on stderr."""
    import contextlib
    import io
    import signal

    from orchestrator.cli import main

    err, handler = io.StringIO(), signal.getsignal(signal.SIGTERM)  # `run` installs its own
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(argv)
            except SystemExit as exit_:  # argparse's refusals exit from parse_args
                code = int(exit_.code or 0)
    finally:
        signal.signal(signal.SIGTERM, handler)
    assert "Traceback" not in err.getvalue()
    return code, err.getvalue().splitlines()


def refused_here(*argv: str) -> str:
    code, lines = in_process(list(argv))
    assert code == 2 and len(lines) == 1, lines
    return lines[0]


def refused_alike(tmp_path: Path, *args: str) -> str:
    """ARGS refused by `cosim validate` and by `cosim run` with the same line; nothing made."""
    out = tmp_path / "out"
    validate = refused_here("validate", *args)
    run = refused_here("run", *args, "--out", str(out))
    assert validate.removeprefix("cosim validate: ") == run.removeprefix("cosim run: ")
    assert not out.exists()  # no --out, so no logs/, so no child process
    return run


@pytest.mark.parametrize(("override", "fragment"), [
    ("graph.weights=nan", "graph.weights: must be a finite number, got nan"),
    ("graph.weights=inf", "graph.weights: must be a finite number, got inf"),
    ("graph.pinned.3=inf", "graph.pinned.3: expected a finite gain ≥ 0, got inf"),
    ('graph.pinned={"³"=1.0}', "graph.pinned: '³' is not a follower 1..5"),
    ('plants.³.fmu="x.fmu"', "plants.³: not a follower"),
    ('plants.default.map={torque=1,position="q",velocity="qd"}', "plants.default.map.torque"),
    ("leader.m0=0", "leader.m0: must be > 0, got 0"),
    ("leader.beta=nan", "leader.beta: must be a finite number"),
    ("leader.amplitudes=[1.0]", "as long as each other"),
    ('leader.phases=["a","b"]', "leader.phases: expected a list of finite numbers"),
    ("simulation.seed=-1", "simulation.seed: must be ≥ 0, got -1"),
    ("simulation.step_deadline=inf", "simulation.step_deadline: must be a finite number"),
    ("simulation.step_deadline=nan", "simulation.step_deadline: must be a finite number"),
    ("simulation.duration=inf", "simulation.duration: must be a finite number"),
])
def test_value_refused_by_validate_and_run_alike(tmp_path: Path, override: str, fragment: str) -> None:
    assert fragment in refused_alike(tmp_path, "default", "--set", override)


def test_seed_option_below_zero_refused(tmp_path: Path) -> None:
    assert "simulation.seed: must be ≥ 0" in refused_alike(tmp_path, "default", "--seed", "-3")


@pytest.mark.parametrize("encoding", ["latin-1", "utf-16"])
def test_scenario_file_not_utf8(tmp_path: Path, encoding: str) -> None:
    path = tmp_path / "latin.toml"
    path.write_bytes('name = "café"\n'.encode(encoding))
    assert f"{path}: not UTF-8 text" in refused_alike(tmp_path, str(path))


def test_scenario_file_not_utf8_through_the_module_entry(tmp_path: Path) -> None:
    path = tmp_path / "latin.toml"
    path.write_bytes('name = "café"\n'.encode("latin-1"))
    assert f"{path}: not UTF-8 text" in refused("module", "run", str(path), out=tmp_path / "out")


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_without_a_binary_for_this_platform(tmp_path: Path, version: int) -> None:
    from tests.helpers.fmus import foreign_platform_copy

    fmu = foreign_platform_copy(tmp_path, version)
    scenario = scenario_with_plant(tmp_path, fmu)
    line = refused_alike(tmp_path, str(scenario))
    assert f"plants.1: {fmu}: no binary for this platform" in line
    assert ("win64" if version == 2 else "x86_64-windows") in line  # what it has instead


@pytest.mark.parametrize("argv", [["--port", "0"], ["--port", "65536"], ["--port", "-1"],
                                  ["--port", "http"], ["--live", "--live-port", "70000"]])
def test_port_outside_1_to_65535(tmp_path: Path, argv: list[str]) -> None:
    line = refused_here("run", "default", *argv, "--out", str(tmp_path / "out"))
    assert f"argument {argv[-2]}" in line and "port" in line
    assert not (tmp_path / "out").exists()


def test_run_refuses_an_endpoint_it_would_not_use(tmp_path: Path) -> None:
    # cosim run hosts its own router on loopback (--port); it used to take --endpoint and ignore it
    line = refused_here("run", "default", "--endpoint", "tcp/10.1.2.3:7447", "--out", str(tmp_path / "out"))
    assert "unrecognized arguments: --endpoint tcp/10.1.2.3:7447" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("run_id", ["a/b", "a*", "**", "$x", "a#b", "a?b", "a b", ""])
def test_run_id_with_key_expression_characters(tmp_path: Path, run_id: str) -> None:
    for command in (["run", "default", "--out", str(tmp_path / "out")], ["leader", "default"]):
        line = refused_here(*command, "--run-id", run_id)
        assert "argument --run-id" in line and "not a run id" in line
    assert not (tmp_path / "out").exists()


def test_run_id_refused_through_the_module_entry(tmp_path: Path) -> None:
    line = refused("module", "run", "default", "--run-id", "cosim/*", out=tmp_path / "out")
    assert "'cosim/*' is not a run id" in line


# --out that cannot be written: a file, a folder under a file, a folder we cannot write
# into (/proc: even root cannot make files there), a name longer than the system allows


def bad_outs(tmp_path: Path) -> dict[str, Path]:
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    return {"a file": a_file, "under a file": a_file / "out", "unwritable": Path("/proc"),
            "too long": tmp_path / ("x" * 300)}


@pytest.mark.parametrize("case", ["a file", "under a file", "unwritable", "too long"])
def test_run_and_reference_refuse_an_out_they_cannot_write(tmp_path: Path, case: str) -> None:
    out = bad_outs(tmp_path)[case]
    for command in ("run", "reference"):
        line = refused_here(command, "default", "--duration", "0.01", "--out", str(out))
        assert f"--out {out}: cannot write into this folder" in line
    assert not (tmp_path / "a_file").is_dir()


@pytest.mark.parametrize("case", ["a file", "under a file", "unwritable", "too long"])
def test_trace_tools_refuse_an_out_they_cannot_write(tmp_path: Path, case: str, reference: Path) -> None:
    out = bad_outs(tmp_path)[case]
    for command in (["export", str(reference)], ["plot", str(reference)]):
        line = refused_here(*command, "--out", str(out))
        assert f"--out {out}: cannot write into this folder" in line
    fixed = out / "fixed.mcap" if case != "too long" else tmp_path / ("y" * 300 + ".mcap")
    line = refused_here("repair", str(reference), "--out", str(fixed))
    assert f"--out {fixed}: cannot write this file" in line


def test_repair_refuses_a_folder_as_its_out(tmp_path: Path, reference: Path) -> None:
    line = refused_here("repair", str(reference), "--out", str(tmp_path))
    assert "is a folder" in line


# --------------------------------------------------------------------------- issue 16, item 4


@pytest.mark.parametrize("link", ["hard", "symbolic"])
def test_repair_refuses_to_write_onto_its_input_by_inode(tmp_path: Path, reference: Path, link: str) -> None:
    """`repair SRC --out LINK-TO-SRC --force` cut SRC to 0 bytes: the names differ, the file is one."""
    import os

    source = tmp_path / "trace.mcap"
    source.write_bytes(reference.read_bytes())
    alias = tmp_path / "alias.mcap"
    (os.link if link == "hard" else os.symlink)(source, alias)
    line = refused_here("repair", str(source), "--out", str(alias), "--force")
    assert f"--out {alias}: is the trace itself" in line
    assert source.read_bytes() == reference.read_bytes()


def test_second_run_into_a_locked_folder_is_refused(tmp_path: Path) -> None:
    """Two `cosim run --out D --force` at once: the second is refused; the first keeps its trace.

    The first run is paced in real time (--realtime, 60 s) so that it is surely still
    running while the second starts, and is then stopped with SIGTERM. The test waits for
    what it asserts, not for a time: the lock held, and the first run stepping (its progress
    line shows the simulated time), so that its recorder has begun the trace. On a loaded
    machine `logs/` appears seconds before the trace does: a SIGTERM in between leaves no
    trace at all, correctly.
    """
    import fcntl
    import os
    import signal
    import threading
    import time

    from orchestrator.trace.reader import read_metadata

    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", "60",
                              "--realtime", "--run-id", "first", "--out", str(out), "--force"],
                             cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             stdin=subprocess.DEVNULL, text=True)
    said: list[str] = []  # the first run's stderr, line by line (a thread drains the pipe)
    drain = threading.Thread(target=lambda: said.extend(iter(first.stderr.readline, "")), daemon=True)
    drain.start()
    try:
        deadline = time.monotonic() + 180
        while not any(line.startswith("t = ") for line in said):  # step 0 is done: it records
            assert first.poll() is None, "".join(said)
            assert time.monotonic() < deadline, f"the first run never began stepping: {said}"
            time.sleep(0.1)
        with open(out / ".cosim.lock", "rb") as lock, pytest.raises(BlockingIOError):
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # held by the first run
        second = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration",
                                 "0.05", "--run-id", "second", "--out", str(out), "--force"],
                                cwd=REPO, capture_output=True, text=True, timeout=120,
                                stdin=subprocess.DEVNULL)
        assert first.poll() is None  # the refusal below happened while the first was running
        assert second.returncode == 2, second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and "another cosim command is writing into this folder" in lines[0], lines
        assert f"pid {first.pid}" in lines[0]
    finally:
        if first.poll() is None:
            os.kill(first.pid, signal.SIGTERM)
        first.wait(timeout=120)
        drain.join(timeout=10)
    assert first.returncode == 143, said
    assert read_metadata(out / "trace.mcap")["run"]["run_id"] == "first"
    assert json.loads((out / "summary.json").read_text())["run_id"] == "first"


@pytest.mark.parametrize("key", ["a\\nb", "a\\rb", "a\\u2028b", "a\\u0085b"])
def test_a_key_with_a_line_break_is_still_one_line(tmp_path: Path, key: str) -> None:
    """Found by tests/unit/test_scenario_property.py: an unknown key holding a newline split
    the one line of the refusal in two."""
    path = tmp_path / "newline.toml"
    path.write_text(f'"{key}" = 1\n')
    assert ": unknown key" in refused_alike(tmp_path, str(path))
