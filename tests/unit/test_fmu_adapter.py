"""PlantFMU / check_fmu: array elements, configuration mode, FMU state, and every error."""

from __future__ import annotations

import re
import timeit
import zipfile
from pathlib import Path

import pytest

from plant_fmu.adapter import FMUError, PlantFMU, PlantOutputs, check_fmu
from tests.helpers.fmus import MAPPING, fmu_path, scheduled_only_copy

ARRAY_MAPPING = {"torque": "tau[1]", "position": "y[1]", "velocity": "y[2]"}


@pytest.fixture(params=[2, 3])
def pendulum(request: pytest.FixtureRequest) -> Path:
    return fmu_path("Pendulum", request.param)


def test_outputs_and_time(pendulum: Path) -> None:
    with PlantFMU(pendulum, MAPPING, {"q_start": 0.25}, start_time=2.0) as plant:
        assert plant.time == 2.0
        first = plant.outputs()
        assert first.q == 0.25 and first.qd == 0.0 and first.f is not None
        out = plant.do_step(0.0, 1e-3)
        assert plant.time == 2.0 + 1e-3 and out == plant.outputs() and out.qd < 0.0


def test_truth_is_optional(pendulum: Path) -> None:
    mapping = {k: v for k, v in MAPPING.items() if k != "truth"}
    with PlantFMU(pendulum, mapping) as plant:
        assert plant.do_step(1.0, 1e-3).f is None


def test_close_is_idempotent_and_removes_extracted_dir(pendulum: Path) -> None:
    plant = PlantFMU(pendulum, MAPPING)
    unzip_dir = Path(plant._unzip_dir)
    assert unzip_dir.is_dir()
    plant.close()
    plant.close()
    assert not unzip_dir.exists()
    with pytest.raises(FMUError, match="closed"):
        plant.do_step(0.0, 1e-3)


def test_state_restore_is_bit_identical(pendulum: Path) -> None:
    with PlantFMU(pendulum, MAPPING, {"q_start": 0.5}) as plant:
        for _ in range(100):
            plant.do_step(0.3, 1e-3)
        checkpoint = plant.get_state()
        t0 = plant.time
        first = [plant.do_step(0.1 * k, 1e-3) for k in range(200)]
        plant.set_state(checkpoint)
        assert plant.time == t0
        again = [plant.do_step(0.1 * k, 1e-3) for k in range(200)]
        assert first == again
        del checkpoint  # freed by its finalizer while the plant is still open


def test_state_from_another_plant_is_rejected(pendulum: Path) -> None:
    with PlantFMU(pendulum, MAPPING) as a, PlantFMU(pendulum, MAPPING) as b:
        with pytest.raises(FMUError, match="checkpoint from this plant"):
            b.set_state(a.get_state())


def test_each_plant_reports_its_own_fmu_log(pendulum: Path) -> None:
    # fmpy's FMI 2 logger proxy keeps one logger per process; before the plants
    # shared one dispatching logger, the first plant's message went to the second's log
    with PlantFMU(pendulum, MAPPING) as first, PlantFMU(pendulum, MAPPING) as second:
        with pytest.raises(FMUError, match=r"h=-0\.001: communication step size must be finite"):
            first.do_step(0.0, -1e-3)
        assert second._log == []
        second.do_step(0.0, 1e-3)


def test_friction_plant_through_adapter() -> None:
    params = {"coulomb": 0.5, "stribeck": 0.0, "damping": 0.0, "q_start": 0.0}
    with PlantFMU(fmu_path("FrictionPendulum", 3), MAPPING, params) as plant:
        # Below the Coulomb torque the arm barely creeps (tanh regularisation).
        for _ in range(1000):
            out = plant.do_step(0.2, 1e-3)
        assert abs(out.qd) < 1e-2
        assert out.f == pytest.approx(-0.2, abs=1e-3)  # friction balances the torque


def test_array_fmu_elements_and_structural_parameter() -> None:
    path = fmu_path("ArrayTest", 3)
    mapping = dict(ARRAY_MAPPING, truth="h_internal")
    with PlantFMU(path, mapping, {"mass": 2.0}, structural_parameters={"n": 4}) as plant:
        for _ in range(1000):
            out = plant.do_step(3.0, 1e-3)
        # mass * y'' = 3  ->  y = 0.75 t^2, y' = 1.5 t; RK4 is exact here.
        assert out.q == pytest.approx(0.75, rel=1e-12)
        assert out.qd == pytest.approx(1.5, rel=1e-12)
        assert out.f == pytest.approx(1e-3 / 4, rel=1e-12)  # n reached the model


def test_array_second_input_element_is_held_at_its_start() -> None:
    mapping = {"torque": "tau[2]", "position": "y[1]", "velocity": "y[2]"}
    with PlantFMU(fmu_path("ArrayTest", 3), mapping) as plant:
        assert plant.do_step(1.0, 0.5).qd == pytest.approx(0.5)


def test_hot_path_is_fast(pendulum: Path) -> None:
    with PlantFMU(pendulum, MAPPING) as plant:
        n = 5000
        seconds = timeit.timeit(lambda: plant.do_step(0.1, 1e-3), number=n)
    assert seconds / n < 100e-6  # measured ~4 us; generous for loaded CI machines


def test_plant_outputs_is_frozen() -> None:
    out = PlantOutputs(1.0, 2.0, None)
    with pytest.raises(AttributeError):
        out.q = 3.0  # type: ignore[misc]


# ------------------------------------------------------------------ errors


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.fmu"
    with pytest.raises(FMUError, match=rf"^{re.escape(str(path))}: FMU file not found$"):
        check_fmu(path, MAPPING)


def test_corrupt_file(tmp_path: Path) -> None:
    path = tmp_path / "garbage.fmu"
    path.write_bytes(b"this is not a zip archive\n" * 10)
    with pytest.raises(FMUError, match=rf"^{re.escape(str(path))}: not an FMU"):
        PlantFMU(path, MAPPING)


def test_zip_without_model_description(tmp_path: Path) -> None:
    path = tmp_path / "empty.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("hello.txt", "hi")
    with pytest.raises(FMUError, match=r"empty\.fmu: not an FMU \(no modelDescription\.xml"):
        check_fmu(path, MAPPING)


def test_neither_co_simulation_nor_model_exchange(tmp_path: Path) -> None:
    path = scheduled_only_copy(tmp_path)
    with pytest.raises(FMUError, match=r"scheduled_only\.fmu: not a co-simulation or "
                                       r"model-exchange FMU.*scheduledExecution"):
        PlantFMU(path, MAPPING)


def test_variable_absent(pendulum: Path) -> None:
    msg = (rf"^{re.escape(str(pendulum))}: variable 'qq' \(role position\) not found; "
           r"the FMU has: u, q, qd, f, J")
    with pytest.raises(FMUError, match=msg):
        check_fmu(pendulum, dict(MAPPING, position="qq"))


def test_wrong_causality(pendulum: Path) -> None:
    with pytest.raises(FMUError, match=r"Pendulum\.fmu: variable 'u' \(role position\) has "
                                       r"causality 'input'; role position needs 'output'"):
        PlantFMU(pendulum, dict(MAPPING, position="u"))
    with pytest.raises(FMUError, match=r"variable 'q' \(role torque\).*needs 'input'"):
        check_fmu(pendulum, dict(MAPPING, torque="q"))


def test_wrong_type() -> None:
    path = fmu_path("ArrayTest", 3)
    with pytest.raises(FMUError, match=r"ArrayTest\.fmu: variable 'count' \(role velocity\) "
                                       r"has type Int32"):
        check_fmu(path, dict(ARRAY_MAPPING, velocity="count"))


def test_index_out_of_range() -> None:
    path = fmu_path("ArrayTest", 3)
    with pytest.raises(FMUError, match=r"ArrayTest\.fmu: variable 'y\[3\]' \(role velocity\): "
                                       r"index out of range; 'y' has shape \(2,\)"):
        PlantFMU(path, dict(ARRAY_MAPPING, velocity="y[3]"))
    with pytest.raises(FMUError, match=r"variable 'y' \(role position\) is an array"):
        check_fmu(path, dict(ARRAY_MAPPING, position="y"))
    with pytest.raises(FMUError, match=r"variable 'h_internal\[1\]' \(role truth\).* scalar"):
        check_fmu(path, dict(ARRAY_MAPPING, truth="h_internal[1]"))


def test_unknown_parameter(pendulum: Path) -> None:
    with pytest.raises(FMUError, match=r"Pendulum\.fmu: unknown parameter 'mass'; the FMU's "
                                       r"parameters are: J, damping, g, l, m, q_start"):
        check_fmu(pendulum, MAPPING, {"mass": 1.0})
    with pytest.raises(FMUError, match=r"variable 'q' is not a parameter"):
        check_fmu(pendulum, MAPPING, {"q": 1.0})


def test_structural_parameters(pendulum: Path) -> None:
    if pendulum.parent.name == "fmi2":
        with pytest.raises(FMUError, match=r"Pendulum\.fmu: structural parameter\(s\) n given, "
                                           r"but FMI 2\.0 has no structural parameters$"):
            check_fmu(pendulum, MAPPING, structural_parameters={"n": 2})
    else:
        with pytest.raises(FMUError, match=r"unknown structural parameter 'n'"):
            check_fmu(pendulum, MAPPING, structural_parameters={"n": 2})
    array = fmu_path("ArrayTest", 3)
    with pytest.raises(FMUError, match=r"ArrayTest\.fmu: structural parameter 'n' \(UInt64\): "
                                       r"got 2\.5 \(a float\); expected an integer"):
        check_fmu(array, ARRAY_MAPPING, structural_parameters={"n": 2.5})


def test_unknown_and_missing_roles(pendulum: Path) -> None:
    with pytest.raises(FMUError, match=r"unknown role\(s\) force"):
        check_fmu(pendulum, dict(MAPPING, force="u"))
    with pytest.raises(FMUError, match=r"mapping lacks role\(s\) velocity"):
        check_fmu(pendulum, {"torque": "u", "position": "q"})


def test_initialization_error_is_reported(pendulum: Path) -> None:
    with pytest.raises(FMUError, match=r"Pendulum\.fmu: initialization failed at t=0\.0 .*"
                                       r"parameter J must be > 0, got -1"):
        PlantFMU(pendulum, MAPPING, {"J": -1.0})


def test_do_step_error_names_file_time_and_variable(pendulum: Path) -> None:
    with PlantFMU(pendulum, MAPPING) as plant:
        plant.do_step(0.0, 1e-3)
        with pytest.raises(FMUError, match=r"Pendulum\.fmu: doStep failed \(error\) at "
                                           r"t=0\.001, h=0\.001: input u is not finite"):
            plant.do_step(float("nan"), 1e-3)
    with PlantFMU(pendulum, MAPPING) as plant:
        with pytest.raises(FMUError, match=r"doStep failed \(error\) at t=0\.0, h=-0\.001: "
                                           r"communication step size"):
            plant.do_step(0.0, -1e-3)


def test_nan_output_names_variable_and_time(pendulum: Path) -> None:
    # A vanishing inertia and a huge torque overflow the state (inf, then inf - inf = nan).
    with PlantFMU(pendulum, MAPPING, {"J": 1e-300}) as plant:
        with pytest.raises(FMUError, match=r"Pendulum\.fmu: output 'q' \(role position\) is "
                                           r"nan at t=0\.001$"):
            plant.do_step(1e300, 1e-3)
