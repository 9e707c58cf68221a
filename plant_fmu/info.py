"""What a user needs to write a plant's `map`: an FMU's interfaces, variables and a guessed map.

``describe_fmu`` reads only the model description (nothing is loaded or run)
and returns plain data; ``cosim fmu info`` prints it as a table or as JSON.
The guess is a proposal: it names a role only when one variable fits it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from fmpy.model_description import ModelDescription, ModelVariable

from plant_fmu.validate import read_description, shape_of
from plant_fmu.values import FLOAT_TYPES

# Names people give each role's variable (lower-cased, compared whole).
_ROLE_NAMES = {
    "torque": ("u", "tau", "torque", "t_motor", "m", "force", "f_in", "input"),
    "position": ("q", "phi", "theta", "angle", "position", "pos", "x", "s"),
    "velocity": ("qd", "dq", "q_dot", "omega", "w", "velocity", "vel", "v", "phi_dot",
                 "theta_dot", "der(q)", "der(phi)", "der(theta)", "der(x)"),
    "truth": ("f",),
}


def _variable(v: ModelVariable, md: ModelDescription) -> dict[str, Any]:
    shape = list(shape_of(v, md, {})) if v.dimensions else []
    return {"name": v.name, "causality": v.causality, "variability": v.variability,
            "type": v.type, "shape": shape, "unit": v.unit, "start": v.start,
            "min": v.min, "max": v.max, "description": v.description,
            "declared_type": v.declaredType.name if v.declaredType is not None else None}


def _si(md: ModelDescription, unit: str | None) -> tuple[float, float] | None:
    """(factor, offset) of a unit to SI from its UnitDefinition, when not the identity."""
    for u in md.unitDefinitions or []:
        if u.name == unit and u.baseUnit is not None:
            factor, offset = float(u.baseUnit.factor or 1.0), float(u.baseUnit.offset or 0.0)
            if (factor, offset) != (1.0, 0.0) and math.isfinite(factor) and factor != 0.0:
                return factor, offset
    return None


def _elements(v: ModelVariable, md: ModelDescription) -> list[str]:
    """The names a map can use for v: itself, or each element of an array."""
    if not v.dimensions:
        return [v.name]
    shape = shape_of(v, md, {})
    if len(shape) != 1:
        return []
    return [f"{v.name}[{i}]" for i in range(1, shape[0] + 1)]


def _guess(md: ModelDescription) -> tuple[dict[str, Any] | None, list[str]]:
    """A proposed map, and what could not be told (empty when the map is complete)."""
    floats = [v for v in md.modelVariables if v.type in FLOAT_TYPES]
    pools = {"torque": [v for v in floats if v.causality == "input"],
             "position": [v for v in floats if v.causality == "output"]}
    pools["velocity"] = pools["truth"] = pools["position"]
    chosen: dict[str, ModelVariable] = {}
    problems: list[str] = []
    for role in ("torque", "position", "velocity", "truth"):
        pool = [v for v in pools[role] if v not in chosen.values()]
        named = [v for v in pool if v.name.lower() in _ROLE_NAMES[role] and not v.dimensions]
        if role == "velocity" and "position" in chosen:
            # A model-exchange state's derivative is its velocity, whatever its name.
            derivative = [v for v in pool if getattr(v, "derivative", None) is chosen["position"]]
            named = derivative or named
        if len(named) == 1:
            chosen[role] = named[0]
        elif role != "truth" and len(pool) == 1 and not pool[0].dimensions:
            chosen[role] = pool[0]
        elif role != "truth" and (named or pool):
            which = ", ".join(v.name + ("[...]" if v.dimensions else "") for v in (named or pool))
            problems.append(f"cannot tell which variable is the {role} (candidates: {which})")
        elif role != "truth":
            kind = "input" if role == "torque" else "output"
            problems.append(f"no floating-point {kind} to be the {role}")
    if problems:
        return None, problems
    mapping: dict[str, Any] = {}
    for role, v in chosen.items():
        si = _si(md, v.unit)
        mapping[role] = v.name if si is None else {"name": v.name, "scale": si[0],
                                                   "offset": si[1]}
    return mapping, []


def describe_fmu(path: str | Path) -> dict[str, Any]:
    """Everything `cosim fmu info` shows, as plain data (JSON-ready)."""
    md = read_description(Path(path))
    interfaces = {name: getattr(md, key).modelIdentifier
                  for name, key in (("co-simulation", "coSimulation"),
                                    ("model exchange", "modelExchange"),
                                    ("scheduled execution", "scheduledExecution"))
                  if getattr(md, key, None) is not None}
    experiment = md.defaultExperiment
    mapping, problems = _guess(md)
    return {
        "fmu": str(path),
        "fmi_version": md.fmiVersion,
        "model_name": md.modelName,
        "description": md.description,
        "generation_tool": md.generationTool,
        "interfaces": interfaces,
        "default_experiment": None if experiment is None else {
            "start_time": experiment.startTime, "stop_time": experiment.stopTime,
            "step_size": experiment.stepSize, "tolerance": experiment.tolerance},
        "variables": [_variable(v, md) for v in md.modelVariables],
        "proposed_map": mapping,
        "map_problems": problems,
    }


def _toml(value: Any) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def format_info(info: dict[str, Any]) -> str:
    """The human-readable listing."""
    lines = [f"{info['fmu']}: FMI {info['fmi_version']}, model '{info['model_name']}'"
             + (f" by {info['generation_tool']}" if info["generation_tool"] else "")]
    if info["description"]:
        lines.append(f"  {info['description']}")
    lines.append("interfaces: " + (", ".join(f"{k} ({v})" for k, v in info["interfaces"].items())
                                   or "none"))
    ex = info["default_experiment"]
    if ex:
        given = [f"{k.replace('_', ' ')} {v}" for k, v in ex.items() if v is not None]
        lines.append(f"default experiment: {', '.join(given) or 'empty'}")
    head = ("name", "causality", "variability", "type", "shape", "unit", "start", "min..max",
            "description")
    rows = [head]
    for v in info["variables"]:
        bounds = "" if v["min"] is None and v["max"] is None else \
            f"{v['min'] if v['min'] is not None else ''}..{v['max'] if v['max'] is not None else ''}"
        type_name = v["type"] + (f" {v['declared_type']}" if v["declared_type"] else "")
        rows.append((v["name"], v["causality"], v["variability"], type_name,
                     "x".join(map(str, v["shape"])) or "scalar", v["unit"] or "",
                     "" if v["start"] is None else str(v["start"]), bounds,
                     v["description"] or ""))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head) - 1)]
    lines.append("variables:")
    for r in rows:
        lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=False))
                     + "  " + r[-1])
    if info["proposed_map"] is not None:
        lines.append("proposed map (check it; [plants.default] or [plants.N] of a scenario):")
        lines.append(f"  map = {_toml(info['proposed_map'])}")
    else:
        lines.append("no map proposed: " + "; ".join(info["map_problems"])
                     + ". Write it by hand: map = { torque = ..., position = ..., velocity = ... }, "
                     "an array element as \"y[1]\" (1-based)")
    return "\n".join(lines)
