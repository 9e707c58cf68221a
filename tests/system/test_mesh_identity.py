"""Identity in the peer mesh: a peer that puts on another participant's keys gets nothing of it
into the peer at the other end of a direct link, whichever of the two dialled, nor, logged in
with the other's password, through the router.

Two real processes, each set up as `cosim run --mesh` sets up its children (a certificate of its
name from orchestrator/bus/certs.py, the run's rules by certificate from
`orchestrator.bus.access.peer_access_control`, a link to a router in this process), linked by one
mutual-TLS link. Agent 3 puts on the orchestrator's clock and on agent 1's state, then on its own
state: messages on one link arrive in order, so once its own last message is in, anything it
sent before would be too.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from orchestrator.bus.access import ROUTER_NAME, new_passwords, participant_names
from orchestrator.bus.certs import run_certificates
from orchestrator.bus.policy import TlsFiles
from orchestrator.bus.session import free_loopback_port, open_router, tls_config, unix_socket_endpoint
from orchestrator.bus.topics import Topics
from tests.helpers.cosim import REPO

RUN_ID = "meshidentity"
NAMES = participant_names(range(1, 6))
TIMEOUT_S = 120.0

PEER = """
import json, sys, time
from pathlib import Path
from orchestrator.bus import session as bus
from orchestrator.bus.policy import TlsFiles
from orchestrator.bus.topics import Topics

name, listen, dial, router, folder, names = sys.argv[1:7]
folder, topics = Path(folder), Topics({run_id!r})
bus.use_tls(TlsFiles(folder / "ca.pem", folder / f"{{name}}.pem", folder / f"{{name}}.key"))
bus.use_mesh(listen, [dial] if dial != "-" else [])
bus.use_peer_rules(names.split(","), {run_id!r}, router)
session = bus.open_session(router)
own = topics.agent_state(3)
if name == "agent-3":
    publisher = session.declare_publisher(own)
    while not publisher.matching_status.matching:  # the other peer's subscription is in
        time.sleep(0.05)
    session.put(topics.clock, b"forged clock")
    session.put(topics.agent_state(1), b"forged state of agent 1")
    publisher.put(b"last")
    sys.stdin.read()  # until the test is done with us
else:
    subscriber = session.declare_subscriber(topics.all)
    got = []
    while True:
        sample = subscriber.recv()
        got.append([str(sample.key_expr), sample.payload.to_bytes().decode()])
        if got[-1] == [own, "last"]:
            break
    print(json.dumps(got), flush=True)
session.close()
"""


@pytest.mark.parametrize("dialler", ["agent-3", "orchestrator"])
def test_a_peer_cannot_put_on_another_s_keys_over_a_direct_link(tmp_path: Path, dialler: str) -> None:
    run_certificates(tmp_path, NAMES)
    router_endpoint = unix_socket_endpoint(tmp_path, "router")
    router = open_router(router_endpoint, mesh=True)
    ends = {name: f"tls/127.0.0.1:{free_loopback_port()}" for name in ("agent-3", "orchestrator")}
    script = PEER.format(run_id=RUN_ID)

    def peer(name: str, dial: str) -> subprocess.Popen[str]:
        return subprocess.Popen([sys.executable, "-c", script, name, ends[name], dial, router_endpoint,
                                 str(tmp_path), ",".join(NAMES)], cwd=REPO, text=True,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    listener = "orchestrator" if dialler == "agent-3" else "agent-3"
    first = peer(listener, "-")
    second = peer(dialler, ends[listener])
    forger, receiver = (first, second) if listener == "agent-3" else (second, first)
    try:
        out, err = receiver.communicate(timeout=TIMEOUT_S)
        assert receiver.returncode == 0, err
    finally:
        forger.communicate(input="", timeout=TIMEOUT_S)
        for proc in (first, second):
            if proc.poll() is None:
                proc.kill()
        router.close()
    received = json.loads(out)
    topics = Topics(RUN_ID)
    # agent 3's own message came over the link, the two on others' keys did not
    assert received == [[topics.agent_state(3), "last"]], received


def _client(user: str, password: str, endpoint: str, tls: TlsFiles | None) -> zenoh.Session:
    """A session logged in as ``user``, showing ``tls``'s certificate if any: anyone's."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls_config(tls)))
    config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(config)


def test_a_peer_with_another_s_password_cannot_put_as_it_through_the_router(tmp_path: Path) -> None:
    """Every peer holds the other peers' passwords (Zenoh's check on a link between peers needs
    them), never their keys: at the router of `cosim run --mesh` a peer's name puts only with
    the certificate of that name. Agent 3 logs in as agent 1, over the router's Unix socket
    without a certificate and over its TLS port with its own; neither put reaches the router's
    session (where the recorder lives), while agent 1 itself, after them, does."""
    peers = [name for name in NAMES if name != "recorder"]
    identities = run_certificates(tmp_path, [*peers, ROUTER_NAME])
    passwords = new_passwords(NAMES)
    unix, tls = unix_socket_endpoint(tmp_path, "router"), f"tls/127.0.0.1:{free_loopback_port()}"
    router = open_router(unix, tls=identities[ROUTER_NAME], users=passwords, run_id=RUN_ID, mesh=True,
                         peers_listen=tls, certified=peers)
    topics = Topics(RUN_ID)
    inbox = router.declare_subscriber(topics.all)
    sessions = []
    try:
        for endpoint, shown, what in ((unix, None, "no"), (tls, "agent-3", "agent 3's"),
                                      (tls, "agent-1", "its own")):
            session = _client("agent-1", passwords["agent-1"], endpoint,
                              identities[shown] if shown else None)
            sessions.append(session)
            session.put(topics.agent_state(1), f"agent 1's password, {what} certificate")
        got = []
        while not got or got[-1] != "agent 1's password, its own certificate":
            sample = inbox.recv()
            got.append(sample.payload.to_bytes().decode())
    finally:
        for session in sessions:
            session.close()
        router.close()
    assert got == ["agent 1's password, its own certificate"], got
