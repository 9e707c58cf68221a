"""`cosim run --sched`: every process of the run scheduled as asked, the recorder left normal, and
a machine that refuses real-time priorities gets a run like any other. Each process's scheduler is
in the trace's process table (participants metadata), as the process saw it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.run.scheduling import PRIORITY
from orchestrator.trace.reader import read_metadata
from tests.helpers.cosim import REPO, cosim

RUN = ["run", "default", "--duration", "0.05", "--force"]


def _schedulers(out: Path) -> dict[str, dict]:
    rows = read_metadata(out / "trace.mcap")["participants"]
    return {row["name"]: row["scheduler"] for row in rows if "scheduler" in row}


def test_without_sched_everyone_is_normal(tmp_path: Path, fmus: Path) -> None:
    cosim(*RUN, "--out", str(tmp_path / "run"))
    seen = _schedulers(tmp_path / "run")
    assert len(seen) == 8  # orchestrator, leader, 5 agents, recorder
    assert {s["policy"] for s in seen.values()} == {"normal"}


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root here")
def test_fifo_and_pin_reach_every_process_but_the_recorder(tmp_path: Path, fmus: Path) -> None:
    cosim(*RUN, "--sched", "fifo,pin", "--out", str(tmp_path / "run"))
    seen = _schedulers(tmp_path / "run")
    cpus = sorted(os.sched_getaffinity(0))
    assert seen["orchestrator"]["policy"] == "fifo"
    assert seen["orchestrator"]["priority"] == PRIORITY["orchestrator"]
    assert seen["orchestrator"]["cpus"] == [cpus[0]]
    for i in range(1, 6):
        agent = seen[f"agent-{i}"]
        assert (agent["policy"], agent["priority"]) == ("fifo", PRIORITY["agent"])
        assert agent["cpus"] == [cpus[i % len(cpus)]]
    assert seen["leader"]["policy"] == "fifo"
    assert seen["recorder"]["policy"] == "normal" and seen["recorder"]["cpus"] == cpus


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs util-linux's setpriv")
def test_a_machine_that_refuses_runs_as_without(tmp_path: Path, fmus: Path) -> None:
    # without CAP_SYS_NICE, as a user who is not root: the run goes on and says nothing of it
    done = subprocess.run(["setpriv", "--bounding-set=-sys_nice", sys.executable, "-m", "orchestrator.cli",
                           *RUN, "--sched", "fifo", "--out", str(tmp_path / "run")], cwd=REPO,
                          capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr
    assert "SCHED" not in done.stderr and "sched" not in done.stderr.lower()
    assert {s["policy"] for s in _schedulers(tmp_path / "run").values()} == {"normal"}


def test_an_unknown_choice_is_one_line(tmp_path: Path) -> None:
    done = cosim(*RUN, "--sched", "deadline", "--out", str(tmp_path / "run"), check=False)
    assert done.returncode == 2 and "--sched" in done.stderr and "Traceback" not in done.stderr


def test_cosim_sched_in_the_environment_turns_nothing_on(tmp_path: Path, fmus: Path) -> None:
    """Scheduling is --sched only, handed to each child on its command line: an environment
    variable left set (earlier versions read COSIM_SCHED) is said, and does nothing."""
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", *RUN, "--out", str(tmp_path / "run")],
                          cwd=REPO, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
                          env={**os.environ, "COSIM_SCHED": "fifo,pin"})
    assert done.returncode == 0, done.stderr
    assert ("cosim run: warning: COSIM_SCHED=fifo,pin in the environment is ignored (scheduling is "
            "--sched only)") in done.stderr
    seen = _schedulers(tmp_path / "run")
    assert {s["policy"] for s in seen.values()} == {"normal"}
    assert {len(s["cpus"]) for s in seen.values()} == {len(os.sched_getaffinity(0))}
