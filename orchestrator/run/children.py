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
from orchestrator.outputs import open_output
from orchestrator.run.lineage import (
    DUMP_HEADER,
    STACK_SIGNAL,
    end_group,
    exit_cause,
    last_words,
    log_tail,
    stack_of,
)
from orchestrator.run.stalls import STATES, process_state

SIGNALS = (signal.SIGINT, signal.SIGTERM)
SETTLE_S = 3.0  # for a process whose token vanished to exit, before it is said to live on
STACK_DUMP_S = 3.0  # for the children told to dump their stacks to have written them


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
        """Every child's whole process group: what its user code forked goes with it."""
        for proc in self.procs.values():
            end_group(proc.pid)

    def start(self, name: str, argv: list[str], secret: str | None = None) -> None:
        """``secret``: one line written to the child's stdin, which is then closed."""
        log = open_output(self.logs / f"{name}.log")  # not through a symlink planted at its name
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

    def exited(self) -> list[str]:
        """The children that have exited, with any code."""
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def wait_all(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass

    def stop(self, names: list[str] | None = None, timeout: float = 5.0) -> None:
        """SIGTERM (they finish cleanly), then, for any that does not, its stack into its log
        and SIGKILL; last, each one's process group, so that nothing its code forked is left."""
        chosen = {n: p for n, p in self.procs.items() if names is None or n in names}
        for proc in chosen.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.send_signal(signal.SIGCONT)  # a stopped (hung) process must run to exit
        deadline = time.monotonic() + timeout
        late = []
        for name, proc in chosen.items():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                late.append(name)
        if late:
            self.dump_stacks(late)  # all at once: STACK_DUMP_S at most, however many
        for name in late:
            self.procs[name].kill()
            self.procs[name].wait()
        for proc in chosen.values():
            end_group(proc.pid)

    def dump_stacks(self, names: list[str]) -> dict[str, str | None]:
        """Have each running child of ``names`` write every thread's stack into its log
        (lineage.STACK_SIGNAL); where each one's main thread was, from that dump (None if it
        wrote none within STACK_DUMP_S; a stopped one's state, which it cannot write)."""
        offsets, found = {}, {}
        for name in names:
            proc = self.procs[name]
            state = process_state(proc.pid)
            if proc.poll() is not None:
                continue
            if state in ("T", "t"):  # it cannot run its handler until it is continued
                found[name] = STATES[state]
                continue
            offsets[name] = (self.logs / f"{name}.log").stat().st_size
            proc.send_signal(STACK_SIGNAL)
            found[name] = None
        sizes: dict[str, int] = {}
        deadline = time.monotonic() + STACK_DUMP_S
        while time.monotonic() < deadline and None in found.values():
            time.sleep(0.1)
            for name, offset in offsets.items():
                if found[name] is not None:
                    continue
                dump = log_tail(self.logs / f"{name}.log", offset)
                # written whole once it has stopped growing (the handler writes it at once)
                if DUMP_HEADER in dump and sizes.get(name) == len(dump):
                    found[name] = stack_of(dump)
                sizes[name] = len(dump)
        return found

    def cause(self, name: str) -> str:
        """``exited with code 3`` or ``was killed by signal 11 (SIGSEGV)``, and its last words."""
        return f"{exit_cause(self.procs[name].returncode)}: {last_words(self.logs / f'{name}.log')}"

    def failure(self, name: str) -> str:
        """One line: who failed, with what code or signal, and the call of user code it died in
        (from its call record, agents/usercode.py) or else the last thing it said."""
        code = self.procs[name].returncode
        inside = usercode.died_in(self._calls(name), code)
        return f"{name} {exit_cause(code)}: {inside}" if inside else f"{name} {self.cause(name)}"


class Progress:
    """Simulated time, steps/s, the real-time factor and ETA on one terminal line, from the run's
    clock; warnings and errors of the run's events on lines of their own."""

    def __init__(self, session: zenoh.Session, topics: Topics, steps: int, h: float,
                 processes: int, children: Children | None = None) -> None:
        """``children``: whose exits explain the orchestrator's "token vanished" (`_event`)."""
        self.subscriber = session.declare_subscriber(topics.clock, zenoh.handlers.RingChannel(1))
        self.events = session.declare_subscriber(topics.all_events, zenoh.handlers.FifoChannel(1024))
        self.steps, self.h, self.processes = steps, h, processes
        self.started = time.monotonic()
        self.last_step = -1
        self.tty = sys.stderr.isatty()
        self.last_print = 0.0
        self.children = children
        self.late: list[str] = []  # who the orchestrator found late at a step deadline
        self.vanished: dict[str, int] = {}  # participant -> the step its token vanished at
        self.said: dict[str, str | None] = {}  # participant -> how it was lost (`settle`)
        self.ended = False  # the orchestrator said the run is over: the others now exit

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
        """A warning or error of the run, on a line of its own (the progress line then goes on).
        A participant whose token vanished is said with what the launcher saw of its process:
        its exit code or signal and its last words, not the token's vanishing."""
        if event is None:
            return
        message = event.get("message")
        if event.get("source") == "orchestrator":
            self.ended = self.ended or event.get("kind") == "end"
            self.late += [str(n) for n in event.get("late") or [] if str(n) not in self.late]
            if isinstance(gone := event.get("vanished"), str):
                self.vanished.setdefault(gone, self.last_step)
                if (said := self.lost_line(gone)) is not None:  # it has exited: say how
                    message = said
        if event.get("level") not in ("warning", "error"):
            return
        prefix = "\n" if self.tty else ""
        print(f"{prefix}{event.get('source')}: {event.get('level')}: {message}",
              file=sys.stderr, flush=True)

    def settle(self, wait_s: float = SETTLE_S) -> None:
        """Judge every participant whose token vanished (`said`): a process that closed its
        session on its way out (SystemExit, Ctrl-C in its code) may take a moment to exit;
        one still there after ``wait_s`` lived on without its session."""
        deadline = time.monotonic() + wait_s
        for name in self.vanished:
            self.said[name] = self.lost_line(name, wait_s=max(0.0, deadline - time.monotonic()))

    def lost_line(self, name: str, wait_s: float | None = None) -> str | None:
        """``agent 2 lost at step 300: its process exited with code 5: ...`` for a participant
        whose token vanished (None if it is no child). A process still there: None if
        ``wait_s`` is None, else after waiting that long for it, that its session, not its
        process, was lost."""
        children = self.children
        if children is None or name not in children.procs:
            return None
        proc = children.procs[name]
        step = self.vanished.get(name, self.last_step)
        when = "before step 0" if step < 0 else f"at step {step}"
        label = name.replace("-", " ") if name.startswith("agent-") else f"the {name}"
        if proc.poll() is None:
            if wait_s is None:
                return None
            try:
                proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                state = STATES.get(process_state(proc.pid) or "", "running")
                return (f"{label} lost {when}: its liveliness token vanished while its process "
                        f"(pid {proc.pid}) was still there, {state}: the bus dropped its "
                        "session (Zenoh's lease ran out: a process stopped, or starved of CPU, "
                        "for longer than that)")
        cause = children.cause(name)
        if proc.returncode == -signal.SIGKILL:  # cosim kills only after the run
            cause = cause.replace("(SIGKILL)", "(SIGKILL, not sent by cosim: the kernel's "
                                  "out-of-memory killer?)", 1)
        return f"{label} lost {when}: its process {cause}"

    def say(self, line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)
        self.subscriber.undeclare()
        self.events.undeclare()
