"""Errors every layer may raise, and the exit codes they end in.

Everything here is imported downward: the bus, the run, the trace tools and
the command line all raise `UsageError` for bad input, and the command line
alone turns it into one line on stderr and exit code 2.
"""

from __future__ import annotations

import errno
import signal
from typing import Any

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2  # bad input: one line, nothing started
EXIT_PEER_LOST = 3  # a process whose run ended without it (orchestrator gone, never came)
EXIT_DAMAGED = 4  # a trace tool read a trace with parts that failed their check (CRC, zstd)
EXIT_DIVERGED = 5  # a run diverged (agents/divergence.py): its trace up to then is kept
EXIT_WRITE_FAILED = 6  # what a command writes could not be written (disk full): one line;
# a run whose recording fails this way stops at once, its trace cut short where the disk filled
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + SIGTERM)
EXIT_BROKEN_PIPE = 141  # stdout closed by its reader (`| head`), as a SIGPIPE death (128 + 13)

# a process whose Zenoh session did not close in time says so after its verdict, in a line that
# starts so: never the last word the launcher quotes (orchestrator/run/lineage.py `last_words`)
UNCLEAN_CLOSE = "its Zenoh session did not close cleanly "
TRACE_FILE = "trace.mcap"  # the name of a run's trace in its output folder


DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)  # no room left for what is written


def is_disk_full(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in DISK_FULL


def write_failure(exc: OSError, path: object = None) -> str:
    """One line for a failed write: 'disk full' when it is, naming the file (a write to an
    open file carries no name: ``path`` gives it)."""
    what = "disk full" if is_disk_full(exc) else "cannot write"
    name = exc.filename or path
    where = f" writing {name}" if name else ""
    return f"{what}{where} ({exc.strerror or exc})"


class UsageError(Exception):
    """Bad input found by a command itself; printed as one line, exit code 2."""


class DamagedSelection(Exception):
    """A selection (--topic, --from/--to) that matches nothing in a trace with damaged parts,
    which may hold it: one line, exit EXIT_DAMAGED, as for any damage (not bad input)."""


def empty_selection(problem: str, damage: str | None) -> Exception:
    """The one rule of an empty selection: bad input (exit 2) on a sound trace; on a damaged
    one, damage (exit 4), since the damaged parts may hold what was asked for."""
    if damage is None:
        return UsageError(problem)
    return DamagedSelection(f"{problem}; the damaged parts may hold it: {damage}")


class ScenarioError(UsageError, ValueError):
    """A scenario that cannot run: one line naming the file, the key and the problem."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, turned into an exception so that every `finally` runs."""


class _SignalsDeferred:
    """``with signals_deferred:`` - SIGTERM and SIGINT that arrive inside the block take effect
    at its end, so that what the block does is all done or not at all.

    For a message sent and counted (`orchestrator.bus.mailbox.Outbox.put`: a SIGTERM between
    the two made the recorder find one message more than was counted) and for a child process
    started and filed (the launcher's `Children.start`). Every handler this project installs
    asks `defer` first; nesting is allowed.
    """

    def __init__(self) -> None:
        self.depth = 0
        self.pending: int | None = None

    def defer(self, signum: int) -> bool:
        """Inside a block: remember ``signum`` for its end and tell the handler to do nothing."""
        if self.depth:
            self.pending = signum
            return True
        return False

    def __enter__(self) -> None:
        self.depth += 1

    def __exit__(self, *_exc: object) -> None:
        self.depth -= 1
        if not self.depth and self.pending is not None:
            self.release()

    def release(self) -> None:
        """At the end of the outermost block: the signal that came inside it takes effect."""
        signum, self.pending = self.pending, None
        if signum is not None:
            signal.raise_signal(signum)  # the handler now runs, outside the block


signals_deferred = _SignalsDeferred()


def exit_cleanly_on_sigterm() -> None:
    """SIGTERM raises `Terminated` and SIGINT `KeyboardInterrupt`, both where the process is
    (so that every `finally` runs) but never inside a `signals_deferred` block."""
    def handler(signum: int, _frame: Any) -> None:
        if signals_deferred.defer(signum):
            return
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def interrupted_exit_code(interrupt: BaseException) -> int:
    """143 for SIGTERM (`Terminated`), 130 for Ctrl-C."""
    return EXIT_TERMINATED if isinstance(interrupt, Terminated) else EXIT_INTERRUPTED
