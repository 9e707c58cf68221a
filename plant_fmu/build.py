"""Compile the plant models in plant_fmu/src into FMI 2.0 and 3.0 co-simulation FMUs.

``python -m plant_fmu.build [--force] [OUT_DIR]`` builds everything and prints the paths.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from plant_fmu.external.build import BuildError  # one error for both kinds of build
from plant_fmu.model_description import (
    fmi2_model_description,
    fmi3_build_description,
    fmi3_model_description,
)
from plant_fmu.variables import ALL_PLANTS, ARRAY_TEST, SYSTEM_PARTS, ModelSpec

SRC_DIR = Path(__file__).resolve().parent / "src"
# where the shipped scenarios look (../build/fmus from scenarios/), whatever the current folder
CHECKOUT_FMUS = Path(__file__).resolve().parents[1] / "build" / "fmus"
INCLUDE_DIR = SRC_DIR / "include"
_PLATFORM_DIR = {2: "linux64", 3: "x86_64-linux"}

# -O2 but no -ffast-math, and no FMA contraction: results must be bit-identical
# across builds and between the FMI 2 and FMI 3 packaging of the same model.
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-Wall")




def _compiler() -> str:
    for candidate in (os.environ.get("CC"), "cc", "gcc"):
        if candidate and shutil.which(candidate):
            return candidate
    raise BuildError("no C compiler found (tried $CC, cc, gcc)")


def _headers(version: int) -> list[Path]:
    return sorted(INCLUDE_DIR.glob(f"fmi{version}*.h"))


def _sources(spec: ModelSpec, version: int) -> list[Path]:
    """Every file shipped in the FMU's sources/ folder."""
    names = [spec.main_source, *spec.extra_sources, f"fmi{version}_wrapper.c", "model.h"]
    return [SRC_DIR / n for n in names] + _headers(version)


def _inputs(spec: ModelSpec, version: int) -> list[Path]:
    """Everything whose change must trigger a rebuild (sources and the XML generators)."""
    here = Path(__file__).resolve().parent
    generators = [here / "build.py", here / "variables.py", here / "model_description.py"]
    return _sources(spec, version) + generators


def _up_to_date(fmu: Path, inputs: list[Path]) -> bool:
    if not fmu.is_file():
        return False
    built = fmu.stat().st_mtime
    return all(p.stat().st_mtime < built for p in inputs)


def _compile(spec: ModelSpec, version: int, library: Path) -> None:
    cmd = [_compiler(), *CFLAGS, f"-I{INCLUDE_DIR}", f"-I{SRC_DIR}", "-o", str(library),
           str(SRC_DIR / spec.main_source), str(SRC_DIR / f"fmi{version}_wrapper.c"), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"compiling {spec.name} (FMI {version}) failed:\n"
                         f"{' '.join(cmd)}\n{result.stderr}")


def build_fmu(spec: ModelSpec, version: int, out_dir: Path, force: bool = False) -> Path:
    """Build one FMU as ``out_dir/fmi<version>/<name>.fmu``; returns its path."""
    fmu = Path(out_dir) / f"fmi{version}" / f"{spec.name}.fmu"
    if not force and _up_to_date(fmu, _inputs(spec, version)):
        return fmu
    fmu.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="plant_fmu_build_") as tmp:
        library = Path(tmp) / f"{spec.name}.so"
        _compile(spec, version, library)
        if version == 2:
            xml = fmi2_model_description(spec)
        else:
            xml = fmi3_model_description(spec)
        # Write next to the target and rename: concurrent test runs never see half a zip.
        partial = fmu.with_name(f".{fmu.name}.{os.getpid()}.partial")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            zf.write(library, f"binaries/{_PLATFORM_DIR[version]}/{spec.name}.so")
            for src in _sources(spec, version):
                zf.write(src, f"sources/{src.name}")
            if version == 3:
                zf.writestr("sources/buildDescription.xml", fmi3_build_description(spec))
        os.replace(partial, fmu)
    return fmu


def build_all(out_dir: Path = CHECKOUT_FMUS, force: bool = False, external: bool = True) -> list[Path]:
    """Build Pendulum, FrictionPendulum, PendulumME and Gear for FMI 2.0 and 3.0 (and, into the
    checkout, the geared arm's SSP), and (``external``) the plants of plant_fmu/external with
    their own generators; returns the paths."""
    from plant_fmu.external.build import build_external

    built = [build_fmu(spec, version, out_dir, force)
             for spec in ALL_PLANTS + SYSTEM_PARTS for version in spec.fmi_versions]
    if Path(out_dir).resolve() == CHECKOUT_FMUS.resolve():
        built.append(build_geared_arm_ssp())
    return built + (build_external(out_dir, force) if external else [])


def build_geared_arm_ssp() -> Path:
    """build/ssp/GearedArm.ssp: scenarios/ssp/GearedArm.ssd packed with its FMUs and its
    parameter set, an SSP that stands alone (its FMUs are this checkout's, built above)."""
    from plant_fmu.ssp.pack import pack_ssp

    ssd = CHECKOUT_FMUS.parents[1] / "scenarios" / "ssp" / "GearedArm.ssd"
    return pack_ssp(ssd, CHECKOUT_FMUS.parent / "ssp" / "GearedArm.ssp")


def build_array_test_fmu(out_dir: Path, force: bool = False) -> Path:
    """Build the FMI 3.0 ArrayTest FMU (array variables, a structural parameter, an Int32)."""
    return build_fmu(ARRAY_TEST, 3, out_dir, force)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plant_fmu.build", description=__doc__)
    parser.add_argument("out_dir", nargs="?", type=Path, default=CHECKOUT_FMUS)
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    args = parser.parse_args(argv)
    try:
        paths = build_all(args.out_dir, force=args.force)
    except BuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for path in paths:
        print(Path(path).absolute())
    return 0


if __name__ == "__main__":
    sys.exit(main())
