"""The leader's command generator (leader/generator.py, docs/PROTOCOL.md §5 (64)-(65))."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from leader.generator import (
    CommandGenerator,
    LeaderParameters,
    LeaderSettings,
    Reference,
    build_leader,
    leader_acceleration,
    leader_input,
    period_problem,
    reference_from_settings,
    rk4_growth,
    sine_reference,
    smooth_square_reference,
    step_reference,
    sum_of_sines_reference,
)
from orchestrator.scenario import DEFAULTS

REFERENCES: dict[str, Reference] = {
    "sine": sine_reference(1.3, 0.8),
    "square": smooth_square_reference(0.7, 4.0, 5.0),
    "sines": sum_of_sines_reference([0.6, 0.3], [1.0, 2.7], [0.0, 0.5]),
    "step": step_reference(0.5, 1.0),
}


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_reference_derivatives_match_finite_differences(name: str) -> None:
    reference = REFERENCES[name]
    dt = 1e-5
    for t in np.linspace(0.05, 7.9, 41):
        if name == "step" and abs(t - 1.0) < 0.01:
            continue
        _, drho, ddrho = reference(t)
        before, after = reference(t - dt), reference(t + dt)
        assert drho == pytest.approx((after[0] - before[0]) / (2 * dt), abs=1e-6)
        assert ddrho == pytest.approx((after[1] - before[1]) / (2 * dt), abs=1e-5)


def test_sine_reference_values() -> None:
    rho = sine_reference(2.0, 3.0)(0.4)
    assert rho == pytest.approx((3 * math.sin(0.8), 6 * math.cos(0.8), -12 * math.sin(0.8)))
    assert step_reference(0.5, 1.0)(0.999)[0] == 0.0 and step_reference(0.5, 1.0)(1.0)[0] == 0.5


def test_leader_input_sign() -> None:
    """(65) with −β² m_0 sin βt: on the trajectory, q̈_0 = −β² sin βt exactly."""
    p = LeaderParameters(m0=2.0, d0=0.5, k0=1.5, K1=100.0, K2=20.0)
    beta, t = 1.7, 0.9
    rho = sine_reference(beta)(t)
    u0 = leader_input(p, rho[0], rho[1], rho)
    expected_u0 = p.d0 * rho[1] + p.k0 * rho[0] - beta**2 * p.m0 * math.sin(beta * t)
    assert u0 == pytest.approx(expected_u0, rel=1e-14)
    assert leader_acceleration(p, rho[0], rho[1], u0) == pytest.approx(-beta**2 * math.sin(beta * t))


def _run(generator: CommandGenerator, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, q, qd = [], [], []
    for _ in range(round(seconds / generator.h) + 1):
        message = generator.message()
        t.append(message["t"])
        q.append(message["q"])
        qd.append(message["qd"])
        generator.advance()
    return np.array(t), np.array(q), np.array(qd)


def test_started_on_the_trajectory_it_stays_on_it() -> None:
    beta = 1.0
    generator = CommandGenerator(LeaderParameters(), sine_reference(beta), h=0.001)
    t, q, qd = _run(generator, 10.0)
    # RK4 at h = 1 ms: the global error is ~1e-12 here; a sign error in (65) would leave
    # a forced error of order 2β²m_0/K_1 = 2e-2.
    assert np.abs(q - np.sin(beta * t)).max() < 1e-9
    assert np.abs(qd - beta * np.cos(beta * t)).max() < 1e-9


def test_tracks_the_sine_after_transients() -> None:
    beta = 2.0
    generator = CommandGenerator(
        LeaderParameters(), sine_reference(beta), h=0.001, start_on_reference=False
    )
    t, q, qd = _run(generator, 6.0)
    assert abs(q[0]) == 0.0 and abs(qd[0]) == 0.0
    late = t >= 3.0  # closed loop (s + 10)²: e^{−30}·30² is far below the bound
    assert np.abs(q[late] - np.sin(beta * t[late])).max() < 1e-9
    assert np.abs(qd[late] - beta * np.cos(beta * t[late])).max() < 1e-9
    assert np.abs(q[:100] - np.sin(beta * t[:100])).max() > 1e-2  # there was a transient


def test_message_fields() -> None:
    generator = CommandGenerator(LeaderParameters(), sine_reference(1.0), h=0.01)
    generator.advance()
    message = generator.message()
    assert set(message) == {"step", "t", "q", "qd", "u0", "reference"}
    assert message["step"] == 1 and message["t"] == pytest.approx(0.01)
    assert message["reference"] == pytest.approx(math.sin(0.01))


def test_built_from_the_scenario_table() -> None:
    settings = LeaderSettings.from_table(DEFAULTS["leader"])
    leader = build_leader(settings, 0.001)
    assert leader.params == LeaderParameters(1.0, 0.5, 1.0, 100.0, 20.0)
    for signal in ("sine", "step", "square", "sines"):
        reference_from_settings(replace(settings, signal=signal))(0.3)
    with pytest.raises(ValueError, match="unknown leader signal"):
        reference_from_settings(replace(settings, signal="chirp"))


def test_a_period_too_large_for_a_double_is_refused_in_words() -> None:
    """h = 1.16e76 s (a random scenario's): (hλ)^4 overflows; the period is refused, no traceback."""
    p = LeaderParameters()
    assert rk4_growth(p, 1.157920892373162e76) == math.inf
    problem = period_problem(p, 1.157920892373162e76)
    assert problem is not None and "overflows in one step" in problem and "stable up to h = 0.27" in problem
    assert period_problem(p, 0.001) is None
