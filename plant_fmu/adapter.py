"""Drive any FMI 2.0 / 3.0 FMU, co-simulation or model exchange, as a torque-in, (q, qd, f)-out plant.

Roles map to FMU variable names (FMI 3 array elements as ``"y[1]"``, 1-based),
optionally with a scale and offset to SI (``{name, scale, offset}``): the
adapter converts once, here, so everything beyond it (controllers, trace)
sees SI values only.
Everything that can be checked is checked before instantiation (see
``plant_fmu.validate``).  The hot path (``do_step``) calls the FMU's C
functions directly with preallocated ctypes buffers: fmpy's convenience
wrappers allocate arrays on every call, which would dominate the cost.
"""

from __future__ import annotations

import ctypes
import itertools
import math
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Model, FMU3Slave

from plant_fmu.archive import instance_folder, remove_instance
from plant_fmu.errors import FMUError, NonFiniteOutput
from plant_fmu.exchange import ExchangeStepper
from plant_fmu.validate import ROLES, Element, Plan, check_fmu, plan_fmu

__all__ = ["FMUError", "PlantFMU", "PlantOutputs", "ROLES", "check_fmu"]

_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
_FATAL = 4
_CTYPE = {"Real": ctypes.c_double, "Float64": ctypes.c_double, "Float32": ctypes.c_float}


def _drop_embedded_python_state(fmu: Any) -> None:
    """Let a pythonfmu binary drop its Python state now, while its statics are alive.

    pythonfmu's C++ wrapper (pythonfmu 0.7, pythonfmu3 0.3) keeps a static
    ``shared_ptr`` to its Python state and resets it again from a library
    destructor at process exit, after the static itself was destroyed: a second
    release of freed memory.  Now and then that corrupts the heap and the process
    aborts at exit ("corrupted double-linked list", exit -6) after all its work
    is done.  The wrapper exports that reset as ``finalizePythonInterpreter``;
    calling it here, before the instance is freed, empties the static, so the
    exit-time reset finds nothing to release.  The instance holds its own
    reference, so the state lives until ``freeInstance``.  FMUs without the
    symbol (every other exporter) are left alone.
    """
    try:
        drop = fmu.dll.finalizePythonInterpreter
    except AttributeError:
        return
    drop.argtypes, drop.restype = [], None
    drop()


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    q: float
    qd: float
    f: float | None  # None when no truth mapping


class _Checkpoint:
    """Opaque FMU state from PlantFMU.get_state; freed when garbage-collected or at close."""

    __slots__ = ("owner", "key", "handle", "time", "outputs", "__weakref__")

    def __init__(self, owner: PlantFMU, key: int, handle: Any, time: float,
                 outputs: PlantOutputs) -> None:
        self.owner = weakref.ref(owner)
        self.key = key
        self.handle = handle
        self.time = time
        self.outputs = outputs


def _release(owner: weakref.ref[PlantFMU], key: int) -> None:
    plant = owner()
    if plant is not None:
        plant._free_state(key)


# fmpy's native proxy for FMI 2's variadic logger keeps one logger for the whole
# process: the one of the last instance that registered.  So every FMI 2 plant
# registers this same logger, and it finds the plant that logged by the
# componentEnvironment each plant passes at instantiation.  Otherwise a plant's
# error lands in another plant's log, and a closed plant's logger dangles.
_FMI2_PLANTS: weakref.WeakValueDictionary[int, Any] = weakref.WeakValueDictionary()
_FMI2_ENVIRONMENTS = itertools.count(1)


def _fmi2_log(environment: int | None, name: bytes, status: int, category: bytes,
              message: bytes | None) -> None:
    plant = _FMI2_PLANTS.get(environment or 0)
    if plant is not None:
        plant._on_log(status, message)


_FMI2_LOGGER = fmi2CallbackLoggerTYPE(_fmi2_log)


def fmi2_callbacks(owner: Any) -> fmi2CallbackFunctions:
    """The callbacks an FMI 2 instance is instantiated with: its log reaches
    ``owner._on_log(status, message)`` (any object with that method, a plant or an SSP
    system's component). Keep the result alive as long as the instance."""
    environment = next(_FMI2_ENVIRONMENTS)
    _FMI2_PLANTS[environment] = owner
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _FMI2_LOGGER
    callbacks.componentEnvironment = environment
    # FMI 2 loggers are variadic; fmpy's native proxy formats the message.
    from fmpy.logging import addLoggerProxy

    addLoggerProxy(ctypes.byref(callbacks))
    return callbacks


def release_instance(fmu: Any, fatal: bool, folder: Path) -> None:
    """Terminate (unless it failed fatally) and free an FMU instance, then remove its folder;
    each step best effort, as after an error the next must still happen."""
    if fmu is not None:
        if not fatal:
            try:
                fmu.terminate()
            except Exception:
                pass  # may fail after an error; freeing must still happen
        _drop_embedded_python_state(fmu)
        try:
            fmu.freeInstance()
        except Exception:
            pass
    remove_instance(folder)


def _status(status: int) -> str:
    return _STATUS[status] if 0 <= status < len(_STATUS) else f"illegal status {status}"


class PlantFMU:
    def __init__(self, path: str | Path, mapping: dict[str, Any],
                 parameters: dict[str, Any] | None = None,
                 structural_parameters: dict[str, Any] | None = None,
                 solver: dict[str, Any] | None = None,
                 instance_name: str = "plant", start_time: float = 0.0) -> None:
        plan = plan_fmu(path, mapping, parameters, structural_parameters, solver)
        self._plan = plan
        self._path = plan.path
        self._fmi3 = plan.fmi_major == 3
        self._closed = False
        self._fatal = False
        self._log: list[str] = []
        self._states: dict[int, Any] = {}
        self._next_key = 0
        self._t = float(start_time)
        # links into this process's one unpacked copy of the FMU, and binaries of its own
        self._unzip_dir = str(instance_folder(plan.path))
        self._fmu: FMU2Slave | FMU3Slave | FMU2Model | FMU3Model | None = None
        self._stepper: ExchangeStepper | None = None  # model exchange only
        try:
            self._open(instance_name)
            self._initialize(plan, self._t)
            if plan.model_exchange:
                self._stepper = self._exchange(lambda: ExchangeStepper(
                    self._fmu, plan.model_description, self._fmi3, plan.solver, self._t),
                    "the initial event iteration")
            self._bind(plan)
            self._out = self._read()
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------- setup

    def _fail(self, what: str, exc: Exception | None = None) -> FMUError:
        detail = f": {self._log[-1]}" if self._log else ""
        if exc is not None and not isinstance(exc, FMICallException) and not detail:
            detail = f": {' '.join(str(exc).split())}"
        return FMUError(f"{self._path}: {what}{detail}")

    def _on_log(self, status: int, message: bytes | None) -> None:
        if status > 1 and message:
            self._log.append(message.decode("utf-8", "replace"))
            del self._log[:-10]

    def _open(self, instance_name: str) -> None:
        md = self._plan.model_description
        try:
            if self._plan.model_exchange:
                cls = FMU3Model if self._fmi3 else FMU2Model
            else:
                cls = FMU3Slave if self._fmi3 else FMU2Slave
            self._fmu = cls(guid=md.guid, unzipDirectory=self._unzip_dir,
                            modelIdentifier=self._plan.model_identifier,
                            instanceName=instance_name)
        except Exception as e:
            raise self._fail("cannot load the FMU's binary for this platform", e) from e
        try:
            if self._fmi3:
                self._fmu.instantiate(
                    logMessage=lambda env, status, category, msg: self._on_log(status, msg))
            else:
                self._callbacks = fmi2_callbacks(self)
                self._fmu.instantiate(callbacks=self._callbacks)
        except Exception as e:
            self._fmu.freeLibrary()
            self._fmu = None
            raise self._fail("instantiation failed", e) from e

    def _set(self, variable: Any, value: Any) -> None:
        """Set one checked value (a flat row-major list for an FMI 3 array) by its type."""
        values = value if isinstance(value, list) else [value]
        t = variable.type
        if self._fmi3:
            setter = "setInt64" if t == "Enumeration" else f"set{t}"
        else:
            setter = {"Real": "setReal", "Boolean": "setBoolean", "String": "setString"}.get(
                t, "setInteger")  # Integer and Enumeration
        getattr(self._fmu, setter)([variable.valueReference], values)

    def _initialize(self, plan: Plan, start_time: float) -> None:
        fmu = self._fmu
        phase = "configuration"
        try:
            if self._fmi3 and plan.structural_parameters:
                fmu.enterConfigurationMode()
                for var, value in plan.structural_parameters:
                    phase = f"setting structural parameter '{var.name}'"
                    self._set(var, value)
                phase = "configuration"
                fmu.exitConfigurationMode()
            for var, value in plan.parameters:
                phase = f"setting parameter '{var.name}'"
                self._set(var, value)
            phase = "initialization"
            if self._fmi3:
                fmu.enterInitializationMode(startTime=start_time)
            else:
                fmu.setupExperiment(startTime=start_time)
                fmu.enterInitializationMode()
            fmu.exitInitializationMode()
        except FMICallException as e:
            self._fatal = "fatal" in str(e)
            raise self._fail(f"{phase} failed at t={start_time!r} ({e})", e) from e

    def _exchange(self, call: Any, what: str) -> Any:
        """A model-exchange call; fmpy's and CVode's failures become one FMUError line."""
        try:
            return call()
        except FMUError as e:
            raise FMUError(f"{self._path}: {what}: {e}") from None
        except (FMICallException, RuntimeError) as e:
            self._fatal = "fatal" in str(e)
            raise self._fail(f"{what} failed", e) from e

    def _bind(self, plan: Plan) -> None:
        """Precompute value references, buffers and raw C functions for the hot path."""
        fmu = self._fmu
        dll = fmu.dll
        self._component = fmu.component
        torque = plan.elements["torque"]
        # Whole-array input buffer: FMI 3 sets an array through its single vr.
        self._u_ctype = _CTYPE[torque.variable.type]
        self._u_vr = (ctypes.c_uint * 1)(torque.variable.valueReference)
        self._u_buf = (self._u_ctype * torque.size)()
        self._u_n = torque.size
        self._u_off = torque.offset
        outputs = [plan.elements[r] for r in ("position", "velocity", "truth")
                   if r in plan.elements]
        self._out_roles = tuple(outputs)
        if self._fmi3:
            self._set_u = getattr(dll, "fmi3SetFloat32" if torque.variable.type == "Float32"
                                  else "fmi3SetFloat64")
            self._do = None if plan.model_exchange else dll.fmi3DoStep
            self._flags = tuple(ctypes.byref(ctypes.c_bool()) for _ in range(3))
            self._last_time = ctypes.byref(ctypes.c_double())
            get_u = getattr(dll, "fmi3GetFloat32" if torque.variable.type == "Float32"
                            else "fmi3GetFloat64")
            if get_u(self._component, self._u_vr, 1, self._u_buf, self._u_n) > 1:
                raise self._fail(f"reading input '{torque.variable.name}' failed")
        else:
            self._set_u = dll.fmi2SetReal
            self._do = None if plan.model_exchange else dll.fmi2DoStep
        # One read group per C type, each a single get call over unique vrs.
        groups: dict[str, list[Element]] = {}
        for el in outputs:
            groups.setdefault(el.variable.type, []).append(el)
        self._groups = []
        where: dict[str, tuple[Any, int]] = {}
        for type_name, elements in groups.items():
            unique = list(dict.fromkeys(el.variable.valueReference for el in elements))
            sizes = {el.variable.valueReference: el.size for el in elements}
            starts, total = {}, 0
            for vr in unique:
                starts[vr] = total
                total += sizes[vr]
            buf = (_CTYPE[type_name] * total)()
            vrs = (ctypes.c_uint * len(unique))(*unique)
            if self._fmi3:
                getter = getattr(dll, f"fmi3Get{type_name}")
                self._groups.append((getter, vrs, len(unique), buf, total))
            else:
                self._groups.append((dll.fmi2GetReal, vrs, len(unique), buf))
            for el in elements:
                where[el.role] = (buf, starts[el.variable.valueReference] + el.offset)
        self._q_buf, self._q_i = where["position"]
        self._qd_buf, self._qd_i = where["velocity"]
        self._f_buf, self._f_i = where.get("truth", (None, -1))
        # SI = scale * FMU value + offset per role; skipped when every role is SI already,
        # so unscaled plants pass values through untouched (bit for bit, -0.0 included).
        roles = [torque, *outputs]
        self._scaled = any(el.si_scale != 1.0 or el.si_offset != 0.0 for el in roles)
        self._u_scale, self._u_shift = torque.si_scale, torque.si_offset
        self._si = {el.role: (el.si_scale, el.si_offset) for el in outputs}
        self._si.setdefault("truth", (1.0, 0.0))

    # --------------------------------------------------------------- hot path

    def _read(self) -> PlantOutputs:
        c = self._component
        for group in self._groups:
            if group[0](c, *group[1:]) > 1:
                raise self._fail(f"reading outputs failed at t={self._t!r}")
        q = self._q_buf[self._q_i]
        qd = self._qd_buf[self._qd_i]
        f = self._f_buf[self._f_i] if self._f_buf is not None else None
        if not (math.isfinite(q) and math.isfinite(qd) and (f is None or math.isfinite(f))):
            self._nonfinite()
        if self._scaled:
            si = self._si
            q = si["position"][0] * q + si["position"][1]
            qd = si["velocity"][0] * qd + si["velocity"][1]
            if f is not None:
                f = si["truth"][0] * f + si["truth"][1]
        return PlantOutputs(q, qd, f)

    def _nonfinite(self) -> None:
        for el in self._out_roles:
            buf, i = {"position": (self._q_buf, self._q_i),
                      "velocity": (self._qd_buf, self._qd_i),
                      "truth": (self._f_buf, self._f_i)}[el.role]
            if not math.isfinite(buf[i]):
                raise NonFiniteOutput(f"{self._path}: output '{el.name}' (role {el.role}) is {buf[i]} "
                               f"at t={self._t!r}")

    def do_step(self, torque: float, h: float) -> PlantOutputs:
        """Zero-order hold: apply torque over [t, t+h], advance, return the new outputs."""
        if self._closed:
            raise FMUError(f"{self._path}: do_step on a closed plant")
        t = self._t
        c = self._component
        self._u_buf[self._u_off] = (torque - self._u_shift) / self._u_scale if self._scaled \
            else torque
        if self._fmi3:
            status = self._set_u(c, self._u_vr, 1, self._u_buf, self._u_n)
        else:
            status = self._set_u(c, self._u_vr, 1, self._u_buf)
        if status > 1:
            raise self._fail(f"setting input '{self._plan.elements['torque'].name}' "
                             f"failed ({_status(status)}) at t={t!r}")
        if self._stepper is not None:
            stepper = self._stepper
            self._exchange(lambda: stepper.advance(t, h), f"integrating over t={t!r}, h={h!r}")
            status = 0
        elif self._fmi3:
            f1, f2, f3 = self._flags
            status = self._do(c, t, h, False, f1, f2, f3, self._last_time)
        else:
            status = self._do(c, t, h, 0)
        if status > 1:
            self._fatal = status == _FATAL
            raise self._fail(f"doStep failed ({_status(status)}) at t={t!r}, h={h!r}")
        self._t = t + h
        out = self._out = self._read()
        return out

    def outputs(self) -> PlantOutputs:
        """Outputs at the current time (as read after initialization or the last step)."""
        return self._out

    @property
    def time(self) -> float:
        return self._t

    # -------------------------------------------------------------- FMU state

    def get_state(self) -> object:
        """Checkpoint of the FMU state, time and outputs, for set_state."""
        if self._closed:
            raise FMUError(f"{self._path}: get_state on a closed plant")
        try:
            handle = self._fmu.getFMUState() if self._fmi3 else self._fmu.getFMUstate()
        except FMICallException as e:
            raise self._fail(f"getting the FMU state failed at t={self._t!r}", e) from e
        key = self._next_key
        self._next_key += 1
        self._states[key] = handle
        checkpoint = _Checkpoint(self, key, handle, self._t, self._out)
        weakref.finalize(checkpoint, _release, weakref.ref(self), key)
        return checkpoint

    def set_state(self, state: object) -> None:
        if self._closed:
            raise FMUError(f"{self._path}: set_state on a closed plant")
        if not isinstance(state, _Checkpoint) or state.owner() is not self \
                or state.key not in self._states:
            raise FMUError(f"{self._path}: set_state needs a checkpoint from this plant's "
                           f"get_state")
        try:
            if self._fmi3:
                self._fmu.setFMUState(state.handle)
            else:
                self._fmu.setFMUstate(state.handle)
        except FMICallException as e:
            raise self._fail(f"setting the FMU state failed at t={self._t!r}", e) from e
        self._t = state.time
        self._out = state.outputs

    def _free_state(self, key: int) -> None:
        handle = self._states.pop(key, None)
        if handle is None or self._closed or self._fmu is None:
            return
        try:
            if self._fmi3:
                self._fmu.freeFMUState(handle)
            else:
                self._fmu.freeFMUstate(handle)
        except FMICallException:
            pass  # freeing is best effort; the instance frees everything anyway

    # ---------------------------------------------------------------- cleanup

    def close(self) -> None:
        """Terminate, free the instance and remove the extracted files; idempotent."""
        if self._closed:
            return
        for key in list(self._states):
            self._free_state(key)
        self._closed = True
        fmu, self._fmu = self._fmu, None
        release_instance(fmu, self._fatal, Path(self._unzip_dir))

    def __enter__(self) -> PlantFMU:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()
