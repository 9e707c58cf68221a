"""Writing where another user of the machine may have prepared the ground.

A folder another user owns, or may write into, is theirs to arrange: a symlink `logs/leader.log`
to a file of ours, planted before we write, makes us empty or overwrite that file. So every
command that writes refuses an output folder (and the existing folder it creates it in) that
another user owns or can write to, except a sticky folder such as /tmp, where nobody may remove
or rename what another made; and it opens every file without following a symlink (O_NOFOLLOW),
or writes a temporary name made afresh (O_EXCL) and renames it over the file.

It imports nothing of the project: every layer that writes uses it.
"""

from __future__ import annotations

import errno
import grp
import os
import stat
from pathlib import Path
from typing import IO

NOFOLLOW = os.O_NOFOLLOW | os.O_CLOEXEC
WRITE_NEW = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | NOFOLLOW
APPEND = os.O_WRONLY | os.O_CREAT | os.O_APPEND | NOFOLLOW


class OutputRefused(OSError):
    """A folder or file this command will not write into; ``str()`` is one line."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(reason)
        self.path, self.reason = path, reason

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


def _group_is_ours_alone(gid: int) -> bool:
    """A user-private group (Debian's USERGROUPS_ENAB): ours, with no member but us."""
    if gid != os.getegid():
        return False
    try:
        members = grp.getgrgid(gid).gr_mem
    except KeyError:
        return True  # a group with no entry has no members but those whose primary group it is
    return all(member == _my_name() for member in members)


def _my_name() -> str:
    import pwd

    try:
        return pwd.getpwuid(os.geteuid()).pw_name
    except KeyError:
        return str(os.geteuid())


def whose(info: os.stat_result) -> str | None:
    """Why another user could arrange this folder (None: they cannot)."""
    if info.st_uid != os.geteuid():
        return f"owned by another user (uid {info.st_uid})"
    mode = info.st_mode
    if mode & stat.S_IWOTH:
        return "writable by every user"
    if mode & stat.S_IWGRP and not _group_is_ours_alone(info.st_gid):
        return f"writable by the users of group {info.st_gid}"
    return None


def _sticky_for_all(info: os.stat_result) -> bool:
    """/tmp-like: every user creates in it, nobody removes or renames what another made."""
    return bool(info.st_mode & stat.S_ISVTX)


def check_folder(folder: Path) -> None:
    """A folder we write files into: a real folder (not a symlink another user left), ours alone."""
    info = os.lstat(folder)
    if stat.S_ISLNK(info.st_mode):
        if info.st_uid != os.geteuid():
            raise OutputRefused(folder, f"is a symlink made by another user (uid {info.st_uid}); "
                                        f"refused, it may lead anywhere")
        info = os.stat(folder)
    if not stat.S_ISDIR(info.st_mode):  # said as mkdir would say it
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(folder))
    if (why := whose(info)) is not None:
        raise OutputRefused(folder, f"is {why}, who could replace what is written there; "
                                    f"choose a folder of your own")


def check_parent(parent: Path) -> None:
    """The existing folder a command creates its output folder in: ours alone, or sticky."""
    info = os.stat(parent)
    if (why := whose(info)) is not None and not _sticky_for_all(info):
        raise OutputRefused(parent, f"is {why} and not sticky, so that user could replace the "
                                    f"folder made in it; choose a folder of your own")


def make_own_folder(folder: Path, mode: int = 0o777) -> Path:
    """FOLDER made (with its parents) where no other user can arrange it, and checked.

    The existing folder the first new one is made in must be ours alone or sticky (/tmp);
    each folder made is then ours; an existing FOLDER must be ours alone."""
    missing = []
    at = folder
    while not os.path.lexists(at):
        missing.append(at)
        if at.parent == at:
            break
        at = at.parent
    if missing:
        check_parent(at)
        for made in reversed(missing):
            try:
                os.mkdir(made, mode)
            except FileExistsError:
                pass  # made meanwhile: checked below as any existing folder is
            check_folder(made)
    else:
        check_folder(folder)
    return folder


def make_folder_for(file: Path) -> Path:
    """The folder a file is written into: made as `make_own_folder` makes one, or, if it exists,
    checked as the folder an output is made in (ours alone, or sticky: `--out /tmp/fixed.mcap`)."""
    folder = file.parent
    if os.path.isdir(folder):
        check_parent(folder)
    else:
        make_own_folder(folder)
    return folder


def open_output(path: Path, mode: str = "wb", flags: int = WRITE_NEW,
                permissions: int = 0o644) -> IO:
    """A file opened for writing without following a symlink at its name (ELOOP if one is there)."""
    fd = os.open(path, flags, permissions)
    return os.fdopen(fd, mode, **({} if "b" in mode else {"newline": "", "encoding": "utf-8"}))


def fresh_partial(path: Path, suffix: str = ".partial") -> Path:
    """A temporary name beside PATH, made afresh (O_EXCL: nothing of anyone's is there)."""
    partial = path.with_name(f".{path.name}.{os.getpid()}{suffix}")
    try:
        os.unlink(partial)  # ours from a killed command of the same pid, or nothing
    except FileNotFoundError:
        pass
    os.close(os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL | NOFOLLOW, 0o644))
    return partial


def replace_file(path: Path, data: bytes) -> Path:
    """PATH replaced by DATA whole: written under a fresh temporary name, then renamed."""
    partial = fresh_partial(path)
    try:
        with open_output(partial, "wb", os.O_WRONLY | NOFOLLOW) as out:
            out.write(data)
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    return path
