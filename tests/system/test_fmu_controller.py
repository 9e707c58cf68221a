"""A controller given as an FMU (docs/PROTOCOL.md §C4): built here by pythonfmu and pythonfmu3,
it reproduces ren-beard bit for bit, in the reference and in a distributed run."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.helpers.cosim import REPO, cosim, plant_states, summary
from tests.system.test_protocols import controls, refused

SOURCES = REPO / "tests" / "helpers" / "controller_fmus"
GAINS = {"k": 600.0, "gamma": 0.2}  # not the FMUs' own defaults: the parameters are set
RB_GAINS = ["--set", f"control.consensus_gain={GAINS['k']}",
            "--set", f"control.consensus_gamma={GAINS['gamma']}"]
MAP = "[control.fmu.map]\n"
LOSSY = ["--set", "links.default.p=0.2", "--set", "links.default.delay=2"]


@pytest.fixture(scope="module")
def controller_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The two controller FMUs, each exported by its own generator into a folder of its own."""
    from pythonfmu.builder import FmuBuilder as Fmi2Builder
    from pythonfmu3.builder import FmuBuilder as Fmi3Builder

    out = tmp_path_factory.mktemp("controller_fmus")
    built = {}
    for version, builder, name in ((2, Fmi2Builder, "PyRenBeard"), (3, Fmi3Builder, "PyRenBeard3")):
        folder = out / f"fmi{version}"
        folder.mkdir()
        built[f"fmi{version}"] = Path(builder.build_FMU(SOURCES / f"{name}.py", dest=folder))
    return built


def fmu_scenario(folder: Path, fmu: Path, extra: str = "") -> Path:
    """A scenario next to a copy of the FMU, naming it by a relative path."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(fmu, folder / fmu.name)
    scenario = folder / "fmu.toml"
    scenario.write_text(f'name = "fmu"\nextends = "default"\n[control]\nprotocol = "fmu"\n'
                        f'[control.fmu]\npath = "{fmu.name}"\n'
                        f'parameters = {{ k = {GAINS["k"]}, gamma = {GAINS["gamma"]} }}\n{extra}')
    return scenario


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_a_controller_fmu_reproduces_ren_beard_bit_for_bit(
        tmp_path: Path, fmus: Path, controller_fmus: dict[str, Path], version: str) -> None:
    scenario = fmu_scenario(tmp_path / "scenario", controller_fmus[version])
    args = ["--duration", "0.5", *LOSSY]
    cosim("reference", str(scenario), *args, "--out", str(tmp_path / "fmu"))
    cosim("reference", "default", *args, "--set", "control.protocol=ren-beard", *RB_GAINS,
          "--out", str(tmp_path / "rb"))
    fmu_trace, rb_trace = tmp_path / "fmu" / "trace.mcap", tmp_path / "rb" / "trace.mcap"
    assert len(plant_states(fmu_trace)) == 5 * 500
    assert plant_states(fmu_trace) == plant_states(rb_trace)
    fmu_controls = controls(fmu_trace)
    assert fmu_controls == controls(rb_trace)  # u, e1, e2 and the link decisions
    assert max(abs(m["u"]) for m in fmu_controls.values()) > 1.0  # the FMU did drive the arms


def test_a_distributed_run_with_a_controller_fmu_equals_its_reference(
        tmp_path: Path, fmus: Path, controller_fmus: dict[str, Path]) -> None:
    scenario = fmu_scenario(tmp_path / "scenario", controller_fmus["fmi2"])
    args = ["--duration", "0.5", *LOSSY]
    cosim("reference", str(scenario), *args, "--out", str(tmp_path / "ref"))
    run = cosim("run", str(scenario), *args, "--out", str(tmp_path / "run"))
    assert "Traceback" not in run.stderr
    assert plant_states(tmp_path / "run" / "trace.mcap") == plant_states(tmp_path / "ref" / "trace.mcap")
    assert controls(tmp_path / "run" / "trace.mcap") == controls(tmp_path / "ref" / "trace.mcap")
    assert summary(tmp_path / "run")["recording"]["complete"] is True


def test_a_bad_controller_fmu_is_refused_in_one_line_before_anything_starts(
        tmp_path: Path, fmus: Path, controller_fmus: dict[str, Path]) -> None:
    fmu = controller_fmus["fmi2"]
    no_path = tmp_path / "a" / "s.toml"
    no_path.parent.mkdir()
    no_path.write_text('[control]\nprotocol = "fmu"\n')
    assert "needs control.fmu.path" in refused("reference", str(no_path), out=tmp_path / "a" / "out")
    missing = fmu_scenario(tmp_path / "b", fmu)
    (tmp_path / "b" / fmu.name).unlink()
    assert "no such regular file" in refused("run", str(missing), out=tmp_path / "b" / "out")
    wrong_name = fmu_scenario(tmp_path / "c", fmu, MAP + 'e1 = "e1"\ne2 = "e2"\ntorque = "tau"\n')
    assert "'tau' is not a variable" in refused("reference", str(wrong_name), out=tmp_path / "c" / "out")
    output_as_input = fmu_scenario(tmp_path / "d", fmu, MAP + 'e1 = "u"\ne2 = "e2"\ntorque = "u"\n')
    line = refused("reference", str(output_as_input), out=tmp_path / "d" / "out")
    assert "e1: u must be a real input" in line
    plant = fmu_scenario(tmp_path / "e", fmus / "fmi2" / "Pendulum.fmu")  # a plant, not a controller
    assert "is not a variable of Pendulum.fmu" in refused("reference", str(plant), out=tmp_path / "e" / "out")
    not_fmu = fmu_scenario(tmp_path / "f", fmu)
    (tmp_path / "f" / fmu.name).write_bytes(b"not a zip")
    assert "not an FMU" in refused("reference", str(not_fmu), out=tmp_path / "f" / "out")


def test_a_controller_fmu_that_raises_ends_with_its_line_not_a_segfault(
        tmp_path: Path, fmus: Path) -> None:
    """Issue 34.9: after the right line, `reference` died of a segfault at exit (rc 139): the
    instance was terminated and freed after fmi2Fatal, which FMI forbids."""
    from pythonfmu.builder import FmuBuilder

    source = (SOURCES / "PyRenBeard.py").read_text().replace("class PyRenBeard(", "class PyRaises(")
    source = source.replace("    def do_step(self, current_time, step_size):\n",
                            "    def do_step(self, current_time, step_size):\n"
                            "        if current_time >= 0.005:\n"
                            "            raise RuntimeError('controller broke')\n")
    (tmp_path / "PyRaises.py").write_text(source)
    fmu = Path(FmuBuilder.build_FMU(tmp_path / "PyRaises.py", dest=tmp_path))
    done = cosim("reference", str(fmu_scenario(tmp_path / "s", fmu)), "--duration", "0.05",
                 "--out", str(tmp_path / "out"), check=False)
    assert done.returncode == 1, (done.returncode, done.stderr)
    assert done.stderr.strip().splitlines()[-1].startswith(  # then the file:line and the log
        "cosim reference: agent 1: protocol fmu failed at step 5 (t = 0.005 s): FMICallException: "
        "fmi2DoStep failed with status 4 (fatal).")
