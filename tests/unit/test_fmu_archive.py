"""plant_fmu.archive: hostile FMU archives refused before anything is unpacked, and each FMU
unpacked once per process however many plants use it."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest

from plant_fmu import archive
from plant_fmu.adapter import FMUError, PlantFMU, check_fmu
from tests.helpers.fmus import MAPPING, fmu_path

REPO = Path(__file__).resolve().parents[2]


def copy_with(tmp_path: Path, name: str, add: Callable[[zipfile.ZipFile], None]) -> Path:
    """A copy of the real FMI 2 Pendulum with something added: valid in every other way."""
    out = tmp_path / f"{name}.fmu"
    with zipfile.ZipFile(fmu_path("Pendulum", 2)) as source, \
            zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as target:
        for info in source.infolist():
            target.writestr(info, source.read(info))
        add(target)
    return out


def member(name: str, data: bytes = b"x") -> Callable[[zipfile.ZipFile], None]:
    return lambda zf: zf.writestr(name, data)


def symlink_member(zf: zipfile.ZipFile) -> None:
    info = zipfile.ZipInfo("resources/passwd")
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    zf.writestr(info, "/etc/passwd")


def zeros(size: int) -> Callable[[zipfile.ZipFile], None]:
    def add(zf: zipfile.ZipFile) -> None:
        info = zipfile.ZipInfo("resources/zeros.bin")
        info.compress_type = zipfile.ZIP_DEFLATED
        block = bytes(1 << 20)
        with zf.open(info, "w", force_zip64=True) as out:
            for _ in range(size // len(block)):
                out.write(block)
    return add


@pytest.mark.parametrize(("name", "add", "reason"), [
    ("backslash", member("..\\..\\tmp\\evil.txt"), "has a backslash"),
    ("dotdot", member("../x"), "climbs out of the folder"),
    ("dotdot_inside", member("resources/../../x"), "climbs out of the folder"),
    ("absolute", member("/tmp/evil.txt"), "is an absolute path"),
    ("drive", member("C:evil.txt"), "names a drive"),
    ("symlink", symlink_member, "is a symbolic link"),
])
def test_a_member_that_would_land_outside_is_refused(tmp_path: Path, name: str, add: Callable,
                                                     reason: str) -> None:
    fmu = copy_with(tmp_path, name, add)
    with pytest.raises(FMUError, match=reason):
        check_fmu(fmu, MAPPING)
    with pytest.raises(FMUError, match=reason):  # and by the plant itself, before unpacking
        PlantFMU(fmu, MAPPING)


def test_an_fmu_that_unpacks_past_the_cap_is_refused(tmp_path: Path) -> None:
    bomb = copy_with(tmp_path, "bomb", zeros(archive.MAX_UNPACKED_BYTES + (16 << 20)))
    assert bomb.stat().st_size < 2 << 20  # a small archive ...
    with pytest.raises(FMUError, match=r"unpacks to 272 MiB, more than the 256 MiB"):
        check_fmu(bomb, MAPPING)  # ... refused from the sizes it declares, nothing unpacked


def test_too_many_members_are_refused(tmp_path: Path) -> None:
    def many(zf: zipfile.ZipFile) -> None:
        for i in range(archive.MAX_MEMBERS):
            zf.writestr(f"resources/{i}", b"")
    with pytest.raises(FMUError, match="more than the 10000 an FMU may hold"):
        check_fmu(copy_with(tmp_path, "many", many), MAPPING)


def test_a_fifo_or_a_device_as_the_fmu_is_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.fmu"
    os.mkfifo(fifo)
    with pytest.raises(FMUError, match="is a FIFO"):
        check_fmu(fifo, MAPPING)
    with pytest.raises(FMUError, match="is a character device"):
        check_fmu(Path("/dev/zero"), MAPPING)


def test_plants_of_one_process_share_one_unpacked_copy(tmp_path: Path) -> None:
    fmu = tmp_path / "Pendulum.fmu"
    shutil.copy(fmu_path("Pendulum", 3), fmu)
    before = archive.unpacked_count()
    first, second = PlantFMU(fmu, MAPPING), PlantFMU(fmu, MAPPING)
    try:
        assert archive.unpacked_count() == before + 1
        a, b = Path(first._unzip_dir), Path(second._unzip_dir)
        assert a != b
        description = (a / "modelDescription.xml").resolve()
        assert description == (b / "modelDescription.xml").resolve()  # one unpacked copy
        library = next((a / "binaries").rglob("*.so"))
        twin = b / library.relative_to(a)
        assert os.stat(library).st_ino != os.stat(twin).st_ino  # a library of its own each
        # and so an instance of its own each: stepping one leaves the other where it was
        moved = [first.do_step(1.0, 1e-3) for _ in range(10)][-1]
        assert second.outputs() != moved and second.do_step(1.0, 1e-3) == first_step(fmu)
    finally:
        first.close()
        second.close()
    assert not a.exists() and not b.exists()
    assert description.exists()  # the unpacked copy stays for the process's next plant
    shutil.copy(fmu_path("Pendulum", 2), fmu)  # other bytes at the same path: unpacked anew
    with PlantFMU(fmu, MAPPING):
        assert archive.unpacked_count() == before + 2


def first_step(fmu: Path) -> object:
    with PlantFMU(fmu, MAPPING) as plant:
        return plant.do_step(1.0, 1e-3)


def test_the_unpacked_copies_are_removed_at_exit(tmp_path: Path) -> None:
    script = ("from plant_fmu.adapter import PlantFMU; from plant_fmu import archive\n"
              f"p = PlantFMU({str(fmu_path('Pendulum', 2))!r}, {MAPPING!r})\n"
              "print(archive._root())\n")
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                          timeout=120, check=True)
    root = Path(done.stdout.strip())
    assert root.name.startswith("plant_fmu_") and not root.exists()
