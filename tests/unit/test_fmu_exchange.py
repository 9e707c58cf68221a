"""Model-exchange plants and scaling in the map, through the one adapter (PlantFMU).

PendulumME is arm.c exported as model exchange only; fmpy's CVode integrates
it.  Its co-simulation twin Pendulum integrates the same equations with RK4
to ~1e-11 (test_fmu_accuracy), so the difference is CVode's error.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from plant_fmu.adapter import FMUError, PlantFMU, check_fmu
from tests.helpers.fmus import MAPPING, fmu_path

STEPS = 300
H = 1e-3


def _torque(k: int) -> float:
    return 3.0 * math.sin(0.02 * k) + (1.0 if k % 100 < 50 else -1.0)  # with jumps


def _max_difference(version: int, rtol: float, steps: int = STEPS) -> tuple[float, float]:
    """(first period's, whole run's) largest |ME - CS| in q and qd, both from q = 0.5."""
    solver = {"method": "cvode", "relative_tolerance": rtol}
    with PlantFMU(fmu_path("Pendulum", version), MAPPING, {"q_start": 0.5}) as cs, \
            PlantFMU(fmu_path("PendulumME", version), MAPPING, {"q_start": 0.5},
                     solver=solver) as me:
        first, worst = None, 0.0
        for k in range(steps):
            a, b = cs.do_step(_torque(k), H), me.do_step(_torque(k), H)
            diff = max(abs(a.q - b.q), abs(a.qd - b.qd), abs(a.f - b.f) / 10.0)
            first = diff if first is None else first
            worst = max(worst, diff)
    return first, worst


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_agrees_with_co_simulation_to_the_tolerance(version: int) -> None:
    rtol = 1e-8
    first, worst = _max_difference(version, rtol)
    # CVode restarts at every period (the held torque jumps there): one period's error is
    # within the tolerance, and n periods' at most n times a small multiple of it.
    assert first <= rtol
    assert worst <= 10 * STEPS * rtol
    # and it is the solver's tolerance that sets the difference
    _, loose = _max_difference(version, 1e-6, steps=100)
    _, tight = _max_difference(version, 1e-10, steps=100)
    assert tight < loose / 100


def test_model_exchange_is_deterministic_and_restores_exactly() -> None:
    path = fmu_path("PendulumME", 2)
    with PlantFMU(path, MAPPING, {"q_start": 0.3}) as a, PlantFMU(path, MAPPING,
                                                                  {"q_start": 0.3}) as b:
        run_a = [a.do_step(_torque(k), H) for k in range(100)]
        run_b = [b.do_step(_torque(k), H) for k in range(100)]
        assert run_a == run_b  # bit for bit
        checkpoint = a.get_state()
        ahead = [a.do_step(_torque(k), H) for k in range(50)]
        a.set_state(checkpoint)
        assert [a.do_step(_torque(k), H) for k in range(50)] == ahead


def test_euler_is_a_fixed_step_choice() -> None:
    with PlantFMU(fmu_path("Pendulum", 3), MAPPING, {"q_start": 0.5}) as cs, \
            PlantFMU(fmu_path("PendulumME", 3), MAPPING, {"q_start": 0.5},
                     solver={"method": "euler", "max_step": 1e-4}) as me:
        for k in range(100):
            a, b = cs.do_step(_torque(k), H), me.do_step(_torque(k), H)
        # first order: error ~ t * max_step * |x''| / 2, far above CVode's and far below 1
        assert 1e-7 < abs(a.q - b.q) < 1e-3


@pytest.mark.parametrize(("solver", "message"), [
    ({"method": "rk45"}, "solver.method: 'rk45' is not one of cvode, euler"),
    ({"relative_tolerance": 0.0}, "solver.relative_tolerance: must be in (0, 1), got 0.0"),
    ({"max_step": -1e-3}, "solver.max_step: must be a finite number >= 0"),
    ({"atol": 1e-3}, "solver: unknown key(s) atol"),
])
def test_bad_solver_settings_are_one_line(solver: dict, message: str) -> None:
    path = fmu_path("PendulumME", 2)
    with pytest.raises(FMUError) as info:
        check_fmu(path, MAPPING, solver=solver)
    assert str(info.value).startswith(f"{path}: {message}")
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------ scaling


def test_scaling_converts_once_at_the_adapter() -> None:
    """An FMU 'in other units': SI = scale * value + offset out, the inverse in."""
    path: Path = fmu_path("Pendulum", 2)
    scaled_map = {"torque": {"name": "u", "scale": 0.5},
                  "position": {"name": "q", "scale": 2.0, "offset": 1.0},
                  "velocity": {"name": "qd", "scale": -3.0},
                  "truth": {"name": "f", "scale": 0.25, "offset": -2.0}}
    with PlantFMU(path, scaled_map, {"q_start": 0.2}) as scaled, \
            PlantFMU(path, MAPPING, {"q_start": 0.2}) as plain:
        assert scaled.outputs().q == 2.0 * plain.outputs().q + 1.0
        for k in range(50):
            s = scaled.do_step(_torque(k), H)
            p = plain.do_step(2.0 * _torque(k), H)  # the FMU receives u / 0.5
            assert (s.q, s.qd, s.f) == (2.0 * p.q + 1.0, -3.0 * p.qd, 0.25 * p.f - 2.0)


@pytest.mark.parametrize(("entry", "message"), [
    ({"name": "q", "scale": 0.0}, "map.position.scale: must not be 0"),
    ({"name": "q", "scale": "2"}, "map.position.scale: expected a finite number, got '2'"),
    ({"name": "q", "offset": float("nan")}, "map.position.offset: expected a finite number"),
    ({"name": "q", "gain": 2.0}, "map.position: unknown key(s) gain; keys are name, scale, offset"),
    ({"scale": 2.0}, "map.position.name: expected a variable name, got None"),
    (3, "map.position: expected a variable name or { name, scale, offset }, got 3"),
])
def test_bad_map_entries_are_one_line(entry: object, message: str) -> None:
    path = fmu_path("Pendulum", 2)
    with pytest.raises(FMUError) as info:
        check_fmu(path, dict(MAPPING, position=entry))
    assert str(info.value).startswith(f"{path}: {message}")
