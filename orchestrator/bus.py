"""One Zenoh session per process, explicit endpoints, and an inbox that never stalls Zenoh.

Zenoh callbacks run on Zenoh's threads, so they only append the sample to a
`queue.SimpleQueue` (non-blocking, unbounded); the process's main loop waits
on that queue with a timeout, which costs no CPU while it waits. Multicast
scouting is off: endpoints are always explicit (DESIGN.md).
"""

from __future__ import annotations

import json
import queue
import socket
from dataclasses import dataclass
from typing import Any

import zenoh

from orchestrator.netsecurity import TlsFiles

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def port_in_use(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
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
    return config


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint such as tcp/127.0.0.1:7447 names this machine's loopback."""
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


class BusConnectError(zenoh.ZError, ConnectionError):
    """Zenoh could not reach the endpoint (router down, or the TLS handshake refused)."""


_process_tls: TlsFiles | None = None  # this process's identity, set once by its command line


def use_tls(tls: TlsFiles | None) -> None:
    """Make TLS the default of every later `open_session`/`open_router` of this process."""
    global _process_tls
    _process_tls = tls


def tls_config(tls: TlsFiles) -> dict[str, Any]:
    """The ``transport/link/tls`` part of a Zenoh 1.x config: mutual TLS, one identity both ways.

    The same certificate serves when this session listens (``listen_*``) and
    when it connects (``connect_*``); ``enable_mtls`` makes a listener demand
    the other side's certificate and check it against ``root_ca_certificate``;
    ``verify_name_on_connect`` makes a connecting side check that the
    listener's certificate names the host it dialled (SAN IP or DNS entry).
    """
    key, cert, ca = str(tls.key.resolve()), str(tls.cert.resolve()), str(tls.ca.resolve())
    return {"root_ca_certificate": ca,
            "listen_private_key": key, "listen_certificate": cert,
            "connect_private_key": key, "connect_certificate": cert,
            "enable_mtls": True, "verify_name_on_connect": True,
            "close_link_on_expiration": True}


def _with_tls(config: zenoh.Config, tls: TlsFiles | None) -> zenoh.Config:
    if tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls_config(tls)))
    return config


def _open(config: zenoh.Config, endpoint: str) -> zenoh.Session:
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        hint = " (is the router up, and are the certificates signed by its CA?)" if endpoint.startswith(
            "tls/") else " (is the router up?)"
        raise BusConnectError(f"cannot open a Zenoh session on {endpoint}: "
                              f"{str(exc).split(' at ')[0]}{hint}") from exc


def open_session(endpoint: str, tls: TlsFiles | None = None, mesh: bool = False) -> zenoh.Session:
    """A client session of the run's router (or listening peer).

    Every message takes two hops, through the router. ``mesh=True`` makes a
    loopback process a peer with direct links to the others instead: one hop,
    measured 83-87 µs vs 152-177 µs ping-pong round trip, but runs started with
    it stalled at step 0 once in about twenty (a neighbour's message or token
    lost while the mesh formed) and a token flapped once in a 45-minute soak,
    so runs do not use it (docs/BENCHMARKS.md, "Levers").
    """
    tls = tls or _process_tls
    if mesh and is_loopback(endpoint):
        config = session_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"], mode="peer")
        config.insert_json5("scouting/gossip/enabled", "true")
        return _open(_with_tls(config, tls), endpoint)
    return _open(_with_tls(session_config(connect=[endpoint], mode="client"), tls), endpoint)


def open_router(listen: str, tls: TlsFiles | None = None) -> zenoh.Session:
    """The run's listening endpoint: a session in router mode (mutual TLS when given ``tls``)."""
    return _open(_with_tls(session_config(listen=[listen], mode="router"), tls or _process_tls), listen)


@dataclass(frozen=True, slots=True)
class Received:
    """One sample as the main loop sees it; ``alive`` is set for liveliness changes.

    ``sender`` is the attachment the publisher put on it: the nonce of the
    participant that sent it (see orchestrator/participant.py).
    """

    key: str
    payload: bytes
    alive: bool | None = None
    sender: bytes = b""


class Inbox:
    """All of a process's subscriptions feeding one queue."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._queue: queue.SimpleQueue[Received] = queue.SimpleQueue()
        self._subscribers: list[Any] = []

    def subscribe(self, key_expr: str) -> None:
        put = self._queue.put

        def on_sample(sample: zenoh.Sample) -> None:
            attachment = sample.attachment
            sender = attachment.to_bytes() if attachment is not None else b""
            put(Received(str(sample.key_expr), sample.payload.to_bytes(), None, sender))

        self._subscribers.append(self.session.declare_subscriber(key_expr, on_sample))

    def watch_liveliness(self, key_expr: str) -> None:
        """Liveliness tokens appearing (alive=True) and vanishing (alive=False), history included."""
        put = self._queue.put

        def on_change(sample: zenoh.Sample) -> None:
            put(Received(str(sample.key_expr), b"", sample.kind == zenoh.SampleKind.PUT))

        self._subscribers.append(
            self.session.liveliness().declare_subscriber(key_expr, on_change, history=True)
        )

    def backlog(self) -> int:
        """Samples received but not yet taken: how far the main loop is behind."""
        return self._queue.qsize()

    def get(self, timeout: float | None) -> Received | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()


class Outbox:
    """Publishers by key, each counting what it sent (for the recorder's check)."""

    def __init__(self, session: zenoh.Session, attachment: bytes = b"", express: bool = False) -> None:
        self.session = session
        self.attachment = attachment or None
        self.express = express
        self._publishers: dict[str, zenoh.Publisher] = {}
        self.counts: dict[str, int] = {}

    def put(self, key: str, payload: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self.session.declare_publisher(
                # BLOCK: never drop under congestion (links are modelled, not left to chance).
                # express=False: measured no slower on the 3-hop relay (p50 145-150 µs vs
                # 155-183 µs express) and a put costs 0.6 µs instead of 9 (docs/BENCHMARKS.md)
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=self.express
            )
            self._publishers[key] = publisher
            self.counts[key] = 0
        publisher.put(payload, attachment=self.attachment)
        self.counts[key] += 1

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()
