"""One follower's controller: the protocol of agents/protocol.py with its state Ŵ_i.

`DasLewis` is the built-in protocol "das-lewis" of the controller interface
(agents/interface.py, docs/PROTOCOL.md §C1); `FollowerController` is its law.
The same classes run inside the agent process and inside the in-process
reference, so both compute bit-identical controls from identical inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.interface import ControllerSetup, Observation
from agents.protocol import (
    Basis,
    State,
    basis_phi,
    control_law,
    local_position_error,
    local_velocity_error,
    make_basis,
    nn_estimate,
    sliding_mode_error,
    tuning_law_step,
)


@dataclass(frozen=True)
class ControllerConstants:
    """What node i knows of itself: its gains and its place in the graph."""

    node: int
    c: float
    lam: float
    kappa: float
    adaptation_gain: float  # Π_i, F_i = Π_i I
    lyapunov_weight: float  # p_i (corrected Lemma 3, the chapter's, or 1 for the local variant)
    in_degree: float  # d_i
    pinning_gain: float  # b_i
    h: float  # control period


@dataclass
class FollowerController:
    constants: ControllerConstants
    basis: Basis
    weights: list[float] = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        # plain floats (see basis_phi); each step makes a new list, so a sent "W" never changes
        self.weights = [0.0] * self.basis.size if self.weights is None else [float(w) for w in self.weights]

    def step(
        self, own: State, neighbours: list[tuple[float, State]], leader: State | None,
        adapt: bool = True,
    ) -> dict[str, float | list[float]]:
        """Control for this period from what the node received; then tune Ŵ over the period.

        ``neighbours`` holds (a_ij, x_j) for the in-neighbours whose value the
        node holds; ``leader`` is x_0 if pinned and known, else None. ``adapt``: tune Ŵ
        (else it is held over the period; das-lewis-age's gate (A3)).
        """
        k = self.constants
        e1 = local_position_error(own, neighbours, leader, k.pinning_gain)
        e2 = local_velocity_error(own, neighbours, leader, k.pinning_gain)
        r = sliding_mode_error(e1, e2, k.lam)
        phi = basis_phi(self.basis, own)
        weights_used = self.weights
        f_hat = nn_estimate(weights_used, phi)
        u = control_law(r, e2, f_hat, k.c, k.lam, k.in_degree, k.pinning_gain)
        if adapt:
            self.weights = tuning_law_step(
                weights_used, phi, r, k.adaptation_gain, k.kappa, k.lyapunov_weight,
                k.in_degree, k.pinning_gain, k.h,
            )
        return {
            "u": u,
            "e1": e1,
            "e2": e2,
            "r": r,
            "f_hat": f_hat,
            "W": weights_used,
        }


def constants_of(setup: ControllerSetup) -> ControllerConstants:
    """Node i's constants of (28)-(30) from its setup: λ, c and p_i as the scenario resolved them."""
    control, derived = setup.control, setup.derived
    return ControllerConstants(
        node=setup.node, c=derived["c"], lam=derived["lambda"], kappa=float(control["kappa"]),
        adaptation_gain=float(control["adaptation_gain"]),
        lyapunov_weight=derived["lyapunov_weight"], in_degree=setup.in_degree,
        pinning_gain=setup.pinning_gain, h=setup.h,
    )


def basis_of(setup: ControllerSetup) -> Basis:
    """Node i's seeded log-sigmoid basis φ_i (docs/PROTOCOL.md §4)."""
    control = setup.control
    return make_basis(int(control["neurons"]), float(control["slope"]), setup.seed, setup.node,
                      float(control["input_scale"]))


class DasLewis:
    """control.protocol = "das-lewis": Theorem 1's protocol, (4), (5), (14), (28), (30)."""

    def __init__(self, setup: ControllerSetup) -> None:
        self.law = FollowerController(constants_of(setup), basis_of(setup))

    def step(self, observation: Observation) -> dict[str, float | list[float]]:
        """u, e1, e2, r, f_hat and the W the control used; values are used as held, whatever their age."""
        neighbours = [(held.weight, held.state) for held in observation.neighbours]
        leader = None if observation.leader is None else observation.leader.state
        return self.law.step(observation.own, neighbours, leader)
