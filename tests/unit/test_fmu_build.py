"""The plant FMUs and the array test FMU: standard-conformant, complete, rebuildable."""

from __future__ import annotations

import os
import shutil
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from plant_fmu.build import build_all
from tests.helpers.fmus import built_fmu_dir, fmu_dir, fmu_path  # noqa: F401

ALL = [("Pendulum", 2), ("Pendulum", 3), ("FrictionPendulum", 2), ("FrictionPendulum", 3),
       ("PendulumME", 2), ("PendulumME", 3), ("ArrayTest", 3), ("Gear", 2), ("Gear", 3)]
PARAMS = {"J": ("kg.m2", 1.0), "damping": ("N.m.s/rad", 0.5), "m": ("kg", 1.0),
          "l": ("m", 1.0), "g": ("m/s2", 9.81), "q_start": ("rad", 0.0),
          "qd_start": ("rad/s", 0.0)}
FRICTION_PARAMS = {"coulomb": ("N.m", 0.3), "stribeck": ("N.m", 0.2),
                   "v_stribeck": ("rad/s", 0.1), "v_smooth": ("rad/s", 0.01)}


@pytest.mark.parametrize("name,version", ALL)
def test_validate_fmu_reports_no_problems(name: str, version: int) -> None:
    assert validate_fmu(str(fmu_path(name, version))) == []


def test_build_all_returns_every_path(fmu_dir: Path) -> None:  # noqa: F811
    paths = build_all(fmu_dir)
    assert sorted(p.relative_to(fmu_dir).as_posix() for p in paths) == [
        "fmi2/FrictionPendulum.fmu", "fmi2/Gear.fmu", "fmi2/Pendulum.fmu", "fmi2/PendulumME.fmu",
        "fmi3/FrictionPendulum.fmu", "fmi3/Gear.fmu", "fmi3/Pendulum.fmu", "fmi3/PendulumME.fmu",
        "pythonfmu/PyPendulum.fmu", "pythonfmu3/PyArmStop.fmu", "pythonfmu3/PyStateSpace.fmu"]


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_pendulum_declares_its_states(version: int) -> None:
    md = read_model_description(str(fmu_path("PendulumME", version)))
    assert md.coSimulation is None and md.modelExchange is not None
    assert md.numberOfContinuousStates == 2 and md.numberOfEventIndicators == 0
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["qd"].derivative is by_name["q"]
    assert by_name["der(qd)"].derivative is by_name["qd"]


@pytest.mark.parametrize("name", ["Pendulum", "FrictionPendulum"])
@pytest.mark.parametrize("version", [2, 3])
def test_variables_units_and_defaults(name: str, version: int) -> None:
    md = read_model_description(str(fmu_path(name, version)))
    by_name = {v.name: v for v in md.modelVariables}
    expected = dict(PARAMS, **(FRICTION_PARAMS if name == "FrictionPendulum" else {}))
    for pname, (unit, start) in expected.items():
        v = by_name[pname]
        assert (v.causality, v.variability, v.unit) == ("parameter", "fixed", unit), pname
        assert float(v.start) == start and v.description, pname
    for oname, unit in [("q", "rad"), ("qd", "rad/s"), ("f", "N.m")]:
        assert (by_name[oname].causality, by_name[oname].unit) == ("output", unit)
    assert (by_name["u"].causality, by_name["u"].unit) == ("input", "N.m")
    assert md.defaultExperiment is not None and float(md.defaultExperiment.stepSize) == 1e-3
    assert md.coSimulation.canGetAndSetFMUstate
    assert md.modelExchange is None


@pytest.mark.parametrize("name,version", ALL)
def test_archive_layout(name: str, version: int) -> None:
    with zipfile.ZipFile(fmu_path(name, version)) as zf:
        names = set(zf.namelist())
    platform = "linux64" if version == 2 else "x86_64-linux"
    assert f"binaries/{platform}/{name}.so" in names
    assert f"sources/fmi{version}_wrapper.c" in names and "sources/model.h" in names
    assert ("sources/buildDescription.xml" in names) == (version == 3)


@pytest.mark.parametrize("name,version", [("FrictionPendulum", 2), ("FrictionPendulum", 3)])
def test_shipped_sources_rebuild(name: str, version: int, tmp_path: Path) -> None:
    """Another tool can rebuild from sources/ using only the listed files."""
    with zipfile.ZipFile(fmu_path(name, version)) as zf:
        zf.extractall(tmp_path)
        if version == 3:
            root = ET.fromstring(zf.read("sources/buildDescription.xml"))
            files = [e.get("name") for e in root.iter("SourceFile")]
        else:
            files = [f.get("name") for f in ET.fromstring(zf.read("modelDescription.xml"))
                     .iter("File")]
    src = tmp_path / "sources"
    cc = shutil.which("cc") or "gcc"
    subprocess.run([cc, "-O2", "-fPIC", "-shared", "-o", str(tmp_path / "x.so"),
                    *[str(src / f) for f in files], "-lm"], check=True, capture_output=True)


def test_skips_rebuild_unless_forced() -> None:
    out = built_fmu_dir()
    path = fmu_path("Pendulum", 3)
    before = path.stat().st_mtime_ns
    build_all(out)
    assert path.stat().st_mtime_ns == before
    os.utime(path, ns=(before - 10**9, before - 10**9))  # keep it newer than the sources
    build_all(out, force=True)
    assert path.stat().st_mtime_ns > before - 10**9
    assert validate_fmu(str(path)) == []


@pytest.mark.parametrize("version", [2, 3])
def test_serialized_state_restores_bit_identically(version: int, tmp_path: Path) -> None:
    """FMU state through bytes (serialize, deserialize, set), as a checkpoint on disk would go."""
    from fmpy import extract, instantiate_fmu
    from fmpy.fmi1 import FMICallException

    path = str(fmu_path("Pendulum", version))
    md = read_model_description(path)
    log: list[bytes] = []
    fmu = instantiate_fmu(extract(path, unzipdir=str(tmp_path)), md, fmi_type="CoSimulation",
                          logger=lambda *args: log.append(args[-1]))
    refs = {v.name: v.valueReference for v in md.modelVariables}
    if version == 2:
        fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    get, put = (fmu.getReal, fmu.setReal) if version == 2 else (fmu.getFloat64, fmu.setFloat64)
    serialize = fmu.serializeFMUstate if version == 2 else fmu.serializeFMUState
    deserialize = fmu.deSerializeFMUstate if version == 2 else fmu.deserializeFMUState
    set_state = fmu.setFMUstate if version == 2 else fmu.setFMUState
    get_state = fmu.getFMUstate if version == 2 else fmu.getFMUState

    def run(steps: int, t0: float) -> list[list[float]]:
        out = []
        for k in range(steps):
            put([refs["u"]], [0.2 * k % 1.3])
            fmu.doStep(t0 + k * 1e-3, 1e-3)
            out.append(get([refs["q"], refs["qd"], refs["f"]]))
        return out

    run(100, 0.0)
    saved = serialize(get_state())
    first = run(200, 0.1)
    set_state(deserialize(saved))
    assert run(200, 0.1) == first
    with pytest.raises(FMICallException):
        deserialize(saved[:-1])  # wrong size: refused, not read past the end
    assert any(b"wrong size" in message for message in log), log
    fmu.terminate()
    fmu.freeInstance()
