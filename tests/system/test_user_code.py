"""User code that misbehaves, in every mode: one line naming the agent or plant, the call and
the step, the right exit code, its traceback or stack kept, the trace finished and true
(issue 31 items 1-4, 6, 7, 20, 22; issue 34 items 4, 5).

The plug-in is tests/helpers/hostile_controller.py (``options.do`` says how it fails, at step
3); the plant is tests/helpers/hostile_arm.c built as an FMU (COSIM_TEST_FMU_MISCHIEF says
how its doStep fails). Runs are 10 steps, with a 1 s deadline.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from tests.helpers.cosim import REPO, summary
from tests.helpers.hostile_fmu import MISCHIEF, build_hostile_fmu

HELPERS = REPO / "tests" / "helpers"
PLUGIN = "hostile_controller:Hostile"
WHO = f"agent 1: protocol {PLUGIN}"
PLANT = "plant of agent 1 (HostilePendulum.fmu), doStep at step 3 (t = 0.003 s)"
HUNG = "did not return within the 1 s deadline (simulation.step_deadline); stopped"
HUNG_RE = re.escape(HUNG)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    """The plug-ins next to the scenarios that name them, and the hostile FMU."""
    here = tmp_path_factory.mktemp("user_code")
    for module in ("hostile_controller.py", "hang_at_import.py"):
        shutil.copy(HELPERS / module, here / module)
    fmu = build_hostile_fmu(fmus / "fmi2" / "Pendulum.fmu", here)
    base = (f'extends = "{REPO / "scenarios" / "default.toml"}"\n'
            '[simulation]\nduration = 0.01\nstep_deadline = 1.0\n')
    (here / "plugin.toml").write_text(f'name = "plugin"\n{base}[control]\nprotocol = "{PLUGIN}"\n'
                                      'options = { do = "nothing", at = 3 }\n')
    (here / "import.toml").write_text(f'name = "import"\n{base}[control]\nprotocol = "hang_at_import:X"\n')
    plant = f'{base}[plants.default]\nfmu = "{fmu}"\n'
    (here / "plant.toml").write_text(f'name = "plant"\n{plant}'.replace(
        "[plants.default]", 'sampling_check = "off"\n[plants.default]'))
    (here / "plant-checked.toml").write_text(f'name = "plant-checked"\n{plant}')
    return here


def cosim(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    # the timeout is the test's own bound: before the fix these hung for ever
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=180, stdin=subprocess.DEVNULL,
                          env={**os.environ, **(env or {})})


def last_line(done: subprocess.CompletedProcess[str]) -> str:
    lines = done.stderr.strip().splitlines()
    return lines[-1] if lines else ""


def end_record(trace: Path) -> dict:
    with open(trace, "rb") as stream:
        for record in make_reader(stream).iter_metadata():
            if record.name == "end":
                return json.loads(record.metadata["json"])
    raise AssertionError(f"{trace}: no end record")


def clock_steps(trace: Path) -> int:
    with open(trace, "rb") as stream:
        return sum(1 for _s, channel, _m in make_reader(stream).iter_messages()
                   if channel.topic.endswith("/clock"))


PLUGIN_CASES = {  # options.do -> exit code, the line after "cosim reference: "
    "raise": (1, rf"{WHO} failed at step 3 \(t = 0.003 s\): ValueError: boom \(.*hostile_controller.py:\d+\) "
                 r"\(traceback in .*logs/reference.log\)"),
    "sysexit": (1, rf"{WHO} failed at step 3 \(t = 0.003 s\): SystemExit: 3 "),
    "hang": (1, rf"{WHO}, step\(\) at step 3 \(t = 0.003 s\) {HUNG_RE} \(its stack is in .*reference.log\)"),
    "spin": (1, rf"{WHO}, step\(\) at step 3 \(t = 0.003 s\) {HUNG_RE}"),
    "segv": (1, rf"{WHO}, step\(\) at step 3 \(t = 0.003 s\): died of SIGSEGV"),
    "exit": (1, rf"{WHO}, step\(\) at step 3 \(t = 0.003 s\): ended the process \(exit code 0\)"),
    "init_raise": (1, rf"{WHO} failed in __init__: KeyError: 'k' \(.*hostile_controller.py:\d+\)"),
    "init_hang": (1, rf"{WHO}, __init__ before step 0 {HUNG_RE}"),
    "close_raise": (1, rf"{WHO} failed in close\(\): RuntimeError: cannot close"),
    "close_hang": (1, rf"{WHO}, close\(\) after the run {HUNG_RE}"),
    "array": (1, rf"{WHO}: control u is array\(\[.*\]\) \(type numpy.ndarray\) at step 3 \(t = 0.003 s\): "
                 r"u is one torque, a finite number \(a float or an int\)"),
    "list": (1, rf"{WHO}: control u is \[.*\] \(type list\) at step 3 \(t = 0.003 s\): u is one torque, "
                r"a finite number \(a float or an int\)"),
    "bigint_u": (1, rf"{WHO}: control u is 1000.*\.\.\. \(type int\) at step 3 .*: u is one torque"),
    "bigint_signal": (1, rf"{WHO}: signal s is 1000000000000000000000000000000 \(type int\) at step 3 "
                         r".*: not a finite number"),
    "hugeint_signal": (1, rf"{WHO}: signal s is 1000.*\.\.\. \(type int\) at step 3 .*: not a finite number"),
    "nan": (5, r"diverged at step 3 \(t = 0.003 s\): agent 1's control u = nan is not finite "
               rf"\(protocol {PLUGIN}, which returned it\)$"),
    "thread": (0, None),  # a non-daemon thread it leaves running does not keep cosim alive
}


@pytest.mark.parametrize("do", list(PLUGIN_CASES))
def test_a_plugin_that_fails_in_reference_is_one_line_and_a_true_trace(folder: Path, tmp_path: Path,
                                                                      do: str) -> None:
    code, line = PLUGIN_CASES[do]
    out = tmp_path / "out"
    done = cosim("reference", str(folder / "plugin.toml"), "--set", f'control.options.do="{do}"',
                 "--out", str(out))
    assert done.returncode == code, done.stderr[-2000:]
    assert "Traceback" not in done.stderr  # one line, not ours
    if line is not None:
        assert re.fullmatch(f"cosim reference: {line}.*", last_line(done)), last_line(done)
    assert "sampled loop" not in done.stderr  # a plug-in's NaN is its own (item 6)
    assert not (out / ".cosim.lock").exists()
    said = summary(out)
    assert (said["error"] is None) == (code == 0)
    if do.startswith("init"):
        assert not (out / "trace.mcap").exists()  # nothing ran
    else:
        end = end_record(out / "trace.mcap")
        assert end["ok"] is (code == 0) and (code == 0 or said["error"].startswith(end["outcome"]))
        # what was recorded stayed recorded: every step before the failure (close: all 10)
        assert clock_steps(out / "trace.mcap") >= (10 if do.startswith("close") or code == 0 else
                                                   0 if do in ("segv", "exit") else 3)
    if do in ("raise", "hang", "init_raise", "close_raise"):  # the user's file and line, kept
        assert re.search(r'hostile_controller.py", line \d+', (out / "logs" / "reference.log").read_text())


PLANT_CASES = {
    "hang": f"{PLANT} {HUNG}",
    "sleep": f"{PLANT} {HUNG}",
    "exit": f"{PLANT}: ended the process (exit code 0): a failure, not an end",
    "segv": f"{PLANT}: died of SIGSEGV",
    "abort": f"{PLANT}: died of SIGABRT",
}


@pytest.mark.parametrize("what", list(PLANT_CASES))
def test_a_plant_fmu_that_fails_in_do_step_in_reference(folder: Path, tmp_path: Path, what: str) -> None:
    done = cosim("reference", str(folder / "plant.toml"), "--out", str(tmp_path / "out"),
                 env={MISCHIEF: f"{what}@3"})
    assert done.returncode == 1, done.stderr[-2000:]
    assert last_line(done).startswith(f"cosim reference: {PLANT_CASES[what]}"), last_line(done)
    assert summary(tmp_path / "out")["error"].startswith(PLANT_CASES[what])
    assert not (tmp_path / "out" / ".cosim.lock").exists()


@pytest.mark.parametrize(("what", "sched"), [("hang", "off"), ("hang", "fifo"), ("exit", "off"),
                                             ("segv", "off")])
def test_a_plant_fmu_that_fails_in_do_step_under_cosim_run(folder: Path, tmp_path: Path, what: str,
                                                          sched: str) -> None:
    done = cosim("run", str(folder / "plant.toml"), "--sched", sched, "--out", str(tmp_path / "out"),
                 env={MISCHIEF: f"{what}@3"})
    assert done.returncode == 1, done.stderr[-2000:]
    said = PLANT_CASES[what].replace("stopped", "stopped (its stack is in its log)") \
        if what == "hang" else PLANT_CASES[what]
    ended = r"(exited with code \d+|was killed by signal \d+ \(SIG\w+\))"  # the launcher's words
    assert re.fullmatch(rf"cosim run: orchestrator {ended}: {re.escape(said)}.*",
                        last_line(done)), last_line(done)
    if what == "hang":  # the orchestrator ended the run itself: every message recorded
        assert summary(tmp_path / "out")["recording"]["complete"] is True


@pytest.mark.parametrize("do", ["init_raise", "close_raise"])
def test_a_plugin_init_or_close_that_raises_under_cosim_run_is_one_line(folder: Path, tmp_path: Path,
                                                                       do: str) -> None:
    done = cosim("run", str(folder / "plugin.toml"), "--set", f'control.options.do="{do}"',
                 "--out", str(tmp_path / "out"))
    assert done.returncode == 1
    call = "__init__: KeyError: 'k'" if do == "init_raise" else "close(): RuntimeError: cannot close"
    # every agent's controller fails alike: whichever the launcher saw first is named
    said = re.search(rf"agent (\d): protocol {PLUGIN} failed in {re.escape(call)}", last_line(done))
    assert said, last_line(done)
    log = (tmp_path / "out" / "logs" / f"agent-{said.group(1)}.log").read_text()
    assert re.search(r'hostile_controller.py", line \d+', log)


@pytest.mark.parametrize(("scenario", "extra", "line"), [
    ("plugin.toml", ["--set", 'control.options.do="init_raise"'], f"{WHO} failed in __init__: KeyError: 'k'"),
    ("plugin.toml", ["--set", 'control.options.do="init_hang"'], f"{WHO}, __init__ before step 0 {HUNG}"),
    ("import.toml", [], f"protocol hang_at_import:X, the import of its module before step 0 {HUNG}"),
    ("plant-checked.toml", [], "plant of agent 1 (HostilePendulum.fmu), doStep in the sampling check "
                               f"(before the run) {HUNG}"),
])
def test_validate_builds_every_controller_and_bounds_user_code(folder: Path, scenario: str,
                                                              extra: list[str], line: str) -> None:
    done = cosim("validate", str(folder / scenario), *extra, env={MISCHIEF: "hang@0"})
    assert done.returncode == 1, done.stderr[-2000:]
    assert last_line(done).startswith(f"cosim validate: {line}"), last_line(done)


def test_a_hung_sweep_point_is_a_failed_row_and_a_resume_does_not_hang(folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    args = ("sweep", str(folder / "plugin.toml"), "--vary", 'control.options.do="hang","nothing"',
            "--out", str(out), "--jobs", "1")
    done = cosim(*args)
    assert done.returncode == 1, done.stderr[-2000:]  # a point that could not run: exit 1
    rows = {json.loads(line)["key"]: json.loads(line)["outcome"] for line in
            (out / "points.jsonl").read_text().splitlines() if line.startswith("{")}
    hung, fine = sorted(rows.values())  # "error: ..." sorts before "ok"
    assert fine == "ok" and hung.startswith(f"error: {WHO}, step() at step 3 (t = 0.003 s) {HUNG}"), rows
    again = cosim(*args)  # the resume: the failed row stays, nothing runs again
    assert again.returncode == 1 and "0 run now" in again.stdout + again.stderr


@pytest.mark.parametrize(("signum", "code", "said", "inherited"), [
    (signal.SIGTERM, 143, "SIGTERM", signal.SIG_DFL), (signal.SIGINT, 130, "Ctrl-C", signal.SIG_DFL),
    # started with SIGINT ignored (a script's background job; once, a test runner's worker):
    # Ctrl-C still reaches it, as it reaches `cosim run`
    (signal.SIGINT, 130, "Ctrl-C", signal.SIG_IGN)])
def test_a_signal_to_cosim_reference_finishes_it_as_cosim_run_does(
        folder: Path, tmp_path: Path, signum: int, code: int, said: str, inherited: Any) -> None:
    out, mark = tmp_path / "out", tmp_path / "stepping"
    ours = signal.signal(signal.SIGINT, inherited)  # what the command starts with
    try:
        proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "reference",
                                 str(folder / "plugin.toml"), "--duration", "600",
                                 "--set", 'control.options.do="mark"',
                                 "--set", f'control.options.mark="{mark}"', "--out", str(out)],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, ours)
    try:
        while not mark.exists():  # the plug-in's step 3 has run
            assert proc.poll() is None, proc.communicate()
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == code, err[-2000:]
    assert re.fullmatch(rf"cosim reference: interrupted \({said}\) at step \d+ \(t = .* s\)",
                        err.strip().splitlines()[-1])
    assert not (out / ".cosim.lock").exists()
    end = end_record(out / "trace.mcap")
    assert end["ok"] is False and end["outcome"] == summary(out)["error"]


@pytest.mark.parametrize("command", ["run", "reference", "sweep"])
def test_an_import_that_hangs_is_bounded_in_every_mode(folder: Path, tmp_path: Path, command: str) -> None:
    extra = ["--vary", "control.c=1,2"] if command == "sweep" else []
    done = cosim(command, str(folder / "import.toml"), *extra, "--out", str(tmp_path / "out"))
    assert done.returncode == 1, done.stderr[-2000:]
    assert last_line(done).startswith(f"cosim {command}: protocol hang_at_import:X, the import of its "
                                      f"module before step 0 {HUNG}"), last_line(done)
