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

from plant_fmu.errors import FMUError

ROLES = ("torque", "position", "velocity", "truth")  # truth optional
REQUIRED_ROLES = ("torque", "position", "velocity")
REAL_TYPES = frozenset({"Real", "Float64", "Float32"})
_INT_TYPES = frozenset({"Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32",
                        "UInt32", "Int64", "UInt64"})
_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<index>[0-9, ]+)\]$")


@dataclass(frozen=True)
class Element:
    """A mapped role resolved to (variable, flat 0-based element offset)."""

    role: str
    name: str
    variable: ModelVariable
    offset: int
    size: int  # number of elements of the whole variable (1 for scalars)


@dataclass(frozen=True)
class Plan:
    path: Path
    model_description: ModelDescription
    fmi_major: int
    elements: dict[str, Element]
    parameters: tuple[tuple[ModelVariable, Any], ...]
    structural_parameters: tuple[tuple[ModelVariable, Any], ...]


def _names(md: ModelDescription, limit: int = 20) -> str:
    names = [v.name for v in md.modelVariables if v.causality != "independent"]
    more = f", ... ({len(names) - limit} more)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def _read(path: Path) -> ModelDescription:
    if not path.exists():
        raise FMUError(f"{path}: FMU file not found")
    if not path.is_file():
        raise FMUError(f"{path}: not a file")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{path}: not an FMU (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as zf:
            if "modelDescription.xml" not in zf.namelist():
                raise FMUError(f"{path}: not an FMU (no modelDescription.xml in the archive)")
        return fmpy.read_model_description(str(path), validate=False)
    except FMUError:
        raise
    except Exception as e:  # fmpy raises bare Exceptions and lxml errors
        reason = " ".join(str(e).split()) or type(e).__name__
        raise FMUError(f"{path}: cannot read modelDescription.xml: {reason}") from e


def _shape(var: ModelVariable, md: ModelDescription, structural: dict[str, Any]) -> tuple[int, ...]:
    """Array shape, honouring structural parameters that will be set in configuration mode."""
    by_vr = {v.valueReference: v for v in md.modelVariables}
    shape = []
    for dim in var.dimensions:
        if dim.start is not None:
            shape.append(int(dim.start))
        else:
            dim_var = by_vr[dim.valueReference]
            shape.append(int(structural.get(dim_var.name, dim_var.start)))
    return tuple(shape)


def _resolve(path: Path, md: ModelDescription, role: str, name: str,
             structural: dict[str, Any]) -> Element:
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
    if var.type not in REAL_TYPES:
        raise FMUError(f"{where} has type {var.type}; a real (Real/Float64/Float32) is required")
    wanted = "input" if role == "torque" else "output"
    if var.causality != wanted:
        raise FMUError(f"{where} has causality '{var.causality}'; role {role} needs '{wanted}'")
    shape = _shape(var, md, structural)
    size = math.prod(shape)
    if indices is None:
        if shape:
            raise FMUError(f"{where} is an array of shape {shape}; name one element, "
                           f"e.g. '{name}[1]'")
        return Element(role, name, var, 0, 1)
    if not shape:
        raise FMUError(f"{where}: '{var.name}' is a scalar, not an array")
    if len(indices) != len(shape) or any(
            not 1 <= i <= n for i, n in zip(indices, shape, strict=True)):
        raise FMUError(f"{where}: index out of range; '{var.name}' has shape {shape} "
                       f"(indices are 1-based)")
    offset = 0
    for i, n in zip(indices, shape, strict=True):  # row-major, as FMI 3 serialises arrays
        offset = offset * n + (i - 1)
    return Element(role, name, var, offset, size)


def _typed_value(path: Path, var: ModelVariable, value: Any) -> Any:
    where = f"{path}: parameter '{var.name}'"
    if var.dimensions:
        raise FMUError(f"{where} is an array; only scalar parameters can be set")
    if isinstance(value, bool) and var.type != "Boolean":
        raise FMUError(f"{where} has type {var.type}; got a bool")
    try:
        if var.type in REAL_TYPES:
            return float(value)
        if var.type in _INT_TYPES:
            if float(value) != int(value):
                raise FMUError(f"{where} has type {var.type}; {value!r} is not an integer")
            return int(value)
        if var.type == "Boolean":
            return bool(value)
    except (TypeError, ValueError):
        raise FMUError(f"{where} has type {var.type}; cannot use {value!r}") from None
    raise FMUError(f"{where} has type {var.type}, which cannot be set")


def _parameters(path: Path, md: ModelDescription, values: dict[str, Any],
                causality: str) -> tuple[tuple[ModelVariable, Any], ...]:
    by_name = {v.name: v for v in md.modelVariables}
    allowed = sorted(v.name for v in md.modelVariables if v.causality == causality)
    kind = "structural parameter" if causality == "structuralParameter" else "parameter"
    result = []
    for name, value in values.items():
        var = by_name.get(name)
        if var is None:
            raise FMUError(f"{path}: unknown {kind} '{name}'; the FMU's {kind}s are: "
                           f"{', '.join(allowed) or '(none)'}")
        if var.causality != causality:
            raise FMUError(f"{path}: variable '{name}' is not a {kind} "
                           f"(causality '{var.causality}'); the FMU's {kind}s are: "
                           f"{', '.join(allowed) or '(none)'}")
        result.append((var, _typed_value(path, var, value)))
    return tuple(result)


def plan_fmu(path: str | Path, mapping: dict[str, str],
             parameters: dict[str, float] | None = None,
             structural_parameters: dict[str, float] | None = None) -> Plan:
    """Validate everything that can be checked without running the FMU."""
    path = Path(path)
    md = _read(path)
    major = int(str(md.fmiVersion).split(".")[0])
    if major not in (2, 3):
        raise FMUError(f"{path}: FMI version {md.fmiVersion} is not supported (need 2.0 or 3.0)")
    if md.coSimulation is None:
        kinds = [k for k in ("modelExchange", "scheduledExecution") if getattr(md, k, None)]
        raise FMUError(f"{path}: not a co-simulation FMU (it supports only "
                       f"{' and '.join(kinds) or 'no interface type'})")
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
    struct_values = _parameters(path, md, structural, "structuralParameter")
    elements = {role: _resolve(path, md, role, name, structural)
                for role, name in mapping.items()}
    param_values = _parameters(path, md, dict(parameters or {}), "parameter")
    return Plan(path, md, major, elements, param_values, struct_values)


def check_fmu(path: str | Path, mapping: dict[str, str],
              parameters: dict[str, float] | None = None,
              structural_parameters: dict[str, float] | None = None) -> None:
    """Raise FMUError if the FMU cannot be driven with this mapping; never instantiates."""
    plan_fmu(path, mapping, parameters, structural_parameters)
