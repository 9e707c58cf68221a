"""An SSP system checked against its FMUs, into the plan the plant master steps.

`plan_system` does every check before anything is instantiated, each refusal one line:
every connector a connection names is declared and exists in its FMU with the matching
causality and type; flows go from an output to an input (or a system input to a component
input, a component output to a system output); no input is driven twice; a
LinearTransformation joins Real connectors only; no algebraic loop; every parameter value
has its variable's type (unknown names are warnings that name them); and the plant's map
names a system input for the torque and outputs for position, velocity and truth.

The order the master steps the components in (`SystemPlan.order`) is worked out here too:
see `stepping_order`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmpy.model_description import ModelDescription, ModelVariable

from plant_fmu.errors import FMUError
from plant_fmu.exchange import SolverSettings
from plant_fmu.ssp.description import (
    Component,
    Connection,
    ParameterValue,
    SystemDescription,
    read_parameter_set,
    read_system,
)
from plant_fmu.validate import read_description
from plant_fmu.values import FLOAT_TYPES, ValueProblem, typed_value

ALGORITHMS = ("gauss-seidel", "jacobi")
_INTEGER_TYPES = frozenset({"Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
                            "Int64", "UInt64"})
_KIND_OF_CAUSALITY = {"input": "input", "output": "output", "parameter": "parameter",
                      "calculatedParameter": "calculatedParameter"}


def connector_type(variable: ModelVariable) -> str:
    """The SSP connector type of an FMU variable: Real, Integer, Boolean (or its FMI type)."""
    if variable.type in FLOAT_TYPES:
        return "Real"
    if variable.type in _INTEGER_TYPES or variable.type == "Enumeration":
        return "Integer"
    return variable.type


@dataclass(frozen=True)
class Port:
    """One end of a data flow: a component's FMU variable (component None: the system's own)."""

    component: str | None
    name: str
    type: str
    variable: ModelVariable | None = None

    def label(self) -> str:
        return f"{self.component}.{self.name}" if self.component else self.name


@dataclass(frozen=True)
class Flow:
    """A connection as data flows through it: target = factor * source + offset."""

    source: Port
    target: Port
    factor: float
    offset: float


@dataclass
class ComponentPlan:
    component: Component
    model_description: ModelDescription
    variables: dict[str, ModelVariable]
    fmi_major: int
    model_identifier: str
    model_exchange: bool = False  # integrated by fmpy's solvers over each macro step
    parameters: list[tuple[ModelVariable, Any]] = field(default_factory=list)


@dataclass
class SystemPlan:
    system: SystemDescription
    algorithm: str
    components: dict[str, ComponentPlan]
    order: tuple[str, ...]  # the components, in the order the master steps them
    flows: tuple[Flow, ...]  # component output -> component input
    torque: list[tuple[Port, float, float]]  # the components' inputs the plant's torque drives
    outputs: dict[str, tuple[Port, float, float]]  # role -> (source, factor, offset), SI
    torque_si: tuple[float, float]  # the map's own scale and offset of the torque
    warnings: list[str]
    parameter_origins: dict[str, str]  # "component.variable" -> where its value came from
    solver: SolverSettings = SolverSettings()  # how model-exchange components are integrated


def _fmi_major(md: ModelDescription) -> int:
    return int(str(md.fmiVersion).split(".")[0])


def _component_plan(component: Component, where: str) -> ComponentPlan:
    md = read_description(component.fmu)
    interface = md.coSimulation or md.modelExchange
    if interface is None:
        raise FMUError(f"{where}: component {component.name!r}: {component.source} has neither "
                       f"a co-simulation nor a model-exchange interface")
    variables = {v.name: v for v in md.modelVariables}
    for connector in component.connectors:
        variable = variables.get(connector.name)
        here = f"{where}: component {component.name!r}: connector {connector.name!r}"
        if variable is None:
            raise FMUError(f"{here}: {component.source} has no such variable")
        if _KIND_OF_CAUSALITY.get(variable.causality, variable.causality) != connector.kind:
            raise FMUError(f"{here}: declared {connector.kind}, but the FMU's variable is "
                           f"{variable.causality}")
        if connector_type(variable) != connector.type:
            raise FMUError(f"{here}: declared {connector.type}, but the FMU's variable is "
                           f"{variable.type}")
        if getattr(variable, "dimensions", None):
            raise FMUError(f"{here}: an array variable; a system's connectors are scalars")
    return ComponentPlan(component, md, variables, _fmi_major(md), interface.modelIdentifier,
                         model_exchange=md.coSimulation is None)


def _port(system: SystemDescription, plans: dict[str, ComponentPlan], element: str | None,
          connector: str, where: str) -> tuple[Port, str]:
    """A connection's end and its connector's kind, once shown declared."""
    if element is None:
        declared = next((c for c in system.connectors if c.name == connector), None)
        if declared is None:
            raise FMUError(f"{where}: the system has no connector {connector!r}")
        return Port(None, connector, declared.type), declared.kind
    plan = plans.get(element)
    if plan is None:
        raise FMUError(f"{where}: no component {element!r}")
    declared = next((c for c in plan.component.connectors if c.name == connector), None)
    if declared is None:
        raise FMUError(f"{where}: component {element!r} declares no connector {connector!r}")
    return Port(element, connector, declared.type, plan.variables[connector]), declared.kind


def _flows(system: SystemDescription, plans: dict[str, ComponentPlan]) -> list[Flow]:
    """Every connection as a flow from its source to its target, directions checked."""
    flows: list[Flow] = []
    driven: dict[str, str] = {}
    for connection in system.connections:
        where = f"{system.path}: connection {connection.describe()}"
        start, start_kind = _port(system, plans, connection.start_element,
                                  connection.start_connector, where)
        end, end_kind = _port(system, plans, connection.end_element, connection.end_connector,
                              where)
        source, target = _direction(start, start_kind, end, end_kind, connection, where)
        if source.type != target.type:
            raise FMUError(f"{where}: a {source.type} connector joined to a {target.type} one")
        if (connection.factor, connection.offset) != (1.0, 0.0) and source.type != "Real":
            raise FMUError(f"{where}: a LinearTransformation on {source.type} connectors "
                           f"(it is for Real ones)")
        previous = driven.get(target.label())
        if previous is not None:
            raise FMUError(f"{where}: {target.label()} is already driven by {previous}")
        driven[target.label()] = source.label()
        flows.append(Flow(source, target, connection.factor, connection.offset))
    return flows


def _direction(start: Port, start_kind: str, end: Port, end_kind: str, connection: Connection,
               where: str) -> tuple[Port, Port]:
    system_end = start.component is None or end.component is None
    if system_end and not (start.component is None and end.component is None):
        if start_kind != end_kind or start_kind not in ("input", "output"):
            raise FMUError(f"{where}: a system connector and a component connector must be both "
                           f"inputs or both outputs (got {start_kind} and {end_kind})")
        outer, inner = (start, end) if start.component is None else (end, start)
        return (outer, inner) if start_kind == "input" else (inner, outer)
    kinds = {start_kind, end_kind}
    if kinds != {"input", "output"}:
        raise FMUError(f"{where}: joins a {start_kind} to a {end_kind}; a connection runs from "
                       f"an output to an input")
    return (start, end) if start_kind == "output" else (end, start)


def _feeds_through(plan: ComponentPlan, output: ModelVariable, input_: ModelVariable) -> bool:
    """Whether the FMU declares (or, declaring nothing, lets us assume) that the output
    follows the input within a step (ModelStructure dependencies; FMI: none declared means
    it depends on every known)."""
    for unknown in plan.model_description.outputs:
        if unknown.variable is output:
            return unknown.dependencies is None or any(d is input_ for d in unknown.dependencies)
    return True


def check_algebraic_loops(plans: dict[str, ComponentPlan], flows: list[Flow]) -> None:
    """Refuse a cycle of connections on which every component's output follows its input
    within the step: the master would need the outputs before it could compute them, and it
    does not iterate. A cycle through a state (an arm's position, say) is no loop."""
    inner = [f for f in flows if f.source.component and f.target.component]
    # edges between ports: target input -> each output of the same component it feeds
    graph: dict[str, list[tuple[str, str]]] = {}
    for flow in inner:
        graph.setdefault(flow.source.label(), []).append((flow.target.label(), "connection"))
    for name, plan in plans.items():
        for out in (v for v in plan.variables.values() if v.causality == "output"):
            for inp in (v for v in plan.variables.values() if v.causality == "input"):
                if _feeds_through(plan, out, inp):
                    graph.setdefault(f"{name}.{inp.name}", []).append((f"{name}.{out.name}",
                                                                       "feedthrough"))
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        path.append(node)
        for nxt, _kind in graph.get(node, []):
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt]
                raise FMUError(f"algebraic loop: {' -> '.join(cycle)} (every output on it follows "
                               f"its input within the step, as the FMUs' ModelStructure declares "
                               f"or leaves undeclared; this master does not iterate)")
            if state.get(nxt) is None:
                visit(nxt)
        path.pop()
        state[node] = 2

    for node in sorted(graph):
        if state.get(node) is None:
            visit(node)


def stepping_order(system: SystemDescription, flows: list[Flow]) -> tuple[str, ...]:
    """The order the components step in: each after the components that feed it, so that in
    Gauss-Seidel a component steps with its sources' outputs of this step (a gear's torque
    reaches the link it drives in the same step); ties, and the edge that closes a feedback
    cycle, go by the order the SSD lists the components. Jacobi steps them in this order too,
    but every component sees the outputs of the previous step, so the order changes nothing."""
    listed = [c.name for c in system.components]
    feeds: dict[str, set[str]] = {name: set() for name in listed}
    for flow in flows:
        if flow.source.component and flow.target.component \
                and flow.source.component != flow.target.component:
            feeds[flow.target.component].add(flow.source.component)
    order: list[str] = []
    remaining = list(listed)
    while remaining:
        ready = [n for n in remaining if not (feeds[n] - set(order))]
        chosen = ready[0] if ready else remaining[0]  # a cycle: break it at the first listed
        order.append(chosen)
        remaining.remove(chosen)
    return tuple(order)


def _parameter_values(system: SystemDescription, plans: dict[str, ComponentPlan],
                      extra: tuple[ParameterValue, ...], inline: dict[str, Any],
                      warnings: list[str]) -> dict[str, str]:
    """Every binding's value typed and put on its component, in rising priority: the system's
    bindings, each component's own, the plant's parameter set (SSV), the scenario's inline
    values. Returns "component.variable" -> where the value that holds came from."""
    chosen: dict[tuple[str, str], tuple[Any, str]] = {}
    unknown: list[str] = []
    # (component or None for a hierarchical name, name, value, origin), lowest priority first
    layers: list[tuple[str | None, str, Any, str]] = []
    layers += [(None, v.name, v.value, v.origin) for v in system.parameters]
    layers += [(name, v.name, v.value, v.origin)
               for name, plan in plans.items() for v in plan.component.parameters]
    layers += [(None, v.name, v.value, v.origin) for v in extra]
    layers += [(None, name, value, "the scenario's parameters") for name, value in inline.items()]
    for component, name, value, origin in layers:
        if component is None:
            component, dot, name = name.partition(".")
            if not dot:
                unknown.append(component)
                continue
        plan = plans.get(component)
        if plan is None or name not in plan.variables:
            unknown.append(f"{component}.{name}")
            continue
        chosen[(component, name)] = (value, origin)
    if unknown:
        names = ", ".join(sorted(set(unknown)))
        warnings.append(f"{system.path}: no such parameter in the system's FMUs (ignored): {names}")
    origins: dict[str, str] = {}
    for (component, variable_name), (value, origin) in sorted(chosen.items()):
        plan = plans[component]
        variable = plan.variables[variable_name]
        if variable.causality not in ("parameter", "input") or variable.variability == "constant":
            raise FMUError(f"{origin}: {component}.{variable_name} is {variable.causality} "
                           f"({variable.variability}); only parameters and inputs' start "
                           f"values can be set")
        if variable.type in FLOAT_TYPES and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        try:
            plan.parameters.append((variable, typed_value(variable, (), value)))
        except ValueProblem as exc:
            raise FMUError(f"{origin}: {component}.{variable_name}: {exc}") from None
        origins[f"{component}.{variable_name}"] = origin
    return origins


def _role(entry: Any, role: str, where: str) -> tuple[str, float, float]:
    if isinstance(entry, str):
        return entry, 1.0, 0.0
    if isinstance(entry, dict) and isinstance(entry.get("name"), str) \
            and set(entry) <= {"name", "scale", "offset"}:
        scale, offset = entry.get("scale", 1.0), entry.get("offset", 0.0)
        for key, number in (("scale", scale), ("offset", offset)):
            if isinstance(number, bool) or not isinstance(number, int | float) \
                    or not math.isfinite(number) or (key == "scale" and number == 0):
                raise FMUError(f"{where}: map.{role}.{key}: a finite number"
                               f"{' other than 0' if key == 'scale' else ''} is needed, got "
                               f"{number!r}")
        return entry["name"], float(scale), float(offset)
    raise FMUError(f"{where}: map.{role}: a connector name or {{ name, scale, offset }} is needed")


def _mapping(system: SystemDescription, plans: dict[str, ComponentPlan], flows: list[Flow],
             mapping: dict[str, Any]) -> tuple[list[tuple[Port, float, float]],
                                               dict[str, tuple[Port, float, float]],
                                               tuple[float, float]]:
    """The torque's targets and each output role's source, from the plant's map. A role
    names a system connector, or a component's variable as "component.variable"."""
    where = str(system.path)
    missing = [r for r in ("torque", "position", "velocity") if r not in mapping]
    if missing:
        raise FMUError(f"{where}: map: no {', '.join(missing)} (torque, position and velocity "
                       f"are required)")
    extra = sorted(set(mapping) - {"torque", "position", "velocity", "truth"})
    if extra:
        raise FMUError(f"{where}: map: unknown role(s) {', '.join(extra)}")

    def component_port(name: str, causality: str, role: str) -> Port | None:
        head, dot, tail = name.partition(".")
        plan = plans.get(head) if dot else None
        if plan is None:
            return None
        variable = plan.variables.get(tail)
        if variable is None or variable.causality != causality:
            raise FMUError(f"{where}: map.{role}: component {head!r} has no {causality} {tail!r}")
        if connector_type(variable) != "Real":
            raise FMUError(f"{where}: map.{role}: {name} is {variable.type}; the role is Real")
        return Port(head, tail, "Real", variable)

    name, scale, offset = _role(mapping["torque"], "torque", where)
    port = component_port(name, "input", "torque")
    if port is not None:
        if any(f.target.label() == port.label() for f in flows):
            raise FMUError(f"{where}: map.torque: {name} is already driven by a connection")
        torque = [(port, 1.0, 0.0)]
    else:
        declared = next((c for c in system.connectors if c.name == name), None)
        if declared is None or declared.kind != "input" or declared.type != "Real":
            raise FMUError(f"{where}: map.torque: {name!r} is neither a Real input connector of "
                           f"the system nor a component's input (component.variable)")
        torque = [(f.target, f.factor, f.offset) for f in flows if f.source.label() == name]
        if not torque:
            raise FMUError(f"{where}: map.torque: the system's input {name!r} drives nothing")
    outputs: dict[str, tuple[Port, float, float]] = {}
    for role in ("position", "velocity", "truth"):
        if role not in mapping:
            continue
        name, scale_r, offset_r = _role(mapping[role], role, where)
        port = component_port(name, "output", role)
        if port is not None:
            outputs[role] = (port, scale_r, offset_r)
            continue
        declared = next((c for c in system.connectors if c.name == name), None)
        if declared is None or declared.kind != "output" or declared.type != "Real":
            raise FMUError(f"{where}: map.{role}: {name!r} is neither a Real output connector "
                           f"of the system nor a component's output (component.variable)")
        feeding = next((f for f in flows if f.target.label() == name), None)
        if feeding is None:
            raise FMUError(f"{where}: map.{role}: nothing drives the system's output {name!r}")
        # SI = scale * (factor * source + offset) + offset_r
        outputs[role] = (feeding.source, scale_r * feeding.factor,
                         scale_r * feeding.offset + offset_r)
    return torque, outputs, (scale, offset)


def plan_system(path: str | Path, mapping: dict[str, Any],
                parameters: dict[str, Any] | None = None,
                parameter_set: str | Path | None = None,
                algorithm: str = "gauss-seidel",
                solver: dict[str, Any] | None = None) -> SystemPlan:
    """Everything checked and resolved before a component is instantiated (one line each)."""
    if algorithm not in ALGORITHMS:
        raise FMUError(f"{path}: algorithm {algorithm!r} is not one of {', '.join(ALGORITHMS)}")
    system = read_system(path)
    plans = {c.name: _component_plan(c, str(system.path)) for c in system.components}
    flows = _flows(system, plans)
    try:
        check_algebraic_loops(plans, flows)
    except FMUError as exc:
        raise FMUError(f"{system.path}: {exc}") from None
    warnings: list[str] = []
    extra = read_parameter_set(Path(parameter_set)) if parameter_set else ()
    origins = _parameter_values(system, plans, extra, dict(parameters or {}), warnings)
    torque, outputs, torque_si = _mapping(system, plans, flows, mapping)
    inner = tuple(f for f in flows if f.source.component and f.target.component)
    settings = SolverSettings.from_table(str(system.path), solver)
    return SystemPlan(system, algorithm, plans, stepping_order(system, flows), inner, torque,
                      outputs, torque_si, warnings, origins, settings)
