"""An FMU's zip archive: checked before anything is unpacked, and unpacked once per process.

An FMU is a file a user names, so it may be hostile. `check_archive` refuses, in one line,
before anything starts: a file that is not regular or is over MAX_FMU_BYTES; a member whose
name would land outside the folder it is unpacked into (``../x``, ``/etc/x``, ``C:x``,
``..\\..\\tmp\\evil.txt``: the zip format's separator is ``/`` only) or that is a symbolic
link; more than MAX_MEMBERS members; members that unpack to more than MAX_UNPACKED_BYTES in
all (a 1 MB archive of zeros unpacks to 1 GiB). The sizes are the ones the archive
declares, and they bind: zipfile stops a member at its declared size and checks its CRC.

`instance_folder` unpacks an FMU the first time a process asks for it (keyed by its path
and the SHA-256 of its bytes, so an FMU rebuilt in place is unpacked anew) and gives each
plant instance a folder of its own in which everything is a link into that one unpacked
copy except ``binaries/``, which is copied: the dynamic loader loads one file once per
process, and an instance must keep the shared library's static state to itself, as it did
when every instance unpacked the whole FMU. The unpacked copies are removed at exit.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from plant_fmu.bounded_files import MIB, FileRefused, open_regular, size_text
from plant_fmu.errors import FMUError

MAX_FMU_BYTES = 256 * MIB  # the archive itself; the shipped FMUs are 28 KiB to 1 MiB
MAX_UNPACKED_BYTES = 256 * MIB  # all members, as they unpack
MAX_MEMBERS = 10_000  # the pythonfmu FMUs hold about 30
# modelDescription.xml, parsed whole in memory (about 60 µs and 2 KiB a variable): the
# shipped ones are 3 to 30 KiB; 8 MiB is some 100,000 variables
MAX_DESCRIPTION_BYTES = 8 * MIB
BINARIES = "binaries"


def open_fmu(path: Path) -> BinaryIO:
    """The FMU file opened, once shown a regular file of at most MAX_FMU_BYTES."""
    if not path.exists():
        raise FMUError(f"{path}: FMU file not found")
    try:
        return open_regular(path, MAX_FMU_BYTES)
    except FileRefused as exc:
        raise FMUError(f"{path}: {exc.reason} (an FMU is a zip archive)") from None


def _member_problem(info: zipfile.ZipInfo) -> str | None:
    """Why a member may not be unpacked, or None."""
    name = info.filename
    if "\\" in name:
        return "has a backslash (a zip archive's separator is '/'; Windows would read it as one)"
    if "\0" in name:
        return "has a NUL character"
    if name.startswith("/"):
        return "is an absolute path"
    if ":" in name:  # C:x, or a device; fmpy refuses these too
        return "names a drive or a device (':')"
    if ".." in PurePosixPath(name).parts:
        return "climbs out of the folder it is unpacked into (..)"
    if stat.S_ISLNK(info.external_attr >> 16):
        return "is a symbolic link"
    return None


def check_members(path: Path, archive: zipfile.ZipFile) -> list[zipfile.ZipInfo]:
    """The members of ``archive``, once each is shown safe to unpack and all fit the caps."""
    members = archive.infolist()
    if len(members) > MAX_MEMBERS:
        raise FMUError(f"{path}: {len(members)} members in the archive, more than the {MAX_MEMBERS} "
                       "an FMU may hold")
    total = 0
    for info in members:
        problem = _member_problem(info)
        if problem is not None:
            raise FMUError(f"{path}: member {info.filename!r} {problem}; refused before unpacking")
        total += info.file_size
    if total > MAX_UNPACKED_BYTES:
        raise FMUError(f"{path}: unpacks to {size_text(total)}, more than the "
                       f"{size_text(MAX_UNPACKED_BYTES)} an FMU may (a zip bomb?); refused before unpacking")
    return members


def check_archive(path: Path) -> None:
    """Raise FMUError unless PATH is a regular file of bounded size, a zip archive whose members
    are all safe to unpack and fit MAX_UNPACKED_BYTES, with a modelDescription.xml."""
    with open_fmu(path) as stream:
        if not zipfile.is_zipfile(stream):
            raise FMUError(f"{path}: not an FMU (not a zip archive)")
        try:
            with zipfile.ZipFile(stream) as archive:
                sizes = {info.filename: info.file_size for info in check_members(path, archive)}
        except zipfile.BadZipFile as exc:
            raise FMUError(f"{path}: not an FMU (a damaged zip archive: {exc})") from None
    if "modelDescription.xml" not in sizes:
        raise FMUError(f"{path}: not an FMU (no modelDescription.xml in the archive)")
    if sizes["modelDescription.xml"] > MAX_DESCRIPTION_BYTES:
        raise FMUError(f"{path}: its modelDescription.xml is {size_text(sizes['modelDescription.xml'])}, "
                       f"more than the {size_text(MAX_DESCRIPTION_BYTES)} cosim reads; refused "
                       "before parsing")


def _digest(stream: BinaryIO) -> str:
    digest = hashlib.sha256()
    stream.seek(0)
    while block := stream.read(MIB):
        digest.update(block)
    stream.seek(0)
    return digest.hexdigest()


_UNPACKED: dict[tuple[str, str], Path] = {}  # (resolved path, sha256) -> this process's unpacked copy
_ROOT: list[Path] = []  # the one temporary folder that holds them all, made on first use


def _root() -> Path:
    if not _ROOT:
        _ROOT.append(Path(tempfile.mkdtemp(prefix="plant_fmu_")))
        atexit.register(shutil.rmtree, _ROOT[0], True)
    return _ROOT[0]


def unpacked(path: Path) -> Path:
    """This process's unpacked copy of the FMU at PATH, unpacked on the first call only. The
    members are checked on the very file that is unpacked (not a copy replaced since)."""
    with open_fmu(path) as stream:
        key = (str(path.resolve()), _digest(stream))
        if key in _UNPACKED:
            return _UNPACKED[key]
        folder = Path(tempfile.mkdtemp(prefix="fmu_", dir=_root()))
        try:
            with zipfile.ZipFile(stream) as archive:
                archive.extractall(folder, members=check_members(path, archive))
        except (zipfile.BadZipFile, OSError) as exc:
            shutil.rmtree(folder, ignore_errors=True)
            raise FMUError(f"{path}: cannot unpack it ({exc})") from None
    _UNPACKED[key] = folder
    return folder


def instance_folder(path: Path) -> Path:
    """A folder for one instance of the FMU at PATH: links into the process's one unpacked copy,
    and a copy of its binaries/ of the instance's own. The caller removes it (`remove_instance`)."""
    source = unpacked(path)
    folder = Path(tempfile.mkdtemp(prefix="instance_", dir=_root()))
    for entry in source.iterdir():
        if entry.name == BINARIES:
            shutil.copytree(entry, folder / BINARIES, symlinks=False)
        else:
            os.symlink(entry, folder / entry.name)
    return folder


def remove_instance(folder: Path) -> None:
    """Remove an instance's folder: its links and its binaries, never the unpacked copy."""
    shutil.rmtree(folder, ignore_errors=True)  # rmtree unlinks symbolic links, never follows them


def unpacked_count() -> int:
    """How many FMUs this process has unpacked (the tests check that it is one per FMU)."""
    return len(_UNPACKED)
