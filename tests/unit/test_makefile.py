"""What `make run` and `make test` install (`make -n` in a copy of the checkout's Makefile,
with no .venv: the commands each would run from a clean clone)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _planned(tmp_path: Path, target: str) -> str:
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy(REPO / name, tmp_path / name)
    # as a top-level make: under `make test` the inherited MAKELEVEL and MAKEFLAGS would add
    # "Entering/Leaving directory" lines and pass on the outer make's flags
    env = {k: v for k, v in os.environ.items() if k not in ("MAKELEVEL", "MAKEFLAGS", "MFLAGS")}
    return subprocess.run(["make", "--no-print-directory", "-n", target], cwd=tmp_path, env=env,
                          capture_output=True, text=True, check=True).stdout


def test_make_run_installs_what_running_needs_not_the_test_extras(tmp_path: Path) -> None:
    planned = _planned(tmp_path, "run")
    assert "pip install --quiet -e '.[plot,live,mesh]'" in planned
    assert "[test]" not in planned and "build-fmu --own" in planned
    assert "cosim run default" in planned.splitlines()[-1]


def test_make_test_adds_the_test_extras_and_every_fmu(tmp_path: Path) -> None:
    planned = _planned(tmp_path, "test")
    assert "pip install --quiet -e '.[test]'" in planned
    assert any(line.endswith("cosim build-fmu") for line in planned.splitlines())  # the external ones too
