"""One follower's controller: the protocol of agents/protocol.py with its state Ŵ_i.

The same class runs inside the agent process and inside the in-process
reference, so both compute bit-identical controls from identical inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.protocol import (
    Basis,
    State,
    basis_phi,
    control_law,
    local_position_error,
    local_velocity_error,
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
        self, own: State, neighbours: list[tuple[float, State]], leader: State | None
    ) -> dict[str, float | list[float]]:
        """Control for this period from what the node received; then tune Ŵ over the period.

        ``neighbours`` holds (a_ij, x_j) for the in-neighbours whose value the
        node holds; ``leader`` is x_0 if pinned and known, else None.
        """
        k = self.constants
        e1 = local_position_error(own, neighbours, leader, k.pinning_gain)
        e2 = local_velocity_error(own, neighbours, leader, k.pinning_gain)
        r = sliding_mode_error(e1, e2, k.lam)
        phi = basis_phi(self.basis, own)
        weights_used = self.weights
        f_hat = nn_estimate(weights_used, phi)
        u = control_law(r, e2, f_hat, k.c, k.lam, k.in_degree, k.pinning_gain)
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
