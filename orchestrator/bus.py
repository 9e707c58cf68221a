"""One Zenoh session per process, explicit endpoints, and an inbox that never stalls Zenoh.

Zenoh callbacks run on Zenoh's threads, so they only append the sample to a
`queue.SimpleQueue` (non-blocking, unbounded); the process's main loop waits
on that queue with a timeout, which costs no CPU while it waits. Multicast
scouting is off: endpoints are always explicit (DESIGN.md).
"""

from __future__ import annotations

import json
import os
import queue
import socket
from dataclasses import dataclass
from typing import Any

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
EXPRESS = os.environ.get("COSIM_EXPRESS", "1") == "1"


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


def open_session(endpoint: str) -> zenoh.Session:
    """A session connected to the run's router (or listening peer).

    On loopback every process is a peer listening on its own loopback port:
    the router's gossip tells peers about each other and they connect
    directly, so a message takes one hop instead of two through the router
    (measured: ping-pong round trip 83-87 µs as peers vs 152-177 µs as clients,
    docs/BENCHMARKS.md). Across machines the processes are clients of the router.
    """
    if is_loopback(endpoint):
        config = session_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"], mode="peer")
        config.insert_json5("scouting/gossip/enabled", "true")
        return zenoh.open(config)
    return zenoh.open(session_config(connect=[endpoint], mode="client"))


def open_router(listen: str) -> zenoh.Session:
    """The run's listening endpoint: a session in router mode."""
    return zenoh.open(session_config(listen=[listen], mode="router"))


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

    def __init__(self, session: zenoh.Session, attachment: bytes = b"") -> None:
        self.session = session
        self.attachment = attachment or None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self.counts: dict[str, int] = {}

    def put(self, key: str, payload: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=EXPRESS
            )
            self._publishers[key] = publisher
            self.counts[key] = 0
        publisher.put(payload, attachment=self.attachment)
        self.counts[key] += 1

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()
