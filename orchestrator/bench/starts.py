"""Consecutive starts of a short run: does every one reach step 0 and finish, and how fast?

Each start is a whole `cosim run` (launcher, router, recorder, every process)
of a few dozen steps, by default in the peer mesh (``--mesh``), with a timeout
of its own. A start that does not finish within it is a stall: its run is
stopped with SIGTERM and its folder (trace, logs of every process, the
launcher's console) kept. A start's time to step 0 is from the launch of
`cosim run` to the recorder's arrival time of the first clock tick, both on the
wall clock (the trace has no other); a tick outside the start's own wall-clock
span means the machine's clock was set meanwhile, and that start's figure is
left out (``clock_moved``). Its handshake time is what the orchestrator logs
for step −1.

    .venv/bin/python scripts/starts.py [--starts 200] [--duration 0.03] [--no-mesh] [--out runs/starts]

(`make starts`). It exits 1 unless every start completed.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from orchestrator.errors import TRACE_FILE
from orchestrator.scenario import REPO_ROOT
from orchestrator.trace.reader import TraceContents, iter_records

START_TIMEOUT_S = 120.0  # a start not finished by then is a stall (the step deadline is far shorter)
HANDSHAKE_LINE = re.compile(r"step -1 handshake complete in ([0-9.]+) s")


@dataclass
class Start:
    """How one start went."""

    number: int
    code: int | None  # None: stalled, stopped after the timeout
    stepping: bool  # the trace holds the clock tick of step 0
    steps: int  # steps the run's summary counts
    complete: bool  # the recording is complete
    to_step0_s: float | None  # from the launch to step 0's clock tick
    handshake_s: float | None  # the step −1 handshake, as the orchestrator logged it
    wall_s: float
    clock_moved: bool = False  # the wall clock was set during the start: no time to step 0
    kept: str | None = None  # the folder of a start that went wrong

    @property
    def ok(self) -> bool:
        return self.code == 0 and self.stepping and self.complete


def first_tick_ns(trace: Path) -> int | None:
    """The recorder's arrival time (ns since the epoch) of the first clock tick."""
    if not trace.exists():
        return None
    for topic, message in iter_records(trace, TraceContents()):
        if topic.endswith("/clock"):
            return int(message.publish_time)
    return None


def one_start(number: int, out: Path, scenario: str = "default", duration: float = 0.03,
              mesh: bool = True, timeout: float = START_TIMEOUT_S, keep: bool = False) -> Start:
    """One `cosim run` of ``duration`` simulated seconds into ``out``; the folder is removed if
    all went well (unless ``keep``)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    console = out.parent / f"{out.name}.console.log"
    argv = [sys.executable, "-m", "orchestrator.cli", "run", scenario, "--duration", repr(duration),
            "--out", str(out), "--force", *(["--mesh"] if mesh else [])]
    launched_ns = time.time_ns()
    started = time.perf_counter()
    with open(console, "wb") as log:
        proc = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        try:
            code: int | None = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            code = None
            proc.send_signal(signal.SIGTERM)  # the launcher stops its children, finishes the trace
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    wall = time.perf_counter() - started
    ended_ns = time.time_ns()
    tick = first_tick_ns(out / TRACE_FILE)
    clock_moved = tick is not None and not launched_ns <= tick <= ended_ns
    summary_file = out / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    log = out / "logs" / "orchestrator.log"
    handshake = HANDSHAKE_LINE.search(log.read_text(errors="replace")) if log.exists() else None
    start = Start(number, code, tick is not None, int(summary.get("steps") or 0),
                  bool((summary.get("recording") or {}).get("complete")),
                  None if tick is None or clock_moved else (tick - launched_ns) / 1e9,
                  float(handshake.group(1)) if handshake else None, wall, clock_moved)
    if out.exists():
        shutil.move(console, out / "console.log")
    if start.ok and not keep:
        shutil.rmtree(out, ignore_errors=True)
    else:
        start.kept = str(out)
    return start


def report(starts: list[Start], mesh: bool) -> dict[str, object]:
    times = sorted(s.to_step0_s for s in starts if s.to_step0_s is not None)
    handshakes = sorted(s.handshake_s for s in starts if s.handshake_s is not None)
    slowest = max((s for s in starts if s.to_step0_s is not None), key=lambda s: s.to_step0_s or 0.0,
                  default=None)
    return {"mesh": mesh, "starts": len(starts),
            "stepping": sum(s.stepping for s in starts),
            "completed": sum(s.ok for s in starts),
            "stalls": [s.number for s in starts if s.code is None],
            "failed": [s.number for s in starts if s.code is not None and not s.ok],
            "clock_moved": [s.number for s in starts if s.clock_moved],
            "to_step0_s": {"median": times[len(times) // 2] if times else None,
                           "max": times[-1] if times else None,
                           "slowest_start": slowest.number if slowest else None},
            "handshake_s": {"median": handshakes[len(handshakes) // 2] if handshakes else None,
                            "max": handshakes[-1] if handshakes else None},
            "kept": [s.kept for s in starts if s.kept]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--starts", type=int, default=200)
    p.add_argument("--duration", type=float, default=0.03,
                   help="simulated seconds per start (default 0.03: 30 steps of the default scenario)")
    p.add_argument("--scenario", default="default")
    p.add_argument("--no-mesh", action="store_true", help="clients of the router instead of the mesh")
    p.add_argument("--timeout", type=float, default=START_TIMEOUT_S, help="seconds before a start is a stall")
    p.add_argument("--out", type=Path, default=REPO_ROOT / "runs" / "starts")
    args = p.parse_args(argv)
    mesh = not args.no_mesh
    starts = []
    for number in range(1, args.starts + 1):
        start = one_start(number, args.out / f"start-{number:03d}", args.scenario, args.duration, mesh,
                          args.timeout)
        starts.append(start)
        what = "ok" if start.ok else ("STALL" if start.code is None else f"FAILED (code {start.code})")
        to0 = "-" if start.to_step0_s is None else f"{start.to_step0_s:.2f} s"
        print(f"start {number}/{args.starts}: {what}, step 0 after {to0}"
              + (f", kept {start.kept}" if start.kept else ""), file=sys.stderr, flush=True)
    result = report(starts, mesh)
    result["runs"] = [asdict(s) for s in starts]
    (args.out / "starts.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "runs"}, indent=2))
    return 0 if result["completed"] == len(starts) else 1


if __name__ == "__main__":
    sys.exit(main())
