"""A follower node: its controller, its in-links and the values it holds.

`FollowerNode.step` is the whole of step 3 of the lockstep (docs/ARCHITECTURE.md) for one
node: decide each in-link's fate for this step, fetch any newly usable value,
compute u_i and tune Ŵ_i. The agent process fetches from the bus, the
reference from memory; the arithmetic is this one function for both. The
scenario builds nodes (`orchestrator.scenario.model.Scenario.follower_node`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from agents.controller import FollowerController
from agents.divergence import Diverged, nonfinite_control
from agents.links import LEADER, HeldInput
from agents.protocol import State

# (source node, send step) -> the state sent then, or None if it will never come (source lost)
Fetch = Callable[[int, int], State | None]


class NumericalFault(Diverged):
    """A NaN or inf in a control: the run diverged (agents/divergence.py); the line names the
    agent and the step."""


class FollowerNode:
    def __init__(
        self,
        controller: FollowerController,
        in_edges: list[tuple[int, float]],
        inputs: dict[int, HeldInput],
    ) -> None:
        self.controller = controller
        self.node = controller.constants.node
        self.in_edges = in_edges  # (j, a_ij)
        self.inputs = inputs  # source -> receiver-side link, the leader under key 0
        self.held: dict[int, State] = {}
        self.held_step: dict[int, int] = {}  # source -> send step of the value held

    def step(self, k: int, t: float, own: State, fetch: Fetch) -> dict[str, Any]:
        """The control message of step k."""
        decisions = []
        for source, held_input in self.inputs.items():
            fate, _age, changed = held_input.advance(k)
            if changed and (value := fetch(source, held_input.used_step)) is not None:  # type: ignore[arg-type]
                self.held[source] = value
                self.held_step[source] = held_input.used_step  # type: ignore[assignment]
            # the age of the value actually held: it differs from the model's once a source is lost
            held_step = self.held_step.get(source)
            age = None if held_step is None else k - held_step
            decisions.append({"from": source, "fate": fate, "age": age})
        # Before a neighbour's first value arrives its term is left out (as if x_j = x_i).
        neighbours = [(a_ij, self.held[j]) for j, a_ij in self.in_edges if j in self.held]
        control = self.controller.step(own, neighbours, self.held.get(LEADER))
        if not math.isfinite(control["u"]):
            raise NumericalFault(k, t, nonfinite_control(self.node, control["u"]))
        return {"step": k, "t": t, **control, "links": decisions}
