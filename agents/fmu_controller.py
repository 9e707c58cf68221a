"""control.protocol = "fmu": a follower's control law given as a co-simulation FMU (docs/PROTOCOL.md §C4).

The agent computes its local neighbourhood errors (4)-(5) from what it holds and
feeds them, with its own plant's state, to the FMU's inputs; the FMU's output is
the torque. Inputs and outputs are named by `control.fmu.map`, role -> FMU
variable, as a plant's are. This is how a controller exported from Simulink or
Modelica comes in. At step k the inputs are set, the FMU steps from t_k over h,
and the torque it then reports is held over [t_k, t_k + h].
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions
from fmpy.fmi3 import FMU3Slave

from agents.interface import ControllerSetup, ControllerSpecError, Observation
from agents.protocol import local_position_error, local_velocity_error
from plant_fmu.adapter import (
    _FMI2_ENVIRONMENTS,
    _FMI2_LOGGER,
    _FMI2_PLANTS,
    _drop_embedded_python_state,
)

# The plants' FMI 2 logger: fmpy keeps one variadic-logger proxy per process, so every FMI 2
# instance in it, plant or controller, must register the same one (plant_fmu/adapter.py).
from plant_fmu.archive import check_archive, instance_folder, remove_instance
from plant_fmu.errors import FMUError

FMI_FATAL = 4  # fmi2Fatal and fmi3Fatal

INPUT_ROLES = ("e1", "e2", "position", "velocity")  # e1, e2 required; the own state optional
OUTPUT_ROLES = ("torque",)
REQUIRED = ("e1", "e2", "torque")
MAX_FMU_BYTES = 512 * 1024 * 1024  # an FMU is a zip read whole by fmpy
REAL_TYPES = ("Real", "Float64")


def fmu_path(control: Mapping[str, Any], folder: Path | None) -> Path:
    """control.fmu.path, relative to the scenario file's folder."""
    path = Path(str(control["fmu"]["path"])).expanduser()
    return path if path.is_absolute() or folder is None else folder / path


def _plan(control: Mapping[str, Any], folder: Path | None) -> tuple[Path, Any, dict[str, Any]]:
    """(path, model description, role -> variable), every check that needs no instance."""
    settings = control["fmu"]
    if not settings.get("path"):
        raise ControllerSpecError("protocol 'fmu' needs control.fmu.path, the controller FMU")
    path = fmu_path(control, folder)
    if not path.is_file():
        raise ControllerSpecError(f"control.fmu.path: {path}: no such regular file")
    if path.stat().st_size > MAX_FMU_BYTES:
        raise ControllerSpecError(f"control.fmu.path: {path}: larger than {MAX_FMU_BYTES} bytes")
    try:  # the plants' own checks: a regular file, members safe to unpack, a bounded size
        check_archive(path)
    except FMUError as exc:
        raise ControllerSpecError(f"control.fmu.path: {exc}") from None
    try:
        md = fmpy.read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - a broken zip or XML: one line
        raise ControllerSpecError(f"control.fmu.path: {path}: not an FMU: {exc}".splitlines()[0]) from None
    if md.coSimulation is None:
        raise ControllerSpecError(f"control.fmu.path: {path}: not a co-simulation FMU")
    mapping = settings["map"]
    unknown = sorted(set(mapping) - set(INPUT_ROLES) - set(OUTPUT_ROLES))
    if unknown:
        raise ControllerSpecError(f"control.fmu.map: unknown role(s) {', '.join(unknown)}; roles are "
                                  f"{', '.join(INPUT_ROLES + OUTPUT_ROLES)}")
    missing = [role for role in REQUIRED if role not in mapping]
    if missing:
        raise ControllerSpecError(f"control.fmu.map: lacks role(s) {', '.join(missing)}")
    variables = {v.name: v for v in md.modelVariables}
    bound = {}
    for role, name in mapping.items():
        want = "output" if role in OUTPUT_ROLES else "input"
        variable = variables.get(name) if isinstance(name, str) else None
        if variable is None:
            raise ControllerSpecError(f"control.fmu.map.{role}: {name!r} is not a variable of {path.name}")
        if variable.causality != want or variable.type not in REAL_TYPES:
            raise ControllerSpecError(f"control.fmu.map.{role}: {name} must be a real {want}, it is "
                                      f"a {variable.type} {variable.causality}")
        bound[role] = variable
    for name, value in settings["parameters"].items():
        variable = variables.get(name)
        if variable is None or variable.causality != "parameter" or variable.type not in REAL_TYPES:
            raise ControllerSpecError(f"control.fmu.parameters.{name}: not a real parameter of {path.name}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ControllerSpecError(f"control.fmu.parameters.{name}: expected a number, got {value!r}")
    return path, md, bound


class FMUController:
    """(4), (5) on the held values, then the FMU: (e1, e2, x_i) in, u out."""

    @staticmethod
    def check_settings(control: Mapping[str, Any], folder: Path | None) -> None:
        """Everything about control.fmu that can be checked before any process starts."""
        _plan(control, folder)

    def __init__(self, setup: ControllerSetup) -> None:
        self.pinning_gain = setup.pinning_gain
        path, md, bound = _plan(setup.control, setup.folder)
        self._fmi3 = md.fmiVersion.startswith("3")
        self._unzip = str(instance_folder(path))  # unpacked once per process, as plants are
        identifier = md.coSimulation.modelIdentifier
        cls = FMU3Slave if self._fmi3 else FMU2Slave
        self._fmu: Any = cls(guid=md.guid, unzipDirectory=self._unzip, modelIdentifier=identifier,
                             instanceName=f"controller-{setup.node}")
        self.log: list[str] = []
        if self._fmi3:
            self._fmu.instantiate(logMessage=lambda env, status, category, msg: self._on_log(status, msg))
        else:
            environment = next(_FMI2_ENVIRONMENTS)
            _FMI2_PLANTS[environment] = self  # type: ignore[assignment]
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = _FMI2_LOGGER
            self._callbacks.componentEnvironment = environment
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self._callbacks))
            self._fmu.instantiate(callbacks=self._callbacks)
        self._set = self._fmu.setFloat64 if self._fmi3 else self._fmu.setReal
        self._get = self._fmu.getFloat64 if self._fmi3 else self._fmu.getReal
        variables = {v.name: v for v in md.modelVariables}
        parameters = setup.control["fmu"]["parameters"]
        if not self._fmi3:
            self._fmu.setupExperiment(startTime=0.0)
        for name, value in parameters.items():  # fixed parameters: before initialisation
            self._set([variables[name].valueReference], [float(value)])
        if self._fmi3:
            self._fmu.enterInitializationMode(startTime=0.0)
        else:
            self._fmu.enterInitializationMode()
        self._fmu.exitInitializationMode()
        self._inputs = [(role, bound[role].valueReference) for role in INPUT_ROLES if role in bound]
        self._input_refs = [ref for _, ref in self._inputs]
        self._torque_ref = [bound["torque"].valueReference]
        self._closed = False

    def _on_log(self, status: int, message: bytes | None) -> None:
        if message:
            self.log.append(message.decode(errors="replace"))

    def step(self, observation: Observation) -> dict[str, float]:
        neighbours = [(held.weight, held.state) for held in observation.neighbours]
        leader = None if observation.leader is None else observation.leader.state
        own = observation.own
        e1 = local_position_error(own, neighbours, leader, self.pinning_gain)
        e2 = local_velocity_error(own, neighbours, leader, self.pinning_gain)
        value = {"e1": e1, "e2": e2, "position": own[0], "velocity": own[1]}
        self._set(self._input_refs, [value[role] for role, _ in self._inputs])
        # fmpy raises on an error status; the node turns it into a fault naming the step
        try:
            self._fmu.doStep(currentCommunicationPoint=observation.t, communicationStepSize=observation.h)
        except FMICallException as exc:
            # after fmi2Fatal/fmi3Fatal the instance may not be called again: close() must not
            # terminate it (pythonfmu's wrapper then crashed the process at exit, rc 139)
            self._fatal = exc.status == FMI_FATAL
            raise
        return {"u": float(self._get(self._torque_ref)[0]), "e1": e1, "e2": e2}

    def close(self) -> None:
        """Terminate, free the instance and remove the extracted files; idempotent."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        if getattr(self, "_fatal", False):  # FMI: after Fatal, no call at all, not even free
            _drop_embedded_python_state(self._fmu)  # the wrapper's, not FMI's: see there
            remove_instance(Path(self._unzip))
            return
        try:
            self._fmu.terminate()
        except Exception:  # noqa: BLE001, S110 - freeing must still happen
            pass
        _drop_embedded_python_state(self._fmu)
        try:
            self._fmu.freeInstance()
        except Exception:  # noqa: BLE001, S110
            pass
        remove_instance(Path(self._unzip))
