"""Runs started in the background by the fault tests, and their processes found by run id."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from tests.helpers.cosim import REPO


def start_run(out: Path, run_id: str, *extra: str, duration: str = "60") -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", duration,
         "--run-id", run_id, "--out", str(out), *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
    )


def pids_of(run_id: str) -> dict[str, int]:
    """name -> pid of every process of the run (found by its unique run id)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv if a]
        if "orchestrator.cli" not in args or run_id not in args:
            continue
        command = args[args.index("orchestrator.cli") + 1]
        if command == "agent":
            command = f"agent-{args[args.index('--id') + 1]}"
        elif command == "record":
            command = "recorder"
        found[command] = int(entry.name)
    return found


def wait_until_stepping(out: Path, run_id: str, timeout: float = 60.0) -> dict[str, int]:
    """Wait until the run's processes are up and the lockstep has run for a while."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pids = pids_of(run_id)
        # the trace being written is trace.partial.mcap, renamed trace.mcap when it ends
        for trace in (out / "trace.partial.mcap", out / "trace.mcap"):
            if "orchestrator" in pids and trace.exists() and trace.stat().st_size > 200_000:
                return pids
        time.sleep(0.2)
    raise AssertionError(f"run {run_id} did not start stepping within {timeout} s")


def finish(proc: subprocess.Popen[str], timeout: float = 60.0) -> tuple[int, str]:
    _out, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


LINE_TIMEOUT_S = 180.0  # generous: the machine is shared


def start_logged(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    """A process of a run started by hand, its output (both streams) into ``log``."""
    with log.open("wb") as out:
        return subprocess.Popen(argv, cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def cosim_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator.cli", *args]


def wait_for_line(log: Path, text: str, proc: subprocess.Popen[bytes],
                  timeout: float = LINE_TIMEOUT_S) -> None:
    """Wait until ``text`` is in ``log``; fail if ``proc`` ends first."""
    deadline = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, f"{text!r} not in {log}"
        time.sleep(0.1)
