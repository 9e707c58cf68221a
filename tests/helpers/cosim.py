"""Running the real `cosim` command line from tests, and reading what it left."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from orchestrator.trace.reader import TraceContents, iter_messages

REPO = Path(__file__).resolve().parents[2]


def cosim(*args: str, timeout: float = 300.0, check: bool = True) -> subprocess.CompletedProcess[str]:
    """`cosim ARGS...` as a user runs it, from the repository root."""
    proc = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", *args],
        cwd=REPO, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"cosim {' '.join(args)} exited {proc.returncode}:\n{proc.stderr[-3000:]}")
    return proc


def make_trace(out: Path, *args: str) -> Path:
    """`cosim ARGS... --out OUT --force`; the trace it wrote (the test fails if the command does)."""
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", *args, "--out", str(out),
                           "--force"], cwd=REPO, capture_output=True, text=True)
    if done.returncode != 0:
        pytest.fail(f"cosim {' '.join(args)} failed: {done.stderr.strip()[-300:]}")
    return out / "trace.mcap"


def truncate(trace: Path, out: Path, fraction: float = 0.6) -> Path:
    """A copy of the first ``fraction`` of a trace: a file whose writer was killed."""
    data = trace.read_bytes()
    out.write_bytes(data[: int(len(data) * fraction)])
    return out


def summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text())


def plant_states(trace: Path) -> dict[tuple[int, int], tuple[float, float]]:
    """(node, step) -> (q, qd) of every plant state message in the trace."""
    states = {}
    for topic, message in iter_messages(trace, TraceContents()):
        parts = topic.split("/")
        if len(parts) == 5 and parts[2] == "plant" and parts[4] == "state":
            states[(int(parts[3]), message["step"])] = (message["q"], message["qd"])
    return states


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purposes only once reaped; check /proc state
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in status


def write_scenario(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


THREE_FOLLOWERS = """
name = "three"
[simulation]
step = 0.001
duration = 3.0
seed = 7
[graph]
followers = 3
edges = [[1, 2], [2, 3], [3, 1]]
pinned = { 1 = 1.0 }
[plants.1]
parameters = { J = 1.0, damping = 0.5, m = 1.0, l = 0.5, q_start = 0.3 }
[plants.2]
parameters = { J = 0.8, damping = 0.3, m = 1.2, l = 0.4, q_start = -0.2 }
[plants.3]
fmu = "FRICTION_FMU"
parameters = { J = 1.2, damping = 0.7, m = 0.9, l = 0.6, q_start = 0.1 }
""".replace(  # absolute: the file is written outside the checkout, and a relative fmu is the file's
    "FRICTION_FMU", str(REPO / "build" / "fmus" / "fmi3" / "FrictionPendulum.fmu"))
