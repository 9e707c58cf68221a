"""The live view shows the run to its own user only (issue 34, item 2).

Before, `cosim run --live` served the whole run (all 26 channels, `plant/<i>/truth` among
them, which the bus gives to the recorder alone) to any local user who opened
ws://127.0.0.1:8765, on the relay's port and on the SDK server's own loopback port alike. Now
the relay admits only a handshake whose URL carries the run's token (printed to the run's
user), and the SDK's port is on a loopback of the launcher's alone. Another local user (useradd,
runuser) tries every TCP port the launcher listens on, as the machine shows them.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from orchestrator.bus.session import free_loopback_port
from tests.helpers.outsider import as_user, other_user
from tests.system.test_live import SUBPROTOCOLS, channels_until, connect, live_url, receive, start_live_run
from tests.system.test_outsiders import _tcp_listeners_of

# what the other user runs, with the system's python and nothing of ours: a WebSocket handshake
# as Foxglove sends it, with or without a token in the URL; the status line and, if it was let
# in, the topics of the first advertise
PROBE = r"""
import base64, json, os, socket, sys
def probe(port, path):
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = s.recv(4096)
        if not chunk:
            break
        data += chunk
    status = data.split(b"\r\n", 1)[0].decode(errors="replace")
    topics = []
    if " 101 " in status:
        s.settimeout(10)
        rest = data.split(b"\r\n\r\n", 1)[1]
        while len(topics) == 0:
            while len(rest) < 4:
                rest += s.recv(65536)
            n = rest[1] & 0x7F
            at = 2
            if n == 126:
                n, at = int.from_bytes(rest[2:4], "big"), 4
            elif n == 127:
                while len(rest) < 10:
                    rest += s.recv(65536)
                n, at = int.from_bytes(rest[2:10], "big"), 10
            while len(rest) < at + n:
                rest += s.recv(65536)
            frame, rest = rest[at:at + n], rest[at + n:]
            try:
                message = json.loads(frame)
            except ValueError:
                continue
            if message.get("op") == "advertise":
                topics = [c["topic"] for c in message["channels"]]
    return {"status": status, "topics": topics}
print(json.dumps({f"{port} {path}": probe(int(port), path)
                  for port in sys.argv[2:] for path in ("/", sys.argv[1])}))
"""


def test_another_user_gets_nothing_of_the_live_view(tmp_path: Path, fmus: Path) -> None:
    user = other_user()
    pytest.importorskip("foxglove")
    port = free_loopback_port()
    run = start_live_run(tmp_path, port)
    try:
        url = live_url(run)
        token = url.partition("?token=")[2] or "none"
        with connect(run, port, SUBPROTOCOLS) as ws:  # the run's own user, with the URL it printed
            # its user sees the whole run, the truths the bus gives the recorder alone included
            channels = channels_until(ws, {"cosim/default/plant/1/state", "cosim/default/plant/1/truth"})
            listening = _tcp_listeners_of(run.pid)  # every TCP port of the launcher another user sees
            wrong = "/?token=" + ("x" if token[0] != "x" else "y") + token[1:]
            said = as_user(user, shlex.join(["/usr/bin/python3", "-I", "-c", PROBE, wrong,
                                             *(str(p) for p in listening)]))
            assert len(receive(ws, channels["cosim/default/plant/1/state"]["id"], 3)) == 3
    finally:
        run.terminate()
        run.communicate(timeout=120)
    results = json.loads(said.strip().splitlines()[-1])
    assert len(results) == 2 * len(listening)
    for where, result in results.items():  # no token, a wrong token: refused before anything is sent
        assert result["topics"] == [], (where, result)
        assert result["status"].startswith("HTTP/1.1 401"), (where, result)
    assert "/?token=" in url, url  # the URL alone opens the view (Foxglove: Open connection)
    assert listening == [port], listening  # the relay's port alone: the SDK's is on a loopback of its own
