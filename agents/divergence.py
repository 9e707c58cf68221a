"""When a run has diverged: the bounds, the check made at every step, and the line that says so.

A run has diverged at the first step k where it has left the region in which
tracking means anything: a follower's disagreement with the leader beyond
`simulation.divergence_bound` (|q_i − q_0|, rad) or its velocity error beyond
`simulation.divergence_velocity_bound` (|q̇_i − q̇_0|, rad/s), or any of those
values not finite, or a control u_i that is not finite. It is a verdict with
its own exit code (docs/FAILURES.md, "Diverged"), not something left to
floating point: an unstable sampled loop grows by a constant factor per step, so
without a bound it runs on to 1e254 rad and reports that as a result.

`cosim reference` (orchestrator/run/reference.py) and the distributed lockstep
(orchestrator/run/lockstep.py) both call `check_states` on x_i(t_k) and x_0(t_k)
before anything of step k is published, so both stop at the same step with the
same line, and the trace holds steps 0..k−1 whole.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from agents.protocol import State

POSITION_KEY = "simulation.divergence_bound"
VELOCITY_KEY = "simulation.divergence_velocity_bound"
# how an outcome that is a divergence begins (summary.json, the sweep's outcome column)
_VERDICT = re.compile(r"diverged at step (\d+) ")


class PlantState(Protocol):
    q: float
    qd: float


@dataclass(frozen=True)
class DivergenceBounds:
    """The scenario's bounds (orchestrator/scenario/defaults.py says why these defaults)."""

    position: float  # [rad] on |q_i − q_0|
    velocity: float  # [rad/s] on |q̇_i − q̇_0|


class Diverged(Exception):
    """The run diverged at ``step``; ``what`` says what crossed which bound, in a few words."""

    def __init__(self, step: int, t: float, what: str) -> None:
        super().__init__(verdict(step, t, what))
        self.step, self.t, self.what = step, t, what

    def record(self) -> dict[str, int | float | str]:
        """The verdict as the trace's end record and summary.json hold it."""
        return {"step": self.step, "t": self.t, "what": self.what}


def verdict(step: int, t: float, what: str) -> str:
    """The one line of a diverged run: its outcome, everywhere it is reported."""
    return f"diverged at step {step} (t = {t:g} s): {what}"


def verdict_step(outcome: str | None) -> int | None:
    """The step of a verdict line, None for any other outcome."""
    match = _VERDICT.match(outcome or "")
    return int(match.group(1)) if match else None


def outcome_of(error: str | None) -> str:
    """A run's outcome in one line: "ok", the verdict if it diverged, else "error: ..."."""
    if error is None:
        return "ok"
    if verdict_step(error) is not None:
        return error
    lines = error.strip().splitlines()
    return f"error: {lines[0] if lines else 'unknown'}"


def crossing(states: Mapping[int, PlantState], leader: State, bounds: DivergenceBounds) -> str | None:
    """What of x_i(t_k), i in order, first left the bounds around x_0(t_k); None if nothing did."""
    q0, qd0 = leader
    if not (math.isfinite(q0) and math.isfinite(qd0)):
        return f"the leader's state (q_0, qd_0) = ({q0}, {qd0}) is not finite"
    for i, x in states.items():
        q, qd = x.q, x.qd
        if not (math.isfinite(q) and math.isfinite(qd)):
            return f"follower {i}'s state (q, qd) = ({q}, {qd}) is not finite"
        if not abs(q - q0) <= bounds.position:
            return (f"|q_{i} - q_0| = {abs(q - q0):.4g} rad is beyond {POSITION_KEY} = "
                    f"{bounds.position:g} rad")
        if not abs(qd - qd0) <= bounds.velocity:
            return (f"|qd_{i} - qd_0| = {abs(qd - qd0):.4g} rad/s is beyond {VELOCITY_KEY} = "
                    f"{bounds.velocity:g} rad/s")
    return None


def check_states(step: int, t: float, states: Mapping[int, PlantState], leader: State,
                 bounds: DivergenceBounds) -> None:
    """Raise `Diverged` if step k's states have left the bounds (`crossing`)."""
    if (what := crossing(states, leader, bounds)) is not None:
        raise Diverged(step, t, what)


def nonfinite_control(node: int, u: float, protocol: str = "das-lewis", sampled: bool = True) -> str:
    """What a control u_i that is NaN or inf is called in the verdict. ``sampled``: a protocol
    whose sampled loop is checked, for which gains too high for h are the likely cause; a
    plug-in's NaN is its own (nothing checked its loop)."""
    if not sampled:
        return f"agent {node}'s control u = {u} is not finite (protocol {protocol}, which returned it)"
    return (f"agent {node}'s control u = {u} is not finite (protocol {protocol}; likely cause: gains "
            "too high for the control period: the sampled loop is unstable)")
