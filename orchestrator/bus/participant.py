"""What every process of a run shares: its session, inbox, outbox, liveliness and end-of-run handshake."""

from __future__ import annotations

import os
import secrets
import socket
import sys
import time
from collections import deque
from typing import Any

import zenoh

from orchestrator.bus.codec import decode, encode, published_counts
from orchestrator.bus.collector import watch
from orchestrator.bus.faults import fault_plan
from orchestrator.bus.mailbox import Inbox, Outbox, Received
from orchestrator.bus.session import close_session, open_session
from orchestrator.bus.topics import Topics, participant_of_token

END = "end"  # event kind that tells every process the run is over
STARTUP_TIMEOUT_S = 90.0  # longer than the orchestrator's own wait for everyone (60 s)
COUNTS_ACK_TIMEOUT_S = 3.0  # how long a process waits for the recorder's receipt of its counts
COUNTS_RESEND_S = 0.5  # and how often it sends them again meanwhile
EXPRESS_ENV = "COSIM_EXPRESS"  # "1": publishers send each message at once instead of batching
MAX_PARKED = 10_000  # samples from not-yet-announced senders kept before the oldest are rejected


def rss_kb() -> int:
    """Resident set size of this process now, in KiB (Linux /proc)."""
    try:
        pages = int(open("/proc/self/statm").read().split()[1])
    except (OSError, IndexError, ValueError):
        return 0
    return pages * os.sysconf("SC_PAGE_SIZE") // 1024


def scheduler() -> dict[str, Any]:
    """How the OS schedules the calling thread (`cosim run --sched`): policy, priority, CPUs."""
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "normal", os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}
    return {"policy": names.get(policy, str(policy)), "priority": os.sched_getparam(0).sched_priority,
            "cpus": sorted(os.sched_getaffinity(0))}


class Participant:
    """One process of a run: ``name`` is e.g. "orchestrator", "leader", "agent-3", "recorder".

    Every message it publishes carries its nonce as attachment, and its
    liveliness token carries the nonce in its key. A receiver accepts a message
    as coming from peer P only if the attachment is a nonce that P's token
    announced: foreign or forged traffic on the run's keys (a message claiming
    to come from another node) is rejected, whatever its content.
    """

    def __init__(self, name: str, run_id: str, endpoint: str | None = None,
                 session: zenoh.Session | None = None) -> None:
        """Open a client session of ``endpoint``, or share ``session`` (the router's own, for the
        recorder inside the router's process: its copies then never cross a socket)."""
        self.name = name
        self.topics = Topics(run_id)
        self.nonce = secrets.token_hex(8)
        if session is None and endpoint is None:
            raise ValueError("a participant needs an endpoint or a session")
        self._owns_session = session is None
        self.session = session if session is not None else open_session(endpoint)  # type: ignore[arg-type]
        fault = fault_plan(name)  # None but in tests of faults
        if fault is not None:
            fault.tick()
        self.inbox = Inbox(self.session, fault)
        # express: the bench's lever only (docs/BENCHMARKS.md, "Levers")
        self.outbox = Outbox(self.session, self.nonce.encode(), express=os.environ.get(EXPRESS_ENV) == "1")
        self.peers: dict[str, set[bytes]] = {}  # name -> every nonce its tokens announced
        self.vanished: set[str] = set()  # names whose token went away (their nonces stay trusted)
        self._known: set[bytes] = {self.nonce.encode()}
        self.names: dict[bytes, str] = {self.nonce.encode(): name}  # nonce -> participant
        self._parked: dict[bytes, list[Received]] = {}  # sender nonce -> samples, in order
        self._n_parked = 0
        self._ready: deque[Received] = deque()
        self.rejected = 0
        self.dropped_prefixes: tuple[str, ...] = ()  # keys no longer listened to (`receive` drops them)
        # keys no user may put on (the access rules give them to no one): what comes there is the
        # router's own session's, which has no token (orchestrator/run/joins.py)
        self.trusted_by_key: frozenset[str] = frozenset()
        self.opened = time.monotonic()
        self._token: Any = None
        self.identity = {"name": name, "pid": os.getpid(), "host": socket.gethostname(),
                         "argv": sys.argv[1:], "started": time.time(), "rss_start_kb": rss_kb(),
                         "scheduler": scheduler()}

    def announce(self) -> None:
        """Declare our liveliness token.

        Called after every subscription is declared, so that a peer that sees the
        token knows our subscriptions are in place.
        """
        self._token = self.session.liveliness().declare_token(
            self.topics.alive(self.name, self.nonce))

    def orchestrator_never_came(self) -> bool:
        """True once STARTUP_TIMEOUT_S has passed without a sign of the orchestrator,
        so that a process whose run never started does not wait for ever."""
        return "orchestrator" not in self.peers and time.monotonic() - self.opened > STARTUP_TIMEOUT_S

    def watch_peers(self) -> None:
        self.inbox.watch_liveliness(self.topics.alive_all)

    def track(self, received: Received) -> str:
        """Note a liveliness change; return the name of the participant it is about."""
        name, nonce = participant_of_token(received.key)
        if received.alive and nonce is not None:
            self.peers.setdefault(name, set()).add(nonce)
            self._known.add(nonce)
            self.names[nonce] = name
            # a peer's first messages can overtake its token: release what it sent meanwhile
            released = self._parked.pop(nonce, [])
            self._n_parked -= len(released)
            self._ready.extend(released)
        elif not received.alive:
            self.vanished.add(name)
        return name

    def receive(self, timeout: float | None, expect: str | None = None) -> Received | None:
        """The next sample or liveliness change, or None after ``timeout`` seconds (``expect``:
        the hot subscription the caller waits on, see `Inbox.get`).

        Data from a sender whose token we have not seen yet is parked until the
        token arrives; data from senders that never announce one (foreign or
        forged traffic) stays parked and is counted as rejected when it overflows.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._ready:
                return self._ready.popleft()
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            received = self.inbox.get(timeout=left, expect=expect)
            if received is None:
                return None
            if received.alive is not None:
                self.track(received)
                return received
            if received.key.startswith(self.dropped_prefixes):
                continue  # e.g. a handshake's last hellos, still queued after it ended
            if received.sender in self._known or received.key in self.trusted_by_key:
                return received
            self._park(received)

    def give_back(self, samples: list[Received]) -> None:
        """Samples taken with `receive` and not used: the next `receive` calls return them first,
        in the order they came."""
        self._ready.extendleft(reversed(samples))

    def _park(self, received: Received) -> None:
        self._parked.setdefault(received.sender, []).append(received)
        self._n_parked += 1
        if self._n_parked > MAX_PARKED:
            oldest = next(iter(self._parked))
            dropped = self._parked.pop(oldest)
            self._n_parked -= len(dropped)
            for sample in dropped:
                self.reject(sample.key, "sender never announced itself")

    def sent_by(self, received: Received, name: str) -> bool:
        """Whether this sample was published by participant ``name`` of this run."""
        return received.sender in self.peers.get(name, ())

    def event(self, level: str, kind: str, message: str, step: int | None = None,
              t: float | None = None, **extra: Any) -> None:
        # an event between steps has no t and no step (absent, not null: docs/TRACES.md)
        when = {name: value for name, value in (("t", t), ("step", step)) if value is not None}
        self.outbox.put(self.topics.events(self.name), encode(
            {**when, "level": level, "source": self.name, "kind": kind, "message": message, **extra}))

    def is_end(self, received: Received) -> dict[str, Any] | None:
        """The orchestrator's end-of-run event, if this sample is it."""
        if received.key != self.topics.end or not self.sent_by(received, "orchestrator"):
            return None
        event = decode(received.payload)
        if event and event.get("kind") == END and event.get("source") == "orchestrator":
            return event
        return None

    def end_after_loss(self, seconds: float = 2.0) -> dict[str, Any] | None:
        """After the orchestrator's token vanished: its end event, if it is still in flight.

        A liveliness change can overtake the data published just before it, so
        a vanished orchestrator is only a fault if no end event follows.
        """
        until = time.monotonic() + seconds
        while (left := until - time.monotonic()) > 0:
            received = self.receive(timeout=left)
            if received is None:
                return None
            if received.alive is None and (event := self.is_end(received)):
                return event
        return None

    def reject(self, key: str, why: str) -> None:
        """Count and log a message we cannot use; never raise."""
        self.rejected += 1
        if self.rejected <= 20 or self.rejected % 1000 == 0:
            print(f"{self.name}: rejected message on {key}: {why} ({self.rejected} so far)",
                  file=sys.stderr)

    def publish_counts(self) -> None:
        """The per-topic totals the recorder checks its own counts against, and who we were.

        Sent last, so it also carries this process's row of the process table:
        at startup the recorder may not be listening yet, at the end it is.
        If a recorder is part of the run, we wait for its receipt (sending again
        meanwhile) before closing: a process's last message, put just before its
        session closed, has been seen not to reach a recorder on the router's session.
        """
        receipts = recorder_tokens = None
        if self.name != "recorder" and self.peers.get("recorder") and "recorder" not in self.vanished:
            # declared before the counts leave, on the same link: the router knows them first
            receipts = self.session.declare_subscriber(self.topics.counts_ack(self.name),
                                                       zenoh.handlers.FifoChannel(64))
            recorder_tokens = self.session.liveliness().declare_subscriber(
                self.topics.alive_of("recorder"), zenoh.handlers.FifoChannel(64))
        counts = encode(
            {"process": self.name, "counts": published_counts(self.outbox.counts),
             # samples still parked were never vouched for by any participant: rejected too
             "rejected": self.rejected + self._n_parked,
             **self.identity, "ended": time.time(), "rss_end_kb": rss_kb(),
             "cpu_s": time.process_time(), "gc": watch().report()})
        self.outbox.put(self.topics.count(self.name), counts)
        if receipts is None or recorder_tokens is None:
            return
        try:
            self._await_receipt(receipts, recorder_tokens,
                                lambda: self.outbox.put(self.topics.count(self.name), counts))
        finally:
            receipts.undeclare()
            recorder_tokens.undeclare()

    def _await_receipt(self, receipts: Any, recorder_tokens: Any, send_again: Any) -> None:
        """Until the recorder acknowledges our counts, its token goes away (it finished or
        died), or COUNTS_ACK_TIMEOUT_S pass."""
        recorder = self.peers.get("recorder", set())
        now = time.monotonic()
        deadline, resend_at = now + COUNTS_ACK_TIMEOUT_S, now + COUNTS_RESEND_S
        while now < deadline:
            while (sample := receipts.try_recv()) is not None:
                attachment = sample.attachment
                if attachment is not None and attachment.to_bytes() in recorder:
                    return
            while (change := recorder_tokens.try_recv()) is not None:
                if change.kind == zenoh.SampleKind.DELETE:
                    return
            if now >= resend_at:
                send_again()
                resend_at = now + COUNTS_RESEND_S
            time.sleep(0.002)
            now = time.monotonic()

    def router_answers(self, timeout_s: float) -> bool:
        """Whether the router answers a liveliness query of the run within ``timeout_s``.

        Measured here: a live router answers at once, even when no token matches; a stopped
        one (SIGSTOP) not at all, and the query ends in a timeout error. Its answer needs no
        other process of the run, so it tells a silent bus from silent participants."""
        replies = self.session.liveliness().get(self.topics.alive_all, timeout=timeout_s)
        return all(reply.ok is not None for reply in replies)

    def acknowledge_counts(self, process: str) -> None:
        """The recorder's receipt of ``process``'s counts (see `publish_counts`)."""
        self.session.put(self.topics.counts_ack(process), b"", attachment=self.nonce.encode())

    def close(self) -> None:
        self.inbox.close()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self.outbox.close()
        if self._owns_session:
            close_session(self.session)
