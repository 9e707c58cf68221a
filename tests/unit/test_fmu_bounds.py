"""What cosim reads of an FMU and allocates for it is bounded (issue 31.23, 34.9): a
description that declares too much is refused in one line before anything is allocated."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import pytest

from plant_fmu.adapter import FMUError, check_fmu
from tests.helpers.cosim import cosim
from tests.helpers.fmus import MAPPING, fmu_path

REPO = Path(__file__).resolve().parents[2]


def _rewritten(src: Path, dst: Path, edit: object) -> Path:
    """SRC with its modelDescription.xml passed through EDIT (a str -> str function)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for name in zin.namelist():
            data = zin.read(name)
            if name == "modelDescription.xml":
                data = edit(data.decode()).encode()  # type: ignore[operator]
            zout.writestr(name, data)
    return dst


def _event_indicators(tmp_path: Path, count: int) -> Path:
    return _rewritten(fmu_path("PendulumME", 2), tmp_path / "indicators.fmu",
                      lambda xml: xml.replace('numberOfEventIndicators="0"',
                                              f'numberOfEventIndicators="{count}"'))


def test_a_model_exchange_fmu_declaring_a_billion_event_indicators_is_refused(
        tmp_path: Path, fmus: Path) -> None:
    with pytest.raises(FMUError, match=r"declares 1000000000 event indicators, more than the 10,000"):
        check_fmu(_event_indicators(tmp_path, 10**9), MAPPING)


def test_an_array_of_four_hundred_million_elements_is_refused(tmp_path: Path, fmus: Path) -> None:
    def huge_output(xml: str) -> str:
        return re.sub(r'(name="y"[^>]*>\s*)<Dimension start="2"/>', r'\1<Dimension start="400000000"/>',
                      xml)

    fmu = _rewritten(fmus / "pythonfmu3" / "PyStateSpace.fmu", tmp_path / "big.fmu", huge_output)
    with pytest.raises(FMUError, match=r"'y' has shape \(400000000,\): more than the 1,000,000"):
        check_fmu(fmu, {"torque": "u", "position": "y[1]", "velocity": "y[2]"})


def test_a_description_past_the_cap_is_refused_before_it_is_parsed(tmp_path: Path, fmus: Path) -> None:
    padding = "<!--" + "x" * (9 * 2**20) + "-->"
    fmu = _rewritten(fmu_path("Pendulum", 2), tmp_path / "padded.fmu",
                     lambda xml: xml.replace("<ModelVariables>", padding + "<ModelVariables>"))
    with pytest.raises(FMUError, match=r"modelDescription.xml is 9 MiB, more than the 8 MiB"):
        check_fmu(fmu, MAPPING)


def test_a_value_reference_beyond_32_bits_is_refused_not_truncated(tmp_path: Path, fmus: Path) -> None:
    fmu = _rewritten(fmu_path("Pendulum", 2), tmp_path / "wide.fmu",
                     lambda xml: re.sub(r'(name="q" valueReference=)"\d+"', r'\1"4294967297"', xml))
    with pytest.raises(FMUError, match=r"'q' has value reference 4294967297, outside 0\.\.4294967295"):
        check_fmu(fmu, MAPPING)


def test_validate_says_so_in_one_line(tmp_path: Path, fmus: Path) -> None:
    fmu = _event_indicators(tmp_path, 10**9)
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'extends = "{REPO / "scenarios" / "default.toml"}"\n'
                        f'[plants.default]\nfmu = "{fmu}"\n')
    done = cosim("validate", str(scenario), check=False)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "event indicators" in done.stderr
