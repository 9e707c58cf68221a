"""Python's garbage collector kept off the step path, and its pauses measured.

A full collection walks every object the process holds: after the imports of numpy, fmpy and
zenoh that is a few hundred thousand, and one such walk stops the process for milliseconds
(tens of them on a loaded machine) in the middle of whatever step it falls on. Nothing a
process allocates once it steps lives long (messages, buffers of a few steps), so at step 0
(`settle`, from the step −1 handshake's end) each process collects once and freezes what it
holds (`gc.freeze`): later collections walk only what was allocated since, and stay short.
Cycles made while stepping are still collected.

`COSIM_GC=default` leaves the collector as Python sets it (the bench's alternative).
Every process measures its collections from step 0 on (`gc.callbacks`) and reports them in
its row of the trace's process table (`participants`, key `gc`).
"""

from __future__ import annotations

import gc
import os
import time
from typing import Any

GC_ENV = "COSIM_GC"  # "default": no collect-and-freeze at step 0 (the bench's lever)
LONG_PAUSE_S = 0.001  # a collection longer than this is counted apart


class CollectorWatch:
    """How often and how long this process's collector ran, per generation."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.pause_s = [0.0, 0.0, 0.0]
        self.max_s = 0.0
        self.long = 0
        self._began: float | None = None
        self.policy = "default"

    def callback(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._began = time.perf_counter()
            return
        if self._began is None:
            return
        pause, self._began = time.perf_counter() - self._began, None
        generation = int(info.get("generation", 2))
        self.collections[generation] += 1
        self.pause_s[generation] += pause
        self.max_s = max(self.max_s, pause)
        self.long += pause > LONG_PAUSE_S

    def reset(self) -> None:
        self.collections, self.pause_s, self.max_s, self.long = [0, 0, 0], [0.0, 0.0, 0.0], 0.0, 0

    def report(self) -> dict[str, Any]:
        return {"policy": self.policy, "collections": list(self.collections),
                "pause_ms": [round(1e3 * s, 3) for s in self.pause_s],
                "pause_max_ms": round(1e3 * self.max_s, 3), "pauses_over_1ms": self.long,
                "frozen_objects": gc.get_freeze_count()}


_watch: CollectorWatch | None = None


def watch() -> CollectorWatch:
    """This process's watch, installed on first use."""
    global _watch
    if _watch is None:
        _watch = CollectorWatch()
        gc.callbacks.append(_watch.callback)
    return _watch


def settle() -> None:
    """Step 0 is next: collect once and freeze what the start-up left (unless COSIM_GC=default),
    and measure the collector from here on. Idempotent: the recorder and the launcher share a
    process, and each participant of it calls this."""
    current = watch()
    if os.environ.get(GC_ENV) != "default" and current.policy != "frozen":
        gc.collect()
        gc.freeze()
        current.policy = "frozen"
    current.reset()
