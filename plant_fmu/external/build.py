"""Build the plants of plant_fmu/external with the independent generators that export them.

pythonfmu (FMI 2.0) and pythonfmu3 (FMI 3.0) package a Python class with their
own prebuilt C wrapper and model description: nothing of plant_fmu/build.py
is used, so these FMUs test the adapter against another tool's FMI
implementation.  ``python -m plant_fmu.external.build [OUT_DIR]``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


class BuildError(RuntimeError):
    """A generator is missing or failed."""
# script -> (generator package, FMU folder under OUT_DIR)
EXTERNAL = {"py_pendulum.py": ("pythonfmu", "pythonfmu"),
            "py_state_space.py": ("pythonfmu3", "pythonfmu3"),
            "py_arm_stop.py": ("pythonfmu3", "pythonfmu3")}
_NAMES = {"py_pendulum.py": "PyPendulum", "py_state_space.py": "PyStateSpace",
          "py_arm_stop.py": "PyArmStop"}


def external_fmu(out_dir: Path, script: str) -> Path:
    return Path(out_dir) / EXTERNAL[script][1] / f"{_NAMES[script]}.fmu"


def build_external(out_dir: Path = Path("build/fmus"), force: bool = False) -> list[Path]:
    """Build each external plant unless newer than its script; returns the FMU paths."""
    paths = []
    for script, (package, _folder) in EXTERNAL.items():
        fmu = external_fmu(out_dir, script)
        source = HERE / script
        if force or not fmu.is_file() or fmu.stat().st_mtime <= source.stat().st_mtime:
            try:
                if package == "pythonfmu":
                    from pythonfmu.builder import FmuBuilder
                else:
                    from pythonfmu3.builder import FmuBuilder
            except ImportError:
                raise BuildError(f"{package} is not installed, so {fmu.name} cannot be built "
                                 f"(pip install -e '.[test]')") from None
            fmu.parent.mkdir(parents=True, exist_ok=True)
            # Built aside and renamed: concurrent test runs never see half a zip.
            with tempfile.TemporaryDirectory(dir=fmu.parent, prefix=".build_") as tmp:
                built = FmuBuilder.build_FMU(source, dest=tmp)
                os.replace(built, fmu)
        paths.append(fmu)
    return paths


if __name__ == "__main__":
    for built in build_external(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("build/fmus")):
        print(built)
