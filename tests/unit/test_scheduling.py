"""Real-time scheduling of a run's processes (orchestrator/run/scheduling.py): SCHED_FIFO at each
role's priority, threads started later inheriting it, CPUs spread, and a quiet fallback where the
OS refuses. Each case runs in a child process: the scheduler of the test process stays as it is."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from orchestrator.run.scheduling import PRIORITY, cpu_of

PROBE = """
import json, os, threading
from orchestrator.run import scheduling
failed = scheduling.apply(NAME, scheduling.asked(SCHED))
seen = {}
def later():
    seen["thread"] = os.sched_getscheduler(threading.get_native_id())
t = threading.Thread(target=later); t.start(); t.join()
print(json.dumps({"failed": failed, "policy": os.sched_getscheduler(0),
                  "priority": os.sched_getparam(0).sched_priority, "thread": seen["thread"],
                  "cpus": sorted(os.sched_getaffinity(0))}))
"""


def _probe(name: str, sched: str | None, without_sys_nice: bool = False) -> dict:
    env = dict(os.environ)
    # without CAP_SYS_NICE even root may not raise a priority: a machine that does not allow it
    drop = ["setpriv", "--bounding-set=-sys_nice"] if without_sys_nice else []
    probe = PROBE.replace("NAME", repr(name)).replace("SCHED", repr(sched))
    done = subprocess.run([*drop, sys.executable, "-c", probe], env=env,
                          capture_output=True, text=True, timeout=60,
                          cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # quiet, whatever happened
    return json.loads(done.stdout)


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root here")


def test_nothing_changes_unless_asked() -> None:
    seen = _probe("orchestrator", None)
    assert seen["failed"] == [] and seen["policy"] == os.SCHED_OTHER
    assert seen["cpus"] == sorted(os.sched_getaffinity(0))


@needs_root
def test_fifo_at_the_roles_priority_inherited_by_later_threads() -> None:
    for name, role in (("orchestrator", "orchestrator"), ("agent-4", "agent"), ("leader", "leader")):
        seen = _probe(name, "fifo")
        assert seen["failed"] == []
        assert seen["policy"] == os.SCHED_FIFO and seen["priority"] == PRIORITY[role]
        assert seen["thread"] == os.SCHED_FIFO  # Zenoh's threads, opened after it, run as it does


def test_pinning_spreads_the_processes_over_the_cpus() -> None:
    cpus = sorted(os.sched_getaffinity(0))
    placed = {name: _probe(name, "pin")["cpus"] for name in ("orchestrator", "leader", "agent-1", "agent-2")}
    assert all(len(v) == 1 for v in placed.values())
    assert placed["orchestrator"] == [cpu_of("orchestrator", cpus)] == [cpus[0]]
    assert placed["agent-1"] == [cpus[1 % len(cpus)]] and placed["agent-2"] == [cpus[2 % len(cpus)]]
    if len(cpus) > 1:
        assert placed["agent-1"] != placed["agent-2"]


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs util-linux's setpriv")
def test_where_the_os_refuses_the_process_runs_normally_and_says_nothing() -> None:
    seen = _probe("orchestrator", "fifo", without_sys_nice=True)
    assert seen["policy"] == os.SCHED_OTHER
    assert len(seen["failed"]) == 1 and "SCHED_FIFO 50" in seen["failed"][0]
