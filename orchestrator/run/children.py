"""The child processes of `cosim run`, and the progress line that follows the run's clock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from agents import usercode
from orchestrator.bus.codec import clock_message, decode
from orchestrator.bus.topics import Topics
from orchestrator.errors import Terminated, signals_deferred

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Children:
    """The processes of the run, their logs and their fate."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.stopping = False  # the run is over or being stopped: clean-up has begun

    def take_signals(self) -> dict[int, Any]:
        """Make SIGINT and SIGTERM ours (`on_signal`) for the run; the handlers they had."""
        return {signum: signal.signal(signum, self.on_signal) for signum in SIGNALS}

    def give_back_signals(self, previous: dict[int, Any]) -> None:
        for signum, handler in previous.items():
            signal.signal(signum, handler)

    def on_signal(self, signum: int, _frame: Any) -> None:
        """The first Ctrl-C or SIGTERM stops the run (raised where the run is, so that its
        clean-up runs); any later one, which may land inside that clean-up, kills every child
        at once, so that no signal can leave a child behind.

        The flag is set here, in the handler, so that no second signal can find it unset.
        """
        if signals_deferred.defer(signum):
            return
        if not self.stopping:
            self.stopping = True
            raise (Terminated if signum == signal.SIGTERM else KeyboardInterrupt)(f"signal {signum}")
        print(f"\nsignal {signum} during clean-up: killing the run's processes", file=sys.stderr,
              flush=True)
        self.kill_all()

    def kill_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()

    def start(self, name: str, argv: list[str], secret: str | None = None) -> None:
        """``secret``: one line written to the child's stdin, which is then closed."""
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 - owned by the child
        with signals_deferred:  # a child started but not filed here would never be stopped
            proc = self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "orchestrator.cli", *argv],
                stdout=log, stderr=subprocess.STDOUT,
                # the call of user code it is in, read if it dies (agents/usercode.py)
                env={**os.environ, usercode.ENV_RECORD: str(self._calls(name))},
                stdin=subprocess.DEVNULL if secret is None else subprocess.PIPE,
                start_new_session=True,  # Ctrl-C reaches us only; we stop them in order
            )
        log.close()
        if proc.stdin is not None:
            try:  # a few bytes into an empty pipe: never blocks
                proc.stdin.write(secret.encode() + b"\n")  # type: ignore[union-attr]
                proc.stdin.close()
            except BrokenPipeError:
                pass  # the child is gone already; supervision says why

    def _calls(self, name: str) -> Path:
        return self.logs / f".{name}.calls"

    def failed(self) -> list[str]:
        """The children that ended with an error, or inside a call of user code (an FMU's exit(0))."""
        ended = [(usercode.died_in(self._calls(n), p.returncode) is None, n)  # user code's first:
                 for n, p in self.procs.items() if p.poll() is not None]  # the others follow it
        return [n for outside, n in sorted(ended, key=lambda e: e[0])
                if not outside or self.procs[n].returncode != 0]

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
        code = self.procs[name].returncode
        return f"{name} exited with code {code}: {usercode.died_in(self._calls(name), code) or last}"


class Progress:
    """Simulated time, steps/s, the real-time factor and ETA on one terminal line, from the run's
    clock; warnings and errors of the run's events on lines of their own."""

    def __init__(self, session: zenoh.Session, topics: Topics, steps: int, h: float,
                 processes: int) -> None:
        self.subscriber = session.declare_subscriber(topics.clock, zenoh.handlers.RingChannel(1))
        self.events = session.declare_subscriber(topics.all_events, zenoh.handlers.FifoChannel(1024))
        self.steps, self.h, self.processes = steps, h, processes
        self.started = time.monotonic()
        self.last_step = -1
        self.tty = sys.stderr.isatty()
        self.last_print = 0.0

    def update(self) -> None:
        sample = self.subscriber.try_recv()
        if sample is not None and (tick := clock_message(sample.payload.to_bytes())) is not None:
            if self.last_step < 0:
                self.started = time.monotonic()  # rates count from step 0, not from the launch
            self.last_step = tick["step"]
        while (event := self.events.try_recv()) is not None:
            self._event(decode(event.payload.to_bytes()))
        now = time.monotonic()
        if not self.tty and now - self.last_print < 5.0:
            return
        self.last_print = now
        print(("\r" + self._line(now)) if self.tty else self._line(now), end="" if self.tty else "\n",
              file=sys.stderr, flush=True)

    def simulated_s(self) -> float:
        """The simulated time the run's clock has reached."""
        return (self.last_step + 1) * self.h

    def _line(self, now: float) -> str:
        if self.last_step < 0:
            return f"starting {self.processes} processes..."
        done = self.last_step + 1
        elapsed = max(1e-9, now - self.started)
        rate = done / elapsed
        eta = (self.steps - done) / rate
        return (f"t = {done * self.h:8.3f} s / {self.steps * self.h:g} s  {rate:7.0f} steps/s  "
                f"real-time factor {done * self.h / elapsed:5.2f}  ETA {eta:6.1f} s")

    def _event(self, event: dict[str, Any] | None) -> None:
        """A warning or error of the run, on a line of its own (the progress line then goes on)."""
        if event is None or event.get("level") not in ("warning", "error"):
            return
        prefix = "\n" if self.tty else ""
        print(f"{prefix}{event.get('source')}: {event.get('level')}: {event.get('message')}",
              file=sys.stderr, flush=True)

    def say(self, line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)
        self.subscriber.undeclare()
        self.events.undeclare()
