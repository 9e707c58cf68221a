"""A test-only hook that makes a process of a run raise, to prove that every process still exits.

``COSIM_TEST_FAULT="agent-3:0,leader:400"`` makes agent 3 raise `InjectedFault` as
soon as its Zenoh session is open, and the leader when it takes its 400th
message from its inbox (mid-run). Names are participant names, and
"launcher" (`cosim run` itself: 0 is just after its router opened, N its Nth
look at the children). Unset, as in every real run, nothing happens. Only
tests/system/test_bounded_exit.py and test_bench.py set it.
"""

from __future__ import annotations

import os

ENV = "COSIM_TEST_FAULT"


class InjectedFault(RuntimeError):
    """The exception `COSIM_TEST_FAULT` asked for."""


class FaultPlan:
    """When ``name`` is to raise: after ``ticks`` more calls of `tick`."""

    def __init__(self, name: str, ticks: int) -> None:
        self.name = name
        self.ticks = ticks

    def tick(self) -> None:
        self.ticks -= 1
        if self.ticks < 0:
            raise InjectedFault(f"{self.name}: fault injected by {ENV}")


def fault_plan(name: str) -> FaultPlan | None:
    """The fault planned for ``name``, or None (always, unless a test set `ENV`)."""
    for spec in os.environ.get(ENV, "").split(","):
        who, _, when = spec.partition(":")
        if who == name and when.isdecimal():
            return FaultPlan(name, int(when))
    return None
