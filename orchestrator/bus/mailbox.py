"""Inbox and outbox: a process's subscriptions and publishers.

Zenoh callbacks run on Zenoh's threads, so they only append the sample to a
`queue.SimpleQueue` (non-blocking, unbounded); the process's main loop waits
on that queue with a timeout, which costs no CPU while it waits. Blocking or
calling Zenoh inside a callback would stall the session.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from typing import Any

import zenoh

from orchestrator.bus.faults import FaultPlan
from orchestrator.errors import signals_deferred

CHANNEL_CAPACITY = 1 << 16  # samples a channel holds before Zenoh waits for our thread to drain it


@dataclass(frozen=True, slots=True)
class Received:
    """One sample as the main loop sees it; ``alive`` is set for liveliness changes.

    ``sender`` is the attachment the publisher put on it: the nonce of the
    participant that sent it (see orchestrator/bus/participant.py).
    """

    key: str
    payload: bytes
    alive: bool | None = None
    sender: bytes = b""


class Inbox:
    """All of a process's subscriptions feeding one queue."""

    def __init__(self, session: zenoh.Session, fault: FaultPlan | None = None) -> None:
        self.session = session
        self._queue: queue.SimpleQueue[Received] = queue.SimpleQueue()
        self._subscribers: list[Any] = []
        self.fault = fault  # tests only (orchestrator/bus/faults.py)

    def subscribe(self, key_expr: str, off_zenoh_threads: bool = False) -> Any:
        """Samples on ``key_expr`` into the queue.

        ``off_zenoh_threads``: Zenoh hands each sample to a channel of its own (no Python, no
        GIL on Zenoh's thread) and a thread of ours moves it into the queue. For a subscriber
        on a router's own session, whose Zenoh threads also route everyone else's messages.
        """
        put = self._queue.put

        def on_sample(sample: zenoh.Sample) -> None:
            attachment = sample.attachment
            sender = attachment.to_bytes() if attachment is not None else b""
            put(Received(str(sample.key_expr), sample.payload.to_bytes(), None, sender))

        if not off_zenoh_threads:
            self._subscribers.append(self.session.declare_subscriber(key_expr, on_sample))
            return self._subscribers[-1]
        subscriber = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))

        def pump() -> None:
            try:
                for sample in subscriber.handler:
                    on_sample(sample)
            except zenoh.ZError:
                pass  # undeclared: the channel is closed

        threading.Thread(target=pump, name=f"inbox {key_expr}", daemon=True).start()
        self._subscribers.append(subscriber)
        return subscriber

    def unsubscribe(self, subscriber: Any) -> None:
        """Undeclare one subscription (what it already queued stays queued)."""
        subscriber.undeclare()
        self._subscribers.remove(subscriber)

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
        if self.fault is not None:
            self.fault.tick()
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
                # express=False: docs/BENCHMARKS.md, "Levers"
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=self.express
            )
            self._publishers[key] = publisher
            self.counts[key] = 0
        with signals_deferred:  # a SIGTERM between the two would leave a message uncounted
            publisher.put(payload, attachment=self.attachment)
            self.counts[key] += 1

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()
