"""The live view's listening port: both names of the Foxglove WebSocket protocol, and no TIME_WAIT refusals.

foxglove-sdk's server accepts only the subprotocol `foxglove.sdk.v1` and
answers HTTP 400 to a client offering only the older `foxglove.websocket.v1`
(older Foxglove and Lichtblick releases, other tools), although Foxglove says
the two are the same protocol under two names. Its listener also binds without
SO_REUSEADDR, so a port whose last connection is still in TIME_WAIT is refused
for a minute after a run (Linux lets such a port be bound again only if the new
listener and the one the old connection came from both set it). So the SDK
server listens on a private loopback port and this relay owns the user's port:
it binds with SO_REUSEADDR, renames the
old subprotocol to the new one in the client's handshake (and back in the
server's answer, which the client checks), then copies bytes both ways. The
frames themselves do not depend on the name.
"""

from __future__ import annotations

import socket
import threading

NEW, OLD = b"foxglove.sdk.v1", b"foxglove.websocket.v1"
HEADER = b"sec-websocket-protocol:"
MAX_HEAD = 64 * 1024


def listening_socket(host: str, port: int) -> socket.socket:
    """A listener that a port in TIME_WAIT does not refuse (one still listening does)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(16)
    except OSError:
        sock.close()
        raise
    return sock


def read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """(the HTTP head up to its blank line, whatever came after it); empty head if the peer left."""
    data = b""
    while b"\r\n\r\n" not in data and len(data) < MAX_HEAD:
        chunk = sock.recv(4096)
        if not chunk:
            return b"", b""
        data += chunk
    head, _, rest = data.partition(b"\r\n\r\n")
    return head + b"\r\n\r\n", rest


def offered(head: bytes) -> list[bytes]:
    """The subprotocols a client's handshake offers."""
    names: list[bytes] = []
    for line in head.split(b"\r\n"):
        if line.lower().startswith(HEADER):
            names += [name.strip() for name in line[len(HEADER):].split(b",")]
    return names


def rename_protocol(head: bytes, old: bytes, new: bytes) -> bytes:
    """``head`` with its Sec-WebSocket-Protocol header naming ``new`` instead of ``old``."""
    lines = [line.replace(old, new) if line.lower().startswith(HEADER) else line
             for line in head.split(b"\r\n")]
    return b"\r\n".join(lines)


def pump(source: socket.socket, target: socket.socket) -> None:
    try:
        while chunk := source.recv(65536):
            target.sendall(chunk)
    except OSError:
        pass
    finally:
        for sock in (source, target):
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


class SubprotocolRelay:
    """Listens on ``port`` (0: any) and relays each connection to the SDK server on ``upstream``."""

    def __init__(self, host: str, port: int, upstream: int) -> None:
        self.upstream = (host, upstream)
        self._listener = listening_socket(host, port)
        self.port = int(self._listener.getsockname()[1])
        self._closed = False
        threading.Thread(target=self._accept, name="cosim-live-relay", daemon=True).start()

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return  # closed
            threading.Thread(target=self._relay, args=(client,), daemon=True).start()

    def _relay(self, client: socket.socket) -> None:
        with client:
            head, rest = read_head(client)
            if not head:
                return
            names = offered(head)
            renamed = OLD in names and NEW not in names
            if renamed:
                head = rename_protocol(head, OLD, NEW)
            try:
                server = socket.create_connection(self.upstream, timeout=10.0)
            except OSError:
                return
            with server:
                server.settimeout(None)
                server.sendall(head + rest)
                answer, rest = read_head(server)
                if not answer:
                    return
                client.sendall((rename_protocol(answer, NEW, OLD) if renamed else answer) + rest)
                back = threading.Thread(target=pump, args=(server, client), daemon=True)
                back.start()
                pump(client, server)
                back.join(timeout=5.0)

    def close(self) -> None:
        self._closed = True
        try:
            self._listener.shutdown(socket.SHUT_RDWR)  # wakes the accept() of the other thread
        except OSError:
            pass
        self._listener.close()
