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
from agents.protocol import (
    State,
    basis_phi,
    control_law,
    local_position_error,
    local_velocity_error,
    nn_estimate,
    sliding_mode_error,
    tuning_law_step,
)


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
        law, k = self.law, self.law.constants
        h = observation.h
        neighbours = [(held.weight, carried_forward(held.state, held.age, h))
                      for held in observation.neighbours]
        held_leader = observation.leader
        leader = None if held_leader is None else carried_forward(held_leader.state, held_leader.age, h)
        own = observation.own
        e1 = local_position_error(own, neighbours, leader, k.pinning_gain)
        e2 = local_velocity_error(own, neighbours, leader, k.pinning_gain)
        r = sliding_mode_error(e1, e2, k.lam)
        phi = basis_phi(law.basis, own)
        weights_used = law.weights
        f_hat = nn_estimate(weights_used, phi)
        u = control_law(r, e2, f_hat, k.c, k.lam, k.in_degree, k.pinning_gain)
        adapting = fresh_enough(observation.neighbours, held_leader, self.max_age)
        if adapting:
            law.weights = tuning_law_step(
                weights_used, phi, r, k.adaptation_gain, k.kappa, k.lyapunov_weight,
                k.in_degree, k.pinning_gain, k.h,
            )
        return {"u": u, "e1": e1, "e2": e2, "r": r, "f_hat": f_hat, "W": weights_used,
                "adapting": 1 if adapting else 0}
