"""Pack an .ssd and the files it names into one .ssp archive.

The components' FMUs go to ``resources/<component>.fmu`` and every parameter set a binding
names to ``resources/<file>``; the packed SystemStructure.ssd names them there, so the
archive stands alone. `cosim build-fmu` packs scenarios/ssp/GearedArm.ssd this way.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from lxml import etree

from plant_fmu.bounded_files import read_regular
from plant_fmu.errors import FMUError
from plant_fmu.ssp.description import MAX_XML_BYTES, parse_xml, read_system


def pack_ssp(ssd: Path, out: Path) -> Path:
    """Write ``out`` (an .ssp) from ``ssd`` and its files; returns ``out``."""
    system = read_system(ssd)  # every source is checked to be there
    root = parse_xml(read_regular(ssd, MAX_XML_BYTES), str(ssd))
    files: dict[str, Path] = {}
    for element in root.iter():
        if not isinstance(element.tag, str):
            continue
        name = etree.QName(element).localname
        source = element.get("source")
        if not source:
            continue
        if name == "Component":
            component = system.component(element.get("name"))
            if component is None:
                raise FMUError(f"{ssd}: a component the reader did not see")
            packed = f"resources/{component.name}.fmu"
            files[packed] = component.fmu
        elif name == "ParameterBinding":
            packed = f"resources/{Path(source).name}"
            files[packed] = ssd.parent / source
        else:
            continue
        element.set("source", packed)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.name}.{os.getpid()}.partial")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd", etree.tostring(root, xml_declaration=True,
                                                               encoding="UTF-8"))
        for packed, path in sorted(files.items()):
            archive.write(path, packed)
    os.replace(partial, out)  # concurrent builds never see half an archive
    return out
