"""Who may say what on the bus: each participant's password, and the router's rules by name.

Identity rests on Zenoh's own mechanisms, enforced by the router, not on
anything a receiver can be shown: a client logs in with a user name (its
participant name: "orchestrator", "leader", "recorder", "agent-3") and a
password (``transport/auth/usrpwd``), and the router's ``access_control``
rules let each user publish only on the keys it owns (the owner column of
`orchestrator.bus.topics`) and declare a liveliness token only under its own
name. Everyone logged in may subscribe to everything of the run, but the
router delivers the plants' truth values (f_i, what the agents' networks
learn) to the recorder alone: an agent subscribed to the whole run does not
get them (`truth_keys`). A client
with a wrong or no password never gets a session; a put or token on a key its
user does not own is dropped by the router, so no other process receives it.

The users file is Zenoh's dictionary format, one ``name:password`` a line. It
must be readable by its owner only, as must a password file (one line, the
password); both are refused otherwise.
"""

from __future__ import annotations

import os
import re
import secrets
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from orchestrator.bus.topics import ACK_ROOT, ALIVE_ROOT, HELLO_ROOT, ROOT
from plant_fmu.bounded_files import MIB, FileRefused, open_regular

MAX_CREDENTIALS_BYTES = 1 * MIB  # the users file of 1000 followers is about 45 KiB
NAME = re.compile(r"(orchestrator|leader|recorder|agent-[1-9][0-9]*|plant-[1-9][0-9]*)")
# what every logged-in user may do anywhere under the run's keys: subscribe, and be delivered to
_LISTEN = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_DELIVERED = ["put", "liveliness_token", "declare_subscriber", "declare_liveliness_subscriber",
              "liveliness_query", "reply"]


class CredentialsError(ValueError):
    """A users or password file that cannot be used (the command line makes it exit code 2)."""


def participant_names(followers: Iterable[int], devices: Iterable[int] = ()) -> list[str]:
    """Every participant of a run: ``devices``, the followers whose plant a device serves
    (`plant-<i>`, docs/WIRE.md §8)."""
    return ["orchestrator", "leader", "recorder", *(f"agent-{i}" for i in followers),
            *(f"plant-{i}" for i in devices)]


def new_passwords(names: Iterable[str]) -> dict[str, str]:
    """A fresh random password per participant: 192 bits each, never reused across runs."""
    return {name: secrets.token_urlsafe(24) for name in names}


def owned_keys(name: str, run_id: str = "*") -> list[str]:
    """The keys ``name`` alone may put on (docs/ARCHITECTURE.md, "Topics")."""
    run = f"{ROOT}/{run_id}"
    own = [f"{run}/events/{name}", f"{run}/count/{name}", f"{HELLO_ROOT}/{run_id}/{name}"]
    if name == "orchestrator":
        return [f"{run}/clock", f"{run}/plant/**", *own]
    if name == "leader":
        return [f"{run}/leader/**", *own]
    if name.startswith("agent-"):
        return [f"{run}/agent/{name.removeprefix('agent-')}/**", *own]
    if name.startswith("plant-"):  # a device: its answers to the orchestrator's torques
        return [f"{run}/device/{name.removeprefix('plant-')}/**", *own]
    if name == "recorder":
        return [f"{ACK_ROOT}/{run_id}/*", *own]  # its receipts of everyone's counts
    return own


def truth_keys(run_id: str = "*") -> list[str]:
    """Where the plants' truth values travel: the bundle, and the per-plant keys the bench
    measures it against (`orchestrator.bus.truths`)."""
    return [f"{ROOT}/{run_id}/plant/truths", f"{ROOT}/{run_id}/plant/*/truth"]


def device_keys(run_id: str = "*") -> list[str]:
    """Where the devices' states travel: with their truth values, so to the orchestrator and
    the recorder alone."""
    return [f"{ROOT}/{run_id}/device/**"]


def _everywhere(run_id: str) -> list[str]:
    """Every key of the run: its messages, tokens, receipts and step −1 hellos."""
    return [f"{ROOT}/{run_id}/**", f"{ALIVE_ROOT}/{run_id}/**", f"{ACK_ROOT}/{run_id}/**",
            f"{HELLO_ROOT}/{run_id}/**"]


def access_control(names: Iterable[str], run_id: str = "*", by: str = "usernames",
                   certified: Iterable[str] = ()) -> dict[str, Any]:
    """The router's ``access_control`` section: everything denied but what is listed.

    ``run_id`` "*" lets one router serve any run (``cosim router`` by hand). ``by``: how a
    remote's participant name is known, its login (``usernames``) or, on the peer mesh's mutual
    TLS links, its certificate (``cert_common_names``; `peer_access_control`). ``certified``:
    the names that may put and declare their token only with the certificate of their name
    besides their login (the mesh's peers: each holds the others' passwords, never their keys).
    """
    names, certified = list(names), set(certified)
    everywhere = _everywhere(run_id)
    rules: list[dict[str, Any]] = [
        {"id": "listen", "permission": "allow", "flows": ["ingress"], "messages": _LISTEN,
         "key_exprs": everywhere},
        {"id": "delivered", "permission": "allow", "flows": ["egress"], "messages": _DELIVERED,
         "key_exprs": everywhere},
    ]
    subjects: list[dict[str, Any]] = [{"id": "participants", by: names}]
    policies: list[dict[str, Any]] = [{"rules": ["listen", "delivered"], "subjects": ["participants"]}]
    # a deny overrides the allows above: the truth values reach no one but the recorder
    not_recorder = [name for name in names if name != "recorder"]
    if not_recorder:
        rules.append({"id": "truth to the recorder only", "permission": "deny", "flows": ["egress"],
                      "messages": ["put"], "key_exprs": truth_keys(run_id)})
        subjects.append({"id": "not the recorder", by: not_recorder})
        policies.append({"rules": ["truth to the recorder only"], "subjects": ["not the recorder"]})
    # a device's state holds its plant's truth too: for the orchestrator and the recorder only
    others = [name for name in names if name not in ("orchestrator", "recorder")]
    if others:
        rules.append({"id": "device states to the orchestrator only", "permission": "deny",
                      "flows": ["egress"], "messages": ["put"], "key_exprs": device_keys(run_id)})
        subjects.append({"id": "neither orchestrator nor recorder", by: others})
        policies.append({"rules": ["device states to the orchestrator only"],
                         "subjects": ["neither orchestrator nor recorder"]})
    for name in names:
        rules += [{"id": f"put {name}", "permission": "allow", "flows": ["ingress"],
                   "messages": ["put"], "key_exprs": owned_keys(name, run_id)},
                  {"id": f"token {name}", "permission": "allow", "flows": ["ingress"],
                   "messages": ["liveliness_token"],
                   "key_exprs": [f"{ALIVE_ROOT}/{run_id}/{name}/*", *([] if run_id == "*" else
                                 [f"{ALIVE_ROOT}/*/{name}/*"])]}]
        # its token under another run id too: delivered to no one (the egress rules are the
        # run's), the router's own session sees it and names a wrong run id (orchestrator/run/joins.py)
        identity: dict[str, Any] = {"id": name, by: [name]}
        if name in certified:  # both must match (Zenoh: a subject's attributes are all required)
            identity["cert_common_names"] = [name]
        subjects.append(identity)
        policies.append({"rules": [f"put {name}", f"token {name}"], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


ROUTER_NAME = "router"  # the common name of the router's certificate in the mesh


def peer_access_control(names: Iterable[str], run_id: str, router_link: str) -> dict[str, Any]:
    """A peer's ``access_control`` in the mesh: the router's rules, applied by this peer to what
    its direct links carry, each remote known by its certificate (orchestrator/bus/certs.py), so
    that a peer puts nothing on another's keys into this one, whichever side dialled.

    The link to the router carries what the router let through under its own rules, from the
    router's session (the recorder's receipts) and from participants that joined as its clients
    (``--external``): it is let through whole. ``router_link``: the router's link protocol; on
    ``tls`` the router is known by its certificate (`ROUTER_NAME`, `cosim run --mesh`), else
    by the protocol (a Unix socket or TCP: the peers' own links are all TLS; `cosim bench`).
    """
    rules = access_control(names, run_id, by="cert_common_names")
    rules["rules"].append({"id": "the router's", "permission": "allow", "flows": ["ingress", "egress"],
                           "messages": sorted({*_DELIVERED, *_LISTEN}), "key_exprs": _everywhere(run_id)})
    known_by = ({"cert_common_names": [ROUTER_NAME]} if router_link == "tls"
                else {"link_protocols": [router_link]})
    rules["subjects"].append({"id": "the router", **known_by})
    rules["policies"].append({"rules": ["the router's"], "subjects": ["the router"]})
    return rules


def _private_text(path: Path, what: str) -> str:
    """The text of an owner-only regular file of at most MAX_CREDENTIALS_BYTES, checked on the
    file that is read (a FIFO or /dev/zero is refused before a byte is read)."""
    try:
        with open_regular(path, MAX_CREDENTIALS_BYTES) as stream:
            if os.fstat(stream.fileno()).st_mode & (stat.S_IRWXG | stat.S_IRWXO):
                raise CredentialsError(f"{what} {path}: readable by others than its owner "
                                       f"(chmod 600 {path})")
            data = stream.read(MAX_CREDENTIALS_BYTES + 1)
        if len(data) > MAX_CREDENTIALS_BYTES:
            raise FileRefused(path, "grew while it was read")
        return data.decode("utf-8")
    except FileRefused as exc:
        raise CredentialsError(f"{what} {path}: {exc.reason}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CredentialsError(f"{what} {path}: cannot read it ({exc})") from None


def read_users(path: Path) -> dict[str, str]:
    """A users file: name -> password."""
    return parse_users(_private_text(path, "users file"), f"users file {path}")


def parse_users(text: str, where: str) -> dict[str, str]:
    """Users text (Zenoh's dictionary format): name -> password; ``where`` names it in errors."""
    users: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        name, sep, password = line.partition(":")
        if not sep or not password or not NAME.fullmatch(name):
            raise CredentialsError(f"{where}, line {number}: not name:password with a "
                                   "name like orchestrator, leader, recorder, agent-3 or plant-3")
        users[name] = password
    if not users:
        raise CredentialsError(f"{where}: no users")
    return users


def read_password(path: Path) -> str:
    password = _private_text(path, "password file").strip()
    if not password or "\n" in password:
        raise CredentialsError(f"password file {path}: not one line holding the password")
    return password


def write_private(path: Path, text: str) -> None:
    """Create ``path`` readable and writable by its owner only, from the first byte on."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write(text)


def users_text(passwords: dict[str, str]) -> str:
    return "".join(f"{name}:{password}\n" for name, password in passwords.items())
