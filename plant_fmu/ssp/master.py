"""A plant made of several FMUs (an SSP system), stepped by a fixed-step master inside it.

`SystemPlant` has the interface of `plant_fmu.adapter.PlantFMU` (``do_step(torque, h)``,
``outputs()``, ``time``, ``get_state``/``set_state``, ``close``), so the orchestrator, the
reference run and the sampling check step it as they step one FMU.

One call of ``do_step`` is one macro step of the master over [t, t + h], in one of two
orders (``algorithm``):

- **Gauss-Seidel** (the default): the components step one after another in
  `plant_fmu.ssp.system.stepping_order`, each with the inputs its sources hold at that
  moment, so a component downstream of another sees that one's outputs at t + h. A chain
  without feedback (a gear driving a link) is then exact: the link is stepped with the
  torque the gear gives for this very step, as if the two were one FMU. A feedback cycle
  closes with the outputs of the previous step on one edge (the one into the first listed).
- **Jacobi**: every component steps with the outputs all components had at t, then the
  outputs are transferred. This is OSP libcosim's fixed-step algorithm, and the tests run
  the same SSP through libcosim and through this master to the same trajectories. Every
  connection then carries a one-step delay: a gear's torque reaches the link a step late.

The plant's torque enters through the system's input connector (or a component's input),
within the same step in both orders: it is the master's own input, held over the step.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.fmi3 import FMU3Model, FMU3Slave

from plant_fmu.adapter import PlantOutputs, fmi2_callbacks, release_instance
from plant_fmu.archive import instance_folder, remove_instance
from plant_fmu.errors import FMUError, NonFiniteOutput
from plant_fmu.exchange import ExchangeStepper, SolverSettings
from plant_fmu.ssp.system import ComponentPlan, Port, SystemPlan, plan_system


class _Instance:
    """One component's FMU instance, driven through fmpy's FMI 2 / 3 co-simulation calls."""

    def __init__(self, plan: ComponentPlan, system: Path, instance_name: str,
                 solver: SolverSettings) -> None:
        self.plan = plan
        self._solver = solver
        self._stepper: ExchangeStepper | None = None  # model exchange only
        self.name = plan.component.name
        self._where = f"{system}: component {self.name!r} ({plan.component.source})"
        self._fmi3 = plan.fmi_major == 3
        self._log: list[str] = []
        self._folder = instance_folder(plan.component.fmu)
        self._fatal = False
        self.fmu: Any = None
        if plan.model_exchange:
            cls = FMU3Model if self._fmi3 else FMU2Model
        else:
            cls = FMU3Slave if self._fmi3 else FMU2Slave
        md = plan.model_description
        try:
            self.fmu = cls(guid=md.guid, unzipDirectory=str(self._folder),
                           modelIdentifier=plan.model_identifier, instanceName=instance_name)
        except Exception as exc:
            remove_instance(self._folder)
            raise self.fail("cannot load the FMU's binary for this platform", exc) from exc
        try:
            if self._fmi3:
                self.fmu.instantiate(
                    logMessage=lambda env, status, category, msg: self._on_log(status, msg))
            else:
                self._callbacks = fmi2_callbacks(self)
                self.fmu.instantiate(callbacks=self._callbacks)
        except Exception as exc:
            self.fmu.freeLibrary()
            self.fmu = None
            remove_instance(self._folder)
            raise self.fail("instantiation failed", exc) from exc

    def _on_log(self, status: int, message: bytes | None) -> None:
        if status > 1 and message:
            self._log.append(message.decode("utf-8", "replace"))
            del self._log[:-10]

    def fail(self, what: str, exc: Exception | None = None) -> FMUError:
        detail = f": {self._log[-1]}" if self._log else ""
        if exc is not None and not isinstance(exc, FMICallException) and not detail:
            detail = f": {' '.join(str(exc).split())}"
        if isinstance(exc, FMICallException):
            self._fatal = self._fatal or "fatal" in str(exc)
        return FMUError(f"{self._where}: {what}{detail}")

    def call(self, what: str, function: Any, *args: Any) -> Any:
        try:
            return function(*args)
        except FMICallException as exc:
            raise self.fail(f"{what} failed ({exc})", exc) from None

    # typed access, by SSP connector type
    def get(self, kind: str, vrs: list[int]) -> list[Any]:
        if kind == "Real":
            name = "getFloat64" if self._fmi3 else "getReal"
        elif kind == "Integer":
            name = "getInt32" if self._fmi3 else "getInteger"
        else:
            name = "getBoolean"
        return list(self.call(f"reading outputs ({name})", getattr(self.fmu, name), vrs))

    def set(self, kind: str, vrs: list[int], values: list[Any]) -> None:
        if kind == "Real":
            name = "setFloat64" if self._fmi3 else "setReal"
        elif kind == "Integer":
            name = "setInt32" if self._fmi3 else "setInteger"
        else:
            name = "setBoolean"
        self.call(f"setting inputs ({name})", getattr(self.fmu, name), vrs, values)

    def set_parameters(self) -> None:
        for variable, value in self.plan.parameters:
            t = variable.type
            if self._fmi3:
                setter = "setInt64" if t == "Enumeration" else f"set{t}"
            else:
                setter = {"Real": "setReal", "Boolean": "setBoolean", "String": "setString"}.get(
                    t, "setInteger")
            self.call(f"setting parameter '{variable.name}'", getattr(self.fmu, setter),
                      [variable.valueReference], [value])

    def enter_initialization(self, start_time: float) -> None:
        if self._fmi3:
            self.call("entering initialization", lambda: self.fmu.enterInitializationMode(
                startTime=start_time))
        else:
            self.call("setting up the experiment", lambda: self.fmu.setupExperiment(
                startTime=start_time))
            self.call("entering initialization", self.fmu.enterInitializationMode)

    def exit_initialization(self, start_time: float) -> None:
        self.call("initialization", self.fmu.exitInitializationMode)
        if self.plan.model_exchange:
            self._stepper = self._exchange(lambda: ExchangeStepper(
                self.fmu, self.plan.model_description, self._fmi3, self._solver, start_time),
                "the initial event iteration")

    def _exchange(self, call: Any, what: str) -> Any:
        """A model-exchange call; fmpy's and CVode's failures become one FMUError line."""
        try:
            return call()
        except FMUError as exc:
            raise FMUError(f"{self._where}: {what}: {exc}") from None
        except (FMICallException, RuntimeError) as exc:
            raise self.fail(f"{what} failed", exc) from None

    def do_step(self, t: float, h: float) -> None:
        if self._stepper is not None:
            stepper = self._stepper
            self._exchange(lambda: stepper.advance(t, h), f"integrating over t={t!r}, h={h!r}")
        elif self._fmi3:
            self.call(f"doStep at t={t!r}, h={h!r}", lambda: self.fmu.doStep(
                currentCommunicationPoint=t, communicationStepSize=h))
        else:
            self.call(f"doStep at t={t!r}, h={h!r}", self.fmu.doStep, t, h)

    def get_state(self) -> Any:
        return self.call("getting the FMU state",
                         self.fmu.getFMUState if self._fmi3 else self.fmu.getFMUstate)

    def set_state(self, state: Any) -> None:
        self.call("setting the FMU state",
                  self.fmu.setFMUState if self._fmi3 else self.fmu.setFMUstate, state)

    def free_state(self, state: Any) -> None:
        try:
            (self.fmu.freeFMUState if self._fmi3 else self.fmu.freeFMUstate)(state)
        except FMICallException:
            pass  # best effort; freeing the instance frees everything

    def close(self) -> None:
        fmu, self.fmu = self.fmu, None
        release_instance(fmu, self._fatal, self._folder)


class _Checkpoint:
    __slots__ = ("owner", "states", "values", "time", "outputs")

    def __init__(self, owner: SystemPlant, states: list[Any], values: dict[str, Any],
                 time: float, outputs: PlantOutputs) -> None:
        self.owner = owner
        self.states = states
        self.values = values
        self.time = time
        self.outputs = outputs


class SystemPlant:
    """An SSP system as one follower's plant: torque in, (q, qd, f) out, SI throughout."""

    def __init__(self, path: str | Path, mapping: dict[str, Any],
                 parameters: dict[str, Any] | None = None,
                 parameter_set: str | Path | None = None, algorithm: str = "gauss-seidel",
                 solver: dict[str, Any] | None = None, instance_name: str = "plant",
                 start_time: float = 0.0) -> None:
        plan = plan_system(path, mapping, parameters, parameter_set, algorithm, solver)
        self._plan: SystemPlan = plan
        self._path = plan.system.path
        self._closed = False
        self._t = float(start_time)
        self._values: dict[str, Any] = {}  # "component.connector" -> its latest output value
        self._instances: dict[str, _Instance] = {}
        self._inputs = self._input_plan(plan)
        self._reads = self._read_plan(plan)
        self._checkpoints: list[_Checkpoint] = []
        try:
            for name in plan.order:
                self._instances[name] = _Instance(plan.components[name], self._path,
                                                  f"{instance_name}.{name}", plan.solver)
            self._initialize(self._t)
            self._out = self._outputs()
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------- plan

    @staticmethod
    def _input_plan(plan: SystemPlan) -> dict[str, list[tuple[str, int, str, float, float]]]:
        """Per component: (type, input vr, source "component.connector", factor, offset)."""
        inputs: dict[str, list[tuple[str, int, str, float, float]]] = {n: [] for n in plan.order}
        for flow in plan.flows:
            assert flow.target.variable is not None and flow.target.component is not None
            inputs[flow.target.component].append((flow.target.type, flow.target.variable.valueReference,
                                                   flow.source.label(), flow.factor, flow.offset))
        return inputs

    @staticmethod
    def _read_plan(plan: SystemPlan) -> dict[str, dict[str, list[tuple[int, str]]]]:
        """Per component and type: (output vr, "component.connector") of every output used."""
        used: dict[str, Port] = {f.source.label(): f.source for f in plan.flows}
        for port, _factor, _offset in plan.outputs.values():
            used[port.label()] = port
        reads: dict[str, dict[str, list[tuple[int, str]]]] = {n: {} for n in plan.order}
        for label, port in sorted(used.items()):
            assert port.variable is not None and port.component is not None
            reads[port.component].setdefault(port.type, []).append(
                (port.variable.valueReference, label))
        return reads

    # ------------------------------------------------------------ stepping

    def _set_inputs(self, name: str, torque: float | None) -> None:
        instance = self._instances[name]
        by_type: dict[str, tuple[list[int], list[Any]]] = {}
        for kind, vr, source, factor, offset in self._inputs[name]:
            value = self._values[source]
            if kind == "Real":
                value = factor * value + offset if (factor, offset) != (1.0, 0.0) else value
            vrs, values = by_type.setdefault(kind, ([], []))
            vrs.append(vr)
            values.append(value)
        if torque is not None:
            for port, factor, offset in self._plan.torque:
                if port.component == name:
                    assert port.variable is not None
                    vrs, values = by_type.setdefault("Real", ([], []))
                    vrs.append(port.variable.valueReference)
                    values.append(factor * torque + offset if (factor, offset) != (1.0, 0.0)
                                  else torque)
        for kind, (vrs, values) in by_type.items():
            instance.set(kind, vrs, values)

    def _read_outputs(self, name: str) -> None:
        instance = self._instances[name]
        for kind, entries in self._reads[name].items():
            values = instance.get(kind, [vr for vr, _ in entries])
            for (_vr, label), value in zip(entries, values, strict=True):
                self._values[label] = value

    def _initialize(self, start_time: float) -> None:
        """Parameters set, initialization entered, the outputs transferred to the inputs
        once in stepping order (outputs computed in initialization mode, as FMI lets a
        master read them; no algebraic loop, so one pass reaches every input), then
        initialization left."""
        for name in self._plan.order:
            instance = self._instances[name]
            instance.set_parameters()
            instance.enter_initialization(start_time)
        for name in self._plan.order:
            if self._inputs[name]:
                # the sources of this component's inputs: read now, in initialization mode
                for _kind, _vr, source, _f, _o in self._inputs[name]:
                    component = source.partition(".")[0]
                    self._read_outputs(component)
                self._set_inputs(name, None)
        for name in self._plan.order:
            self._instances[name].exit_initialization(start_time)
        for name in self._plan.order:
            self._read_outputs(name)

    def do_step(self, torque: float, h: float) -> PlantOutputs:
        """Zero-order hold: torque applied over [t, t + h], one macro step of the master."""
        if self._closed:
            raise FMUError(f"{self._path}: do_step on a closed plant")
        t = self._t
        scale, offset = self._plan.torque_si
        u = (torque - offset) / scale if (scale, offset) != (1.0, 0.0) else torque
        order = self._plan.order
        if self._plan.algorithm == "jacobi":
            for name in order:
                self._set_inputs(name, u)
            for name in order:
                self._instances[name].do_step(t, h)
            for name in order:
                self._read_outputs(name)
        else:
            for name in order:
                self._set_inputs(name, u)
                self._instances[name].do_step(t, h)
                self._read_outputs(name)
        self._t = t + h
        self._out = self._outputs()
        return self._out

    def _outputs(self) -> PlantOutputs:
        values: dict[str, float] = {}
        for role, (port, factor, offset) in self._plan.outputs.items():
            raw = self._values[port.label()]
            value = factor * raw + offset if (factor, offset) != (1.0, 0.0) else raw
            if not math.isfinite(value):
                raise NonFiniteOutput(f"{self._path}: output {port.label()} (role {role}) is "
                                      f"{value} at t={self._t!r}")
            values[role] = value
        return PlantOutputs(values["position"], values["velocity"], values.get("truth"))

    def outputs(self) -> PlantOutputs:
        return self._out

    @property
    def time(self) -> float:
        return self._t

    @property
    def plan(self) -> SystemPlan:
        return self._plan

    def values(self) -> dict[str, Any]:
        """The latest value of every output the master reads ("component.connector")."""
        return dict(self._values)

    # ---------------------------------------------------------- FMU state

    def get_state(self) -> object:
        if self._closed:
            raise FMUError(f"{self._path}: get_state on a closed plant")
        states = [self._instances[name].get_state() for name in self._plan.order]
        checkpoint = _Checkpoint(self, states, dict(self._values), self._t, self._out)
        self._checkpoints.append(checkpoint)
        return checkpoint

    def set_state(self, state: object) -> None:
        if self._closed:
            raise FMUError(f"{self._path}: set_state on a closed plant")
        if not isinstance(state, _Checkpoint) or state.owner is not self:
            raise FMUError(f"{self._path}: set_state needs a checkpoint from this plant's get_state")
        for name, handle in zip(self._plan.order, state.states, strict=True):
            self._instances[name].set_state(handle)
        self._values = dict(state.values)
        self._t = state.time
        self._out = state.outputs

    # -------------------------------------------------------------- cleanup

    def close(self) -> None:
        """Terminate and free every component; idempotent."""
        if self._closed:
            return
        self._closed = True
        for checkpoint in self._checkpoints:
            for name, handle in zip(self._plan.order, checkpoint.states, strict=False):
                if name in self._instances:
                    self._instances[name].free_state(handle)
        self._checkpoints.clear()
        for instance in reversed(list(self._instances.values())):
            instance.close()
        self._instances.clear()

    def __enter__(self) -> SystemPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()
