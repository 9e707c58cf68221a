"""The README's controller example (its tutorial, step 5; docs/CONTROLLERS.md prints the same),
exactly as printed, runs and tracks the leader."""

from __future__ import annotations

import re
from pathlib import Path

from tests.helpers.cosim import REPO, cosim, summary


def readme_example(page: str = "README.md") -> tuple[str, str]:
    """The Python and TOML blocks that follow the example marker of a page."""
    text = (REPO / page).read_text()
    section = text.split("<!-- the example of tests/system/test_readme_controller.py -->", 1)[1]
    python, toml = re.findall(r"```(?:python|toml)\n(.*?)```", section, flags=re.S)[:2]
    return python, toml


def test_the_controllers_guide_prints_the_readmes_example() -> None:
    # the README's tutorial and docs/CONTROLLERS.md both print it: the guide's copy is this one
    assert readme_example("docs/CONTROLLERS.md") == readme_example()


def test_the_readme_controller_example_runs_as_written(tmp_path: Path, fmus: Path) -> None:
    python, toml = readme_example()
    assert len(python.strip().splitlines()) == 10  # the ten lines the README promises
    (tmp_path / "pd.py").write_text(python)
    (tmp_path / "pd.toml").write_text(toml)
    cosim("reference", str(tmp_path / "pd.toml"), "--duration", "10", "--out", str(tmp_path / "ref"))
    result = summary(tmp_path / "ref")
    assert result["error"] is None and result["steady_state"] is True
    # over the last 5 s of 10, on the default arms; gravity is left to the error, which stays
    assert 0.0 < result["last_5s"]["max_abs_q_error"] < 0.05
    assert result["last_5s"]["rms_f_error"] is None  # no NN: no f_hat in its trace
