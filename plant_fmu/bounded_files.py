"""Reading a file a user named, which may be hostile: a FIFO (that blocks for ever), /dev/zero
(that never ends), a folder, a socket, or a regular file of gigabytes.

Every reader of a user-supplied path goes through `open_regular` or `read_regular`: the file is
opened without blocking (O_NONBLOCK: opening a FIFO waits for no writer), then checked on its
descriptor (fstat, so that what is checked is what is read) to be a regular file of at most
``limit`` bytes, before a byte of it is read. Anything else raises `FileRefused`, whose text is
one line that names the file and the reason; each layer turns it into its own error.

It imports nothing of the project and lives in the lowest layer that reads files, the plants
(which may not import the orchestrator), so that the orchestrator and `plant_fmu.archive` both
use the one check.
"""

from __future__ import annotations

import errno
import fcntl
import os
import stat
from pathlib import Path
from typing import BinaryIO

KIB = 1024
MIB = 1024 * KIB
GIB = 1024 * MIB

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


class FileRefused(OSError):
    """A file that is not a regular file of bounded size, or cannot be opened; ``str()`` is one line.

    An OSError, so that code which already reports an unreadable file reports this one alike;
    ``strerror`` is the reason alone, without the path.
    """

    def __init__(self, path: str | os.PathLike[str], reason: str, code: int = errno.EINVAL) -> None:
        super().__init__(code, reason, str(path))
        self.path = str(path)
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


def size_text(size: int) -> str:
    for unit, scale in (("GiB", GIB), ("MiB", MIB), ("KiB", KIB)):
        if size >= scale:
            return f"{size / scale:.3g} {unit}"
    return f"{size} bytes"


def kind_of(mode: int) -> str:
    """What a non-regular file is, in words."""
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def open_regular(path: str | os.PathLike[str], limit: int | None) -> BinaryIO:
    """PATH opened for reading in binary, once shown a regular file of at most ``limit`` bytes
    (None: any size, for traces). Raises `FileRefused` otherwise."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise FileRefused(path, f"cannot read it ({exc.strerror or exc})", exc.errno or errno.EIO) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileRefused(path, f"is {kind_of(info.st_mode)}, not a regular file")
        if limit is not None and info.st_size > limit:
            raise FileRefused(path, f"is {size_text(info.st_size)}, more than the {size_text(limit)} "
                              "this file may hold", errno.EFBIG)
        flags = fcntl.fcntl(fd, fcntl.F_GETFL)
        fcntl.fcntl(fd, fcntl.F_SETFL, flags & ~os.O_NONBLOCK)  # a regular file: reads as usual
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | os.PathLike[str], limit: int) -> bytes:
    """The bytes of PATH, a regular file of at most ``limit`` bytes (checked before reading, and
    again while reading, for a file that grows meanwhile). Raises `FileRefused` otherwise."""
    with open_regular(path, limit) as stream:
        try:
            data = stream.read(limit + 1)
        except OSError as exc:
            raise FileRefused(path, f"cannot read it ({exc.strerror or exc})",
                              exc.errno or errno.EIO) from None
    if len(data) > limit:
        raise FileRefused(path, f"grew past the {size_text(limit)} this file may hold while it was read",
                          errno.EFBIG)
    return data


def read_regular_text(path: str | os.PathLike[str], limit: int, encoding: str = "utf-8") -> str:
    """`read_regular`, decoded (UnicodeDecodeError as from `Path.read_text`)."""
    return read_regular(path, limit).decode(encoding)


def check_regular(path: str | os.PathLike[str], limit: int | None) -> Path:
    """PATH, once shown a regular file of at most ``limit`` bytes, for a library that opens it
    itself by name; prefer `open_regular`, which hands over the very file that was checked."""
    with open_regular(path, limit):
        pass
    return Path(path)
