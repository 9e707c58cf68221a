"""control.protocol = "das-lewis-age": Das–Lewis with each held value carried over its age
(docs/PROTOCOL.md §C2), one equation per function.

A value node i holds from node j was sent `τ_j` steps ago. The chapter's protocol
uses it as if it were x_j now; this one carries it forward over `τ_j h` with the
velocity j reported, and lets the tuning law (30) adapt only while every value
it used is at most `control.adapt_max_age` steps old. With every age 0 both
corrections vanish and the control is Das–Lewis's to the bit.
"""

from __future__ import annotations

from agents.controller import FollowerController, basis_of, constants_of
from agents.interface import ControllerSetup, Held, Observation
from agents.protocol import State


def carried_forward(state: State, age: int, h: float) -> State:
    """x̂_j = (x_j¹ + τ_j h x_j², x_j²): the held value moved over its age at its reported velocity (A1)."""
    position, velocity = state
    return (position + (age * h) * velocity, velocity)


def fresh_enough(neighbours: tuple[Held, ...], leader: Held | None, max_age: int) -> bool:
    """Adapt only when every value used is at most τ_max steps old (A3)."""
    if leader is not None and leader.age > max_age:
        return False
    return all(held.age <= max_age for held in neighbours)


class AgeAwareController:
    """(A1) in (4)-(5), then (14), (28) as Das–Lewis, and (30) gated by (A3)."""

    def __init__(self, setup: ControllerSetup) -> None:
        self.law = FollowerController(constants_of(setup), basis_of(setup))
        self.max_age = int(setup.control["adapt_max_age"])

    def step(self, observation: Observation) -> dict[str, float | list[float]]:
        h = observation.h
        neighbours = [(held.weight, carried_forward(held.state, held.age, h))
                      for held in observation.neighbours]
        held_leader = observation.leader
        leader = None if held_leader is None else carried_forward(held_leader.state, held_leader.age, h)
        adapting = fresh_enough(observation.neighbours, held_leader, self.max_age)
        signals = self.law.step(observation.own, neighbours, leader, adapt=adapting)
        return {**signals, "adapting": 1 if adapting else 0}
