"""FMUs another tool built (pythonfmu, pythonfmu3) driven through the one adapter.

They share no code with plant_fmu/build.py: their C wrappers and model
descriptions are the generators' own.  Here each typed parameter must reach
the model, scaling must convert degrees, and the arrays must set the model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from plant_fmu.adapter import PlantFMU
from tests.helpers.fmus import MAPPING, built_fmu_dir, fmu_path

DEG = math.pi / 180
PY_MAP = {"torque": "tau", "position": {"name": "phi", "scale": DEG},
          "velocity": {"name": "omega", "scale": DEG}}
ARM = {"J": 0.8, "damping": 0.3, "m": 1.2, "l": 0.4}


def _torque(k: int) -> float:
    return math.sin(0.01 * k) + (0.5 if k % 80 < 40 else -0.5)


def _py_pendulum(**typed: object) -> PlantFMU:
    parameters = {**ARM, "phi_start": 0.3 / DEG, "substeps": 10, "gravity": True,
                  "integrator": "rk4", **typed}
    return PlantFMU(built_fmu_dir() / "pythonfmu" / "PyPendulum.fmu", PY_MAP, parameters)


def _largest_difference(plant: PlantFMU, steps: int = 200) -> float:
    with plant, PlantFMU(fmu_path("Pendulum", 2), MAPPING, {**ARM, "q_start": 0.3}) as ours:
        worst = 0.0
        for k in range(steps):
            a, b = plant.do_step(_torque(k), 1e-3), ours.do_step(_torque(k), 1e-3)
            worst = max(worst, abs(a.q - b.q), abs(a.qd - b.qd))
    return worst


def test_pythonfmu_pendulum_in_degrees_equals_ours_in_radians() -> None:
    # same RK4 with 10 substeps of 1e-4 s: equal to rounding, through the degree scaling
    assert _largest_difference(_py_pendulum()) < 1e-12


@pytest.mark.parametrize("typed", [{"integrator": "euler"}, {"gravity": False},
                                   {"substeps": 1, "integrator": "euler"}])
def test_integer_boolean_and_string_parameters_reach_the_model(typed: dict) -> None:
    assert _largest_difference(_py_pendulum(**typed)) > 1e-9


def test_pythonfmu3_state_space_is_set_by_its_array_parameters() -> None:
    a = np.array([[0.0, 1.0], [-4.0, -0.4]])
    b = np.array([0.0, 2.0])
    x = np.array([0.1, -0.2])
    params = {"A": a.tolist(), "B": b.tolist(), "x0": x.tolist(), "C": [1, 0, 0, 1]}
    mapping = {"torque": "u", "position": "y[1]", "velocity": "y[2]"}
    augmented = np.zeros((3, 3))
    augmented[:2, :2], augmented[:2, 2] = a, b
    step = expm(augmented * 1e-3)
    with PlantFMU(built_fmu_dir() / "pythonfmu3" / "PyStateSpace.fmu", mapping, params) as plant:
        assert (plant.outputs().q, plant.outputs().qd) == (0.1, -0.2)
        for k in range(100):
            out = plant.do_step(_torque(k), 1e-3)
            x = step[:2, :2] @ x + step[:2, 2] * _torque(k)
    assert out.q == pytest.approx(x[0], abs=1e-12) and out.qd == pytest.approx(x[1], abs=1e-12)


def test_state_events_of_a_model_exchange_fmu_are_handled_as_fmi_requires() -> None:
    """PyArmStop bounces off q_max: CVode must find the crossing, the FMU take the event."""
    mapping = {"torque": "u", "position": "q", "velocity": "qd", "truth": "bounces"}
    params = {"q_max": 0.5, "restitution": 0.5, "g": 0.0, "damping": 0.0}
    hit = math.sqrt(0.5)  # q = t^2 under u = 2, J = 1 reaches 0.5 here, at qd = 2 * hit
    with PlantFMU(built_fmu_dir() / "pythonfmu3" / "PyArmStop.fmu", mapping, params) as plant:
        outputs = [plant.do_step(2.0, 1e-3) for _ in range(1500)]
    bounces = [k for k in range(1, 1500) if outputs[k].f != outputs[k - 1].f]
    assert bounces == [707, 1414]  # the periods holding t = hit and t = 2 * hit
    assert max(o.q for o in outputs) <= 0.5 + 1e-9  # never through the stop
    after = outputs[707]  # t = 0.708: bounced to -hit, then accelerated for 0.708 - hit
    assert after.qd == pytest.approx(-hit + 2.0 * (0.708 - hit), abs=1e-4)


@pytest.mark.parametrize("generator", ["pythonfmu", "pythonfmu3"])
def test_pythonfmu_state_is_dropped_at_close_and_a_new_plant_still_runs(generator: str) -> None:
    """The adapter empties pythonfmu's static Python state at close.

    Left to the library's exit-time destructor, that state is released a second
    time after it was freed, which now and then aborts the process at exit
    (plant_fmu.adapter._drop_embedded_python_state).  The hook must exist in these
    binaries, and a plant opened after the drop must run as the first did.
    """
    def open_plant() -> PlantFMU:
        if generator == "pythonfmu":
            return _py_pendulum()
        return PlantFMU(built_fmu_dir() / "pythonfmu3" / "PyStateSpace.fmu",
                        {"torque": "u", "position": "y[1]", "velocity": "y[2]"},
                        {"A": [[0.0, 1.0], [-4.0, -0.4]], "B": [0.0, 2.0], "x0": [0.1, -0.2]})

    first = open_plant()
    assert hasattr(first._fmu.dll, "finalizePythonInterpreter")
    before = [first.do_step(_torque(k), 1e-3) for k in range(50)]
    first.close()
    with open_plant() as second:
        assert [second.do_step(_torque(k), 1e-3) for k in range(50)] == before
