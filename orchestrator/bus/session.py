"""One Zenoh session per process, on explicit endpoints.

Multicast scouting is off (it finds nothing on this kind of machine):
endpoints are always explicit. Off loopback the session is mutual TLS
(`tls_config`), as `orchestrator.bus.policy` requires. A router given users
admits only them, each with its own rights (`orchestrator.bus.access`); a
client logs in with the process's credentials (`use_credentials`).
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import shutil
import socket
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zenoh

from orchestrator.bus.access import access_control, peer_access_control, users_text, write_private
from orchestrator.bus.policy import TlsFiles, is_local, scheme_and_host
from orchestrator.errors import UNCLEAN_CLOSE

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
HANDSHAKE_TIMEOUT_MS = 60_000  # for a session's opening handshake (Zenoh's default: 10 s)
# A TCP port, even on loopback, is open to every user of the machine (`ss -ltn` shows it). A
# link that has not logged in within this time is dropped: measured, a router's close waits for
# every link still in its handshake, so an idle connection held it for the handshake's whole
# time (60 s, longer than close's own 10 s: `close operation timed out!`). Zenoh's default.
REACHABLE_ACCEPT_TIMEOUT_MS = 10_000
# Links in their handshake at once (Zenoh's default: 100, beyond which it drops new links at
# once). At 100, 1000 random-byte connections locked every participant out: room for this many
# (measured here: 3000 pending links took 29 MiB, so ~20 MiB at most); a flood must outnumber it.
MAX_PENDING_LINKS = 2048
UNIX_SOCKET = "unixsock-stream"
SOCKET_PATH_MAX = 107  # bytes of a Unix socket's path (sun_path: 108 with its NUL)
# Zenoh's runtimes of a client process all handed over to one ("app"): 3 threads instead of 7,
# measured 1.14x the lockstep's steps/s on a 2-core machine (docs/BENCHMARKS.md, "Levers").
# Zenoh reads ZENOH_RUNTIME when a process's first session opens: `cosim orchestrator`, `agent`,
# `leader` and `record` set it unless the user did (orchestrator/cli/process_start.py). With it, a
# process's last put before close was seen lost; the counts handshake
# (`Participant.publish_counts`) now holds every process open until the recorder has them.
# The bench's levers, read when a session opens, so set alike in every process of a run: "1":
# every session (router, clients, peers) on Zenoh's lowlatency transport (no batching, no QoS
# priorities); "peers": only a peer mesh's links between peers. Neither is the default: in a
# mesh it made a 3 ms run fall behind less and a 5 ms run, which the mesh holds, hold less
# (docs/BENCHMARKS.md, "Lowlatency in the mesh"). Zenoh uses it on a link only when both ends
# ask for it: a session without it still links to one with it (scripts/lowlatency_mix.py)
LOWLATENCY_ENV = "COSIM_LOWLATENCY"
CLIENT_RUNTIME = "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app))"


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def port_in_use(host: str, port: int, reuse_address: bool = False) -> bool:
    """Whether a listener could not bind ``port``; ``reuse_address``: one that sets SO_REUSEADDR,
    which a port whose last connection is in TIME_WAIT does not refuse (one listening still does)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        if reuse_address:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError:
            return True
    return False


def session_config(connect: list[str] | None = None, listen: list[str] | None = None,
                   mode: str = "client") -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if mode != "router":
        config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(connect or []))
    config.insert_json5("listen/endpoints", json.dumps(listen or []))
    # Zenoh gives a handshake 10 s. On a 2-core machine loaded 15-20x over, just-started
    # processes of runs with logins failed to connect now and then; a slow handshake is the
    # likely cause (not proven). A refusal (wrong password, no router) still ends at once.
    config.insert_json5("transport/unicast/open_timeout", str(HANDSHAKE_TIMEOUT_MS))
    reachable = any(scheme_and_host(endpoint)[0] != UNIX_SOCKET for endpoint in listen or [])
    config.insert_json5("transport/unicast/accept_timeout",
                        str(REACHABLE_ACCEPT_TIMEOUT_MS if reachable else HANDSHAKE_TIMEOUT_MS))
    config.insert_json5("transport/unicast/accept_pending", str(MAX_PENDING_LINKS))
    lowlatency = os.environ.get(LOWLATENCY_ENV)
    if lowlatency == "1" or (lowlatency == "peers" and mode == "peer"):
        config.insert_json5("transport/unicast/lowlatency", "true")
        config.insert_json5("transport/unicast/qos/enabled", "false")  # lowlatency requires it
    return config


@contextlib.contextmanager
def private_socket_folder() -> Iterator[Path]:
    """A fresh folder only this user can enter (mode 0700), for the Unix sockets of a run on one
    machine: another user cannot even connect to a socket in it, let alone hold a link open or
    flood it; removed afterwards."""
    folder = Path(tempfile.mkdtemp(prefix="cosim-"))
    if len(str(folder).encode()) + len("/orchestrator.sock") > SOCKET_PATH_MAX:
        folder.rmdir()  # a long TMPDIR: a socket path must fit in 107 bytes
        folder = Path(tempfile.mkdtemp(prefix="cosim-", dir="/tmp"))
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def unix_socket_endpoint(folder: Path, name: str) -> str:
    """The Zenoh endpoint of the Unix socket ``name`` in ``folder`` (`private_socket_folder`)."""
    return f"{UNIX_SOCKET}/{folder / name}.sock"


class BusConnectError(zenoh.ZError, ConnectionError):
    """Zenoh could not reach the endpoint (router down, or the TLS handshake refused)."""


_process_tls: TlsFiles | None = None  # this process's identity, set once by its command line
_process_mesh: tuple[str, list[str]] | None = None  # (listen, connect) in the run's peer mesh
_process_peer_rules: dict[str, Any] | None = None  # a mesh peer's access_control (use_peer_rules)
_process_login: dict[str, str] | None = None  # {"user", "password"} of this process, if any
_process_users: dict[str, str] | None = None  # a mesh peer's: the other peers' passwords


def use_credentials(user: str, password: str, users: dict[str, str] | None = None) -> None:
    """Log every later `open_session` of this process in as ``user``. ``users`` (name ->
    password, the mesh's other peers'): Zenoh's password check on a link between peers needs
    them on the side that listens. They prove nothing of who is who: on those links the
    certificate does, and the router asks a peer for both (docs/MULTIHOST.md, "The peer mesh")."""
    global _process_login, _process_users
    _process_login = {"user": user, "password": password}
    _process_users = users


def use_tls(tls: TlsFiles | None) -> None:
    """Make TLS the default of every later `open_session`/`open_router` of this process."""
    global _process_tls
    _process_tls = tls


def use_mesh(listen: str, peers: list[str]) -> None:
    """Make every later `open_session` of this process a loopback peer of the run's mesh,
    listening on ``listen`` and linked to ``peers`` (``--mesh``; docs/ARCHITECTURE.md, "The
    peer mesh")."""
    global _process_mesh
    _process_mesh = (listen, peers)


def use_peer_rules(names: list[str], run_id: str, router: str) -> None:
    """The rules this process, a peer of the mesh, holds its direct links to: the router's, by
    certificate (`orchestrator.bus.access.peer_access_control`; ``router``: the router's
    endpoint, whose link it lets through). Set once the scenario says who takes part."""
    global _process_peer_rules
    _process_peer_rules = peer_access_control(names, run_id, scheme_and_host(router)[0])


def mesh_plan(names: list[str]) -> dict[str, list[str]]:
    """The mesh's links, fixed before anyone starts: each process listens on a loopback port of
    its own, mutual TLS (each with a certificate of its name: orchestrator/bus/certs.py), and
    connects to every process before it in ``names`` (the order they are started in), so that
    every pair has one link, dialled by one side. Peers do not find each other by
    gossip: with it, in 1 of 5 starts seen here the orchestrator never saw three agents'
    tokens (a missing link is the likely cause, not proven; two sides dialling each other at
    once is one candidate). Returns each name's command-line arguments (``--mesh-listen``,
    ``--mesh-peer``)."""
    ports: set[int] = set()
    while len(ports) < len(names):  # distinct, and free when asked
        ports.add(free_loopback_port())
    endpoints = [f"tls/127.0.0.1:{port}" for port in sorted(ports)]
    return {name: ["--mesh-listen", endpoints[i],
                   *(arg for earlier in endpoints[:i] for arg in ("--mesh-peer", earlier))]
            for i, name in enumerate(names)}


def tls_config(tls: TlsFiles, close_on_expiration: bool = True) -> dict[str, Any]:
    """The ``transport/link/tls`` part of a Zenoh 1.x config: mutual TLS, one identity both ways.

    The same certificate serves when this session listens (``listen_*``) and
    when it connects (``connect_*``); ``enable_mtls`` makes a listener demand
    the other side's certificate and check it against ``root_ca_certificate``;
    ``verify_name_on_connect`` makes a connecting side check that the
    listener's certificate names the host it dialled (SAN IP or DNS entry).
    ``close_on_expiration``: a link ends when the other side's certificate expires. Off on
    lowlatency links: there zenoh 1.10.2 closes a TLS link twice when it ends, and the second
    close panics in its expiry watch ("handle should be set"; the orchestrator exited 1 at the
    end of a 60 s run); the mesh's certificates are the run's own, valid for 30 days.
    """
    key, cert, ca = str(tls.key.resolve()), str(tls.cert.resolve()), str(tls.ca.resolve())
    return {"root_ca_certificate": ca,
            "listen_private_key": key, "listen_certificate": cert,
            "connect_private_key": key, "connect_certificate": cert,
            "enable_mtls": True, "verify_name_on_connect": True,
            "close_link_on_expiration": close_on_expiration}


def _with_tls(config: zenoh.Config, tls: TlsFiles | None) -> zenoh.Config:
    if tls is not None:
        lowlatency = json.loads(config.get_json("transport/unicast/lowlatency")) is True
        config.insert_json5("transport/link/tls", json.dumps(tls_config(tls, not lowlatency)))
    return config


_opened: list[zenoh.Session] = []  # every session this process opened, for close_all_sessions


def close_all_sessions() -> None:
    """Close every session this process opened and has not closed yet.

    A session's callbacks run on Python threads of zenoh's own that are not
    daemons: a process that leaves a session open waits for them for ever at
    exit (in ``threading._shutdown``). The command line calls this last, so
    that a process ends in bounded time whatever exception it ends on.
    """
    while _opened:
        session = _opened.pop()
        if not session.is_closed():
            close_session(session)


def close_session(session: zenoh.Session) -> None:
    """Close ``session``; if Zenoh's close times out, say so in one line (stderr, the process's
    log) and go on: what the process sent and recorded stands. A link to a peer that is stopped
    (SIGSTOP) held it in a mesh run, and the process ended on a traceback instead of its verdict."""
    if (failure := _close_failure(session)) is not None:
        print(f"{UNCLEAN_CLOSE}({failure}): a link to a stopped or hung process may have held it",
              file=sys.stderr, flush=True)


def _close_failure(session: zenoh.Session) -> str | None:
    """Close ``session``; Zenoh's error without its source location if the close timed out."""
    try:
        session.close()
    except zenoh.ZError as exc:
        return str(exc).split(" at ")[0]
    return None


def _open(config: zenoh.Config, endpoint: str, login: str | None = None) -> zenoh.Session:
    try:
        session = zenoh.open(config)
        _opened.append(session)
        return session
    except zenoh.ZError as exc:
        checks = ["is the router up"]
        if endpoint.startswith("tls/"):
            checks.append("are the certificates signed by its CA")
        if login is not None:  # a router with users refuses a wrong password as it refuses no router
            checks.append(f"does it admit {login} with this password")
        raise BusConnectError(f"cannot open a Zenoh session on {endpoint}: "
                              f"{str(exc).split(' at ')[0]} ({', and '.join(checks)}?)") from exc


def open_session(endpoint: str, tls: TlsFiles | None = None, login: tuple[str, str] | None = None,
                 mesh: tuple[str, list[str]] | None = None) -> zenoh.Session:
    """A client session of the run's router (or listening peer).

    Every message takes two hops, through the router. ``mesh`` (listen, peers;
    default: the process's `use_mesh`) makes a loopback process a peer with direct
    links to the others instead: one hop, and the router no longer checks who
    publishes what on those links (docs/ARCHITECTURE.md, "The peer mesh"). ``login``
    (user, password) instead of the process's own (`use_credentials`).
    """
    tls = tls or _process_tls
    mesh = mesh or _process_mesh
    if mesh is not None:
        listen, peers = mesh
        if not all(map(is_local, [endpoint, listen, *peers])):
            raise ValueError(f"{endpoint}: the peer mesh is for runs on one machine only")
        config = session_config(connect=[endpoint, *peers], listen=[listen], mode="peer")
        if _process_peer_rules is not None:
            config.insert_json5("access_control", json.dumps(_process_peer_rules))
    else:
        config = session_config(connect=[endpoint], mode="client")
    user = {"user": login[0], "password": login[1]} if login else _process_login
    config = _with_tls(config, tls)
    if user is None:
        return _open(config, endpoint)
    if mesh is not None and _process_users is not None:
        # other peers connect to this one: it admits only the run's users (Zenoh's usrpwd
        # needs a dictionary on the side that listens)
        return _open_with_users(config, _process_users, endpoint, user)
    config.insert_json5("transport/auth/usrpwd", json.dumps(user))
    return _open(config, endpoint, user["user"])


def _open_with_users(config: zenoh.Config, users: dict[str, str], endpoint: str,
                     login: dict[str, str] | None = None) -> zenoh.Session:
    """Open a session that admits only ``users``. Zenoh reads them from a file: it lives,
    readable by this user only, in a private folder only while the session opens (Zenoh reads
    it then, once), and is removed at once."""
    with tempfile.TemporaryDirectory(prefix="cosim-users-") as private:  # mode 0700
        dictionary = Path(private) / "users"
        write_private(dictionary, users_text(users))
        config.insert_json5("transport/auth/usrpwd",
                            json.dumps({**(login or {}), "dictionary_file": str(dictionary)}))
        return _open(config, endpoint, login["user"] if login else None)


def _room_for_pending_links() -> None:
    """Let this process hold MAX_PENDING_LINKS links beside its own files: a flood of
    connections to a TCP router whose descriptors run out (a soft limit of 1024 is common) locks
    the run's participants out as a full pending queue would. Up to the hard limit only."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    wanted = MAX_PENDING_LINKS + 1024
    if soft != resource.RLIM_INFINITY and soft < wanted:
        resource.setrlimit(resource.RLIMIT_NOFILE, (wanted if hard == resource.RLIM_INFINITY
                                                    else min(wanted, hard), hard))


def close_router(router: zenoh.Session) -> str | None:
    """Close the router's session; what went wrong, in one line, if it did not close in time.

    Zenoh's close waits (10 s at most) for links still in their handshake, which a connection
    that never logs in holds open: what the run recorded stands whatever happens here."""
    if (failure := _close_failure(router)) is None:
        return None
    return (f"the router's session did not close cleanly ({failure}); a connection that never "
            "logged in may have held it; the run's result stands")


def open_router(listen: str, tls: TlsFiles | None = None, users: dict[str, str] | None = None,
                run_id: str = "*", mesh: bool = False, peers_listen: str | None = None,
                certified: list[str] | None = None) -> zenoh.Session:
    """The run's listening endpoint: a session in router mode (mutual TLS when given ``tls``).

    ``mesh``: the run's processes are peers linked to each other directly, and the router never
    forwards between two of them (no failover brokering), so that each message between peers
    has one path only: the step −1 handshake then proves every pair's direct link before step 0.

    With ``users`` (name -> password) it admits only them, with the rights of
    `orchestrator.bus.access.access_control` on run ``run_id``.

    ``peers_listen``: with ``mesh``, a second endpoint, mutual TLS (``tls`` is the router's
    certificate), where the mesh's peers link to it; each of ``certified`` may then put only
    with the certificate of its name as well as its password (`cosim run --mesh`).
    """
    endpoints = [listen, *([peers_listen] if peers_listen else [])]
    config = _with_tls(session_config(listen=endpoints, mode="router"), tls or _process_tls)
    if any(scheme_and_host(endpoint)[0] != UNIX_SOCKET for endpoint in endpoints):
        _room_for_pending_links()
    if mesh:
        config.insert_json5("routing/router/peers_failover_brokering", "false")
    if users is None:
        return _open(config, listen)
    rules = access_control(users, run_id, certified=certified or ())
    config.insert_json5("access_control", json.dumps(rules))
    return _open_with_users(config, users, listen)
