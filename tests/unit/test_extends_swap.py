"""`extends` with a plant swapped for an FMU of other variables: the parent's parameters and
map of that plant go with its FMU (docs/RUNNING.md, the extends section)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from orchestrator.errors import ScenarioError
from orchestrator.scenario import load
from orchestrator.scenario.plants import check_plants

REPO = Path(__file__).resolve().parents[2]
PYPENDULUM = REPO / "build" / "fmus" / "pythonfmu" / "PyPendulum.fmu"
FRICTION = REPO / "build" / "fmus" / "fmi2" / "FrictionPendulum.fmu"
PY_MAP = ('map = { torque = "tau", position = { name = "phi", scale = 0.017453292519943295 }, '
          'velocity = { name = "omega", scale = 0.017453292519943295 } }\n')


def guide_swap() -> str:
    """docs/RUNNING.md's example of a plant swapped with extends, as written there."""
    text = (REPO / "docs" / "RUNNING.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    [block] = [b for b in blocks if b.startswith('extends = "default"') and "PyPendulum" in b]
    return block


def test_the_guides_swap_in_with_extends_validates(tmp_path: Path, fmus: Path) -> None:
    folder = tmp_path / "scenarios"  # the example's relative path is from a file in scenarios/
    folder.mkdir()
    (tmp_path / "build").symlink_to(REPO / "build")
    path = folder / "swap.toml"
    path.write_text(guide_swap())
    scenario = load(str(path))
    check_plants(scenario)  # the FMU accepts every parameter and the map: no q_start left
    swapped = scenario.plant(2)
    assert swapped.fmu.name == "PyPendulum.fmu"
    assert swapped.parameters == {"J": 0.8, "l": 0.4, "phi_start": -22.9}
    assert swapped.mapping["torque"] == "tau"
    kept = scenario.plant(1)  # the others keep the parent's FMU and parameters
    assert kept.fmu.name == "Pendulum.fmu" and kept.parameters["q_start"] == 0.5


def test_the_same_fmu_written_again_keeps_merging_key_by_key(tmp_path: Path) -> None:
    default_fmu = (REPO / "build" / "fmus" / "fmi2" / "Pendulum.fmu")
    path = tmp_path / "same.toml"
    path.write_text(f'extends = "default"\n[plants.2]\nfmu = "{default_fmu}"\nparameters = {{ J = 2.0 }}\n')
    parameters = load(str(path)).plant(2).parameters
    assert parameters["J"] == 2.0 and parameters["q_start"] == -0.4  # the parent's others stay


def test_a_new_default_fmu_drops_what_the_parent_wrote_for_the_old_one(tmp_path: Path, fmus: Path) -> None:
    path = tmp_path / "all.toml"
    path.write_text(f'extends = "default"\n[plants.default]\nfmu = "{PYPENDULUM}"\n{PY_MAP}')
    scenario = load(str(path))
    check_plants(scenario)
    assert all(scenario.plant(i).parameters == {} for i in scenario.followers)


def test_a_plant_that_names_its_own_fmu_keeps_it_when_the_default_changes(tmp_path: Path) -> None:
    base = tmp_path / "base.toml"
    base.write_text(f'extends = "default"\n[plants.3]\nfmu = "{FRICTION}"\n'
                    'parameters = { coulomb = 0.2 }\n')
    child = tmp_path / "child.toml"
    child.write_text(f'extends = "base.toml"\n[plants.default]\nfmu = "{PYPENDULUM}"\n{PY_MAP}')
    scenario = load(str(child))
    assert scenario.plant(3).fmu == FRICTION and scenario.plant(3).parameters == {"coulomb": 0.2}
    assert scenario.plant(1).parameters == {}


def test_without_the_swap_the_old_parameters_are_still_refused(tmp_path: Path, fmus: Path) -> None:
    """What the rule mends: a parent's parameter the new FMU does not have is named in one line
    when the file does not change the FMU but another key of it."""
    path = tmp_path / "bad.toml"
    path.write_text('extends = "default"\n[plants.2.parameters]\nphi_start = 1.0\n')
    with pytest.raises(ScenarioError, match="unknown parameter 'phi_start'"):
        check_plants(load(str(path)))
