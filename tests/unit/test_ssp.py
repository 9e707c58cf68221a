"""SSP plants in-process: the two-FMU arm against the one-FMU arm, the master against OSP
libcosim on the same SSP, and every bad system refused in one line before anything runs."""

from __future__ import annotations

import math
import os
import shutil
import zipfile
from pathlib import Path

import pytest

from plant_fmu.adapter import PlantFMU
from plant_fmu.errors import FMUError
from plant_fmu.ssp.master import SystemPlant
from plant_fmu.ssp.pack import pack_ssp
from plant_fmu.ssp.system import plan_system

REPO = Path(__file__).resolve().parents[2]
GEARED = REPO / "scenarios" / "ssp" / "GearedArm.ssd"
ROLES = {"torque": "u", "position": "q", "velocity": "qd", "truth": "f"}
# follower 2 of scenarios/default.toml, the arm scenarios/ssp/arm.ssv makes through a 2:1 gear
ONE_FMU_ARM = {"J": 0.8, "damping": 0.3, "m": 1.2, "l": 0.4, "q_start": -0.4, "qd_start": 0.5}
H = 1e-3

pytestmark = pytest.mark.usefixtures("fmus")

NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"')


def torque_at(k: int) -> float:
    return 2.0 * math.sin(0.013 * k) + 0.5 * math.cos(0.071 * k)


def _run_against_one_fmu(system: SystemPlant, steps: int) -> float:
    arm = PlantFMU(REPO / "build" / "fmus" / "fmi2" / "Pendulum.fmu", ROLES, ONE_FMU_ARM)
    worst = 0.0
    try:
        for k in range(steps):
            a, b = system.do_step(torque_at(k), H), arm.do_step(torque_at(k), H)
            worst = max(worst, abs(a.q - b.q), abs(a.qd - b.qd), abs(a.f - b.f))
    finally:
        system.close()
        arm.close()
    return worst


def test_geared_arm_equals_the_one_fmu_arm_bit_for_bit() -> None:
    """Gauss-Seidel steps the gear first: its torque of this step reaches the link, and the
    ratio 2 (a power of two) leaves every rounding alone, so the two-FMU arm is the arm."""
    assert _run_against_one_fmu(SystemPlant(GEARED, ROLES), 3000) == 0.0


def test_jacobi_delays_the_gear_by_one_step() -> None:
    """Jacobi hands the link the gear's torque of the previous step: the arm drifts from the
    one-FMU arm, by a measured amount (not bit for bit, not far either)."""
    worst = _run_against_one_fmu(SystemPlant(GEARED, ROLES, algorithm="jacobi"), 3000)
    assert 1e-7 < worst < 1e-2, worst


def test_packed_ssp_equals_its_ssd(tmp_path: Path) -> None:
    packed = pack_ssp(GEARED, tmp_path / "GearedArm.ssp")
    with zipfile.ZipFile(packed) as archive:
        assert sorted(archive.namelist()) == ["SystemStructure.ssd", "resources/arm.ssv",
                                              "resources/gear.fmu", "resources/link.fmu"]
    assert _run_against_one_fmu(SystemPlant(packed, ROLES), 500) == 0.0


def test_get_and_set_state_rewind_the_whole_system() -> None:
    with SystemPlant(GEARED, ROLES) as plant:
        plant.do_step(1.0, H)
        start = plant.get_state()
        first = [plant.do_step(torque_at(k), H) for k in range(50)]
        plant.set_state(start)
        again = [plant.do_step(torque_at(k), H) for k in range(50)]
    assert first == again


# ------------------------------------------------------------ against libcosim

COUPLED = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription version="1.0" name="Coupled" {NS}>
  <ssd:System name="coupled">
    <ssd:Elements>
      <ssd:Component name="link1" source="Pendulum.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="q" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="p1"><ssv:Parameters>
            <ssv:Parameter name="u"><ssv:Real value="0.7"/></ssv:Parameter>
            <ssv:Parameter name="q_start"><ssv:Real value="0.3"/></ssv:Parameter>
            <ssv:Parameter name="damping"><ssv:Real value="0.05"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="gear" source="Gear.fmu">
        <ssd:Connectors>
          <ssd:Connector name="tau_in" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="tau_out" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding source="gear.ssv"/></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="link2" source="Pendulum.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="q" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="link1" startConnector="q" endElement="gear" endConnector="tau_in">
        <ssc:LinearTransformation factor="-2.0" offset="0.25"/>
      </ssd:Connection>
      <ssd:Connection startElement="gear" startConnector="tau_out" endElement="link2" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="1.0"/>
</ssd:SystemStructureDescription>
"""
GEAR_SSV = f"""<ssv:ParameterSet version="1.0" name="gear" {NS}><ssv:Parameters>
  <ssv:Parameter name="ratio"><ssv:Real value="3.0"/></ssv:Parameter>
  <ssv:Parameter name="efficiency"><ssv:Real value="0.9"/></ssv:Parameter>
</ssv:Parameters></ssv:ParameterSet>"""


def _coupled(folder: Path) -> Path:
    """Two arms coupled through a gear: link1's angle, transformed, drives the gear, whose
    torque drives link2. Parameters inline, from an .ssv file and on an input's start (each
    on its component: libcosim 0.0.6 leaves a binding on the system itself unread)."""
    fmus = REPO / "build" / "fmus" / "fmi2"
    shutil.copy(fmus / "Pendulum.fmu", folder)
    shutil.copy(fmus / "Gear.fmu", folder)
    (folder / "gear.ssv").write_text(GEAR_SSV)
    ssd = folder / "SystemStructure.ssd"
    ssd.write_text(COUPLED)
    return ssd


def test_master_equals_libcosim_on_the_same_ssp(tmp_path: Path) -> None:
    """The same SSP run by OSP libcosim (its fixed-step algorithm: every component steps, then
    the outputs are transferred) and by this master in Jacobi order: the same trajectories."""
    libcosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    ssd = _coupled(tmp_path)
    steps = 2000
    log_output_level(CosimLogLevel.ERROR)
    execution = libcosim.CosimExecution.from_ssp_file(ssp_path=str(tmp_path), step_size=1_000_000)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    index = {s.name.decode(): s.index for s in execution.slave_infos()}
    theirs = []
    for _ in range(steps):
        execution.step(step_count=1)
        theirs.append((observer.last_real_values(slave_index=index["link1"], variable_references=[2])[0],
                       observer.last_real_values(slave_index=index["gear"], variable_references=[2])[0],
                       observer.last_real_values(slave_index=index["link2"], variable_references=[2])[0]))
    ours = []
    with SystemPlant(ssd, {"torque": "link1.u", "position": "link2.q", "velocity": "link2.qd"},
                     algorithm="jacobi") as plant:
        for _ in range(steps):
            plant.do_step(0.7, H)  # link1.u is held at its start value, 0.7, in libcosim too
            values = plant.values()
            ours.append((values["link1.q"], values["gear.tau_out"], values["link2.q"]))
    worst = max(abs(a - b) for mine, other in zip(ours, theirs, strict=True)
                for a, b in zip(mine, other, strict=True))
    assert worst <= 1e-9, worst
    moved = max(abs(row[2]) for row in ours)
    assert moved > 1e-2, "link2 must move for the comparison to mean anything"


# --------------------------------------------------------------- bad systems

def _system(folder: Path, connectors: str = "", elements: str | None = None,
            connections: str = "", extra: str = "") -> Path:
    fmus = REPO / "build" / "fmus" / "fmi2"
    if elements is None:
        elements = f"""
      <ssd:Component name="gear" source="{fmus / 'Gear.fmu'}">
        <ssd:Connectors>
          <ssd:Connector name="tau_in" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="tau_out" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="link" source="{fmus / 'Pendulum.fmu'}">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="q" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="qd" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>"""
    ssd = folder / "bad.ssd"
    ssd.write_text(f"""<ssd:SystemStructureDescription version="1.0" name="bad" {NS}>
  <ssd:System name="s"><ssd:Connectors>{connectors}</ssd:Connectors>
    <ssd:Elements>{elements}</ssd:Elements>
    <ssd:Connections>{connections}</ssd:Connections>{extra}</ssd:System>
</ssd:SystemStructureDescription>""")
    return ssd


GOOD_CONNECTIONS = """
  <ssd:Connection startElement="gear" startConnector="tau_out" endElement="link" endConnector="u"/>"""
MAP = {"torque": "gear.tau_in", "position": "link.q", "velocity": "link.qd"}


def test_a_good_system_of_the_helper_is_accepted(tmp_path: Path) -> None:
    """The base every bad case below changes one thing of: accepted as it is."""
    plan = plan_system(_system(tmp_path, connections=GOOD_CONNECTIONS), MAP)
    assert plan.order == ("gear", "link") and not plan.warnings


@pytest.mark.parametrize(("case", "expected"), [
    ("missing connector", "component 'link' declares no connector 'torque'"),
    ("type mismatch", "a Boolean connector joined to a Real one"),
    ("declared type", "declared Boolean, but the FMU's variable is Real"),
    ("algebraic loop", "algebraic loop: gear."),
    ("driven twice", "link.u is already driven by"),
    ("input to input", "joins a input to a input"),
    ("nested system", "a nested system"),
    ("no such variable", "has no such variable"),
])
def test_bad_systems_are_refused_in_one_line(tmp_path: Path, case: str, expected: str) -> None:
    fmus = REPO / "build" / "fmus" / "fmi2"
    connectors, connections, elements = "", GOOD_CONNECTIONS, None
    if case == "missing connector":
        connections = """<ssd:Connection startElement="gear" startConnector="tau_out"
                                          endElement="link" endConnector="torque"/>"""
    elif case == "type mismatch":
        connectors = '<ssd:Connector name="b" kind="input"><ssc:Boolean/></ssd:Connector>'
        connections += '<ssd:Connection startConnector="b" endElement="gear" endConnector="tau_in"/>'
    elif case == "declared type":
        elements = f"""<ssd:Component name="gear" source="{fmus / 'Gear.fmu'}"><ssd:Connectors>
            <ssd:Connector name="tau_in" kind="input"><ssc:Boolean/></ssd:Connector>
            </ssd:Connectors></ssd:Component>"""
        connections = ""
    elif case == "algebraic loop":  # two gears feeding each other: all direct feedthrough
        gear = """<ssd:Component name="{n}" source="{s}"><ssd:Connectors>
          <ssd:Connector name="tau_in" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="tau_out" kind="output"><ssc:Real/></ssd:Connector>
          </ssd:Connectors></ssd:Component>"""
        elements = gear.format(n="gear", s=fmus / "Gear.fmu") + gear.format(n="gear2", s=fmus / "Gear.fmu")
        connections = """
          <ssd:Connection startElement="gear" startConnector="tau_out"
                          endElement="gear2" endConnector="tau_in"/>
          <ssd:Connection startElement="gear2" startConnector="tau_out"
                          endElement="gear" endConnector="tau_in"/>"""
    elif case == "driven twice":
        connectors = '<ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>'
        connections += '<ssd:Connection startConnector="u" endElement="link" endConnector="u"/>'
    elif case == "input to input":
        connections = """<ssd:Connection startElement="gear" startConnector="tau_in"
                                          endElement="link" endConnector="u"/>"""
    elif case == "nested system":
        elements = '<ssd:System name="inner"/>'
    elif case == "no such variable":
        elements = f"""<ssd:Component name="gear" source="{fmus / 'Gear.fmu'}"><ssd:Connectors>
            <ssd:Connector name="speed" kind="input"><ssc:Real/></ssd:Connector>
            </ssd:Connectors></ssd:Component>"""
        connections = ""
    ssd = _system(tmp_path, connectors, elements, connections)
    with pytest.raises(FMUError) as caught:
        plan_system(ssd, MAP)
    message = str(caught.value)
    assert expected in message and "\n" not in message, message


def test_unknown_parameters_are_a_warning_that_names_them(tmp_path: Path) -> None:
    ssd = _system(tmp_path, connections=GOOD_CONNECTIONS)
    plan = plan_system(ssd, MAP, parameters={"link.J": 2.0, "link.jay": 1.0, "nobody.x": 1.0,
                                             "gear.ratio": 3.0})
    assert plan.warnings == [f"{ssd}: no such parameter in the system's FMUs (ignored): "
                             f"link.jay, nobody.x"]
    assert plan.parameter_origins == {"gear.ratio": "the scenario's parameters",
                                      "link.J": "the scenario's parameters"}


def test_a_parameter_of_the_wrong_type_is_refused(tmp_path: Path) -> None:
    ssd = _system(tmp_path, connections=GOOD_CONNECTIONS)
    with pytest.raises(FMUError, match="link.J"):
        plan_system(ssd, MAP, parameters={"link.J": "heavy"})


def _zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return path


@pytest.mark.parametrize(("case", "expected"), [
    ("not a zip", "not an SSP (not a zip archive)"),
    ("no ssd", "no SystemStructure.ssd in the archive"),
    ("climbs out", "climbs out of the folder it is unpacked into"),
    ("fifo", "is a FIFO"),
    ("not xml", "not well-formed XML"),
    ("deep", "not well-formed XML"),
    ("entities", "has a document type declaration"),
    ("source climbs out", "climbs out of the archive"),
])
def test_hostile_files_are_refused_in_one_line(tmp_path: Path, case: str, expected: str) -> None:
    path = tmp_path / "x.ssp"
    if case == "not a zip":
        path.write_bytes(b"PK but not really" * 10)
    elif case == "no ssd":
        _zip(path, {"resources/a.fmu": b""})
    elif case == "climbs out":
        _zip(path, {"SystemStructure.ssd": b"<x/>", "../evil": b"x"})
    elif case == "fifo":
        path = tmp_path / "x.ssd"
        os.mkfifo(path)
    elif case == "not xml":
        _zip(path, {"SystemStructure.ssd": b"<ssd:SystemStructureDescription"})
    elif case == "deep":
        _zip(path, {"SystemStructure.ssd": b"<a>" * 5000 + b"</a>" * 5000})
    elif case == "entities":
        laughs = b'<!DOCTYPE a [<!ENTITY a "aaaaaaaaaa">' + b"".join(
            b'<!ENTITY %s "%s">' % (b"a" * (i + 2), b"&" + b"a" * (i + 1) + b";" * 1) * 1
            for i in range(8)) + b"]><a>&aaaaaaaaa;</a>"
        _zip(path, {"SystemStructure.ssd": laughs})
    elif case == "source climbs out":
        _zip(path, {"SystemStructure.ssd": f"""<ssd:SystemStructureDescription version="1.0" {NS}>
            <ssd:System name="s"><ssd:Elements><ssd:Component name="c" source="../Gear.fmu"/>
            </ssd:Elements></ssd:System></ssd:SystemStructureDescription>""".encode()})
    with pytest.raises(FMUError) as caught:
        plan_system(path, MAP)
    message = str(caught.value)
    assert expected in message and "\n" not in message, message


def test_fmi3_and_model_exchange_components_as_one_fmu_plants_are(tmp_path: Path) -> None:
    """The geared arm with FMI 3.0 FMUs and the link model exchange only: integrated by the
    same solver as a one-FMU PendulumME plant, so bit for bit that plant again."""
    text = GEARED.read_text().replace("../../build/fmus/fmi2/Gear.fmu",
                                      str(REPO / "build" / "fmus" / "fmi3" / "Gear.fmu"))
    text = text.replace("../../build/fmus/fmi2/Pendulum.fmu",
                        str(REPO / "build" / "fmus" / "fmi3" / "PendulumME.fmu"))
    ssd = tmp_path / "GearedME.ssd"
    ssd.write_text(text)
    shutil.copy(GEARED.parent / "arm.ssv", tmp_path / "arm.ssv")
    system = SystemPlant(ssd, ROLES)
    assert [system.plan.components[n].model_exchange for n in system.plan.order] == [False, True]
    arm = PlantFMU(REPO / "build" / "fmus" / "fmi3" / "PendulumME.fmu", ROLES, ONE_FMU_ARM)
    try:
        for k in range(200):
            assert system.do_step(torque_at(k), H) == arm.do_step(torque_at(k), H), k
    finally:
        system.close()
        arm.close()
