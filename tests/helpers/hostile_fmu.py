"""The hostile plant FMU: Pendulum (FMI 2) with tests/helpers/hostile_arm.c as its binary, so
its doStep hangs, sleeps, exits, segfaults or aborts at the step COSIM_TEST_FMU_MISCHIEF says."""

from __future__ import annotations

import subprocess
import zipfile
from pathlib import Path

from plant_fmu.build import CFLAGS, INCLUDE_DIR, SRC_DIR, _compiler

HERE = Path(__file__).resolve().parent
MISCHIEF = "COSIM_TEST_FMU_MISCHIEF"


def build_hostile_fmu(pendulum: Path, out: Path) -> Path:
    """A copy of ``pendulum`` (FMI 2 Pendulum.fmu) whose binary misbehaves on request."""
    library = out / "Pendulum.so"
    subprocess.run([_compiler(), *CFLAGS, f"-I{INCLUDE_DIR}", f"-I{SRC_DIR}", "-o", str(library),
                    str(HERE / "hostile_arm.c"), str(SRC_DIR / "fmi2_wrapper.c"), "-lm"],
                   check=True, capture_output=True)
    fmu = out / "HostilePendulum.fmu"
    with zipfile.ZipFile(pendulum) as source, zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as target:
        for item in source.infolist():
            if item.filename.startswith("binaries/"):
                continue
            target.writestr(item, source.read(item.filename))
        target.write(library, "binaries/linux64/Pendulum.so")
    library.unlink()
    return fmu


__all__ = ["MISCHIEF", "build_hostile_fmu"]
