"""Stability of the sampled closed loop, docs/PROTOCOL.md §7, one equation per function.

The co-simulation holds each control over one period h and tunes Ŵ_i with the
exact step of (30). Linearised at the initial state, the network of followers,
their controllers and their weights is one linear map z_{k+1} = M z_k (S5);
the loop is stable at h exactly when the spectral radius of M is below 1.
Everything here is numpy on matrices: how a plant's (Φ_i, Γ_i) are measured
from its FMU is the orchestrator's business (orchestrator/scenario/sampling.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


class NotIdentifiable(ValueError):
    """A plant whose response to the torque does not span its (position, velocity) state."""


@dataclass(frozen=True)
class SampledPlant:
    """δ_{k+1} = Φ δ_k + Γ u_k: one follower's plant over one held period, linearised   (S1)."""

    phi: np.ndarray  # (2, 2)
    gamma: np.ndarray  # (2,)


@dataclass(frozen=True)
class LoopGains:
    """The protocol's constants that shape the sampled loop: (14), (28), (30) and h."""

    c: float
    lam: float
    kappa: float
    adaptation_gain: float  # Π
    h: float


@dataclass(frozen=True)
class NetworkModel:
    """What the loop's matrix needs of the network besides the gains.

    ``phi_norm2[i]`` is |φ_i(x_i(0))|², the basis at the initial state: the weights
    enter the loop only through s_i = φ_iᵀ Ŵ_i (S4).
    """

    adjacency: np.ndarray  # A, (N, N)
    pinning: np.ndarray  # b_i, (N,)
    lyapunov_weights: np.ndarray  # p_i, (N,)
    phi_norm2: np.ndarray  # |φ_i|², (N,)
    plants: tuple[SampledPlant, ...]


def plant_from_impulse_response(responses: np.ndarray) -> SampledPlant:
    """(Φ, Γ) from the state's response to a unit torque impulse held over the first period   (S2).

    ``responses[k]`` is ∂x_{k+1}/∂u_0 for k = 0, 1, 2, i.e. Γ, ΦΓ, Φ²Γ, so
    Φ [Γ  ΦΓ] = [ΦΓ  Φ²Γ]. Needs [Γ ΦΓ] invertible (the torque reaches both states).
    """
    responses = np.asarray(responses, dtype=float)
    gamma, phi_gamma, phi2_gamma = responses[0], responses[1], responses[2]
    reach = np.column_stack([gamma, phi_gamma])
    scale = float(np.linalg.norm(reach))
    if not math.isfinite(scale) or scale == 0.0 or np.linalg.cond(reach) > 1e12:
        raise NotIdentifiable("its position and velocity do not both respond to the torque "
                              "over two periods")
    phi = np.column_stack([phi_gamma, phi2_gamma]) @ np.linalg.inv(reach)
    return SampledPlant(phi=phi, gamma=gamma)


def weight_decay(kappa: float, adaptation_gain: float, h: float) -> float:
    """a = e^{−κΠh}, the factor of Ŵ_i over one period in the exact step of (30)   (S3)."""
    return math.exp(-kappa * adaptation_gain * h)


def weight_drive(kappa: float, adaptation_gain: float, h: float) -> float:
    """g = (1 − e^{−κΠh})/κ (Πh when κ = 0), the gain of φ r p (d+b) in that step   (S3)."""
    if kappa * adaptation_gain * h == 0.0:
        return adaptation_gain * h
    return -math.expm1(-kappa * adaptation_gain * h) / kappa


def closed_loop_matrix(network: NetworkModel, gains: LoopGains) -> np.ndarray:
    """M of z_{k+1} = M z_k, z = (δ¹, δ², s), each a vector over the N followers   (S5).

    With M_LB = L + B:  r = −M_LB (δ² + λ δ¹)  (4, 5, 14),
    u = c r + Λ e² − s,  Λ = diag(λ / (d_i + b_i))  (28),
    δ_{k+1} = Φ δ_k + Γ u_k per node  (S1),
    s_{k+1} = a s_k − g diag(|φ_i|² p_i (d_i + b_i)) r_k  (S4).
    Without adaptation (Π = 0) Ŵ stays 0 and z is (δ¹, δ²) alone.
    """
    n = len(network.pinning)
    adjacency = np.asarray(network.adjacency, dtype=float)
    degree_plus_pin = adjacency.sum(axis=1) + network.pinning
    m_lb = np.diag(degree_plus_pin) - adjacency  # L + B
    # e^k = −M_LB δ^k (7–9); r and u as rows over (δ¹, δ²)
    r_rows = np.hstack([-gains.lam * m_lb, -m_lb])
    u_rows = gains.c * r_rows + np.hstack([np.zeros((n, n)), -np.diag(gains.lam / degree_plus_pin) @ m_lb])
    phi = [p.phi for p in network.plants]
    gamma1 = np.diag([p.gamma[0] for p in network.plants])
    gamma2 = np.diag([p.gamma[1] for p in network.plants])
    plant = np.block([
        [np.diag([f[0, 0] for f in phi]), np.diag([f[0, 1] for f in phi])],
        [np.diag([f[1, 0] for f in phi]), np.diag([f[1, 1] for f in phi])],
    ])
    gamma = np.vstack([gamma1, gamma2])
    states = plant + gamma @ u_rows
    if gains.adaptation_gain == 0.0:
        return states
    a = weight_decay(gains.kappa, gains.adaptation_gain, gains.h)
    g = weight_drive(gains.kappa, gains.adaptation_gain, gains.h)
    drive = -g * np.diag(network.phi_norm2 * network.lyapunov_weights * degree_plus_pin)
    return np.block([
        [states, -gamma],  # u = ... − s
        [drive @ r_rows, a * np.eye(n)],
    ])


def spectral_radius(matrix: np.ndarray) -> float:
    """ρ(M) = max |eig M|; the sampled loop is stable when ρ < 1   (S6)."""
    if not np.all(np.isfinite(matrix)):  # gains so large the map overflows: nothing is stable
        return math.inf
    eigenvalues = np.linalg.eigvals(matrix)
    if not np.all(np.isfinite(eigenvalues)):
        return math.inf
    return float(np.max(np.abs(eigenvalues)))


def loop_radius(network: NetworkModel, gains: LoopGains) -> float:
    """ρ of the sampled loop with these gains (S5, S6)."""
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is an answer here: ρ = inf
        return spectral_radius(closed_loop_matrix(network, gains))


def largest_stable(radius: Callable[[float], float], start: float, limit: float = 1.0,
                   tolerance: float = 1e-4) -> float | None:
    """The largest x > 0 with radius(x) < limit, to a relative ``tolerance``.

    Looked for on the grid start·2^k, k = −40..40, then bisected between the largest stable
    grid point and the next one up. None if no grid point is stable; inf if the top one is.
    Used for the largest stable c (or Π) with everything else held.
    """
    grid = [start * 2.0**k for k in range(-40, 41)]
    stable_points = [x for x in grid if radius(x) < limit]
    if not stable_points:
        return None
    stable = max(stable_points)
    if stable == grid[-1]:
        return math.inf
    unstable = 2.0 * stable
    while unstable - stable > tolerance * stable:
        middle = 0.5 * (stable + unstable)
        if radius(middle) < limit:
            stable = middle
        else:
            unstable = middle
    return stable


def gain_with_margin(largest: float, margin: float) -> float:
    """x = x_max / m: a gain that leaves the loop stable under an m-fold rise of itself alone
    (a gain margin of m; for c, also an m-fold rise of the plants' input gains 1/J_i)   (S7)."""
    return largest / margin


def sliding_rate_for_period(h: float, scenario_lam: float, fraction: float) -> float:
    """λ = min(λ_scenario, fraction / h): the sliding surface r = e² + λ e¹ (14) keeps its pole
    λ well inside the sampling rate 1/h   (S7)."""
    return min(scenario_lam, fraction / h)


def sampled_gains(network: NetworkModel, gains: LoopGains, margin: float, fraction: float,
                  ) -> LoopGains | None:
    """The gains (S7) chooses for the period h, from the scenario's ``gains``:
    λ = min(λ, fraction/h); c = c_max/margin, c_max the largest stable c with the weights
    off (Π = 0); Π = min(Π, Π_max/margin), Π_max the largest stable Π at that c. κ and h are
    kept. None if no c is stable at this λ and h even without the weights."""
    lam = sliding_rate_for_period(gains.h, gains.lam, fraction)

    def radius(c: float, adaptation_gain: float) -> float:
        return loop_radius(network, LoopGains(c, lam, gains.kappa, adaptation_gain, gains.h))

    c_max = largest_stable(lambda c: radius(c, 0.0), max(gains.c, 1.0))
    if c_max is None:
        return None
    c = gains.c if math.isinf(c_max) else gain_with_margin(c_max, margin)
    adaptation_gain = 0.0
    if gains.adaptation_gain > 0.0:
        pi_max = largest_stable(lambda pi: radius(c, pi), gains.adaptation_gain)
        if pi_max is not None:
            adaptation_gain = min(gains.adaptation_gain, gain_with_margin(pi_max, margin))
    return LoopGains(c, lam, gains.kappa, adaptation_gain, gains.h)


def phi_norm2(phi: Sequence[float]) -> float:
    """|φ|², the squared norm of the basis vector."""
    return float(sum(p * p for p in phi))
