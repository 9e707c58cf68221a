"""A team with an SSP plant (scenarios/geared.toml: follower 2's arm is a gear and a link, two
FMUs), run as a user runs it: distributed equals reference bit for bit, and both equal the
team whose follower 2 is one FMU of the same arm; parameter sets from SSV files; bad systems
refused by `cosim validate` in one line with exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from orchestrator.cli import main
from tests.helpers.cosim import REPO, cosim, make_trace

pytestmark = pytest.mark.usefixtures("fmus")

SSV = """<ssv:ParameterSet version="1.0" name="{name}"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"><ssv:Parameters>
{parameters}
</ssv:Parameters></ssv:ParameterSet>"""


def _ssv(path: Path, name: str, **values: float) -> Path:
    rows = "\n".join(f'<ssv:Parameter name="{k.replace("__", ".")}"><ssv:Real value="{v!r}"/>'
                     f"</ssv:Parameter>" for k, v in values.items())
    path.write_text(SSV.format(name=name, parameters=rows))
    return path


def test_geared_team_distributed_equals_reference_and_the_one_fmu_team(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = make_trace(tmp_path / "run", "run", "geared", "--duration", "0.5")
    reference = make_trace(tmp_path / "ref", "reference", "geared", "--duration", "0.5")
    one_fmu = make_trace(tmp_path / "one", "reference", "default", "--duration", "0.5")
    capsys.readouterr()
    assert main(["diff", str(run), str(reference)]) == 0
    assert "identical" in capsys.readouterr().out
    # the same team with follower 2 one FMU of the same arm: every message equal; only the
    # plant's configuration differs
    assert main(["diff", str(reference), str(one_fmu)]) == 0
    out = capsys.readouterr().out
    assert "identical" in out and "plants.2.fmu" in out


def test_a_parameter_set_on_the_command_line_wins_and_validate_prints_it(tmp_path: Path) -> None:
    heavy = _ssv(tmp_path / "heavy.ssv", "heavy", J=2.5, m=1.5)
    done = cosim("validate", "default", "--parameters", f"1={heavy}", "--print")
    printed = done.stdout.split("[plants.1.parameters]")[1].split("[")[0]
    assert "J = 2.5" in printed and "m = 1.5" in printed and "damping = 0.5" in printed
    # an SSP plant: hierarchical names; one its FMUs lack is a warning that names it
    geared = _ssv(tmp_path / "geared.ssv", "g", link__J=1.7, link__jay=1.0)
    done = cosim("validate", "geared", "--parameters", f"2={geared}", "--print")
    assert "no such parameter in the system's FMUs (ignored): link.jay" in done.stderr
    assert '"link.J" = 1.7' in done.stdout
    # a scenario file names a set too, relative to its folder; the file's own parameters
    # lie above it (default.toml writes J for follower 1, not g)
    _ssv(tmp_path / "heavy.ssv", "heavy", J=2.5, g=9.0)
    scenario = tmp_path / "mine.toml"
    scenario.write_text(f'extends = "{REPO / "scenarios" / "default.toml"}"\n'
                        '[plants.1]\nparameter_set = "heavy.ssv"\n')
    done = cosim("validate", str(scenario), "--print")
    printed = done.stdout.split("[plants.1.parameters]")[1].split("[")[0]
    assert "J = 1.0" in printed and "g = 9.0" in printed


def test_fmu_info_of_an_ssp_proposes_the_map() -> None:
    done = cosim("fmu", "info", "build/ssp/GearedArm.ssp", "--json")
    info = json.loads(done.stdout)
    assert info["proposed_map"] == {"torque": "u", "position": "q", "velocity": "qd",
                                    "truth": "f"}
    assert info["stepping_order"] == ["gear", "link"]
    assert {"from": "link.f", "to": "f", "factor": 0.5, "offset": 0.0} in info["connections"]
    assert {p["name"] for p in info["parameters"]} >= {"gear.ratio", "link.J"}


def _bad_ssd(folder: Path, connection: str) -> Path:
    text = (REPO / "scenarios" / "ssp" / "GearedArm.ssd").read_text()
    text = text.replace("../../build", str(REPO / "build")).replace('source="arm.ssv"', 'source="'
                        + str(REPO / "scenarios" / "ssp" / "arm.ssv") + '"')
    bad = folder / "bad.ssd"
    bad.write_text(text.replace("<ssd:Connections>", "<ssd:Connections>" + connection))
    return bad


@pytest.mark.parametrize(("name", "connection", "expected"), [
    ("missing connector", '<ssd:Connection startElement="gear" startConnector="torque" '
                          'endElement="link" endConnector="u"/>',
     "component 'gear' declares no connector 'torque'"),
    ("two drivers", '<ssd:Connection startElement="link" startConnector="q" endElement="link" '
                    'endConnector="u"/>', "link.u is already driven by"),
])
def test_validate_refuses_a_bad_system_in_one_line(tmp_path: Path, name: str, connection: str,
                                                   expected: str) -> None:
    bad = _bad_ssd(tmp_path, connection)
    done = cosim("validate", "geared", "--set", f"plants.2.fmu={json.dumps(str(bad))}", check=False)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "plants.2" in lines[0], done.stderr


def test_validate_refuses_a_zip_bomb_ssp(tmp_path: Path) -> None:
    """A member that declares more than an archive may unpack to: refused before unpacking."""
    import zipfile

    bomb = tmp_path / "bomb.ssp"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd", "<x/>")
        with archive.open("resources/zeros.bin", "w", force_zip64=True) as member:
            block = bytes(1 << 20)
            for _ in range(260):
                member.write(block)
    assert bomb.stat().st_size < 2 << 20
    done = cosim("validate", "geared", "--set", f"plants.2.fmu={json.dumps(str(bomb))}", check=False)
    assert done.returncode == 2 and "a zip bomb?" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
