"""No process of a run can hang: an exception anywhere, repeated Ctrl-C, a stopped leader.

Exceptions are injected with the test-only hook of orchestrator/bus/faults.py
(`COSIM_TEST_FAULT`): a process raises `InjectedFault` just after its Zenoh
session opened, or at its Nth message. Before the fix a child that raised with
its session open waited for ever in `threading._shutdown` (zenoh's callback
threads are not daemons), and the launcher waited for it. Each test ends when
`cosim run` exits, and then not one process of the run may be left.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.bus.faults import ENV
from orchestrator.run.stalls import process_state
from tests.helpers.cosim import REPO
from tests.helpers.runs import finish, pids_of, wait_until_stepping

CHILDREN = ["orchestrator", "leader", *(f"agent-{i}" for i in range(1, 6))]  # the recorder is a
# thread of the launcher, on the router's session: its faults are the launcher's to survive
BOUND_S = 120.0  # generous: the machine is shared; a hang is for ever


def run_with_faults(out: Path, run_id: str, faults: str, *extra: str, duration: str = "3"
                    ) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", duration,
         "--run-id", run_id, "--out", str(out), *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL, env={**os.environ, ENV: faults})


def ends_with_nothing_left(proc: subprocess.Popen[str], run_id: str) -> tuple[int, str]:
    code, err = finish(proc, timeout=BOUND_S)
    assert pids_of(run_id) == {}, f"left behind: {pids_of(run_id)}"
    return code, err


def test_every_child_raising_at_start_ends_the_run(tmp_path: Path, fmus: Path) -> None:
    run_id = "bounded-start"
    out = tmp_path / "run"
    faults = ",".join(f"{name}:0" for name in CHILDREN)
    code, err = ends_with_nothing_left(run_with_faults(out, run_id, faults), run_id)
    assert code == 1, err[-2000:]
    # the first child to raise ends the run, and the launcher stops the others: a child still
    # starting then (on a loaded machine, with both cores taken) never opened its session, and
    # its log is empty; every child that did raise says so, and one at least did
    logs = {name: (out / "logs" / f"{name}.log").read_text() for name in CHILDREN}
    raised = [name for name, text in logs.items() if "InjectedFault" in text]
    assert raised, (err[-2000:], logs)
    assert all(text.strip() == "" for name, text in logs.items() if name not in raised), logs


@pytest.mark.parametrize("victim", ["orchestrator", "leader", "recorder", "agent-3"])
def test_a_child_raising_mid_run_ends_the_run_naming_it(tmp_path: Path, fmus: Path, victim: str) -> None:
    run_id = f"bounded-mid-{victim}"
    out = tmp_path / "run"
    code, err = ends_with_nothing_left(run_with_faults(out, run_id, f"{victim}:300"), run_id)
    assert code == 1, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert victim in last or victim.replace("-", " ") in last, last  # "agent-3 exited", "agent 3 lost"
    said = err if victim == "recorder" else (out / "logs" / f"{victim}.log").read_text()
    assert "InjectedFault" in said


@pytest.mark.parametrize("fault", ["launcher:0", "launcher:10", "recorder:0"])
def test_the_launcher_raising_leaves_no_child(tmp_path: Path, fmus: Path, fault: str) -> None:
    """At its start, in mid-run, and in the recorder it hosts as it starts."""
    run_id = f"bounded-{fault.replace(':', '-')}"
    code, err = ends_with_nothing_left(run_with_faults(tmp_path / "run", run_id, fault), run_id)
    assert code == 1 and "InjectedFault" in err


def test_ctrl_c_twice_leaves_no_child(tmp_path: Path, fmus: Path) -> None:
    """The second Ctrl-C lands in the clean-up the first one started: it kills what is left."""
    run_id = "bounded-ctrl-c-twice"
    out = tmp_path / "run"
    proc = run_with_faults(out, run_id, "", duration="60")
    wait_until_stepping(out, run_id, timeout=BOUND_S)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    code, err = ends_with_nothing_left(proc, run_id)
    assert code == 130, err[-2000:]
    assert "Traceback" not in err


def test_a_stopped_leader_is_blamed_on_the_leader(tmp_path: Path, fmus: Path) -> None:
    """Agent 3, pinned to the leader, waits on it: the verdict must still name the leader."""
    run_id = "bounded-leader-stopped"
    out = tmp_path / "run"
    proc = run_with_faults(out, run_id, "", "--set", "simulation.step_deadline=3.0", duration="60")
    pids = wait_until_stepping(out, run_id, timeout=BOUND_S)
    os.kill(pids["leader"], signal.SIGSTOP)
    code, err = ends_with_nothing_left(proc, run_id)
    assert code == 1
    last = err.strip().splitlines()[-1]
    assert "leader" in last and "agent 3 lost" not in err, last


@pytest.mark.parametrize("mesh", [False, True], ids=["router", "mesh"])
def test_a_stopped_launcher_is_named_not_the_leader(tmp_path: Path, fmus: Path, mesh: bool) -> None:
    """The launcher hosts the router and the recorder: stopped, it silences the bus, and the
    verdict must name it (and say it is stopped), not the leader the pinned agents wait on."""
    run_id = f"bounded-launcher-stopped-{int(mesh)}"
    out = tmp_path / "run"
    proc = run_with_faults(out, run_id, "", "--set", "simulation.step_deadline=3.0",
                           *(["--mesh"] if mesh else []), duration="60")
    wait_until_stepping(out, run_id, timeout=BOUND_S)
    log = out / "logs" / "orchestrator.log"
    os.kill(proc.pid, signal.SIGSTOP)
    try:  # the orchestrator's verdict comes while the launcher is still stopped
        deadline = time.monotonic() + BOUND_S
        while "cosim orchestrator:" not in log.read_text(errors="replace"):
            assert time.monotonic() < deadline, f"no verdict within {BOUND_S} s: {log.read_text()}"
            time.sleep(0.2)
        assert process_state(proc.pid) == "T"
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    code, err = ends_with_nothing_left(proc, run_id)
    assert code == 1
    last = err.strip().splitlines()[-1]
    assert f"the launcher (cosim run, pid {proc.pid}), which is stopped" in last, last
    assert "leader sent no state" not in err and "lost" not in last, last
