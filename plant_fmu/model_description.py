"""Generate modelDescription.xml (FMI 2.0 / 3.0) and buildDescription.xml from a ModelSpec."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from plant_fmu.variables import UNITS, ModelSpec, Variable

_FMI2_TYPES = {"Float64": "Real", "Int32": "Integer"}
_GENERATOR = "plant_fmu.build"


def _tostring(root: ET.Element) -> bytes:
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def _unit_definitions(parent: ET.Element, spec: ModelSpec, fmi2: bool) -> None:
    used = sorted({v.unit for v in spec.variables if v.unit and (v.fmi2 or not fmi2)})
    if not used:
        return
    defs = ET.SubElement(parent, "UnitDefinitions")
    for name in used:
        unit = ET.SubElement(defs, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})


def _common_attributes(v: Variable) -> dict[str, str]:
    attrs = {"name": v.name, "valueReference": str(v.vr), "causality": v.causality,
             "variability": v.variability, "description": v.description}
    if v.initial is not None and v.causality != "input":
        attrs["initial"] = v.initial
    return attrs


def _source_files(spec: ModelSpec, version: int) -> list[str]:
    """Translation units an importer must compile (the rest are #included)."""
    return [spec.main_source, f"fmi{version}_wrapper.c"]


def fmi2_model_description(spec: ModelSpec) -> bytes:
    if 2 not in spec.fmi_versions:
        raise ValueError(f"{spec.name} is not built for FMI 2.0")
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": spec.name, "guid": spec.token,
        "description": spec.description, "generationTool": _GENERATOR,
        "variableNamingConvention": "structured", "numberOfEventIndicators": "0"})
    if spec.model_exchange:
        interface = ET.SubElement(root, "ModelExchange", {
            "modelIdentifier": spec.name, "completedIntegratorStepNotNeeded": "true",
            "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
            "canNotUseMemoryManagementFunctions": "true"})
    else:
        interface = ET.SubElement(root, "CoSimulation", {
            "modelIdentifier": spec.name, "canHandleVariableCommunicationStepSize": "true",
            "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
            "canNotUseMemoryManagementFunctions": "true"})
    files = ET.SubElement(interface, "SourceFiles")
    for name in _source_files(spec, 2):
        ET.SubElement(files, "File", name=name)
    _unit_definitions(root, spec, fmi2=True)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=repr(spec.stop_time),
                  stepSize=repr(spec.step_size))
    variables = [v for v in spec.variables if v.fmi2]
    index = {v.name: i + 1 for i, v in enumerate(variables)}  # FMI 2 indices are 1-based
    mv = ET.SubElement(root, "ModelVariables")
    for v in variables:
        if v.shape:
            raise ValueError(f"{spec.name}.{v.name}: FMI 2.0 has no array variables")
        sv = ET.SubElement(mv, "ScalarVariable", _common_attributes(v))
        typed = ET.SubElement(sv, _FMI2_TYPES[v.type])
        if v.unit:
            typed.set("unit", v.unit)
        if v.start is not None:
            typed.set("start", v.start)
        if v.derivative_of is not None:
            typed.set("derivative", str(index[v.derivative_of]))
    ms = ET.SubElement(root, "ModelStructure")
    outputs = [v for v in variables if v.causality == "output"]
    derivatives = [v for v in variables if v.derivative_of is not None]
    if outputs:
        out = ET.SubElement(ms, "Outputs")
        for v in outputs:
            unknown = ET.SubElement(out, "Unknown", index=str(index[v.name]))
            if v.depends_on is not None:
                unknown.set("dependencies", " ".join(str(index[d]) for d in v.depends_on))
    if derivatives:
        der = ET.SubElement(ms, "Derivatives")
        for v in derivatives:
            ET.SubElement(der, "Unknown", index=str(index[v.name]))
    initial = sorted({index[v.name] for v in outputs + derivatives})
    if initial:
        ini = ET.SubElement(ms, "InitialUnknowns")
        for i in initial:
            ET.SubElement(ini, "Unknown", index=str(i))
    return _tostring(root)


def fmi3_model_description(spec: ModelSpec) -> bytes:
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0", "modelName": spec.name, "instantiationToken": spec.token,
        "description": spec.description, "generationTool": _GENERATOR,
        "variableNamingConvention": "structured"})
    if spec.model_exchange:
        ET.SubElement(root, "ModelExchange", {
            "modelIdentifier": spec.name, "needsCompletedIntegratorStep": "false",
            "canGetAndSetFMUState": "true", "canSerializeFMUState": "true"})
    else:
        ET.SubElement(root, "CoSimulation", {
            "modelIdentifier": spec.name, "canHandleVariableCommunicationStepSize": "true",
            "canGetAndSetFMUState": "true", "canSerializeFMUState": "true",
            "hasEventMode": "false", "providesIntermediateUpdate": "false"})
    _unit_definitions(root, spec, fmi2=False)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=repr(spec.stop_time),
                  stepSize=repr(spec.step_size))
    mv = ET.SubElement(root, "ModelVariables")
    vrs = {v.name: v.vr for v in spec.variables}
    for v in spec.variables:
        el = ET.SubElement(mv, v.type, _common_attributes(v))
        if v.unit:
            el.set("unit", v.unit)
        if v.start is not None:
            el.set("start", v.start)
        if v.derivative_of is not None:
            el.set("derivative", str(vrs[v.derivative_of]))
        for size in v.shape:
            ET.SubElement(el, "Dimension", start=str(size))
    ms = ET.SubElement(root, "ModelStructure")
    outputs = [v for v in spec.variables if v.causality == "output"]
    derivatives = [v for v in spec.variables if v.derivative_of is not None]
    for v in outputs:
        output = ET.SubElement(ms, "Output", valueReference=str(v.vr))
        if v.depends_on is not None:
            output.set("dependencies", " ".join(str(vrs[d]) for d in v.depends_on))
    for v in derivatives:
        ET.SubElement(ms, "ContinuousStateDerivative", valueReference=str(v.vr))
    for vr in sorted({v.vr for v in outputs + derivatives}):
        ET.SubElement(ms, "InitialUnknown", valueReference=str(vr))
    return _tostring(root)


def fmi3_build_description(spec: ModelSpec) -> bytes:
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    config = ET.SubElement(root, "BuildConfiguration", modelIdentifier=spec.name)
    files = ET.SubElement(config, "SourceFileSet", language="C99")
    for name in _source_files(spec, 3):
        ET.SubElement(files, "SourceFile", name=name)
    ET.SubElement(config, "Library", name="m", description="C math library (libm)")
    return _tostring(root)
