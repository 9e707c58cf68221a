"""Does a Zenoh peer hold a directly linked peer to its `access_control` rules? (docs/BENCHMARKS.md,
"Calls per step", the peer mesh and identity)

Three peers on loopback, each logged in (`transport/auth/usrpwd`): "alice" and "mallory" may each
put only on their own keys (`k/alice/**`, `k/mallory/**`), and each puts on both. Once the
rules are on the side that listens (the others dial it), once on a side that dials. Prints what
the side with the rules received. Then the same two cases over mutual TLS, each peer with a
certificate of its own name (a throwaway CA, the openssl command line) and the rules' subjects
by `cert_common_names` instead of `usernames`. Last, whether peers that also log in with a
password (as a run's processes do to its router) still link to each other when those that
listen hold no users' dictionary.

    .venv/bin/python scripts/peer_access_probe.py
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.bus.policy import TlsFiles  # noqa: E402
from orchestrator.bus.session import free_loopback_port, tls_config  # noqa: E402
from tests.helpers.certs import make_ca, make_host_cert  # noqa: E402

PASSWORDS = {"alice": "a-password", "mallory": "m-password", "listener": "l-password"}
RULES = {
    "enabled": True, "default_permission": "deny",
    "rules": [
        {"id": "alice's", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": ["k/alice/**"]},
        {"id": "mallory's", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": ["k/mallory/**"]},
        {"id": "subscribe", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber"], "key_exprs": ["k/**"]}],
    "subjects": [{"id": "alice", "usernames": ["alice"]}, {"id": "mallory", "usernames": ["mallory"]},
                 {"id": "both", "usernames": ["alice", "mallory"]}],
    "policies": [{"rules": ["alice's"], "subjects": ["alice"]},
                 {"rules": ["mallory's"], "subjects": ["mallory"]},
                 {"rules": ["subscribe"], "subjects": ["both"]}],
}


def by_certificate(rules: dict[str, Any]) -> dict[str, Any]:
    """The same rules, their subjects named by the certificate's common name."""
    return {**rules, "subjects": [{"id": s["id"], "cert_common_names": s["usernames"]}
                                  for s in rules["subjects"]]}


def peer(user: str, users: Path | None, listen: str | None = None, connect: str | None = None,
         rules: dict[str, Any] | None = None, certs: Path | None = None,
         login: bool = False) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps([connect]))
    if certs is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls_config(TlsFiles(
            ca=certs / "ca.pem", cert=certs / f"{user}.pem", key=certs / f"{user}.key"))))
    if login:  # a password to show, no dictionary to check others' with
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": PASSWORDS[user]}))
    elif certs is None:
        config.insert_json5("transport/auth/usrpwd", json.dumps(
            {"user": user, "password": PASSWORDS[user], "dictionary_file": str(users)}))
    if rules:
        config.insert_json5("access_control", json.dumps(rules))
    return zenoh.open(config)


def received(sessions: list[zenoh.Session], watcher: zenoh.Session, putters: list[tuple[str, zenoh.Session]]
             ) -> list[str]:
    got: list[str] = []
    subscriber = watcher.declare_subscriber("k/**", lambda s: got.append(s.payload.to_bytes().decode()))
    time.sleep(1.0)  # the subscription reaches the other peers
    for who, session in putters:
        for owner in ("alice", "mallory"):
            session.put(f"k/{owner}/x", f"{who} on {owner}'s key")
    time.sleep(1.0)  # a probe, not a test: what came within a second
    subscriber.undeclare()
    for session in sessions:
        session.close()
    return sorted(got)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        users = Path(tmp) / "users"
        users.write_text("".join(f"{name}:{password}\n" for name, password in PASSWORDS.items()))
        certs = Path(tmp) / "certs"
        ca = make_ca(certs)
        for name in PASSWORDS:
            make_host_cert(ca, certs, name, ["127.0.0.1"], ["localhost"])
        for scheme, tls, rules in (("tcp", None, RULES), ("tls", certs, by_certificate(RULES))):
            how = "mutual TLS, subjects by certificate" if tls else "usrpwd, subjects by user name"
            endpoint = f"{scheme}/127.0.0.1:{free_loopback_port()}"
            listener = peer("listener", users, listen=endpoint, rules=rules, certs=tls)
            alice = peer("alice", users, connect=endpoint, certs=tls)
            mallory = peer("mallory", users, connect=endpoint, certs=tls)
            print(f"{how}; rules on the side that listens, received:",
                  received([alice, mallory, listener], listener, [("alice", alice), ("mallory", mallory)]))
            endpoint = f"{scheme}/127.0.0.1:{free_loopback_port()}"
            mallory = peer("mallory", users, listen=endpoint, certs=tls)
            alice = peer("alice", users, connect=endpoint, rules=rules, certs=tls)
            print(f"{how}; rules on the side that dials, received from the listener:",
                  received([alice, mallory], alice, [("mallory", mallory)]))
        endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
        mallory = peer("mallory", None, listen=endpoint, certs=certs, login=True)
        alice = peer("alice", None, connect=endpoint, certs=certs, login=True)
        time.sleep(1.0)  # the link, if any, is up
        print("mutual TLS and a password each, no dictionary: alice's links to peers:",
              len(list(alice.info.peers_zid())))
        for session in (alice, mallory):
            session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
