"""Processes of `cosim run` that exit, hang, or lose their launcher are named with their cause,
and nothing a process forked is left behind (orchestrator/run/lineage.py, verdicts.py).

Each case is a real run whose plug-in controller misbehaves in a way no Python code of the
agent can catch (os._exit, a segfault, an endless loop): only the launcher, which sees each
child's exit status and log, can say what happened."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from tests.helpers.cosim import REPO, cosim, pid_alive
from tests.helpers.runs import finish, pids_of, start_run, wait_until_stepping

BOUND_S = 120.0  # generous bounds on what must end by itself: the machine is shared


def plugin(folder: Path, body_init: str = "", body_step: str = "", extra: str = "") -> Path:
    """A scenario whose controller is ``Misbehaves`` in misbehaves.py next to it: a PD law with
    ``body_init`` run in __init__ and ``body_step`` at the start of each step (``self.node``,
    ``obs.step`` at hand)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "misbehaves.py").write_text(f'''
import ctypes, os, subprocess, sys, time

class Misbehaves:
    def __init__(self, setup):
        self.node = setup.node
{_indent(body_init)}

    def step(self, obs):
{_indent(body_step)}
        e1 = sum(n.weight * (n.state[0] - obs.own[0]) for n in obs.neighbours)
        return {{"u": 5.0 * e1}}
''')
    scenario = folder / "user.toml"
    scenario.write_text(f'name = "user"\n[control]\nprotocol = "misbehaves:Misbehaves"\n{extra}')
    return scenario


def _indent(code: str) -> str:
    return "\n".join("        " + line for line in (code.strip() or "pass").splitlines())


def run(scenario: Path, out: Path, *extra: str, duration: str = "0.2") -> subprocess.CompletedProcess[str]:
    return cosim("run", str(scenario), "--duration", duration, "--out", str(out), *extra,
                 check=False, timeout=BOUND_S)


@pytest.mark.parametrize(("how", "said"), [
    ("os._exit(0)", "its process exited with code 0"),
    ("os._exit(5)", "its process exited with code 5"),
    ("ctypes.string_at(0)", "its process was killed by signal 11 (SIGSEGV): Fatal Python error: "
                            "Segmentation fault, step (misbehaves.py:"),
], ids=["exit-0", "exit-5", "segfault"])
def test_an_agent_that_dies_is_named_with_its_own_exit(tmp_path: Path, fmus: Path, how: str,
                                                       said: str) -> None:
    scenario = plugin(tmp_path / "s", body_step=f"if self.node == 2 and obs.step == 30:\n    {how}")
    done = run(scenario, tmp_path / "run")
    assert done.returncode == 1, done.stderr[-2000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("cosim run: agent 2 lost at step "), last
    assert said in last, last
    assert "liveliness token" not in last


def test_an_agent_that_exits_during_startup_is_named_at_once(tmp_path: Path, fmus: Path) -> None:
    # code 0: no failure to the launcher's eyes before, so the orchestrator waited 60 s for it
    scenario = plugin(tmp_path / "s", body_init="if self.node == 2:\n"
                      "    print('agent 2 gives up in __init__', file=sys.stderr, flush=True)\n"
                      "    os._exit(0)")
    done = run(scenario, tmp_path / "run")
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert last == ("cosim run: startup: agent-2 exited with code 0: agent 2 gives up in __init__ "
                    "(before step 0)"), last
    # the orchestrator was stopped at once, not after its 60 s start-up timeout
    assert "no sign of" not in (tmp_path / "run" / "logs" / "orchestrator.log").read_text()


def test_hung_agents_are_all_named_with_where_each_hung(tmp_path: Path, fmus: Path) -> None:
    scenario = plugin(tmp_path / "s", body_step="while obs.step >= 20:\n    pass",
                      extra="[simulation]\nstep_deadline = 1.0\n")
    done = run(scenario, tmp_path / "run", duration="0.1")
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert "agents 1, 2, 3, 4, 5 lost: none sent its control for step 20" in last, last
    for i in range(1, 6):  # every one named where it was, and its stack in its log
        assert f"agent-{i} in step (misbehaves.py:" in last, last
        log = (tmp_path / "run" / "logs" / f"agent-{i}.log").read_text()
        assert "most recent call first" in log and "misbehaves.py" in log, log[-2000:]
    recording = next(line for line in done.stdout.splitlines() if line.startswith("recording:"))
    assert "complete)" in recording or "INCOMPLETE: no counts from" in recording, recording


@pytest.mark.parametrize("mesh", [False, True], ids=["router", "mesh"])
def test_a_token_that_vanishes_while_its_process_lives_is_not_a_process_gone(
        tmp_path: Path, fmus: Path, mesh: bool) -> None:
    """A 100-follower ring under load failed "agent 9 lost: its liveliness token vanished
    (process gone)" before step 0, with an empty log: the process was alive, and the router had
    dropped its session. A stopped agent, with a step deadline longer than the session's lease,
    is the same, and is said as it is. In a mesh, the orchestrator's link to the stopped agent
    held its session's close past Zenoh's timeout, and the run ended on that traceback."""
    run_id = f"fates-lease-{int(mesh)}"
    proc = start_run(tmp_path / "run", run_id, "--set", "simulation.step_deadline=300",
                     *(["--mesh"] if mesh else []))
    pids = wait_until_stepping(tmp_path / "run", run_id)
    os.kill(pids["agent-3"], signal.SIGSTOP)
    code, err = finish(proc, timeout=BOUND_S)
    assert code == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("cosim run: agent 3 lost at step "), last
    assert (f"its liveliness token vanished while its process (pid {pids['agent-3']}) was still "
            "there, stopped (SIGSTOP?): the bus dropped its session") in last, last
    assert "Traceback" not in (tmp_path / "run" / "logs" / "orchestrator.log").read_text()


def _socket_folder(pid: int) -> Path:
    argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    endpoint = argv[argv.index("--endpoint") + 1]
    return Path(endpoint.partition("/")[2]).parent


def test_a_killed_launcher_is_named_and_leaves_nothing(tmp_path: Path, fmus: Path) -> None:
    """SIGKILL of `cosim run` (under --sched fifo where the OS allows it: an orchestrator left at
    SCHED_FIFO 50 spun at 93 % of a CPU): every child says the launcher is gone, no child
    blames another, every one ends at once, and the run's socket folder is removed."""
    run_id = "fates-launcher"
    out = tmp_path / "run"
    proc = start_run(out, run_id, "--sched", "fifo")
    pids = wait_until_stepping(out, run_id)
    folder = _socket_folder(pids["orchestrator"])
    assert (folder / "router.sock").exists()
    os.kill(pids["run"], signal.SIGKILL)
    proc.communicate(timeout=10)
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline and (pids_of(run_id) or folder.exists()):
        time.sleep(0.1)
    assert pids_of(run_id) == {} and not folder.exists()
    for name in ("orchestrator", "leader", *(f"agent-{i}" for i in range(1, 6))):
        log = (out / "logs" / f"{name}.log").read_text()
        assert f"{name}: the launcher of this run (pid {pids['run']}) is gone" in log, (name, log)
        assert "orchestrator vanished" not in log and " lost:" not in log, (name, log)


SPAWN = "subprocess.Popen(['sleep', '{marker}'], stdin=subprocess.DEVNULL)"


def _left(marker: str) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if marker.encode() in (entry / "cmdline").read_bytes():
                    found.append(int(entry.name))
            except OSError:
                pass
    return [pid for pid in found if pid_alive(pid)]


@pytest.mark.parametrize("mode", ["run", "reference", "sweep"])
def test_what_a_controller_spawns_is_ended_with_the_command(tmp_path: Path, fmus: Path,
                                                            mode: str) -> None:
    marker = f"{1000 + uuid.uuid4().int % 1000}.{uuid.uuid4().int % 10**6}"  # a unique `sleep`
    # a child, and a grandchild whose parent exits at once (it is re-parented)
    scenario = plugin(tmp_path / "s", body_init=SPAWN.format(marker=marker) + "\n"
                      "subprocess.Popen(['sh', '-c', 'sleep " + marker + " & exit 0'])")
    args = {"run": ["run", str(scenario), "--out", str(tmp_path / "out")],
            "reference": ["reference", str(scenario), "--out", str(tmp_path / "out")],
            "sweep": ["sweep", str(scenario), "--vary", "links.default.p=0.1,0.2", "--jobs", "2",
                      "--out", str(tmp_path / "out")]}[mode]
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", *args, "--duration", "0.05"],
                          cwd=REPO, capture_output=True, text=True, timeout=BOUND_S,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-2000:]
    assert _left(marker) == []
