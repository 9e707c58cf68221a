"""Early validation of an FMU against a role mapping, without instantiating it.

Produces a ``Plan`` (resolved variables, element offsets, typed parameter
values) that ``PlantFMU`` uses to instantiate; ``check_fmu`` runs only this.
"""

from __future__ import annotations

import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import fmpy
from fmpy.model_description import ModelDescription, ModelVariable

from plant_fmu.archive import check_archive, open_fmu
from plant_fmu.errors import FMUError
from plant_fmu.exchange import SolverSettings
from plant_fmu.values import FLOAT_TYPES, SETTABLE_TYPES, ValueProblem, describe, typed_value

ROLES = ("torque", "position", "velocity", "truth")  # truth optional
REQUIRED_ROLES = ("torque", "position", "velocity")
_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<index>[0-9, ]+)\]$")
# What cosim reads of an FMU and allocates for it, bounded: a description declaring 10^9 event
# indicators or an array of 4·10^8 elements would otherwise take gigabytes before the first
# step. The shipped plants have 2 states, no event indicator, at most a 4×4 matrix.
MAX_CONTINUOUS_STATES = 10_000  # an ME FMU's states, integrated here (plant_fmu.exchange)
MAX_EVENT_INDICATORS = 10_000  # an ME FMU's event indicators, read at every step
MAX_ARRAY_ELEMENTS = 1_000_000  # one array variable that is mapped or given a value
MAX_VALUE_REFERENCE = 2**32 - 1  # fmi2ValueReference and fmi3ValueReference are 32-bit


@dataclass(frozen=True)
class Element:
    """A mapped role resolved to (variable, flat 0-based element offset)."""

    role: str
    name: str
    variable: ModelVariable
    offset: int
    size: int  # number of elements of the whole variable (1 for scalars)
    si_scale: float = 1.0  # SI = si_scale * FMU value + si_offset
    si_offset: float = 0.0


@dataclass(frozen=True)
class Plan:
    path: Path
    model_description: ModelDescription
    fmi_major: int
    elements: dict[str, Element]
    parameters: tuple[tuple[ModelVariable, Any], ...]
    structural_parameters: tuple[tuple[ModelVariable, Any], ...]
    model_identifier: str  # of the interface used
    model_exchange: bool  # only a ModelExchange interface: plant_fmu.exchange integrates it
    solver: SolverSettings


def _names(md: ModelDescription, limit: int = 20) -> str:
    names = [v.name for v in md.modelVariables if v.causality != "independent"]
    more = f", ... ({len(names) - limit} more)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def read_description(path: Path) -> ModelDescription:
    check_archive(path)  # a regular file, every member safe to unpack, the unpacked size capped
    try:
        return fmpy.read_model_description(str(path), validate=False)
    except Exception as e:  # fmpy raises bare Exceptions and lxml errors
        reason = " ".join(str(e).split()) or type(e).__name__
        raise FMUError(f"{path}: cannot read modelDescription.xml: {reason}") from e


def shape_of(var: ModelVariable, md: ModelDescription, structural: dict[str, Any],
             path: Path | None = None) -> tuple[int, ...]:
    """Array shape, honouring structural parameters that will be set in configuration mode;
    FMUError if it holds more than MAX_ARRAY_ELEMENTS elements (or a dimension is negative)."""
    by_vr = {v.valueReference: v for v in md.modelVariables}
    shape = []
    for dim in var.dimensions:
        if dim.start is not None:
            shape.append(int(dim.start))
        else:
            dim_var = by_vr[dim.valueReference]
            shape.append(int(structural.get(dim_var.name, dim_var.start)))
    if any(n < 0 for n in shape) or math.prod(shape) > MAX_ARRAY_ELEMENTS:
        raise FMUError(f"{'' if path is None else f'{path}: '}variable '{var.name}' has shape "
                       f"{tuple(shape)}: more than the "
                       f"{MAX_ARRAY_ELEMENTS:,} elements cosim allocates for one array, or a "
                       "negative dimension")
    return tuple(shape)


def check_bounds(path: Path, md: ModelDescription) -> None:
    """One line unless what the description declares fits what cosim reads and allocates:
    value references of 32 bits, and an ME FMU's states and event indicators."""
    for var in md.modelVariables:
        if not 0 <= int(var.valueReference) <= MAX_VALUE_REFERENCE:
            raise FMUError(f"{path}: variable '{var.name}' has value reference {var.valueReference}, "
                           f"outside 0..{MAX_VALUE_REFERENCE} (FMI value references are 32-bit)")
    if md.coSimulation is None:  # integrated here: its states and indicators are ours to hold
        for what, count, limit in (
                ("continuous states", md.numberOfContinuousStates, MAX_CONTINUOUS_STATES),
                ("event indicators", md.numberOfEventIndicators, MAX_EVENT_INDICATORS)):
            if not 0 <= int(count) <= limit:
                raise FMUError(f"{path}: declares {count} {what}, more than the {limit:,} cosim "
                               "integrates (a model-exchange FMU's are read at every step)")


def _resolve(path: Path, md: ModelDescription, role: str, name: str, scale: float,
             offset: float, structural: dict[str, Any]) -> Element:
    by_name = {v.name: v for v in md.modelVariables}
    where = f"{path}: variable '{name}' (role {role})"
    var = by_name.get(name)  # exact match first: FMI 2 scalars may be named "y[1]"
    indices: list[int] | None = None
    if var is None:
        m = _ELEMENT.match(name)
        if m and m["base"] in by_name:
            var = by_name[m["base"]]
            try:
                indices = [int(i) for i in m["index"].split(",")]
            except ValueError:
                raise FMUError(f"{where}: malformed array index") from None
    if var is None:
        raise FMUError(f"{where} not found; the FMU has: {_names(md)}")
    if var.type not in FLOAT_TYPES:
        raise FMUError(f"{where} has type {var.type}; a real (Real/Float64/Float32) is required")
    wanted = "input" if role == "torque" else "output"
    if var.causality != wanted:
        raise FMUError(f"{where} has causality '{var.causality}'; role {role} needs '{wanted}'")
    shape = shape_of(var, md, structural, path)
    size = math.prod(shape)
    if indices is None:
        if shape:
            raise FMUError(f"{where} is an array of shape {shape}; name one element, "
                           f"e.g. '{name}[1]'")
        return Element(role, name, var, 0, 1, scale, offset)
    if not shape:
        raise FMUError(f"{where}: '{var.name}' is a scalar, not an array")
    if len(indices) != len(shape) or any(
            not 1 <= i <= n for i, n in zip(indices, shape, strict=True)):
        raise FMUError(f"{where}: index out of range; '{var.name}' has shape {shape} "
                       f"(indices are 1-based)")
    flat = 0
    for i, n in zip(indices, shape, strict=True):  # row-major, as FMI 3 serialises arrays
        flat = flat * n + (i - 1)
    return Element(role, name, var, flat, size, scale, offset)


def _parameters(path: Path, md: ModelDescription, values: dict[str, Any], causality: str,
                structural: dict[str, Any]) -> tuple[tuple[ModelVariable, Any], ...]:
    """Each value checked against its variable's causality, type and shape."""
    by_name = {v.name: v for v in md.modelVariables}
    allowed = sorted(v.name for v in md.modelVariables if v.causality == causality)
    kind = "structural parameter" if causality == "structuralParameter" else "parameter"
    listing = f"the FMU's {kind}s are: {', '.join(allowed) or '(none)'}"
    result = []
    for name, value in values.items():
        var = by_name.get(name)
        if var is None:
            raise FMUError(f"{path}: unknown {kind} '{name}'; {listing}")
        if var.causality != causality:
            raise FMUError(f"{path}: variable '{name}' {_why_not(var, kind)}; {listing}")
        shape = shape_of(var, md, structural, path)
        where = f"{path}: {kind} '{name}' ({describe(var, shape)})"
        if var.type not in SETTABLE_TYPES:
            raise FMUError(f"{where}: a {var.type} cannot be set from a scenario")
        try:
            result.append((var, typed_value(var, shape, value)))
        except ValueProblem as e:
            raise FMUError(f"{where}: {e}") from None
    return tuple(result)


def _why_not(var: ModelVariable, kind: str) -> str:
    """Why a variable cannot be set as a (structural) parameter."""
    if var.causality == "structuralParameter":
        return ("is a structural parameter, settable only in configuration mode: "
                "set it under structural_parameters")
    if var.causality == "calculatedParameter":
        return "is a calculated parameter: the FMU computes it, it cannot be set"
    if var.causality == "parameter":
        return "is a parameter, not a structural parameter: set it under parameters"
    return f"is not a {kind} (causality '{var.causality}')"


def _role(path: Path, role: str, entry: Any) -> tuple[str, float, float]:
    """(variable name, scale, offset) of a map entry: "q" or { name = "q", scale, offset }."""
    if isinstance(entry, str):
        return entry, 1.0, 0.0
    where = f"{path}: map.{role}"
    if not isinstance(entry, dict):
        raise FMUError(f"{where}: expected a variable name or {{ name, scale, offset }}, "
                       f"got {entry!r}")
    unknown = sorted(set(entry) - {"name", "scale", "offset"})
    if unknown:
        raise FMUError(f"{where}: unknown key(s) {', '.join(unknown)}; keys are name, scale, offset")
    name = entry.get("name")
    if not isinstance(name, str):
        raise FMUError(f"{where}.name: expected a variable name, got {name!r}")
    numbers = []
    for key, default in (("scale", 1.0), ("offset", 0.0)):
        value = entry.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise FMUError(f"{where}.{key}: expected a finite number, got {value!r}")
        numbers.append(float(value))
    if numbers[0] == 0.0:
        raise FMUError(f"{where}.scale: must not be 0 (SI = scale * value + offset)")
    return name, numbers[0], numbers[1]


def _check_binary(path: Path, model_identifier: str, major: int) -> None:
    """The shared library fmpy will load on this machine is in the archive (FMI 2 and 3 name
    their platform folders differently: linux64, x86_64-linux)."""
    folder = fmpy.platform if major == 2 else fmpy.platform_tuple
    wanted = f"binaries/{folder}/{model_identifier}{fmpy.sharedLibraryExtension}"
    with open_fmu(path) as stream, zipfile.ZipFile(stream) as zf:
        names = zf.namelist()
    if wanted not in names:
        present = sorted({n.split("/")[1] for n in names
                          if n.startswith("binaries/") and n.count("/") >= 2 and not n.endswith("/")})
        raise FMUError(f"{path}: no binary for this platform ({wanted} is not in the FMU; it has "
                       f"binaries for: {', '.join(present) or 'none'})")


def plan_fmu(path: str | Path, mapping: dict[str, Any],
             parameters: dict[str, Any] | None = None,
             structural_parameters: dict[str, Any] | None = None,
             solver: dict[str, Any] | None = None) -> Plan:
    """Validate everything that can be checked without running the FMU."""
    path = Path(path)
    md = read_description(path)
    major = int(str(md.fmiVersion).split(".")[0])
    if major not in (2, 3):
        raise FMUError(f"{path}: FMI version {md.fmiVersion} is not supported (need 2.0 or 3.0)")
    settings = SolverSettings.from_table(str(path), solver)
    if md.coSimulation is not None:
        interface = md.coSimulation
    elif md.modelExchange is not None:
        interface = md.modelExchange  # integrated by plant_fmu.exchange
    else:
        kinds = [k for k in ("scheduledExecution",) if getattr(md, k, None)]
        raise FMUError(f"{path}: not a co-simulation or model-exchange FMU (it supports only "
                       f"{' and '.join(kinds) or 'no interface type'})")
    _check_binary(path, interface.modelIdentifier, major)
    check_bounds(path, md)
    unknown = sorted(set(mapping) - set(ROLES))
    if unknown:
        raise FMUError(f"{path}: unknown role(s) {', '.join(unknown)}; roles are: "
                       f"{', '.join(ROLES)}")
    missing = [r for r in REQUIRED_ROLES if r not in mapping]
    if missing:
        raise FMUError(f"{path}: mapping lacks role(s) {', '.join(missing)}")
    structural = dict(structural_parameters or {})
    if structural and major == 2:
        raise FMUError(f"{path}: structural parameter(s) {', '.join(structural)} given, but "
                       f"FMI 2.0 has no structural parameters")
    struct_values = _parameters(path, md, structural, "structuralParameter", {})
    applied = {var.name: value for var, value in struct_values}
    elements = {role: _resolve(path, md, role, *_role(path, role, entry), applied)
                for role, entry in mapping.items()}
    param_values = _parameters(path, md, dict(parameters or {}), "parameter", applied)
    return Plan(path, md, major, elements, param_values, struct_values,
                interface.modelIdentifier, md.coSimulation is None, settings)


def check_fmu(path: str | Path, mapping: dict[str, Any],
              parameters: dict[str, Any] | None = None,
              structural_parameters: dict[str, Any] | None = None,
              solver: dict[str, Any] | None = None) -> None:
    """Raise FMUError if the FMU cannot be driven with this mapping; never instantiates."""
    plan_fmu(path, mapping, parameters, structural_parameters, solver)
