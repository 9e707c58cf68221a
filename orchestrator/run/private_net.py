"""A loopback of our own for the live view's inner server: no other user of the machine reaches it.

foxglove-sdk's WebSocket server has no login and listens on TCP; every local user can connect to
a loopback port. The live view's relay (live_relay.py) checks a token on the user's port, so the
SDK's own port must be reachable by the relay alone. Linux lets one thread leave the process's
network namespace (unshare(CLONE_NEWNET) acts on the calling thread only): the SDK's listener,
bound from that thread, lives on a loopback that exists for this process alone, and the relay's
connections to it are dialled from the same thread. Making a namespace needs CAP_SYS_ADMIN
(root); without it the thread stays on the machine's loopback and `private` says so.
"""

from __future__ import annotations

import ctypes
import fcntl
import socket
import struct
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

CLONE_NEWNET = 0x40000000
SIOCGIFFLAGS, SIOCSIFFLAGS, IFF_UP = 0x8913, 0x8914, 0x1
T = TypeVar("T")


def _loopback_up() -> None:
    """`ip link set lo up` in this thread's namespace (a new one starts with lo down)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        request = struct.pack("16sH14s", b"lo", 0, b"")
        flags = struct.unpack("16sH14s", fcntl.ioctl(sock, SIOCGIFFLAGS, request))[1]
        fcntl.ioctl(sock, SIOCSIFFLAGS, struct.pack("16sH14s", b"lo", flags | IFF_UP, b""))


class PrivateLoopback:
    """One thread, in a network namespace of its own where the kernel allows: what it binds and
    dials is on a loopback no other process sees."""

    def __init__(self) -> None:
        self.private = False
        self.why_not: str | None = None
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cosim-live-net")
        self._thread.submit(self._enter).result()

    def _enter(self) -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.unshare(CLONE_NEWNET) != 0:
            errno = ctypes.get_errno()
            self.why_not = f"a network namespace of its own is not allowed here (errno {errno}; needs root)"
            return
        try:
            _loopback_up()
        except OSError as exc:
            self.why_not = f"its loopback could not be brought up ({exc})"
            return
        self.private = True

    def call(self, work: Callable[[], T]) -> T:
        """``work()`` run on the thread: sockets it makes belong to the private loopback."""
        return self._thread.submit(work).result()

    def dial(self, address: tuple[str, int], timeout: float) -> socket.socket:
        return self.call(lambda: socket.create_connection(address, timeout=timeout))

    def close(self) -> None:
        self._thread.shutdown(wait=False)
