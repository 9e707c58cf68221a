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
    """The largest x > 0 with radius(x) < limit, to a relative ``tolerance``: the top of
    `stable_interval`. None if no grid point is stable; inf if the top one is."""
    interval = stable_interval(radius, start, limit, tolerance)
    return None if interval is None else interval[1]


GRID_OCTAVES = 20  # the search spans 2^±20 ≈ 10^±6 times the gain in force: ρ is O(N³) each


def stable_interval(radius: Callable[[float], float], start: float, limit: float = 1.0,
                    tolerance: float = 1e-4) -> tuple[float, float] | None:
    """[low, high]: the stretch of stable x > 0 that holds the largest stable x, each end to a
    relative ``tolerance``. A loop can be unstable for small gains as well as for large ones
    (a c too small for the weights' drive Π), so the largest stable x alone does not say
    whether the x in force is too large or too small. low is 0 if x is stable down to the
    bottom of the grid start·2^-20 (a millionth of the gain in force); high is inf if up to its
    top, start·2^20. None: no grid point is stable."""
    grid = [start * 2.0**k for k in range(-GRID_OCTAVES, GRID_OCTAVES + 1)]
    stable_flags = [radius(x) < limit for x in grid]
    if not any(stable_flags):
        return None
    top = max(k for k, flag in enumerate(stable_flags) if flag)
    bottom = top
    while bottom > 0 and stable_flags[bottom - 1]:
        bottom -= 1

    def bisect(stable: float, unstable: float) -> float:
        while abs(unstable - stable) > tolerance * stable:
            middle = 0.5 * (stable + unstable)
            stable, unstable = (middle, unstable) if radius(middle) < limit else (stable, middle)
        return stable

    high = math.inf if top == len(grid) - 1 else bisect(grid[top], grid[top + 1])
    low = 0.0 if bottom == 0 else bisect(grid[bottom], grid[bottom - 1])
    return low, high


def gain_with_margin(largest: float, margin: float) -> float:
    """x = x_max / m: a gain that leaves the loop stable under an m-fold rise of itself alone
    (a gain margin of m; for c, also an m-fold rise of the plants' input gains 1/J_i)   (S7)."""
    return largest / margin


def sliding_rate_for_period(h: float, scenario_lam: float, fraction: float) -> float:
    """λ = min(λ_scenario, fraction / h): the sliding surface r = e² + λ e¹ (14) keeps its pole
    λ well inside the sampling rate 1/h   (S7)."""
    return min(scenario_lam, fraction / h)


def starts_at_zero(interval: tuple[float, float], relative: float = 1e-6) -> bool:
    """Whether the stable stretch reaches down to 0 but for rounding: at Π → 0 the weights'
    eigenvalue a = e^{−κΠh} (S3) rounds to 1, which is not below 1, so the grid's lowest points
    look unstable."""
    low, high = interval
    return low <= relative * high


def inside_with_margin(interval: tuple[float, float], margin: float, preferred: float) -> float:
    """A gain in the stable stretch [low, high] with a margin m to both ends where it has one:
    high/m if that is still ≥ m·low, else the stretch's geometric middle √(low·high), the most
    margin it has; ``preferred`` (the scenario's) if the stretch is unbounded above   (S7)."""
    low, high = interval
    if math.isinf(high):
        return max(preferred, low * margin)
    top = gain_with_margin(high, margin)
    if low == 0.0 or top >= low * margin:
        return top
    return math.sqrt(low * high)


def sampled_gains(network: NetworkModel, gains: LoopGains, margin: float, fraction: float,
                  ) -> LoopGains | None:
    """The gains (S7) chooses for the period h, from the scenario's ``gains``:
    λ = min(λ, fraction/h); c inside the stable stretch of c with the weights off (Π = 0), a
    gain margin from both its ends (`inside_with_margin`); Π = min(Π, Π_max/margin), Π_max the
    end of the stable stretch of Π from 0 at that c. κ and h are kept. The choice is checked:
    None if no c is stable at this λ and h even without the weights."""
    lam = sliding_rate_for_period(gains.h, gains.lam, fraction)

    def radius(c: float, adaptation_gain: float) -> float:
        return loop_radius(network, LoopGains(c, lam, gains.kappa, adaptation_gain, gains.h))

    c_interval = stable_interval(lambda c: radius(c, 0.0), max(gains.c, 1.0))
    if c_interval is None:
        return None
    c = inside_with_margin(c_interval, margin, gains.c)
    if radius(c, 0.0) >= 1.0:  # the stretch's ends are bisected to 1e-4; its middle is stable
        return None
    adaptation_gain = 0.0
    if gains.adaptation_gain > 0.0:
        pi_interval = stable_interval(lambda pi: radius(c, pi), gains.adaptation_gain)
        if pi_interval is not None and starts_at_zero(pi_interval):  # the stretch from Π = 0
            adaptation_gain = min(gains.adaptation_gain, gain_with_margin(pi_interval[1], margin))
            if radius(c, adaptation_gain) >= 1.0:
                adaptation_gain = 0.0
    return LoopGains(c, lam, gains.kappa, adaptation_gain, gains.h)


def phi_norm2(phi: Sequence[float]) -> float:
    """|φ|², the squared norm of the basis vector."""
    return float(sum(p * p for p in phi))
