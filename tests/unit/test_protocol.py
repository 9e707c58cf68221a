"""The protocol of docs/PROTOCOL.md §3-§4 (agents/protocol.py, agents/controller.py) by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agents.controller import ControllerConstants, FollowerController
from agents.protocol import (
    Basis,
    basis_phi,
    control_law,
    local_position_error,
    local_velocity_error,
    make_basis,
    sliding_mode_error,
    tuning_law_step,
)

OWN = (0.5, -1.0)
NEIGHBOURS = [(1.0, (1.0, 0.0)), (2.0, (0.0, 2.0))]  # (a_ij, x_j)
LEADER = (1.5, 1.0)


def test_local_errors_by_hand() -> None:
    # (4): 1·(1 − 0.5) + 2·(0 − 0.5) + b·(1.5 − 0.5) with b = 3: 0.5 − 1 + 3 = 2.5
    assert local_position_error(OWN, NEIGHBOURS, LEADER, 3.0) == pytest.approx(2.5)
    # (5): 1·(0 + 1) + 2·(2 + 1) + 3·(1 + 1) = 1 + 6 + 6 = 13
    assert local_velocity_error(OWN, NEIGHBOURS, LEADER, 3.0) == pytest.approx(13.0)
    # not pinned (leader None): the b_i term is absent
    assert local_position_error(OWN, NEIGHBOURS, None, 3.0) == pytest.approx(-0.5)
    assert local_velocity_error(OWN, NEIGHBOURS, None, 3.0) == pytest.approx(7.0)
    assert local_position_error(OWN, [], None, 0.0) == 0.0


def test_local_errors_are_the_global_form() -> None:
    """e^k = −(L+B) δ^k (7)-(9) on the default graph, for random states."""
    from agents.graph import Graph, laplacian

    edges = ((1, 2), (2, 3), (3, 4), (4, 5), (5, 1), (3, 1), (4, 2))  # scenarios/default.toml
    graph = Graph(5, tuple((j, i, 1.0) for j, i in edges), (0.0, 0.0, 1.0, 0.0, 0.0))
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 2))
    x0 = rng.normal(size=2)
    lb = laplacian(graph.A) + graph.B
    for k, error in ((0, local_position_error), (1, local_velocity_error)):
        local = [
            error(
                tuple(x[i - 1]),
                [(a, tuple(x[j - 1])) for j, a in graph.in_neighbours(i)],
                tuple(x0) if graph.pinning_gain(i) > 0 else None,
                graph.pinning_gain(i),
            )
            for i in range(1, 6)
        ]
        np.testing.assert_allclose(local, -lb @ (x[:, k] - x0[k]), atol=1e-12)


def test_sliding_mode_error() -> None:
    assert sliding_mode_error(2.5, 13.0, 4.0) == pytest.approx(23.0)  # (14): e² + λ e¹


def test_control_law_by_hand() -> None:
    # (28): c r − f̂ + λ/(d+b) e² = 10·23 − 1.5 + 4/(3+3)·13
    u = control_law(r=23.0, e2=13.0, f_hat=1.5, c=10.0, lam=4.0, in_degree=3.0, pinning_gain=3.0)
    assert u == pytest.approx(230.0 - 1.5 + 4.0 / 6.0 * 13.0)


TUNE = {"r": 2.0, "adaptation_gain": 10.0, "lyapunov_weight": 0.5, "in_degree": 1.0,
        "pinning_gain": 1.0, "h": 0.01}
W0 = np.array([1.0, 2.0])
PHI = np.array([0.5, 0.25])


def test_tuning_law_exact_exponential() -> None:
    kappa = 0.1
    new = tuning_law_step(W0, PHI, kappa=kappa, **TUNE)
    drive = PHI * (2.0 * 0.5 * 2.0)  # φ r p (d+b) = [1, 0.5]
    rate = kappa * 10.0 * 0.01  # κ Π h
    expected = math.exp(-rate) * W0 - (1 - math.exp(-rate)) / kappa * drive
    np.testing.assert_allclose(new, expected, rtol=1e-14)

    # the same as integrating (30) with φ, r held: dŴ/dt = −Π φ r p (d+b) − κ Π Ŵ
    def rhs(_t: float, w: np.ndarray) -> np.ndarray:
        return -10.0 * drive - kappa * 10.0 * w

    solution = solve_ivp(rhs, (0.0, 0.01), W0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(new, solution.y[:, -1], rtol=1e-9)


def test_tuning_law_kappa_zero_is_forward_euler() -> None:
    euler = W0 - 10.0 * 0.01 * PHI * (2.0 * 0.5 * 2.0)  # Ŵ − Π h φ r p (d+b)
    np.testing.assert_allclose(tuning_law_step(W0, PHI, kappa=0.0, **TUNE), euler, rtol=1e-15)
    # the limit κ → 0 of the exponential form tends to the Euler step
    np.testing.assert_allclose(tuning_law_step(W0, PHI, kappa=1e-9, **TUNE), euler, rtol=1e-8)


def test_tuning_law_large_decay_stays_bounded() -> None:
    """κΠh ≫ 2 (where Euler would blow up): Ŵ goes to the fixed point −φ r p (d+b)/κ."""
    params = {**TUNE, "adaptation_gain": 1e6}
    new = tuning_law_step(W0, PHI, kappa=1.0, **params)
    np.testing.assert_allclose(new, -PHI * 2.0, rtol=1e-12)


def test_basis_shape_and_determinism() -> None:
    basis = make_basis(neurons=7, slope=2.0, seed=1, node=3, input_scale=0.5)
    assert basis.size == 7
    assert basis.input_weights.shape == (7, 2) and basis.biases.shape == (7,)
    assert np.abs(basis.input_weights).max() <= 0.5 and np.abs(basis.biases).max() <= 0.5
    again = make_basis(neurons=7, slope=2.0, seed=1, node=3, input_scale=0.5)
    np.testing.assert_array_equal(basis.input_weights, again.input_weights)
    np.testing.assert_array_equal(basis.biases, again.biases)
    other_node = make_basis(neurons=7, slope=2.0, seed=1, node=4, input_scale=0.5)
    other_seed = make_basis(neurons=7, slope=2.0, seed=2, node=3, input_scale=0.5)
    assert not np.array_equal(basis.input_weights, other_node.input_weights)
    assert not np.array_equal(basis.input_weights, other_seed.input_weights)
    x = (0.3, -0.7)
    phi = np.asarray(basis_phi(basis, x))
    s = basis.input_weights @ np.array(x) + basis.biases
    np.testing.assert_allclose(phi, 1 / (1 + np.exp(-2.0 * s)), rtol=1e-15)
    assert phi.shape == (7,) and ((phi > 0) & (phi < 1)).all()


def test_basis_phi_by_hand() -> None:
    basis = Basis(input_weights=np.array([[1.0, 0.0], [0.0, -1.0]]), biases=np.array([0.0, 1.0]),
                  slope=3.0)
    # s = [q, 1 − qd] = [0, 0] at x = (0, 1): φ = [½, ½]
    np.testing.assert_allclose(basis_phi(basis, (0.0, 1.0)), [0.5, 0.5])
    np.testing.assert_allclose(basis_phi(basis, (1.0, 1.0))[0], 1 / (1 + math.exp(-3.0)))
    # a huge state overflows e^{-k s}: the unit is off (0), the other is saturated (1), no error
    assert basis_phi(basis, (-1e6, -1e6)) == [0.0, 1.0]


def _controller(kappa: float = 0.0) -> FollowerController:
    constants = ControllerConstants(
        node=2, c=10.0, lam=2.0, kappa=kappa, adaptation_gain=1.0, lyapunov_weight=1.0,
        in_degree=1.0, pinning_gain=1.0, h=0.1,
    )
    basis = Basis(input_weights=np.zeros((2, 2)), biases=np.zeros(2), slope=1.0)  # φ = [½, ½]
    return FollowerController(constants, basis, weights=np.array([1.0, -3.0]))


def test_follower_controller_step_by_hand() -> None:
    controller = _controller()
    out = controller.step((0.0, 0.0), [(1.0, (1.0, 0.5))], (2.0, 1.0))
    # e¹ = 1·(1−0) + 1·(2−0) = 3, e² = 0.5 + 1 = 1.5, r = 1.5 + 2·3 = 7.5
    assert out["e1"] == pytest.approx(3.0)
    assert out["e2"] == pytest.approx(1.5)
    assert out["r"] == pytest.approx(7.5)
    assert out["f_hat"] == pytest.approx(-1.0)  # Ŵᵀφ = ½·1 − ½·3
    assert out["u"] == pytest.approx(10 * 7.5 + 1.0 + 2.0 / 2.0 * 1.5)  # (28) = 77.5
    assert out["W"] == [1.0, -3.0]  # the weights the control used
    # (30), κ = 0: Ŵ − Π h φ r p (d+b) = [1, −3] − 0.1·½·7.5·2
    np.testing.assert_allclose(controller.weights, [0.25, -3.75])


def test_follower_controller_starts_at_zero_weights() -> None:
    basis = make_basis(3, 1.0, seed=1, node=1)
    constants = ControllerConstants(
        node=1, c=1.0, lam=1.0, kappa=0.0, adaptation_gain=0.0, lyapunov_weight=1.0,
        in_degree=0.0, pinning_gain=1.0, h=0.001,
    )
    controller = FollowerController(constants, basis)
    np.testing.assert_array_equal(controller.weights, np.zeros(3))
    out = controller.step((0.0, 0.0), [], (1.0, 0.0))
    assert out["f_hat"] == 0.0 and out["u"] == pytest.approx(1.0)  # c r with r = λ e¹ = 1
    np.testing.assert_array_equal(controller.weights, np.zeros(3))  # Π = 0 keeps Ŵ at 0
