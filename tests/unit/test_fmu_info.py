"""`cosim fmu info`'s data: every variable as the model description states it, and the guessed map."""

from __future__ import annotations

import zipfile
from pathlib import Path

from plant_fmu.info import describe_fmu, format_info
from tests.helpers.fmus import built_fmu_dir, fmu_path

_IN_DEGREES = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Deg" instantiationToken="{deg}">
  <ModelExchange modelIdentifier="Deg"/>
  <UnitDefinitions>
    <Unit name="deg"><BaseUnit rad="1" factor="0.017453292519943295"/></Unit>
    <Unit name="deg/s"><BaseUnit rad="1" s="-1" factor="0.017453292519943295"/></Unit>
    <Unit name="mN.m"><BaseUnit kg="1" m="2" s="-2" factor="0.001"/></Unit>
  </UnitDefinitions>
  <ModelVariables>
    <Float64 name="u" valueReference="1" causality="input" variability="continuous" unit="mN.m"
             start="0"/>
    <Float64 name="angle" valueReference="2" causality="output" variability="continuous"
             unit="deg"/>
    <Float64 name="omega" valueReference="3" causality="output" variability="continuous"
             unit="deg/s"/>
    <Float64 name="alpha" valueReference="4" causality="output" variability="continuous"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="2"/><Output valueReference="3"/>
    <Output valueReference="4"/></ModelStructure>
</fmiModelDescription>
"""


def test_units_become_the_scale_of_the_proposed_map(tmp_path: Path) -> None:
    path = tmp_path / "deg.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", _IN_DEGREES)
    info = describe_fmu(path)
    assert info["interfaces"] == {"model exchange": "Deg"}
    deg = 0.017453292519943295
    assert info["proposed_map"] == {"torque": {"name": "u", "scale": 0.001, "offset": 0.0},
                                    "position": {"name": "angle", "scale": deg, "offset": 0.0},
                                    "velocity": {"name": "omega", "scale": deg, "offset": 0.0}}


def test_model_exchange_state_derivative_is_the_velocity() -> None:
    info = describe_fmu(fmu_path("PendulumME", 2))
    assert info["proposed_map"] == {"torque": "u", "position": "q", "velocity": "qd",
                                    "truth": "f"}
    text = format_info(info)
    assert "interfaces: model exchange (PendulumME)" in text
    assert 'map = { torque = "u", position = "q", velocity = "qd", truth = "f" }' in text


def test_says_which_roles_it_cannot_tell() -> None:
    info = describe_fmu(built_fmu_dir() / "pythonfmu3" / "PyStateSpace.fmu")
    assert info["proposed_map"] is None
    assert info["map_problems"] == ["cannot tell which variable is the position (candidates: y[...])",
                                    "cannot tell which variable is the velocity (candidates: y[...])"]
    a = next(v for v in info["variables"] if v["name"] == "A")
    assert (a["causality"], a["type"], a["shape"]) == ("parameter", "Float64", [2, 2])
    assert "no map proposed" in format_info(info)
