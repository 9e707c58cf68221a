"""Numerical accuracy of the compiled plants against scipy, and FMI 2 vs FMI 3 identity."""

from __future__ import annotations

import numpy as np
import pytest

from plant_fmu.adapter import PlantFMU
from tests.helpers.fmus import DEFAULTS, FRICTION_DEFAULTS, MAPPING, fmu_path, reference

H = 1e-3
N = 5000  # 5 s of 1 ms steps


def run(name: str, version: int, params: dict[str, float], u: float = 0.0, n: int = N,
        h: float = H) -> np.ndarray:
    """(n+1, 3) array of q, qd, f at the communication points."""
    out = np.empty((n + 1, 3))
    with PlantFMU(fmu_path(name, version), MAPPING, params) as plant:
        o = plant.outputs()
        out[0] = o.q, o.qd, o.f
        for k in range(1, n + 1):
            o = plant.do_step(u, h)
            out[k] = o.q, o.qd, o.f
    return out


CASES = {
    "free_swing": (dict(DEFAULTS, q_start=0.5), 0.0),
    "constant_torque": (dict(DEFAULTS), 2.0),
}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("case", sorted(CASES))
def test_pendulum_matches_solve_ivp(case: str, version: int) -> None:
    params, u = CASES[case]
    q_ref, qd_ref = reference(params, u, params.get("q_start", 0.0), 0.0)
    got = run("Pendulum", version, params, u)
    assert np.max(np.abs(got[:, 0] - q_ref)) < 1e-7
    assert np.max(np.abs(got[:, 1] - qd_ref)) < 1e-7
    from tests.helpers.fmus import nonlinearity

    assert np.allclose(got[:, 2], nonlinearity(got[:, 0], got[:, 1], params), rtol=0,
                       atol=1e-12)


@pytest.mark.parametrize("version", [2, 3])
def test_friction_pendulum_matches_solve_ivp(version: int) -> None:
    params = dict(FRICTION_DEFAULTS, q_start=1.0)
    u = 1.5  # below gravity + stiction at some angles: exercises sticking and slipping
    q_ref, qd_ref = reference(params, u, 1.0, 0.0)
    got = run("FrictionPendulum", version, params, u)
    assert np.max(np.abs(got[:, 0] - q_ref)) < 1e-7
    assert np.max(np.abs(got[:, 1] - qd_ref)) < 1e-7


@pytest.mark.parametrize("name", ["Pendulum", "FrictionPendulum"])
def test_fmi2_and_fmi3_builds_are_bit_identical(name: str) -> None:
    params = {"q_start": 0.5, "qd_start": -1.0}
    a = run(name, 2, params, u=0.7, n=2000)
    b = run(name, 3, params, u=0.7, n=2000)
    assert np.max(np.abs(a - b)) <= 1e-12
    assert np.array_equal(a, b)


@pytest.mark.parametrize("version", [2, 3])
def test_energy_conserved_without_damping(version: int) -> None:
    p = dict(DEFAULTS, damping=0.0, q_start=0.5)
    x = run("Pendulum", version, p)
    energy = 0.5 * p["J"] * x[:, 1] ** 2 + p["m"] * p["g"] * p["l"] * (1 - np.cos(x[:, 0]))
    assert np.max(np.abs(energy / energy[0] - 1.0)) < 1e-9


@pytest.mark.parametrize("version", [2, 3])
def test_energy_decays_monotonically_with_damping(version: int) -> None:
    p = dict(DEFAULTS, damping=0.5, q_start=0.5)
    x = run("Pendulum", version, p)
    energy = 0.5 * p["J"] * x[:, 1] ** 2 + p["m"] * p["g"] * p["l"] * (1 - np.cos(x[:, 0]))
    assert np.all(np.diff(energy) < 0.0)


@pytest.mark.parametrize("h", [1e-3, 2.5e-4, 0.0137, 0.1])
def test_any_step_size_is_accurate(h: float) -> None:
    """Internal substeps make the result independent of the communication step."""
    t_end = 1.0
    n = round(t_end / h) if h < 0.01 else int(t_end / h)
    params = dict(DEFAULTS, q_start=0.5)
    got = run("Pendulum", 3, params, u=0.3, n=n, h=h)
    q_ref, qd_ref = reference(params, 0.3, 0.5, 0.0, t_end=n * h, h=h)
    assert np.max(np.abs(got[:, 0] - q_ref)) < 1e-9
    assert np.max(np.abs(got[:, 1] - qd_ref)) < 1e-9


def test_same_inputs_give_bit_identical_outputs() -> None:
    rng = np.random.default_rng(1)
    torques = rng.normal(size=500)
    runs = []
    for _ in range(2):
        with PlantFMU(fmu_path("FrictionPendulum", 3), MAPPING) as plant:
            runs.append([plant.do_step(float(u), H) for u in torques])
    assert runs[0] == runs[1]
