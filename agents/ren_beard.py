"""control.protocol = "ren-beard": second-order consensus with a leader, PD form (docs/PROTOCOL.md §C3).

W. Ren and R. W. Beard, *Distributed Consensus in Multi-vehicle Cooperative
Control*, Springer, 2008 (its double-integrator algorithms), and W. Ren, "On
consensus algorithms for double-integrator dynamics", IEEE TAC 53(6), 2008:
each node is driven by the weighted position and velocity differences to its
neighbours and, if pinned, to the leader. No model of the plant and no
learning: gravity and damping are left to the error.
"""

from __future__ import annotations

from agents.interface import ControllerSetup, Observation
from agents.protocol import local_position_error, local_velocity_error


def consensus_pd(e1: float, e2: float, gain: float, gamma: float) -> float:
    """u_i = k (e_i¹ + γ e_i²)   (RB1), i.e. k Σ_j a_ij[(x_j¹−x_i¹) + γ(x_j²−x_i²)] + k b_i[...]."""
    return gain * (e1 + gamma * e2)


class RenBeardController:
    """(4), (5) on the held values, then (RB1)."""

    def __init__(self, setup: ControllerSetup) -> None:
        self.pinning_gain = setup.pinning_gain
        self.gain = float(setup.control["consensus_gain"])
        self.gamma = float(setup.control["consensus_gamma"])

    def step(self, observation: Observation) -> dict[str, float]:
        neighbours = [(held.weight, held.state) for held in observation.neighbours]
        leader = None if observation.leader is None else observation.leader.state
        e1 = local_position_error(observation.own, neighbours, leader, self.pinning_gain)
        e2 = local_velocity_error(observation.own, neighbours, leader, self.pinning_gain)
        return {"u": consensus_pd(e1, e2, self.gain, self.gamma), "e1": e1, "e2": e2}
