"""The cooperative tracking protocol of Theorem 1 (docs/PROTOCOL.md §3-§4), one equation per function.

Everything here is what node i can compute from what it receives: its own
measured state x_i, its in-neighbours' states x_j, the leader's x_0 if it is
pinned, and its own constants (a_ij, d_i, b_i, p_i, λ, c, κ, Π).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

State = tuple[float, float]  # (x¹, x²) = (position, velocity)


@dataclass(frozen=True)
class Basis:
    """φ(x): η log-sigmoid units 1/(1+e^{−k s}), s = vᵀx + β, fixed seeded v and β."""

    input_weights: np.ndarray  # (η, 2)
    biases: np.ndarray  # (η,)
    slope: float

    @property
    def size(self) -> int:
        return len(self.biases)

    @cached_property
    def units(self) -> tuple[tuple[float, float, float], ...]:
        """(v_q, v_qd, β) of each unit as plain floats, for `basis_phi`."""
        return tuple(zip(self.input_weights[:, 0].tolist(), self.input_weights[:, 1].tolist(),
                         self.biases.tolist(), strict=True))


def make_basis(neurons: int, slope: float, seed: int, node: int, input_scale: float = 1.0) -> Basis:
    """Seeded fixed input layer of node ``node``: weights and biases ~ U(−s, s)."""
    rng = np.random.default_rng([seed, node, 0xB45])
    input_weights = rng.uniform(-input_scale, input_scale, size=(neurons, 2))
    biases = rng.uniform(-input_scale, input_scale, size=neurons)
    return Basis(input_weights=input_weights, biases=biases, slope=slope)


def basis_phi(basis: Basis, x: State) -> list[float]:
    """φ_i(x_i) ∈ R^η, the log-sigmoid activations (docs/PROTOCOL.md §4).

    Plain floats, not numpy: for η ≈ 10 numpy's cost per call is several times the
    arithmetic, and this runs once per agent per step (docs/BENCHMARKS.md, "Inspection").
    """
    position, velocity = x
    slope = basis.slope
    phi = []
    for v_q, v_qd, bias in basis.units:
        try:
            decay = math.exp(-slope * (v_q * position + v_qd * velocity + bias))
        except OverflowError:  # e^{-k s} → inf for a huge state: φ → 0, which is right
            decay = math.inf
        phi.append(1.0 / (1.0 + decay))
    return phi


def nn_estimate(weights: Sequence[float], phi: Sequence[float]) -> float:
    """f̂_i = Ŵ_iᵀ φ_i(x_i), the network's estimate of the unknown dynamics (docs/PROTOCOL.md §4)."""
    estimate = 0.0
    for w, p in zip(weights, phi, strict=True):
        estimate += w * p
    return estimate


def _neighbourhood_error(
    own: State, neighbours: list[tuple[float, State]], leader: State | None, pinning_gain: float,
    component: int,
) -> float:
    """Σ_j a_ij (x_j^k − x_i^k) + b_i (x_0^k − x_i^k) for component k of the state."""
    error = 0.0
    for a_ij, x_j in neighbours:
        error += a_ij * (x_j[component] - own[component])
    if leader is not None:
        error += pinning_gain * (leader[component] - own[component])
    return error


def local_position_error(
    own: State, neighbours: list[tuple[float, State]], leader: State | None, pinning_gain: float
) -> float:
    """e_i¹ = Σ_j a_ij (x_j¹ − x_i¹) + b_i (x_0¹ − x_i¹)   (4)."""
    return _neighbourhood_error(own, neighbours, leader, pinning_gain, 0)


def local_velocity_error(
    own: State, neighbours: list[tuple[float, State]], leader: State | None, pinning_gain: float
) -> float:
    """e_i² = Σ_j a_ij (x_j² − x_i²) + b_i (x_0² − x_i²)   (5)."""
    return _neighbourhood_error(own, neighbours, leader, pinning_gain, 1)


def sliding_mode_error(e1: float, e2: float, lam: float) -> float:
    """r_i = e_i² + λ_i e_i¹   (14)."""
    return e2 + lam * e1


def control_law(
    r: float, e2: float, f_hat: float, c: float, lam: float, in_degree: float, pinning_gain: float
) -> float:
    """u_i = c r_i − Ŵ_iᵀ φ_i(x_i) + (λ_i / (d_i + b_i)) e_i²   (28)."""
    return c * r - f_hat + (lam / (in_degree + pinning_gain)) * e2


def tuning_law_step(
    weights: Sequence[float],
    phi: Sequence[float],
    r: float,
    adaptation_gain: float,
    kappa: float,
    lyapunov_weight: float,
    in_degree: float,
    pinning_gain: float,
    h: float,
) -> list[float]:
    """Ŵ_i(t+h) from dŴ/dt = −F φ r p (d+b) − κ F Ŵ, F = Π I   (30).

    Integrated exactly over the control period with φ_i and r_i held (zero-order
    hold, as the control is): the law is linear in Ŵ, so
    Ŵ(t+h) = e^{−κΠh} Ŵ(t) − (1 − e^{−κΠh})/κ · φ r p (d+b),
    which tends to the forward-Euler step −Π h φ r p (d+b) as κ → 0. Exact
    integration stays stable for any κΠh, where Euler would not.
    """
    drive_gain = r * lyapunov_weight * (in_degree + pinning_gain)  # drive = φ r p (d+b)
    decay_rate = kappa * adaptation_gain * h
    if decay_rate == 0.0:
        step = adaptation_gain * h
        return [w - step * (p * drive_gain) for w, p in zip(weights, phi, strict=True)]
    decay = math.exp(-decay_rate)
    gain = -math.expm1(-decay_rate) / kappa
    return [decay * w - gain * (p * drive_gain) for w, p in zip(weights, phi, strict=True)]
