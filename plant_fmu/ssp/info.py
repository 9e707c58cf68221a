"""`cosim fmu info SYSTEM.ssp`: an SSP system's components, connectors, connections and
parameter sets, and a proposed map, as plain data and as a listing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from plant_fmu.info import _ROLE_NAMES, _toml
from plant_fmu.ssp.description import read_system
from plant_fmu.ssp.system import plan_system


def _proposed_map(system: Any) -> tuple[dict[str, str] | None, list[str]]:
    """The system's Real input as the torque, its Real outputs by the names people give
    each role (compared whole, lower-cased); what cannot be told otherwise."""
    inputs = [c for c in system.connectors if c.kind == "input" and c.type == "Real"]
    outputs = [c for c in system.connectors if c.kind == "output" and c.type == "Real"]
    mapping: dict[str, str] = {}
    problems: list[str] = []
    if len(inputs) == 1:
        mapping["torque"] = inputs[0].name
    else:
        named = [c for c in inputs if c.name.lower() in _ROLE_NAMES["torque"]]
        if len(named) == 1:
            mapping["torque"] = named[0].name
        else:
            problems.append("cannot tell which system input is the torque (candidates: "
                            + (", ".join(c.name for c in inputs) or "none") + ")")
    for role in ("position", "velocity", "truth"):
        named = [c for c in outputs if c.name.lower() in _ROLE_NAMES[role]
                 and c.name not in mapping.values()]
        if len(named) == 1:
            mapping[role] = named[0].name
        elif role != "truth":
            problems.append(f"cannot tell which system output is the {role} (candidates: "
                            + (", ".join(c.name for c in outputs) or "none") + ")")
    return (None, problems) if problems else (mapping, [])


def describe_system(path: str | Path) -> dict[str, Any]:
    """Everything `cosim fmu info` shows of an SSP system (JSON-ready)."""
    system = read_system(path)
    mapping, problems = _proposed_map(system)
    info: dict[str, Any] = {
        "ssp": str(path), "name": system.name, "version": system.version,
        "default_experiment": {"start_time": system.start_time, "stop_time": system.stop_time},
        "connectors": [{"name": c.name, "kind": c.kind, "type": c.type}
                       for c in system.connectors],
        "components": [{"name": c.name, "source": c.source,
                        "connectors": [{"name": k.name, "kind": k.kind, "type": k.type}
                                       for k in c.connectors]} for c in system.components],
        "connections": [{"from": c.describe().split(" -> ")[0], "to": c.describe().split(" -> ")[1],
                         "factor": c.factor, "offset": c.offset} for c in system.connections],
        "parameters": [{"name": v.name, "value": v.value, "from": v.origin}
                       for v in system.parameters]
        + [{"name": f"{c.name}.{v.name}", "value": v.value, "from": v.origin}
           for c in system.components for v in c.parameters],
        "proposed_map": mapping, "map_problems": problems,
    }
    if mapping is not None:  # check it all against the FMUs, as a run would
        plan = plan_system(path, mapping)
        info["stepping_order"] = list(plan.order)
        info["warnings"] = plan.warnings
        for component in info["components"]:
            md = plan.components[component["name"]].model_description
            component["fmi_version"] = md.fmiVersion
            component["model_name"] = md.modelName
    return info


def format_system_info(info: dict[str, Any]) -> str:
    lines = [f"{info['ssp']}: SSP {info['version']}, system '{info['name']}'"]
    ex = info["default_experiment"]
    lines.append(f"default experiment: start time {ex['start_time']}"
                 + (f", stop time {ex['stop_time']}" if ex["stop_time"] is not None else ""))
    lines.append("system connectors: " + (", ".join(
        f"{c['name']} ({c['kind']}, {c['type']})" for c in info["connectors"]) or "none"))
    lines.append("components:")
    for c in info["components"]:
        version = f", FMI {c['fmi_version']} '{c['model_name']}'" if "fmi_version" in c else ""
        lines.append(f"  {c['name']}: {c['source']}{version}; connectors "
                     + ", ".join(f"{k['name']} ({k['kind']})" for k in c["connectors"]))
    lines.append("connections:")
    for c in info["connections"]:
        transform = "" if (c["factor"], c["offset"]) == (1.0, 0.0) else \
            f"  (x {c['factor']:g} + {c['offset']:g})"
        lines.append(f"  {c['from']} -> {c['to']}{transform}")
    lines.append("parameters:" if info["parameters"] else "parameters: none")
    for p in info["parameters"]:
        lines.append(f"  {p['name']} = {_toml(p['value'])}  ({p['from']})")
    if "stepping_order" in info:
        lines.append("stepping order (gauss-seidel): " + ", ".join(info["stepping_order"]))
    for warning in info.get("warnings", []):
        lines.append(f"warning: {warning}")
    if info["proposed_map"] is not None:
        lines.append("proposed map (check it; [plants.default] or [plants.N] of a scenario):")
        lines.append(f"  map = {_toml(info['proposed_map'])}")
    else:
        lines.append("no map proposed: " + "; ".join(info["map_problems"]))
    return "\n".join(lines)
