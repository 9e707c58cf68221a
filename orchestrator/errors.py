"""Errors every layer may raise, and the exit codes they end in.

Everything here is imported downward: the bus, the run, the trace tools and
the command line all raise `UsageError` for bad input, and the command line
alone turns it into one line on stderr and exit code 2.
"""

from __future__ import annotations

import signal
from typing import Any

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2  # bad input: one line, nothing started
EXIT_PEER_LOST = 3  # a process whose run ended without it (orchestrator gone, never came)
EXIT_DAMAGED = 4  # a trace tool read a trace with parts that failed their check (CRC, zstd)
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + SIGTERM)
EXIT_BROKEN_PIPE = 141  # stdout closed by its reader (`| head`), as a SIGPIPE death (128 + 13)

TRACE_FILE = "trace.mcap"  # the name of a run's trace in its output folder


class UsageError(Exception):
    """Bad input found by a command itself; printed as one line, exit code 2."""


class ScenarioError(UsageError, ValueError):
    """A scenario that cannot run: one line naming the file, the key and the problem."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, turned into an exception so that every `finally` runs."""


def exit_cleanly_on_sigterm() -> None:
    def handler(signum: int, _frame: Any) -> None:
        raise Terminated(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)


def interrupted_exit_code(interrupt: BaseException) -> int:
    """143 for SIGTERM (`Terminated`), 130 for Ctrl-C."""
    return EXIT_TERMINATED if isinstance(interrupt, Terminated) else EXIT_INTERRUPTED
