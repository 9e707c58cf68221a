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

Access: the SDK's server has no login, and a loopback port is open to every user of the
machine. So the relay admits a client only if its handshake's URL carries the run's token
(`ws://127.0.0.1:PORT/?token=...`, printed by `cosim run --live` to its own user, so that the
URL alone opens the view in Foxglove); any other request is answered 401 before a byte reaches
the SDK, whose own port is on a loopback of the launcher's alone (private_net.py).
"""

from __future__ import annotations

import hmac
import socket
import threading
from collections.abc import Callable
from urllib.parse import parse_qs, urlsplit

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


UNAUTHORIZED = (b"HTTP/1.1 401 Unauthorized\r\nContent-Type: text/plain\r\nConnection: close\r\n"
                b"Content-Length: 45\r\n\r\nthe live view's URL with its token is needed\n")


def admitted(head: bytes, token: str) -> bytes | None:
    """The handshake with its token taken out of the URL, if it carries ``token``; else None."""
    line, _, rest = head.partition(b"\r\n")
    parts = line.split(b" ")
    if len(parts) != 3:
        return None
    target = urlsplit(parts[1].decode("latin-1"))
    offered_tokens = parse_qs(target.query).get("token", [])
    if len(offered_tokens) != 1 or not hmac.compare_digest(offered_tokens[0].encode(), token.encode()):
        return None
    return b" ".join([parts[0], (target.path or "/").encode("latin-1"), parts[2]]) + b"\r\n" + rest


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

    def __init__(self, host: str, port: int, upstream: int, token: str,
                 dial: Callable[[tuple[str, int], float], socket.socket] = socket.create_connection) -> None:
        self.upstream = (host, upstream)
        self.token = token
        self.dial = dial  # connects to the SDK's server: on its private loopback (private_net.py)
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
            checked = admitted(head, self.token)
            if checked is None:  # no token, or not the run's: nothing of the run is shown
                try:
                    client.sendall(UNAUTHORIZED)
                except OSError:
                    pass
                return
            head = checked
            names = offered(head)
            renamed = OLD in names and NEW not in names
            if renamed:
                head = rename_protocol(head, OLD, NEW)
            try:
                server = self.dial(self.upstream, 10.0)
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
