"""Inbox and outbox: a process's subscriptions and publishers.

Receiving does no Python work on Zenoh's threads and no second hand-off for the
run's data: each *hot* subscription (the data a process steps on) is a Zenoh
FIFO channel that the process's main loop drains itself, `try_recv` on each in
turn, and when all are empty a blocking `recv` (which releases the GIL) on the
one the caller expects next. *Cold* subscriptions (liveliness, hellos, events:
a few messages a run) have a thread of ours that blocks on their channel, keeps
what comes in a short list and wakes the main loop; the main loop is woken, and
a deadline is kept, by a sample put on the channel it waits on, locally (it
never leaves the session), carrying this inbox's own marker as attachment.
Blocking or calling Zenoh inside a Zenoh callback would stall the session;
nothing here runs in one.

`COSIM_INBOX=queue` brings back the earlier inbox (a Python callback on Zenoh's
threads feeding one `queue.SimpleQueue`), for the bench's lever only.
"""

from __future__ import annotations

import os
import queue
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import zenoh

from orchestrator.bus.faults import FaultPlan
from orchestrator.errors import signals_deferred

CHANNEL_CAPACITY = 1 << 16  # samples a channel holds before Zenoh waits for us to drain it
INBOX_ENV = "COSIM_INBOX"  # "queue": the callback-and-queue inbox (the bench's alternative)
CLOSE_JOIN_S = 2.0  # how long close() waits for each of our threads to leave Zenoh's code
WAKE_CHUNK = "_wake"  # in the key of a wake-up sample put on a wildcard subscription


@dataclass(slots=True)  # not frozen: a frozen one took 0.73 µs to build, this 0.20 (40 a step)
class Received:
    """One sample as the main loop sees it; ``alive`` is set for liveliness changes.

    ``sender`` is the attachment the publisher put on it: the nonce of the
    participant that sent it (see orchestrator/bus/participant.py).
    """

    key: str
    payload: bytes
    alive: bool | None = None
    sender: bytes = b""


def _received(sample: zenoh.Sample) -> Received:
    attachment = sample.attachment
    return Received(str(sample.key_expr), sample.payload.to_bytes(), None,
                    attachment.to_bytes() if attachment is not None else b"")


def _sender(sample: zenoh.Sample) -> bytes:
    attachment = sample.attachment
    return attachment.to_bytes() if attachment is not None else b""


def _change(sample: zenoh.Sample) -> Received:
    return Received(str(sample.key_expr), b"", sample.kind == zenoh.SampleKind.PUT)


def wake_key(key_expr: str) -> str:
    """A concrete key that ``key_expr`` matches (each wildcard chunk made WAKE_CHUNK)."""
    return "/".join(WAKE_CHUNK if "*" in chunk else chunk for chunk in key_expr.split("/"))


def is_wake_key(key: str) -> bool:
    return WAKE_CHUNK in key.split("/")


class Inbox:
    """All of a process's subscriptions, drained by its main loop (see the module's docstring)."""

    def __new__(cls, session: zenoh.Session, fault: FaultPlan | None = None) -> Inbox:
        if cls is Inbox and os.environ.get(INBOX_ENV) == "queue":
            return super().__new__(QueueInbox)
        return super().__new__(cls)

    def __init__(self, session: zenoh.Session, fault: FaultPlan | None = None) -> None:
        self.session = session
        self.fault = fault  # tests only (orchestrator/bus/faults.py)
        self._hot: list[tuple[str, Any]] = []  # (key expression, subscriber), in turn
        self._wake_keys: dict[str, str] = {}  # key expression -> its wake key
        self._next = 0  # the hot channel tried first next time (each gets its turn)
        self._cold: deque[Received] = deque()  # from the cold channels' threads
        self._subscribers: list[Any] = []
        self._marker = b"\0wake" + secrets.token_bytes(8)  # never sent off this session
        self._lock = threading.Lock()
        self._blocked_on: str | None = None  # the wake key of the channel the main loop waits on
        self._wake_at = float("inf")  # monotonic deadline of that wait
        self._woken = threading.Condition(self._lock)  # the deadline thread's, told of earlier ones
        self._deadline_thread: threading.Thread | None = None
        self._threads: list[threading.Thread] = []  # the cold channels' threads
        self._closed = False

    def subscribe(self, key_expr: str, hot: bool = False) -> Any:
        """Samples on ``key_expr``; ``hot``: the data the process steps on (a channel the main
        loop drains itself), else a cold one (a thread of ours moves its few samples over)."""
        subscriber = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))
        self._subscribers.append(subscriber)
        if hot:
            self._hot.append((key_expr, subscriber))
            self._wake_keys[key_expr] = wake_key(key_expr)
        else:
            self._pump(subscriber, _received, key_expr)
        return subscriber

    def unsubscribe(self, subscriber: Any) -> None:
        """Undeclare one subscription (what it already delivered to us stays)."""
        subscriber.undeclare()
        self._subscribers.remove(subscriber)
        self._hot = [(k, s) for k, s in self._hot if s is not subscriber]

    def watch_liveliness(self, key_expr: str) -> None:
        """Liveliness tokens appearing (alive=True) and vanishing (alive=False), history included."""
        subscriber = self.session.liveliness().declare_subscriber(
            key_expr, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY), history=True)
        self._subscribers.append(subscriber)
        self._pump(subscriber, _change, key_expr)

    def _pump(self, subscriber: Any, convert: Any, key_expr: str) -> None:
        def pump() -> None:
            try:
                for sample in subscriber.handler:
                    with self._lock:
                        self._cold.append(convert(sample))
                        blocked_on = self._blocked_on
                    if blocked_on is not None:
                        self._wake(blocked_on)
            except zenoh.ZError:
                pass  # undeclared: the channel is closed

        thread = threading.Thread(target=pump, name=f"inbox {key_expr}", daemon=True)
        thread.start()
        self._threads.append(thread)

    def _wake(self, key: str) -> None:
        """A sample on the channel the main loop waits on, that it knows for a wake-up."""
        try:
            self.session.put(key, b"", attachment=self._marker,
                             allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except zenoh.ZError:
            pass  # the session is closing

    def _keep_deadlines(self) -> None:
        """The deadline thread: at the main loop's deadline, wake it if it still waits."""
        with self._lock:
            while not self._closed:
                now = time.monotonic()
                if now >= self._wake_at:
                    key, self._wake_at = self._blocked_on, float("inf")
                    if key is None:
                        continue  # it passed while the main loop was busy: nothing to wake
                    self._lock.release()
                    try:
                        self._wake(key)
                    finally:
                        self._lock.acquire()
                    continue
                self._woken.wait(None if self._wake_at == float("inf") else self._wake_at - now)

    def backlog(self) -> int:
        """Samples received by the cold channels' threads but not yet taken (the hot channels'
        depth is Zenoh's and not visible)."""
        return len(self._cold)

    def get(self, timeout: float | None, expect: str | None = None) -> Received | None:
        """The next sample or liveliness change, or None after ``timeout`` seconds; ``expect``:
        the key expression of the hot subscription whose sample the caller waits for, the one
        to block on when nothing is there (by default the first hot one)."""
        if self.fault is not None:
            self.fault.tick()
        deadline = None
        while True:
            if self._cold:
                return self._cold.popleft()
            # the hot channels in turn, here and not in a method: this runs for every sample
            hot = self._hot
            n = len(hot)
            turn = 0
            while turn < n:
                i = (self._next + turn) % n
                sample = hot[i][1].try_recv()
                if sample is None:
                    turn += 1
                    continue
                self._next = (i + 1) % n
                attachment = sample.attachment
                sender = attachment.to_bytes() if attachment is not None else b""
                if sender == self._marker:
                    turn = 0  # an old wake-up: look again, from the next channel
                    continue
                return Received(str(sample.key_expr), sample.payload.to_bytes(), None, sender)
            if deadline is None and timeout is not None:  # found empty: the clock only now
                deadline = time.monotonic() + timeout
            if deadline is not None and time.monotonic() >= deadline:
                return None
            received = self._block(deadline, expect)
            if received is not None:
                return received

    def _hot_of(self, key_expr: str | None) -> tuple[str, Any] | None:
        """The first hot subscription on ``key_expr`` (a loop, not a generator: one call less)."""
        if key_expr is not None:
            for hot in self._hot:
                if hot[0] == key_expr:
                    return hot
        return None

    def _block(self, deadline: float | None, expect: str | None) -> Received | None:
        """Wait on one hot channel until a sample (or a wake-up) comes; with none, on the deadline."""
        hot = self._hot_of(expect)
        if hot is None and self._hot:
            hot = self._hot[0]
        expect, chosen = hot if hot is not None else (expect, None)
        if chosen is None:  # only cold subscriptions (a test's inbox): poll them
            time.sleep(0.001 if deadline is None else max(0.0, min(0.001, deadline - time.monotonic())))
            return None
        assert expect is not None
        with self._lock:
            if self._cold:
                return None  # came while we looked elsewhere
            self._blocked_on = self._wake_keys[expect]
            if deadline is not None:
                if deadline < self._wake_at:
                    self._wake_at = deadline
                    self._woken.notify()  # only when earlier than what the thread waits for
                if self._deadline_thread is None:
                    self._deadline_thread = threading.Thread(target=self._keep_deadlines,
                                                             name="inbox deadlines", daemon=True)
                    self._deadline_thread.start()
        try:
            sample = chosen.recv()
        except zenoh.ZError:
            sample = None
        finally:
            with self._lock:
                self._blocked_on = None
        if sample is None:
            return None
        sender = _sender(sample)
        if sender == self._marker:
            return None
        return Received(str(sample.key_expr), sample.payload.to_bytes(), None, sender)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._woken.notify()
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        self._hot.clear()
        # undeclared, each channel ends its thread's wait; a thread still inside Zenoh's code
        # when the interpreter exits would abort the process
        for thread in [*self._threads, *([self._deadline_thread] if self._deadline_thread else [])]:
            thread.join(CLOSE_JOIN_S)
        self._threads.clear()


class QueueInbox(Inbox):
    """The earlier inbox: every subscription's Python callback, on Zenoh's threads, puts each
    sample on one `queue.SimpleQueue` that the main loop waits on (the bench's alternative)."""

    def __init__(self, session: zenoh.Session, fault: FaultPlan | None = None) -> None:
        super().__init__(session, fault)
        self._queue: queue.SimpleQueue[Received] = queue.SimpleQueue()

    def subscribe(self, key_expr: str, hot: bool = False) -> Any:
        put = self._queue.put
        subscriber = self.session.declare_subscriber(key_expr, lambda sample: put(_received(sample)))
        self._subscribers.append(subscriber)
        return subscriber

    def watch_liveliness(self, key_expr: str) -> None:
        put = self._queue.put
        self._subscribers.append(self.session.liveliness().declare_subscriber(
            key_expr, lambda sample: put(_change(sample)), history=True))

    def backlog(self) -> int:
        return self._queue.qsize()

    def get(self, timeout: float | None, expect: str | None = None) -> Received | None:
        if self.fault is not None:
            self.fault.tick()
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None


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
        # `with signals_deferred:` written out (two Python calls fewer for every message): a
        # SIGTERM between the put and its count would leave a message uncounted
        deferred = signals_deferred
        deferred.depth += 1
        try:
            publisher.put(payload, attachment=self.attachment)
            self.counts[key] += 1
        finally:
            deferred.depth -= 1
            if not deferred.depth and deferred.pending is not None:
                deferred.release()

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()
