"""`cosim run`: start the listening endpoint and every process of a run, watch them, clean up.

Order: router (in this process), recorder, leader, agents, orchestrator. The
orchestrator waits for everyone's liveliness token before step 0. When it
exits, the others finish by themselves (the end-of-run event); whatever is
still running after a grace period is terminated, so no process is left.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from orchestrator.bus import free_loopback_port, open_router, port_in_use
from orchestrator.processes_cli import Terminated, _load, exit_cleanly_on_sigterm

GRACE_S = 15.0  # for the others to finish after the orchestrator exits
ORCHESTRATOR_VERDICT_S = 3.0  # after a child failed, for the orchestrator to say why
RECORDER_FINISH_S = 15.0  # for the recorder to record the end of the run and close the file


def _child_arguments(args: argparse.Namespace, scenario: Any, run_id: str, endpoint: str) -> list[str]:
    common = [scenario.source, "--run-id", run_id, "--endpoint", endpoint]
    for override in args.overrides:
        common += ["--set", override]
    if args.duration is not None:
        common += ["--duration", repr(args.duration)]
    if args.seed is not None:
        common += ["--seed", str(args.seed)]
    if args.loss is not None:
        common += ["--loss", repr(args.loss)]
    return common


class Children:
    """The processes of the run, their logs and their fate."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, argv: list[str]) -> None:
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 - owned by the child
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "orchestrator.cli", *argv],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C reaches us only; we stop them in order
        )
        log.close()

    def failed(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None and p.returncode != 0]

    def wait_all(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass

    def stop(self, names: list[str] | None = None, timeout: float = 5.0) -> None:
        """SIGTERM (they finish cleanly), then SIGKILL for any that does not."""
        chosen = [p for n, p in self.procs.items() if names is None or n in names]
        for proc in chosen:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.send_signal(signal.SIGCONT)  # a stopped (hung) process must run to exit
        deadline = time.monotonic() + timeout
        for proc in chosen:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def failure(self, name: str) -> str:
        """One line: who failed, with what code, and the last thing it said."""
        lines = (self.logs / f"{name}.log").read_text(errors="replace").strip().splitlines()
        last = lines[-1] if lines else "(no output)"
        return f"{name} exited with code {self.procs[name].returncode}: {last}"


class Progress:
    """Simulated time, steps/s and ETA on one terminal line, from the run's clock topic."""

    def __init__(self, session: zenoh.Session, clock_key: str, steps: int, h: float) -> None:
        self.subscriber = session.declare_subscriber(clock_key, zenoh.handlers.RingChannel(1))
        self.steps, self.h = steps, h
        self.started = time.monotonic()
        self.last_step = -1
        self.tty = sys.stderr.isatty()
        self.last_print = 0.0

    def update(self) -> None:
        sample = self.subscriber.try_recv()
        if sample is not None:
            self.last_step = json.loads(sample.payload.to_bytes())["step"]
        now = time.monotonic()
        if not self.tty and now - self.last_print < 5.0:
            return
        self.last_print = now
        done = self.last_step + 1
        rate = done / max(1e-9, now - self.started)
        eta = (self.steps - done) / rate if rate > 0 else float("inf")
        line = (f"t = {done * self.h:8.3f} s / {self.steps * self.h:g} s  "
                f"{rate:7.0f} steps/s  ETA {eta:6.1f} s")
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n",
              file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)
        self.subscriber.undeclare()


def launch(args: argparse.Namespace) -> int:
    from orchestrator.cli import UsageError, _prepare_out

    exit_cleanly_on_sigterm()
    scenario, run_id = _load(args)  # every check of the input happens here, before any process
    if args.port is not None and port_in_use("127.0.0.1", args.port):
        raise UsageError(f"--port {args.port}: port already in use on 127.0.0.1")
    if args.live and port_in_use("127.0.0.1", args.live_port):
        raise UsageError(f"--live-port {args.live_port}: port already in use on 127.0.0.1")
    out = _prepare_out(args.out, scenario.name, args.force)
    for stale in ("summary.json", "recording.json"):
        (out / stale).unlink(missing_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{args.port or free_loopback_port()}"
    router = open_router(endpoint)
    children = Children(out / "logs")
    progress = Progress(router, f"cosim/{run_id}/clock", scenario.steps, scenario.h)
    live = None
    if args.live:
        from orchestrator.live import LiveView
        from orchestrator.trace import Topics

        live = LiveView(router, Topics(run_id), args.live_port)
        print(f"live view: Foxglove WebSocket on ws://127.0.0.1:{live.port}", file=sys.stderr, flush=True)
    started = time.perf_counter()
    code, problem = 0, None
    try:
        common = _child_arguments(args, scenario, run_id, endpoint)
        children.start("recorder", ["record", *common, "--out", str(out)])
        children.start("leader", ["leader", *common])
        for i in scenario.followers:
            children.start(f"agent-{i}", ["agent", *common, "--id", str(i)])
        children.start("orchestrator", ["orchestrator", *common, *(["--realtime"] if args.realtime else [])])
        problem = supervise(children, progress, scenario.data["simulation"]["on_agent_loss"] == "abort")
        children.wait_all(GRACE_S)
    except KeyboardInterrupt as interrupt:
        code = 143 if isinstance(interrupt, Terminated) else 130
        problem = "interrupted"
    finally:
        progress.close()
        if live is not None:
            live.close()
        # everyone but the recorder first; the recorder then finishes by itself once it has
        # recorded the end of the run, and is only signalled if it does not
        children.stop([n for n in children.procs if n != "recorder"])
        children.wait_all(RECORDER_FINISH_S)
        children.stop(["recorder"], timeout=10.0)
        router.close()
    return report(args, scenario, run_id, out, children, problem, code, time.perf_counter() - started)


def supervise(children: Children, progress: Progress, abort_on_loss: bool) -> str | None:
    """Wait for the orchestrator, showing progress; return what went wrong, if anything."""
    orchestrator = children.procs["orchestrator"]
    while orchestrator.poll() is None:
        # under hold/zero a lost agent is the orchestrator's business, not a failure
        failed = [n for n in children.failed()
                  if n != "orchestrator" and (abort_on_loss or not n.startswith("agent-"))]
        if failed:
            # the orchestrator notices too and says more (which step, which policy)
            try:
                orchestrator.wait(timeout=ORCHESTRATOR_VERDICT_S)
            except subprocess.TimeoutExpired:
                return children.failure(failed[0])
            break
        progress.update()
        time.sleep(0.2)
    progress.update()
    return children.failure("orchestrator") if orchestrator.returncode != 0 else None


def report(args: argparse.Namespace, scenario: Any, run_id: str, out: Path, children: Children,
           problem: str | None, code: int, wall: float) -> int:
    """summary.json from the trace, the summary on the terminal, and the exit code."""
    from orchestrator.cli import print_summary, write_summary
    from orchestrator.metadata import gains_report
    from orchestrator.metrics import trace_metrics
    from orchestrator.tracefile import read_metadata

    trace = out / "trace.mcap"
    if not trace.exists():
        print(f"cosim run: no trace was written ({problem})", file=sys.stderr)
        return code or 1
    meta = read_metadata(trace)
    end = meta.get("end") or {}
    lost = {f"agent-{i}" for i in end.get("lost_agents", [])}
    for name in children.failed():
        if problem is None and name not in lost:
            problem = children.failure(name)
    metrics, _ = trace_metrics(trace)
    recording = meta.get("recording", {"published": None, "recorded": None, "complete": False})
    summary: dict[str, Any] = {"mode": "distributed", "scenario": scenario.name, "run_id": run_id,
                               **metrics, "wall_time_s": wall, "gains": gains_report(scenario),
                               "recording": recording, "processes": len(children.procs) + 1,
                               "pids": {n: p.pid for n, p in children.procs.items()},
                               "launcher_cpu_s": time.process_time(),  # the router lives here
                               "error": problem}
    if args.realtime and end:
        summary["realtime"] = end.get("realtime")
    if lost:
        summary["lost_agents"] = sorted(lost)
        print(f"cosim run: warning: {', '.join(sorted(lost))} lost during the run; "
              f"policy {end.get('policy')} kept the run going", file=sys.stderr)
    write_summary(out, summary)
    print_summary(summary)
    print(f"recording: {recording.get('recorded')} of {recording.get('published')} messages "
          f"({'complete' if recording.get('complete') else 'INCOMPLETE'})")
    print(f"trace: {trace}\nsummary: {out / 'summary.json'}")
    if problem:
        print(f"cosim run: {problem}", file=sys.stderr)
        return code or 1
    if not recording.get("complete"):
        print("cosim run: the recording is incomplete (see summary.json 'recording')", file=sys.stderr)
        return 1
    return code
