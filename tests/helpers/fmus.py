"""Shared fixtures of the FMU tests (tests/unit/test_fmu_*.py).

The FMUs are built once per test process into a private temporary directory,
so tests never race with ``build/fmus`` or with each other's modules.
"""

from __future__ import annotations

import atexit
import functools
import re
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_fmu.build import build_all, build_array_test_fmu

MAPPING = {"torque": "u", "position": "q", "velocity": "qd", "truth": "f"}
DEFAULTS = {"J": 1.0, "damping": 0.5, "m": 1.0, "l": 1.0, "g": 9.81}
FRICTION_DEFAULTS = {**DEFAULTS, "coulomb": 0.3, "stribeck": 0.2, "v_stribeck": 0.1,
                     "v_smooth": 0.01}


@functools.cache
def built_fmu_dir() -> Path:
    out = Path(tempfile.mkdtemp(prefix="test_fmu_"))
    atexit.register(shutil.rmtree, out, True)
    build_all(out)
    build_array_test_fmu(out)
    return out


@pytest.fixture(scope="session")
def fmu_dir() -> Path:
    return built_fmu_dir()


def fmu_path(name: str, version: int) -> Path:
    return built_fmu_dir() / f"fmi{version}" / f"{name}.fmu"


def nonlinearity(q: float, qd: float, p: dict[str, float]) -> float:
    """f(q, qd) of the C models, written independently for the reference solution."""
    friction = p["damping"] * qd
    if "coulomb" in p:
        friction += (p["coulomb"] + p["stribeck"] * np.exp(-(qd / p["v_stribeck"]) ** 2)) \
            * np.tanh(qd / p["v_smooth"])
    return -friction - p["m"] * p["g"] * p["l"] * np.sin(q)


def reference(p: dict[str, float], u: float, q0: float, qd0: float, t_end: float = 5.0,
              h: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """solve_ivp DOP853 (rtol = atol = 1e-12) at the communication points k*h."""
    n = round(t_end / h)
    t_eval = np.arange(n + 1) * h

    def rhs(_t: float, x: np.ndarray) -> list[float]:
        return [x[1], (u + nonlinearity(x[0], x[1], p)) / p["J"]]

    sol = solve_ivp(rhs, (0.0, t_eval[-1]), [q0, qd0], method="DOP853", t_eval=t_eval,
                    rtol=1e-12, atol=1e-12)
    assert sol.success, sol.message
    return sol.y[0], sol.y[1]


def scheduled_only_copy(tmp_path: Path) -> Path:
    """The FMI 3.0 pendulum re-labelled as scheduled execution only (a plant `cosim` must refuse)."""
    src = fmu_path("Pendulum", 3)
    dst = tmp_path / "scheduled_only.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        xml = zin.read("modelDescription.xml").decode()
        xml = re.sub(r"<CoSimulation [^>]*/>", '<ScheduledExecution modelIdentifier="Pendulum"/>',
                     xml)
        zout.writestr("modelDescription.xml", xml)
    return dst


def foreign_platform_copy(tmp_path: Path, version: int = 2) -> Path:
    """The pendulum with its binary moved to another platform's folder (a Windows-only FMU)."""
    src = fmu_path("Pendulum", version)
    dst = tmp_path / f"windows_only_fmi{version}.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            target = re.sub(r"^binaries/[^/]+/Pendulum\.so$",
                            "binaries/win64/Pendulum.dll" if version == 2
                            else "binaries/x86_64-windows/Pendulum.dll", name)
            zout.writestr(target, zin.read(name))
    return dst
