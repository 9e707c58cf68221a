"""An SSP system structure (SSD) and its parameter sets (SSV), read into plain records.

SSP (System Structure and Parameterization, Modelica Association, 1.0 and 2.0) describes a
system of FMUs: its components, their connectors, the connections between them (with an
optional linear transformation), parameter bindings and a default experiment. This module
reads the subset a plant of this project needs, the one OSP libcosim accepts too:

- one flat system (no nested systems), its components (name and FMU source);
- connectors of type Real, Integer or Boolean, on the system and on its components;
- connections, each with an optional ``LinearTransformation`` (factor, offset: target =
  factor * source + offset, Real connectors only);
- parameter bindings, from an ``.ssv`` file of the archive or inline, with their prefix;
- the default experiment (start and stop time).

Anything else that changes what the system computes (a nested system, a signal dictionary,
a parameter mapping, another transformation) is refused by name rather than ignored. The
files are read through the project's bounded reader and parsed with entities, DTDs and the
network off. Elements are matched by their local name, so SSP 1.0 and 2.0 files read alike.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlparse

from lxml import etree

from plant_fmu.archive import check_members, unpacked
from plant_fmu.bounded_files import MIB, FileRefused, open_regular, read_regular
from plant_fmu.errors import FMUError

MAX_SSP_BYTES = 256 * MIB  # the .ssp archive (it holds the FMUs)
MAX_XML_BYTES = 16 * MIB  # one .ssd or .ssv; the shipped ones are a few KiB
MAX_ELEMENTS = 100_000  # elements of one XML document, counted as they are parsed
CONNECTOR_TYPES = ("Real", "Integer", "Boolean")
FMU_MIME = "application/x-fmu-sharedlibrary"


@dataclass(frozen=True)
class Connector:
    name: str
    kind: str  # input | output | parameter | calculatedParameter | ...
    type: str  # Real | Integer | Boolean


@dataclass(frozen=True)
class ParameterValue:
    name: str  # as the binding resolves it: "component.variable", or "variable" on a component
    type: str  # Real | Integer | Boolean | String
    value: float | int | bool | str
    origin: str  # the file (and set) it came from, for messages


@dataclass(frozen=True)
class Component:
    name: str
    source: str  # as written in the SSD
    fmu: Path  # the FMU it names, resolved
    connectors: tuple[Connector, ...]
    parameters: tuple[ParameterValue, ...]  # its own bindings, names bare


@dataclass(frozen=True)
class Connection:
    start_element: str | None  # None: the system's own connector
    start_connector: str
    end_element: str | None
    end_connector: str
    factor: float = 1.0  # LinearTransformation: target = factor * source + offset
    offset: float = 0.0

    def describe(self) -> str:
        start = f"{self.start_element}.{self.start_connector}" if self.start_element \
            else self.start_connector
        end = f"{self.end_element}.{self.end_connector}" if self.end_element else self.end_connector
        return f"{start} -> {end}"


@dataclass(frozen=True)
class SystemDescription:
    path: Path  # the .ssp or .ssd named by the scenario
    name: str  # the system's name
    version: str  # the SSD's version attribute
    connectors: tuple[Connector, ...]  # the system's own
    components: tuple[Component, ...]  # in the order the SSD lists them
    connections: tuple[Connection, ...]
    parameters: tuple[ParameterValue, ...]  # the system's bindings, names "component.variable"
    start_time: float
    stop_time: float | None

    def component(self, name: str) -> Component | None:
        return next((c for c in self.components if c.name == name), None)


def _local(element: Any) -> str:
    return etree.QName(element).localname if isinstance(element.tag, str) else ""


def _children(element: Any, name: str) -> list[Any]:
    return [child for child in element if _local(child) == name]


def _child(element: Any, name: str) -> Any | None:
    found = _children(element, name)
    return found[0] if found else None


def parse_xml(data: bytes, where: str) -> Any:
    """The root element of an XML document, parsed with entities, DTDs and the network off."""
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                             huge_tree=False, remove_comments=True, remove_pis=True)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        raise FMUError(f"{where}: not well-formed XML ({' '.join(str(exc).split())})") from None
    if root.getroottree().docinfo.doctype:
        raise FMUError(f"{where}: has a document type declaration (<!DOCTYPE>); SSP files have "
                       f"none, and entities are not expanded here")
    count = sum(1 for _ in root.iter())
    if count > MAX_ELEMENTS:
        raise FMUError(f"{where}: {count} XML elements, more than the {MAX_ELEMENTS} read here")
    return root


def _read_xml(path: Path, what: str) -> Any:
    try:
        data = read_regular(path, MAX_XML_BYTES)
    except FileRefused as exc:
        raise FMUError(f"{path}: {exc.reason} (an {what})") from None
    return parse_xml(data, str(path))


def _number(element: Any, attribute: str, where: str, default: float | None = None) -> float | None:
    text = element.get(attribute)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise FMUError(f"{where}: {attribute}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise FMUError(f"{where}: {attribute}={text!r} is not finite")
    return value


def _connectors(owner: Any, where: str) -> tuple[Connector, ...]:
    found: list[Connector] = []
    block = _child(owner, "Connectors")
    for element in [] if block is None else _children(block, "Connector"):
        name, kind = element.get("name"), element.get("kind")
        if not name or not kind:
            raise FMUError(f"{where}: a Connector without a name or a kind")
        types = [_local(c) for c in element if _local(c) in CONNECTOR_TYPES + (
            "Float64", "Float32", "Int32", "Int64", "String", "Enumeration", "Binary")]
        if not types:
            raise FMUError(f"{where}: connector {name!r} has no type (Real, Integer or Boolean)")
        kind_of = {"Float64": "Real", "Float32": "Real", "Int32": "Integer", "Int64": "Integer"}
        type_name = kind_of.get(types[0], types[0])
        if type_name not in CONNECTOR_TYPES:
            raise FMUError(f"{where}: connector {name!r} is of type {types[0]}; a plant's system "
                           f"takes Real, Integer and Boolean connectors only")
        if any(c.name == name for c in found):
            raise FMUError(f"{where}: connector {name!r} is declared twice")
        found.append(Connector(name, kind, type_name))
    return tuple(found)


def _parameter_value(element: Any, name: str, where: str) -> tuple[str, Any]:
    for typed in element:
        kind = _local(typed)
        text = typed.get("value")
        if kind in ("Real", "Float64", "Float32"):
            value = _number(typed, "value", f"{where}: parameter {name!r}")
            if value is None:
                raise FMUError(f"{where}: parameter {name!r} has no value")
            return "Real", value
        if kind in ("Integer", "Int32", "Int64", "UInt32", "UInt64", "Int8", "Int16"):
            try:
                return "Integer", int(text or "")
            except ValueError:
                raise FMUError(f"{where}: parameter {name!r}: {text!r} is not an integer") from None
        if kind == "Boolean":
            if text not in ("true", "false", "1", "0"):
                raise FMUError(f"{where}: parameter {name!r}: {text!r} is not true or false")
            return "Boolean", text in ("true", "1")
        if kind == "String":
            return "String", text or ""
        if kind == "Enumeration":
            return "String", text or ""
    raise FMUError(f"{where}: parameter {name!r} has no Real, Integer, Boolean or String value")


def parameter_set(root: Any, where: str, prefix: str = "") -> tuple[ParameterValue, ...]:
    """The values of one SSV ParameterSet element, each name with ``prefix`` prepended."""
    if _local(root) != "ParameterSet":
        raise FMUError(f"{where}: not an SSV parameter set (its root is <{_local(root)}>)")
    block = _child(root, "Parameters")
    values: list[ParameterValue] = []
    origin = f"{where} ({root.get('name') or 'unnamed set'})"
    for element in [] if block is None else _children(block, "Parameter"):
        name = element.get("name")
        if not name:
            raise FMUError(f"{where}: a Parameter without a name")
        type_name, value = _parameter_value(element, name, where)
        values.append(ParameterValue(prefix + name, type_name, value, origin))
    return tuple(values)


def read_parameter_set(path: Path) -> tuple[ParameterValue, ...]:
    """An .ssv file's values (``--parameters FILE.ssv``, scenario key ``parameter_set``)."""
    return parameter_set(_read_xml(path, "SSV parameter set"), str(path))


def _uri_path(base: Path, uri: str, where: str, inside: Path | None) -> Path:
    """The file a relative URI of the SSD names. Inside an archive it must stay in it."""
    parsed = urlparse(uri)
    if parsed.scheme not in ("", "file") or parsed.netloc:
        raise FMUError(f"{where}: source {uri!r} is not a relative file reference")
    relative = PurePosixPath(unquote(parsed.path))
    if relative.is_absolute() and inside is not None:
        raise FMUError(f"{where}: source {uri!r} is an absolute path inside an archive")
    if inside is not None and ".." in relative.parts:
        raise FMUError(f"{where}: source {uri!r} climbs out of the archive (..)")
    return Path(relative) if relative.is_absolute() else base / Path(relative)


def _bindings(owner: Any, base: Path, where: str, inside: Path | None) -> tuple[ParameterValue, ...]:
    block = _child(owner, "ParameterBindings")
    values: list[ParameterValue] = []
    for binding in [] if block is None else _children(block, "ParameterBinding"):
        if _child(binding, "ParameterMapping") is not None:
            raise FMUError(f"{where}: a ParameterBinding with a ParameterMapping (SSM) is not "
                           f"supported; give the names as the FMUs declare them")
        prefix = binding.get("prefix") or ""
        source = binding.get("source")
        if source:
            path = _uri_path(base, source, where, inside)
            root = _read_xml(path, "SSV parameter set")
            values.extend(parameter_set(root, str(path), prefix))
            continue
        inline = _child(binding, "ParameterValues")
        sets = [] if inline is None else _children(inline, "ParameterSet")
        if not sets:
            raise FMUError(f"{where}: a ParameterBinding with neither a source nor inline values")
        for root in sets:
            values.extend(parameter_set(root, f"{where} (inline)", prefix))
    return tuple(values)


_REFUSED_IN_SYSTEM = {
    "SignalDictionaries": "signal dictionaries",
    "SignalDictionaryReference": "signal dictionary references",
}


def _component(element: Any, base: Path, where: str, inside: Path | None) -> Component:
    name = element.get("name")
    if not name:
        raise FMUError(f"{where}: a Component without a name")
    here = f"{where}: component {name!r}"
    kind = element.get("type", FMU_MIME)
    if kind != FMU_MIME:
        raise FMUError(f"{here}: type {kind!r}; a plant's components are FMUs ({FMU_MIME})")
    source = element.get("source")
    if not source:
        raise FMUError(f"{here}: no source")
    fmu = _uri_path(base, source, here, inside)
    if not fmu.is_file():
        raise FMUError(f"{here}: its FMU {source!r} is not there ({fmu})")
    return Component(name, source, fmu, _connectors(element, here),
                     _bindings(element, base, here, inside))


def _connection(element: Any, where: str) -> Connection:
    attrs = {k: element.get(k) for k in ("startElement", "startConnector", "endElement",
                                         "endConnector")}
    if not attrs["startConnector"] or not attrs["endConnector"]:
        raise FMUError(f"{where}: a Connection without a startConnector or an endConnector")
    factor, offset = 1.0, 0.0
    for child in element:
        kind = _local(child)
        if kind == "LinearTransformation":
            here = f"{where}: connection to {attrs['endConnector']!r}"
            factor = _number(child, "factor", here, 1.0)
            offset = _number(child, "offset", here, 0.0)
        elif kind.endswith("Transformation"):
            raise FMUError(f"{where}: a connection with a {kind} (only LinearTransformation is "
                           f"supported)")
    return Connection(attrs["startElement"] or None, attrs["startConnector"],
                      attrs["endElement"] or None, attrs["endConnector"], factor, offset)


def _system(root: Any, path: Path, base: Path, inside: Path | None) -> SystemDescription:
    where = str(path)
    if _local(root) != "SystemStructureDescription":
        raise FMUError(f"{where}: not an SSD (its root is <{_local(root)}>)")
    system = _child(root, "System")
    if system is None:
        raise FMUError(f"{where}: no System")
    for name, what in _REFUSED_IN_SYSTEM.items():
        if _child(system, name) is not None:
            raise FMUError(f"{where}: {what} are not supported in a plant's system")
    elements = _child(system, "Elements")
    components: list[Component] = []
    for element in [] if elements is None else list(elements):
        kind = _local(element)
        if kind == "System":
            raise FMUError(f"{where}: a nested system ({element.get('name')!r}); a plant's "
                           f"system is flat")
        if kind == "SignalDictionaryReference":
            raise FMUError(f"{where}: signal dictionary references are not supported")
        if kind != "Component":
            continue
        component = _component(element, base, where, inside)
        if any(c.name == component.name for c in components):
            raise FMUError(f"{where}: component {component.name!r} is declared twice")
        components.append(component)
    if not components:
        raise FMUError(f"{where}: the system has no components")
    block = _child(system, "Connections")
    connections = tuple(_connection(c, where)
                        for c in ([] if block is None else _children(block, "Connection")))
    experiment = _child(root, "DefaultExperiment")
    start = 0.0 if experiment is None else _number(experiment, "startTime", where, 0.0)
    stop = None if experiment is None else _number(experiment, "stopTime", where, None)
    return SystemDescription(path, system.get("name") or "system", root.get("version") or "",
                             _connectors(system, where), tuple(components), connections,
                             _bindings(system, base, where, inside), start, stop)


def _open_archive(path: Path) -> Path:
    """The folder this process unpacked the .ssp into, once its members are shown safe."""
    try:
        with open_regular(path, MAX_SSP_BYTES) as stream:
            if not zipfile.is_zipfile(stream):
                raise FMUError(f"{path}: not an SSP (not a zip archive)")
            with zipfile.ZipFile(stream) as archive:
                names = {info.filename for info in check_members(path, archive)}
    except FileRefused as exc:
        raise FMUError(f"{path}: {exc.reason} (an SSP is a zip archive)") from None
    except zipfile.BadZipFile as exc:
        raise FMUError(f"{path}: not an SSP (a damaged zip archive: {exc})") from None
    if "SystemStructure.ssd" not in names:
        raise FMUError(f"{path}: not an SSP (no SystemStructure.ssd in the archive)")
    return unpacked(path)


def is_system(path: str | Path) -> bool:
    """Whether a plant's file names an SSP system rather than one FMU (by its suffix)."""
    return Path(path).suffix.lower() in (".ssp", ".ssd")


def read_system(path: str | Path) -> SystemDescription:
    """The system of an ``.ssp`` archive (its SystemStructure.ssd) or of an ``.ssd`` file, whose
    FMU sources are then relative to the .ssd's folder."""
    path = Path(path)
    if not path.exists():
        raise FMUError(f"{path}: SSP file not found")
    if path.suffix.lower() == ".ssp":
        folder = _open_archive(path)
        inside = f"{folder}/"

        def named(text: str) -> str:  # a member as "archive.ssp:member", not the temporary copy
            return text.replace(inside, f"{path}:")

        try:
            root = _read_xml(folder / "SystemStructure.ssd", "SSD")
            system = _system(root, path, folder, inside=folder)
        except FMUError as exc:
            raise FMUError(named(str(exc))) from None
        return replace(system, parameters=tuple(replace(v, origin=named(v.origin))
                                                for v in system.parameters),
                       components=tuple(replace(c, parameters=tuple(
                           replace(v, origin=named(v.origin)) for v in c.parameters))
                           for c in system.components))
    root = _read_xml(path, "SSD")
    return _system(root, path, path.parent, inside=None)
