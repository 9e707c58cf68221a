"""What every process of a run shares: its session, inbox, outbox, liveliness and end-of-run handshake."""

from __future__ import annotations

import os
import socket
import sys
import time
from typing import Any

from orchestrator.bus import Inbox, Outbox, open_session
from orchestrator.trace import Topics, encode
from orchestrator.wire import decode

END = "end"  # event kind that tells every process the run is over


class Participant:
    """One process of a run: ``name`` is e.g. "orchestrator", "leader", "agent-3", "recorder"."""

    def __init__(self, name: str, run_id: str, endpoint: str) -> None:
        self.name = name
        self.topics = Topics(run_id)
        self.session = open_session(endpoint)
        self.inbox = Inbox(self.session)
        self.outbox = Outbox(self.session)
        self.rejected = 0
        self._token: Any = None
        self.identity = {"name": name, "pid": os.getpid(), "host": socket.gethostname(),
                         "argv": sys.argv[1:], "started": time.time()}

    def announce(self) -> None:
        """Declare our liveliness token.

        Called after every subscription is declared, so that a peer that sees the
        token knows our subscriptions are in place.
        """
        self._token = self.session.liveliness().declare_token(self.topics.alive(self.name))

    def event(self, level: str, kind: str, message: str, step: int | None = None,
              t: float | None = None, **extra: Any) -> None:
        self.outbox.put(self.topics.events, encode(
            {"t": t, "step": step, "level": level, "source": self.name, "kind": kind,
             "message": message, **extra}))

    def is_end(self, key: str, payload: bytes) -> dict[str, Any] | None:
        """The orchestrator's end-of-run event, if this sample is it."""
        if key != self.topics.events:
            return None
        event = decode(payload)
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
            received = self.inbox.get(timeout=left)
            if received is None:
                return None
            if received.alive is None and (event := self.is_end(received.key, received.payload)):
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
        """
        self.outbox.put(self.topics.count(self.name), encode(
            {"process": self.name, "counts": dict(self.outbox.counts), "rejected": self.rejected,
             **self.identity, "ended": time.time()}))

    def close(self) -> None:
        self.inbox.close()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self.outbox.close()
        self.session.close()
