"""The sampled loop's maths (agents/sampling.py, docs/PROTOCOL.md §7) on cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from agents.controller import ControllerConstants, FollowerController
from agents.graph import adjacency_matrix
from agents.protocol import basis_phi, make_basis
from agents.sampling import (
    LoopGains,
    NetworkModel,
    NotIdentifiable,
    SampledPlant,
    closed_loop_matrix,
    inside_with_margin,
    largest_stable,
    loop_radius,
    phi_norm2,
    plant_from_impulse_response,
    sampled_gains,
    stable_interval,
    weight_decay,
    weight_drive,
)

pytestmark = pytest.mark.unit


def double_integrator(h: float, inertia: float = 1.0) -> SampledPlant:
    """q̈ = u/J under a zero-order hold: Φ = [[1, h], [0, 1]], Γ = [h²/2, h]/J."""
    return SampledPlant(phi=np.array([[1.0, h], [0.0, 1.0]]), gamma=np.array([h * h / 2, h]) / inertia)


def one_pinned_node(plant: SampledPlant, phi2: float = 0.0) -> NetworkModel:
    return NetworkModel(adjacency=np.zeros((1, 1)), pinning=np.array([1.0]),
                        lyapunov_weights=np.array([1.0]), phi_norm2=np.array([phi2]), plants=(plant,))


def test_one_node_without_adaptation_has_the_radius_worked_by_hand() -> None:
    # N = 1, b = 1: u = −cλ δ¹ − (c + λ) δ², so M = Φ − Γ [cλ, c+λ] with
    # tr M = 2 − h²cλ/2 − h(c+λ) and det M = 1 − h(c+λ) + h²cλ/2.
    # h = 0.1, c = 10, λ = 2: tr 0.7, det −0.1, z² − 0.7 z − 0.1 = 0, ρ = (0.7 + √0.89)/2
    h = 0.1
    network = one_pinned_node(double_integrator(h))
    radius = loop_radius(network, LoopGains(c=10.0, lam=2.0, kappa=0.0, adaptation_gain=0.0, h=h))
    assert radius == pytest.approx((0.7 + math.sqrt(0.89)) / 2, rel=1e-12)
    # c = 30: tr −1.5, det −1.9, z² + 1.5 z − 1.9 = 0, ρ = (1.5 + √9.85)/2 > 1
    radius = loop_radius(network, LoopGains(c=30.0, lam=2.0, kappa=0.0, adaptation_gain=0.0, h=h))
    assert radius == pytest.approx((1.5 + math.sqrt(9.85)) / 2, rel=1e-12)


def test_the_weights_factor_alone_is_the_exact_step_of_the_tuning_law() -> None:
    # A plant the torque does not reach (Γ = 0) leaves s_{k+1} = e^{−κΠh} s_k as its own mode.
    plant = SampledPlant(phi=np.diag([0.5, 0.25]), gamma=np.zeros(2))
    network = one_pinned_node(plant, phi2=2.0)
    gains = LoopGains(c=10.0, lam=2.0, kappa=1.5, adaptation_gain=10.0, h=0.01)
    eigenvalues = sorted(abs(np.linalg.eigvals(closed_loop_matrix(network, gains))))
    assert eigenvalues == pytest.approx(sorted([0.5, 0.25, math.exp(-0.15)]), rel=1e-12)
    assert weight_decay(1.5, 10.0, 0.01) == math.exp(-0.15)
    assert weight_drive(1.5, 10.0, 0.01) == pytest.approx((1 - math.exp(-0.15)) / 1.5, rel=1e-15)
    assert weight_drive(0.0, 10.0, 0.01) == pytest.approx(0.1, rel=1e-15)


def test_the_loop_matrix_is_what_the_controllers_do_on_linear_plants() -> None:
    """Iterate the real FollowerController ((4), (5), (14), (28), (30)) on linear plants from a
    tiny error: the error's growth rate per step is the predicted ρ, stable or not."""
    h, n = 0.01, 3
    edges = ((1, 2, 1.0), (2, 3, 1.0), (3, 1, 1.0))
    pinning = np.array([1.0, 0.0, 0.0])
    plants = tuple(double_integrator(h, inertia) for inertia in (1.0, 0.8, 1.2))
    bases = [make_basis(4, 1.0, 7, i, 1.0) for i in range(1, n + 1)]
    norms = np.array([phi_norm2(basis_phi(b, (0.0, 0.0))) for b in bases])
    network = NetworkModel(adjacency=adjacency_matrix(n, edges), pinning=pinning,
                           lyapunov_weights=np.ones(n), phi_norm2=norms, plants=plants)
    for c, expect_stable in ((20.0, True), (150.0, False)):
        gains = LoopGains(c=c, lam=3.0, kappa=0.5, adaptation_gain=40.0, h=h)
        radius = loop_radius(network, gains)
        assert (radius < 1.0) == expect_stable
        controllers = [FollowerController(ControllerConstants(
            node=i, c=c, lam=3.0, kappa=0.5, adaptation_gain=40.0, lyapunov_weight=1.0,
            in_degree=sum(w for _j, dst, w in edges if dst == i), pinning_gain=pinning[i - 1], h=h),
            bases[i - 1]) for i in range(1, n + 1)]
        states = [np.array([1e-9 * i, -1e-9]) for i in range(1, n + 1)]  # leader at rest at 0
        sizes = []
        for _ in range(400):
            held = [(float(x[0]), float(x[1])) for x in states]
            torques = []
            for i, controller in enumerate(controllers, start=1):
                neighbours = [(w, held[j - 1]) for j, dst, w in edges if dst == i]
                leader = (0.0, 0.0) if pinning[i - 1] > 0 else None
                torques.append(controller.step(held[i - 1], neighbours, leader)["u"])
            states = [p.phi @ x + p.gamma * u for p, x, u in zip(plants, states, torques, strict=True)]
            weights = np.concatenate([ctrl.weights for ctrl in controllers])
            sizes.append(math.hypot(float(np.linalg.norm(np.concatenate(states))),
                                    float(np.linalg.norm(weights))))
        rate = (sizes[-1] / sizes[-101]) ** (1 / 100)
        assert rate == pytest.approx(radius, rel=0.01), (c, rate, radius)


def test_a_plant_is_recovered_from_its_impulse_response() -> None:
    phi = np.array([[0.9, 0.05], [-0.3, 0.8]])
    gamma = np.array([0.002, 0.04])
    responses = [gamma, phi @ gamma, phi @ phi @ gamma]
    plant = plant_from_impulse_response(np.array(responses))
    assert plant.phi == pytest.approx(phi, rel=1e-12)
    assert plant.gamma == pytest.approx(gamma, rel=1e-15)
    with pytest.raises(NotIdentifiable):  # the torque moves the position only: no velocity to see
        plant_from_impulse_response(np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))


def test_the_largest_stable_value_is_the_edge_of_the_stable_interval() -> None:
    assert largest_stable(lambda x: x / 7.0, 1.0) == pytest.approx(7.0, rel=1e-4)
    assert largest_stable(lambda x: x / 7.0, 100.0) == pytest.approx(7.0, rel=1e-4)
    # stable only in [3, 5]: found from a start below and above it
    window = lambda x: 0.5 if 3.0 <= x <= 5.0 else 2.0  # noqa: E731
    assert largest_stable(window, 1.0) == pytest.approx(5.0, rel=1e-3)
    assert largest_stable(window, 40.0) == pytest.approx(5.0, rel=1e-3)
    assert largest_stable(lambda x: 2.0, 1.0) is None
    assert largest_stable(lambda x: 0.5, 1.0) == math.inf


def test_the_stable_interval_has_both_ends() -> None:
    """A loop unstable for small c too (issue 31.9): both ends, not only the largest c."""
    window = lambda x: 0.5 if 3.0 <= x <= 5.0 else 2.0  # noqa: E731
    low, high = stable_interval(window, 100.0)
    assert low == pytest.approx(3.0, rel=1e-3) and high == pytest.approx(5.0, rel=1e-3)
    assert stable_interval(lambda x: x / 7.0, 1.0)[0] == 0.0  # stable down to the grid's bottom
    assert stable_interval(lambda x: 2.0, 1.0) is None


def test_a_gain_chosen_in_a_narrow_stable_window_is_inside_it() -> None:
    """Issue 34.7: half the largest stable c was below the smallest one, so the choice the
    check then refused. In a window narrower than the margin squared, its geometric middle."""
    assert inside_with_margin((498.3, 894.8), 2.0, 100.0) == pytest.approx(math.sqrt(498.3 * 894.8))
    assert inside_with_margin((100.0, 1000.0), 2.0, 1.0) == 500.0  # room for the margin: c_max / 2
    assert inside_with_margin((0.0, 1000.0), 2.0, 1.0) == 500.0


def test_sampled_gains_keep_a_gain_margin_of_two() -> None:
    h = 0.01
    network = one_pinned_node(double_integrator(h), phi2=2.0)
    asked = LoopGains(c=100.0, lam=50.0, kappa=0.001, adaptation_gain=5000.0, h=h)
    chosen = sampled_gains(network, asked, margin=2.0, fraction=0.1)
    assert chosen is not None
    assert chosen.lam == pytest.approx(10.0)  # min(50, 0.1/h)
    assert loop_radius(network, chosen) < 1.0
    without_weights = LoopGains(chosen.c, chosen.lam, chosen.kappa, 0.0, h)
    # c is half the edge of stability without the weights: stable at 1.99 c, not at 2.01 c
    assert loop_radius(network, LoopGains(1.99 * chosen.c, chosen.lam, 0.001, 0.0, h)) < 1.0
    assert loop_radius(network, LoopGains(2.01 * chosen.c, chosen.lam, 0.001, 0.0, h)) >= 1.0
    assert loop_radius(network, without_weights) < 1.0
    # Π was lowered (5000 is unstable here) to half its edge at that c
    assert chosen.adaptation_gain < 5000.0
    assert loop_radius(network, LoopGains(chosen.c, chosen.lam, 0.001, 1.99 * chosen.adaptation_gain, h)) < 1
    assert loop_radius(network, LoopGains(chosen.c, chosen.lam, 0.001, 2.01 * chosen.adaptation_gain, h)) >= 1


def test_the_pendulum_fmu_is_measured_as_the_linearised_arm() -> None:
    """(S2) on the real Pendulum FMU against (63) linearised at q_0 and discretised exactly."""
    from orchestrator.scenario import load
    from orchestrator.scenario.sampling import measure_plant

    scenario = load("default", ["simulation.step=0.01"])
    config = scenario.plant(1)
    plant, start = measure_plant(config, 0.01)
    p = config.parameters
    stiffness = p["m"] * 9.81 * p["l"] * math.cos(p["q_start"]) / p["J"]
    a = np.array([[0.0, 1.0], [-stiffness, -p["damping"] / p["J"]]])
    augmented = np.zeros((3, 3))
    augmented[:2, :2] = a
    augmented[1, 2] = 1.0 / p["J"]
    exact = expm(augmented * 0.01)
    assert start == (p["q_start"], 0.0)
    # the arm moves from rest at q_0 over the 3 periods measured, so its cos q drifts a little
    assert plant.phi == pytest.approx(exact[:2, :2], abs=2e-4)
    assert plant.gamma == pytest.approx(exact[:2, 2], rel=1e-3)
