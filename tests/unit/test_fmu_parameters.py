"""Parameters of every FMI type and shape: what is accepted, and every refusal as one line.

The checks read only the model description (``check_fmu`` never instantiates),
so most cases use description-only FMUs written here with one variable of each
FMI 2.0 / 3.0 type; the array parameter that reaches a running model is the
ArrayTest FMU's ``gain``, compiled from plant_fmu/src/array_model.c.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path
from typing import Any

import pytest

from plant_fmu.adapter import FMUError, PlantFMU, check_fmu
from plant_fmu.validate import plan_fmu
from tests.helpers.fmus import fmu_path

_FMI3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Typed" instantiationToken="{typed}">
  <CoSimulation modelIdentifier="Typed"/>
  <TypeDefinitions>
    <EnumerationType name="Mode"><Item name="off" value="0"/><Item name="slow" value="1"/>
      <Item name="fast" value="5"/></EnumerationType>
  </TypeDefinitions>
  <ModelVariables>
    <Float64 name="u" valueReference="1" causality="input" variability="continuous" start="0"/>
    <Float64 name="q" valueReference="2" causality="output" variability="continuous"/>
    <Float64 name="qd" valueReference="3" causality="output" variability="continuous"/>
    <Float64 name="J" valueReference="4" causality="parameter" variability="fixed" start="1"/>
    <Float64 name="J_pos" valueReference="5" causality="parameter" variability="fixed" start="1"
             min="0.001" max="100"/>
    <Float32 name="f32" valueReference="6" causality="parameter" variability="fixed" start="1"/>
    <Int8 name="i8" valueReference="7" causality="parameter" variability="fixed" start="0"/>
    <UInt8 name="u8" valueReference="8" causality="parameter" variability="fixed" start="0"/>
    <Int16 name="i16" valueReference="9" causality="parameter" variability="fixed" start="0"/>
    <UInt16 name="u16" valueReference="10" causality="parameter" variability="fixed" start="0"/>
    <Int32 name="i32" valueReference="11" causality="parameter" variability="fixed" start="0"
           min="-5" max="5"/>
    <UInt32 name="u32" valueReference="12" causality="parameter" variability="fixed" start="0"/>
    <Int64 name="i64" valueReference="13" causality="parameter" variability="fixed" start="0"/>
    <UInt64 name="u64" valueReference="14" causality="parameter" variability="fixed" start="0"/>
    <Boolean name="flag" valueReference="15" causality="parameter" variability="fixed"
             start="false"/>
    <String name="label" valueReference="16" causality="parameter" variability="fixed"
            start="a"/>
    <Enumeration name="mode" valueReference="17" declaredType="Mode" causality="parameter"
                 variability="fixed" start="0"/>
    <Float64 name="A" valueReference="18" causality="parameter" variability="fixed"
             start="0 0 0 0 0 0"><Dimension start="2"/><Dimension start="3"/></Float64>
    <UInt64 name="n" valueReference="19" causality="structuralParameter" variability="fixed"
            start="2"/>
    <Float64 name="w" valueReference="20" causality="parameter" variability="fixed"
             start="0 0"><Dimension valueReference="19"/></Float64>
    <Float64 name="J2" valueReference="21" causality="calculatedParameter" variability="fixed"/>
    <Binary name="blob" valueReference="22" causality="parameter" variability="fixed"/>
    <Float64 name="x" valueReference="23" causality="local" variability="continuous"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="2"/><Output valueReference="3"/></ModelStructure>
</fmiModelDescription>
"""

_FMI2 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Typed2" guid="{typed2}">
  <CoSimulation modelIdentifier="Typed2"/>
  <TypeDefinitions>
    <SimpleType name="Gear"><Enumeration><Item name="low" value="1"/><Item name="high" value="2"/>
    </Enumeration></SimpleType>
  </TypeDefinitions>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="1" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="q" valueReference="2" causality="output" variability="continuous">
      <Real/></ScalarVariable>
    <ScalarVariable name="qd" valueReference="3" causality="output" variability="continuous">
      <Real/></ScalarVariable>
    <ScalarVariable name="J" valueReference="4" causality="parameter" variability="fixed">
      <Real start="1"/></ScalarVariable>
    <ScalarVariable name="k" valueReference="5" causality="parameter" variability="fixed">
      <Integer start="1"/></ScalarVariable>
    <ScalarVariable name="flag" valueReference="6" causality="parameter" variability="fixed">
      <Boolean start="false"/></ScalarVariable>
    <ScalarVariable name="label" valueReference="7" causality="parameter" variability="fixed">
      <String start="a"/></ScalarVariable>
    <ScalarVariable name="gear" valueReference="8" causality="parameter" variability="tunable">
      <Enumeration declaredType="Gear" start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/><Unknown index="3"/></Outputs></ModelStructure>
</fmiModelDescription>
"""

MAP = {"torque": "u", "position": "q", "velocity": "qd"}


def _description_only(tmp_path: Path, name: str, xml: str) -> Path:
    """An FMU of a model description and an empty stand-in for its binary: what `plan_fmu`
    checks (the binary's presence, the variables) without ever loading it."""
    path = tmp_path / name
    identifier = re.search(r'modelIdentifier="([^"]+)"', xml).group(1)  # type: ignore[union-attr]
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", xml)
        for platform in ("linux64", "x86_64-linux"):  # FMI 2's and FMI 3's folder names
            zf.writestr(f"binaries/{platform}/{identifier}.so", b"")
    return path


@pytest.fixture
def fmi3(tmp_path: Path) -> Path:
    return _description_only(tmp_path, "typed3.fmu", _FMI3)


@pytest.fixture
def fmi2(tmp_path: Path) -> Path:
    return _description_only(tmp_path, "typed2.fmu", _FMI2)


def _values(path: Path, parameters: dict[str, Any],
            structural: dict[str, Any] | None = None) -> dict[str, Any]:
    plan = plan_fmu(path, MAP, parameters, structural)
    return {var.name: value for var, value in plan.parameters}


def _refusal(path: Path, parameters: dict[str, Any],
             structural: dict[str, Any] | None = None) -> str:
    with pytest.raises(FMUError) as info:
        check_fmu(path, MAP, parameters, structural)
    line = str(info.value)
    assert "\n" not in line and line.startswith(f"{path}: "), line
    return line


# ---------------------------------------------------------------- accepted


def test_every_fmi3_scalar_type_is_accepted(fmi3: Path) -> None:
    given = {"J": 2, "J_pos": 0.5, "f32": 1.5, "i8": -128, "u8": 255, "i16": -32768,
             "u16": 65535, "i32": 5, "u32": 2**32 - 1, "i64": -(2**63), "u64": 2**64 - 1,
             "flag": True, "label": "hello", "mode": "fast"}
    got = _values(fmi3, given)
    assert got == {**given, "J": 2.0, "mode": 5}
    assert isinstance(got["J"], float)
    assert _values(fmi3, {"mode": 1})["mode"] == 1  # by value as well as by name


def test_every_fmi2_scalar_type_is_accepted(fmi2: Path) -> None:
    got = _values(fmi2, {"J": 3.5, "k": -7, "flag": False, "label": "x", "gear": "high"})
    assert got == {"J": 3.5, "k": -7, "flag": False, "label": "x", "gear": 2}


def test_array_flat_row_major_and_nested_give_the_same_elements(fmi3: Path) -> None:
    flat = _values(fmi3, {"A": [1, 2, 3, 4, 5, 6]})["A"]
    nested = _values(fmi3, {"A": [[1, 2, 3], [4, 5, 6]]})["A"]
    assert flat == nested == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_array_shape_follows_the_structural_parameter(fmi3: Path) -> None:
    assert _values(fmi3, {"w": [1, 2, 3, 4]}, {"n": 4})["w"] == [1.0, 2.0, 3.0, 4.0]
    line = _refusal(fmi3, {"w": [1, 2, 3, 4]})  # n keeps its start value 2
    assert "parameter 'w' (Float64 of shape [2])" in line and "a list of 4 where 2" in line


def test_array_parameter_reaches_the_running_model() -> None:
    mapping = {"torque": "tau[1]", "position": "y[1]", "velocity": "y[2]"}
    with PlantFMU(fmu_path("ArrayTest", 3), mapping, {"gain": [2.0, 1.0]}) as p:
        out = p.do_step(1.0, 1.0)  # y'' = gain[1] * tau[1] = 2
    assert out.qd == pytest.approx(2.0, rel=1e-12)


# ---------------------------------------------------------------- refused

WRONG = [
    # (parameters, structural, what the line must say)
    ({"J": True}, None, r"parameter 'J' \(Float64\): got true \(a boolean\); expected a number"),
    ({"J": "1.5"}, None, r"parameter 'J' \(Float64\): got '1\.5' \(a string\); expected a number"),
    ({"J": float("nan")}, None, r"parameter 'J' \(Float64\): got nan; .*not NaN"),
    ({"J": [1.0]}, None, r"parameter 'J' \(Float64\): got a list of 1; the variable is a scalar"),
    ({"J_pos": 0.0}, None, r"'J_pos' \(Float64 in \[0\.001, 100\]\): 0\.0 is below the minimum"),
    ({"J_pos": 1e3}, None, r"'J_pos' \(Float64 in \[0\.001, 100\]\): 1000\.0 is above the maximum"),
    ({"f32": 1e39}, None, r"'f32' \(Float32\): 1e\+39 does not fit a Float32"),
    ({"i8": 128}, None, r"'i8' \(Int8\): 128 does not fit a Int8 \[-128, 127\]"),
    ({"u8": -1}, None, r"'u8' \(UInt8\): -1 does not fit a UInt8"),
    ({"u64": 2**64}, None, r"'u64' \(UInt64\): 18446744073709551616 does not fit"),
    ({"i32": 6}, None, r"'i32' \(Int32 in \[-5, 5\]\): 6 is above the maximum 5"),
    ({"i16": 2.0}, None, r"'i16' \(Int16\): got 2\.0 \(a float\); expected an integer"),
    ({"i64": True}, None, r"'i64' \(Int64\): got true \(a boolean\); expected an integer"),
    ({"flag": 1}, None, r"'flag' \(Boolean\): got 1 \(an integer\); expected true or false"),
    ({"label": 3}, None, r"'label' \(String\): got 3 \(an integer\); expected a string"),
    ({"mode": "medium"}, None,
     r"'mode' \(Enumeration \(off=0, slow=1, fast=5\)\): got 'medium' \(a string\); the items"),
    ({"mode": 2}, None, r"'mode' .*: 2 is no item's value; the items are off=0, slow=1, fast=5"),
    ({"A": [1, 2, 3, 4, 5]}, None,
     r"'A' \(Float64 of shape \[2, 3\]\): got a flat list of 5; expected 6 \(row-major\)"),
    ({"A": [[1, 2], [3, 4], [5, 6]]}, None,
     r"'A' \(Float64 of shape \[2, 3\]\): a list of 3 where 2 are needed"),
    ({"A": [[1, 2, 3], [4, 5]]}, None, r"'A' .*: at \[2\] a list of 2 where 3 are needed"),
    ({"A": [[1, 2, 3], [4, 5, [6]]]}, None, r"'A' .*: element \[2, 3\] is a list; the nesting"),
    ({"A": [[1, 2, 3], [4, True, 6]]}, None,
     r"'A' .*: element \[2, 2\] \(1-based\): got true \(a boolean\); expected a number"),
    ({"A": [1, 2, "x", 4, 5, 6]}, None, r"'A' .*: element 3 of the flat list: got 'x'"),
    ({"A": 1.0}, None, r"'A' .*: got 1\.0 \(a float\); expected a list of 6 \(flat, row-major\)"),
    ({"blob": "00"}, None, r"parameter 'blob' \(Binary\): a Binary cannot be set"),
    ({"nope": 1.0}, None, r"unknown parameter 'nope'; the FMU's parameters are: A, J, J_pos"),
    ({"x": 1.0}, None, r"variable 'x' is not a parameter \(causality 'local'\)"),
    ({"u": 1.0}, None, r"variable 'u' is not a parameter \(causality 'input'\)"),
    ({"J2": 1.0}, None, r"variable 'J2' is a calculated parameter: the FMU computes it"),
    ({"n": 3}, None, r"variable 'n' is a structural parameter, settable only in configuration "
                     r"mode: set it under structural_parameters"),
    ({}, {"J": 1.0}, r"variable 'J' is a parameter, not a structural parameter"),
    ({}, {"n": -1}, r"structural parameter 'n' \(UInt64\): -1 does not fit a UInt64"),
]


@pytest.mark.parametrize(("parameters", "structural", "pattern"), WRONG,
                         ids=[re.sub(r"\W+", "_", repr(w[:2]))[:40] for w in WRONG])
def test_every_mismatch_is_one_line(fmi3: Path, parameters: dict[str, Any],
                                    structural: dict[str, Any] | None, pattern: str) -> None:
    assert re.search(pattern, _refusal(fmi3, parameters, structural))


def test_fmi2_mismatches(fmi2: Path) -> None:
    assert re.search(r"'k' \(Integer\): 2147483648 does not fit a Integer",
                     _refusal(fmi2, {"k": 2**31}))
    assert re.search(r"'gear' \(Enumeration \(low=1, high=2\)\): got 'neutral'",
                     _refusal(fmi2, {"gear": "neutral"}))
    assert re.search(r"'J' \(Real\): got true", _refusal(fmi2, {"J": True}))
    assert "FMI 2.0 has no structural parameters" in _refusal(fmi2, {}, {"J": 1.0})
