"""The sweep's progress bar on stderr: points done, failures, elapsed time and ETA."""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 24


def _clock(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class Progress:
    """One line, redrawn in place on a terminal and printed whole per point elsewhere (a log)."""

    def __init__(self, total: int, already: int, stream: TextIO = sys.stderr) -> None:
        self.total, self.done, self.diverged, self.errors = total, already, 0, 0
        self.already = already  # finished by an earlier run of the command: not timed here
        self.started = time.monotonic()
        self.stream = stream
        self.tty = stream.isatty()
        self.draw()

    def point_done(self, outcome: str) -> None:
        """Count a point finished in this run (diverged and errors: of this run only)."""
        self.done += 1
        self.diverged += outcome.startswith("diverged")
        self.errors += outcome.startswith("error")
        self.draw()

    def line(self) -> str:
        elapsed = time.monotonic() - self.started
        ran = self.done - self.already
        eta = _clock(elapsed / ran * (self.total - self.done)) if ran else "?"
        filled = BAR_WIDTH * self.done // max(1, self.total)
        return (f"sweep [{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {self.done}/{self.total} points, "
                f"{self.diverged} diverged, {self.errors} errors, {_clock(elapsed)} elapsed, ETA {eta}")

    def draw(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
