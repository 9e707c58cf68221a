"""The leader's command generator, docs/PROTOCOL.md eqs. (64)-(65).

    m_0 q̈_0 + d_0 q̇_0 + k_0 q_0 = u_0                                     (64)
    u_0 = −[K_1 (q_0 − ρ) + K_2 (q̇_0 − ρ̇)] + d_0 q̇_0 + k_0 q_0 + m_0 ρ̈       (65)

with ρ(t) the reference signal. For ρ = sin βt this is the chapter's (65)
with the corrected sign (−β² m_0 sin βt = m_0 ρ̈). The closed loop is
q̈_0 − ρ̈ = −(K_1 e + K_2 ė)/m_0, so q_0 tracks ρ.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from dataclasses import dataclass

Reference = Callable[[float], tuple[float, float, float]]  # t -> (ρ, ρ̇, ρ̈)


def sine_reference(beta: float, amplitude: float = 1.0) -> Reference:
    """ρ = A sin βt, the chapter's command."""

    def reference(t: float) -> tuple[float, float, float]:
        s, c = math.sin(beta * t), math.cos(beta * t)
        return amplitude * s, amplitude * beta * c, -amplitude * beta * beta * s

    return reference


def step_reference(amplitude: float, step_time: float) -> Reference:
    """ρ = A for t ≥ t_step, else 0 (the leader's own loop smooths it)."""

    def reference(t: float) -> tuple[float, float, float]:
        return (amplitude if t >= step_time else 0.0), 0.0, 0.0

    return reference


def smooth_square_reference(amplitude: float, period: float, sharpness: float) -> Reference:
    """ρ = A tanh(σ sin ωt)/tanh σ: a square wave with smooth edges, ω = 2π/period."""
    omega = 2.0 * math.pi / period
    norm = amplitude / math.tanh(sharpness)

    def reference(t: float) -> tuple[float, float, float]:
        s, c = math.sin(omega * t), math.cos(omega * t)
        th = math.tanh(sharpness * s)
        sech2 = 1.0 - th * th
        ds = sharpness * omega * c  # d(σ sin ωt)/dt
        dds = -sharpness * omega * omega * s
        return norm * th, norm * sech2 * ds, norm * (sech2 * dds - 2.0 * th * sech2 * ds * ds)

    return reference


def sum_of_sines_reference(
    amplitudes: list[float], frequencies: list[float], phases: list[float]
) -> Reference:
    """ρ = Σ A_k sin(ω_k t + φ_k), ω in rad/s."""
    terms = list(zip(amplitudes, frequencies, phases, strict=True))

    def reference(t: float) -> tuple[float, float, float]:
        rho = drho = ddrho = 0.0
        for a, w, phase in terms:
            s, c = math.sin(w * t + phase), math.cos(w * t + phase)
            rho += a * s
            drho += a * w * c
            ddrho -= a * w * w * s
        return rho, drho, ddrho

    return reference


@dataclass(frozen=True)
class LeaderParameters:
    m0: float = 1.0
    d0: float = 0.5
    k0: float = 1.0
    K1: float = 100.0  # noqa: N815 - the chapter's names
    K2: float = 20.0  # noqa: N815


def leader_input(p: LeaderParameters, q0: float, qd0: float, rho: tuple[float, float, float]) -> float:
    """u_0 of (65)."""
    r, dr, ddr = rho
    return -(p.K1 * (q0 - r) + p.K2 * (qd0 - dr)) + p.d0 * qd0 + p.k0 * q0 + p.m0 * ddr


def leader_acceleration(p: LeaderParameters, q0: float, qd0: float, u0: float) -> float:
    """q̈_0 from (64)."""
    return (u0 - p.d0 * qd0 - p.k0 * q0) / p.m0


class CommandGenerator:
    """The leader node: state x_0 = (q_0, q̇_0), stepped at the control period.

    Classical RK4 over each period with (65) evaluated inside the right-hand
    side, since the leader's input is a known function of its state and time
    (no zero-order hold: the leader is not a sampled plant).
    """

    def __init__(
        self, params: LeaderParameters, reference: Reference, h: float, start_on_reference: bool = True
    ) -> None:
        self.params = params
        self.reference = reference
        self.h = h
        self.step_index = 0
        rho = reference(0.0)
        self.q, self.qd = (rho[0], rho[1]) if start_on_reference else (0.0, 0.0)

    def _derivative(self, t: float, q: float, qd: float) -> tuple[float, float]:
        u0 = leader_input(self.params, q, qd, self.reference(t))
        return qd, leader_acceleration(self.params, q, qd, u0)

    def message(self) -> dict[str, float | int]:
        """The leader's state at the current step, as published."""
        t = self.step_index * self.h
        rho = self.reference(t)
        return {
            "step": self.step_index,
            "t": t,
            "q": self.q,
            "qd": self.qd,
            "u0": leader_input(self.params, self.q, self.qd, rho),
            "reference": rho[0],
        }

    def advance(self) -> None:
        """x_0(t_k) → x_0(t_k + h)."""
        t, h, q, qd = self.step_index * self.h, self.h, self.q, self.qd
        k1 = self._derivative(t, q, qd)
        k2 = self._derivative(t + h / 2, q + h / 2 * k1[0], qd + h / 2 * k1[1])
        k3 = self._derivative(t + h / 2, q + h / 2 * k2[0], qd + h / 2 * k2[1])
        k4 = self._derivative(t + h, q + h * k3[0], qd + h * k3[1])
        self.q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        self.qd = qd + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.step_index += 1


def rk4_growth(p: LeaderParameters, h: float) -> float:
    """How much one RK4 step of length h multiplies the leader's tracking error at most:
    |R(hλ)| over the eigenvalues λ of ë = −(K_1 e + K_2 ė)/m_0 (the loop of (64)-(65)), with
    R(z) = 1 + z + z²/2 + z³/6 + z⁴/24 RK4's amplification. Below 1 the integrator is stable;
    at or above it the leader's own state blows up, whatever the followers do."""
    a, b = p.K2 / p.m0, p.K1 / p.m0  # λ² + a λ + b = 0
    root = cmath.sqrt(a * a - 4.0 * b)
    growth = 0.0
    for lam in ((-a + root) / 2.0, (-a - root) / 2.0):
        z = h * lam
        try:
            growth = max(growth, abs(1 + z + z * z / 2 + z**3 / 6 + z**4 / 24))
        except OverflowError:  # |hλ| beyond what a double holds to the fourth power: unstable
            return math.inf
    return growth


def largest_rk4_period(p: LeaderParameters, start: float) -> float:
    """The largest h ≤ start at which `rk4_growth` is below 1, to 0.1 % (halving, then bisecting)."""
    high = start
    low = start / 2.0
    while rk4_growth(p, low) >= 1.0 and low > 1e-12:
        high, low = low, low / 2.0
    while high - low > 1e-3 * low:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if rk4_growth(p, middle) < 1.0 else (low, middle)
    return low


def period_problem(p: LeaderParameters, h: float) -> str | None:
    """Why the leader cannot be stepped at h, or None: past `largest_rk4_period` its own state
    blows up, and a divergence verdict would blame the first follower left behind."""
    growth = rk4_growth(p, h)
    if growth < 1.0:
        return None
    return (f"the leader's own integrator (RK4 of (64)-(65) with K1 = {p.K1:g}, K2 = {p.K2:g}, "
            f"m0 = {p.m0:g}) is unstable at this period (its error "
            f"{'overflows in one step' if math.isinf(growth) else f'grows {growth:.3g}-fold a step'}); "
            f"it is stable up to h = {largest_rk4_period(p, h):.3g} s, or lower leader.K1 and leader.K2")


@dataclass(frozen=True)
class LeaderSettings:
    """A scenario's [leader] table: the reference signal and the leader's dynamics (64)-(65).

    Keys, defaults and units are listed once, in `orchestrator.scenario.defaults.DEFAULTS`.
    """

    signal: str
    beta: float
    amplitude: float
    step_time: float
    period: float
    sharpness: float
    amplitudes: tuple[float, ...]
    frequencies: tuple[float, ...]
    phases: tuple[float, ...]
    m0: float
    d0: float
    k0: float
    K1: float
    K2: float

    @classmethod
    def from_table(cls, table: dict) -> LeaderSettings:
        """From a checked [leader] table (numbers as floats, lists as tuples)."""
        values = {}
        for name, value in table.items():
            values[name] = tuple(value) if isinstance(value, list) else value
        return cls(**values)

    @property
    def parameters(self) -> LeaderParameters:
        return LeaderParameters(m0=float(self.m0), d0=float(self.d0), k0=float(self.k0),
                                K1=float(self.K1), K2=float(self.K2))


def reference_from_settings(settings: LeaderSettings) -> Reference:
    """The reference signal a scenario's [leader] table selects."""
    signal = settings.signal
    if signal == "sine":
        return sine_reference(float(settings.beta), float(settings.amplitude))
    if signal == "step":
        return step_reference(float(settings.amplitude), float(settings.step_time))
    if signal == "square":
        return smooth_square_reference(
            float(settings.amplitude), float(settings.period), float(settings.sharpness)
        )
    if signal == "sines":
        return sum_of_sines_reference(
            list(settings.amplitudes), list(settings.frequencies), list(settings.phases)
        )
    raise ValueError(f"unknown leader signal {signal!r}")


def build_leader(settings: LeaderSettings, h: float) -> CommandGenerator:
    """The leader a scenario's [leader] table configures."""
    return CommandGenerator(settings.parameters, reference_from_settings(settings), h)
