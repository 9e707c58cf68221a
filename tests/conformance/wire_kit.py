"""What every participant written from docs/WIRE.md needs, whatever its role: the login, the
queue its callbacks fill, the schemas its messages are checked against, the key prefix, the
counted puts with its nonce, the tokens of the others.

Like the participants beside it, this file imports nothing of the project (tests/conformance/
ruff.toml enforces it): it is written from WIRE.md §1-§4 alone.
"""

from __future__ import annotations

import hashlib
import json
import os
import queue
import secrets
import sys
import time
from pathlib import Path
from typing import Any

import jsonschema
import zenoh

WIRE_VERSION = 1  # WIRE.md §3: every hello says it
HELLO_PERIOD_S = 0.05  # §4.2: a hello every 50 ms until go
RECEIPT_TIMEOUT_S = 3.0  # §4.4: how long the counts wait for the recorder's receipt
RESEND_S = 0.5  # §4.4: the counts again, until the receipt
NO_ORCHESTRATOR_S = 90.0  # §4.5: a participant gives up on a run that never comes
END_AFTER_LOSS_S = 2.0  # §4.4: a token's end can overtake the end event sent just before it


class Ended(Exception):
    """The run ended without us: exit with ``code`` (WIRE.md §4.5)."""

    def __init__(self, code: int, why: str) -> None:
        super().__init__(why)
        self.code = code


class Schemas:
    """The wire's JSON Schemas, one file per message kind (WIRE.md §3)."""

    def __init__(self, folder: Path) -> None:
        self._validators = {}
        for path in sorted(folder.glob("*.schema.json")):
            schema = json.loads(path.read_text())
            self._validators[path.name.removesuffix(".schema.json")] = \
                jsonschema.Draft202012Validator(schema)

    def valid(self, kind: str, message: Any) -> bool:
        return self._validators[kind].is_valid(message)

    def check(self, kind: str, message: dict[str, Any]) -> dict[str, Any]:
        self._validators[kind].validate(message)
        return message


def digest_of(scenario: dict[str, Any]) -> str:
    """WIRE.md §4.2: "sha256:" and the first 16 hex digits of the SHA-256 of the scenario's
    keys as JSON with sorted keys (Python's json.dumps separators)."""
    text = json.dumps(scenario, sort_keys=True)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:16]


class WireClient:
    """A client session of the run's router, logged in as ``name`` (WIRE.md §1, §2)."""

    def __init__(self, endpoint: str, run_id: str, name: str, password: str,
                 schemas: Schemas) -> None:
        self.run_id = run_id
        self.name = name
        self.schemas = schemas
        self.wire = WIRE_VERSION  # what its hellos say (another only to test the refusal)
        self.nonce = secrets.token_hex(8)  # §3: the attachment of every message it puts
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": name, "password": password}))
        self.session = zenoh.open(config)
        self.opened = time.monotonic()
        self.inbox: queue.SimpleQueue[tuple[str, str, bytes, bytes | None]] = queue.SimpleQueue()
        self.counts: dict[str, int] = {}  # key -> messages put on it (§4.4)
        self.publishers: dict[str, Any] = {}
        self.peers: dict[str, set[bytes]] = {}  # name -> the nonces its tokens announced
        self.orchestrator_gone_at: float | None = None  # when its token went (`take`)

    # The callbacks only queue: nothing blocks in them (WIRE.md §1, a Zenoh rule).
    def _on_sample(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        self.inbox.put(("data", str(sample.key_expr), sample.payload.to_bytes(),
                        attachment.to_bytes() if attachment is not None else None))

    def _on_token(self, sample: zenoh.Sample) -> None:
        kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        self.inbox.put((kind, str(sample.key_expr), b"", None))

    def key(self, rest: str) -> str:
        return f"cosim/{self.run_id}/{rest}"

    def put(self, key: str, kind: str, message: dict[str, Any], checked: bool = True) -> None:
        """``message`` on ``key``, checked against its schema first (unless not ``checked``: a
        participant breaking the contract on purpose), counted, with the nonce attached."""
        if checked:
            self.schemas.check(kind, message)
        publisher = self.publishers.get(key)
        if publisher is None:
            publisher = self.publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
            self.counts[key] = 0
        publisher.put(json.dumps(message, allow_nan=False), attachment=self.nonce.encode())
        self.counts[key] += 1

    def from_orchestrator(self, sender: bytes | None) -> bool:
        return sender is not None and sender in self.peers.get("orchestrator", set())

    def note_token(self, kind: str, key: str) -> str:
        """File a token's nonce under its name (cosim-alive/<run>/<name>/<nonce>); the name."""
        parts = key.split("/")
        name = parts[2] if len(parts) > 3 else ""
        if kind == "alive":
            self.peers.setdefault(name, set()).add(parts[3].encode())
        return name

    def take(self) -> tuple[str, str, bytes, bytes | None] | None:
        """The next item of the inbox, tokens filed (`note_token`); None once the orchestrator's
        token has been gone END_AFTER_LOSS_S with no end event after it (WIRE.md §4.4: the
        token's end can overtake the end event the orchestrator sent just before it)."""
        while True:
            gone = self.orchestrator_gone_at
            try:
                item = self.inbox.get(timeout=None if gone is None else
                                      max(0.0, gone + END_AFTER_LOSS_S - time.monotonic()))
            except queue.Empty:
                return None
            kind, key = item[0], item[1]
            if kind != "data" and self.note_token(kind, key) == "orchestrator" and kind == "gone":
                self.orchestrator_gone_at = time.monotonic()
            return item

    def send_counts(self, rejected: int = 0, **extra: Any) -> None:
        """WIRE.md §4.4: the counts, sent again until the recorder's receipt comes (``extra``:
        the fields a role adds, e.g. ``external``)."""
        receipts: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        receiver = self.session.declare_subscriber(
            f"cosim-ack/{self.run_id}/{self.name}",
            lambda s: receipts.put(s.attachment.to_bytes() if s.attachment is not None else None))
        counts = {"process": self.name,
                  "counts": [{"topic": k, "count": n} for k, n in self.counts.items()],
                  "rejected": rejected, **extra, "pid": os.getpid(), "argv": sys.argv[1:]}
        recorder = self.peers.get("recorder", set())
        try:
            deadline = time.monotonic() + RECEIPT_TIMEOUT_S
            while time.monotonic() < deadline:
                self.put(self.key(f"count/{self.name}"), "count", counts)
                try:
                    if receipts.get(timeout=RESEND_S) in recorder:
                        return
                except queue.Empty:
                    continue
        finally:
            receiver.undeclare()

    def handshake(self, start_ends_it: bool = False) -> dict[str, Any]:
        """Hello until go; the orchestrator's scenario, adopted (WIRE.md §4.2). A participant
        that waits for nobody but the orchestrator (the leader, a device). With
        ``start_ends_it`` (a device, §8.4) the start event, which follows go and may overtake
        it, ends the handshake too, and an end event before it is the run's end."""
        heard, digest, scenario = False, None, None
        next_hello = 0.0
        parked: list[tuple[str, str, bytes, bytes | None]] = []
        events = self.key("events/orchestrator")
        while True:
            now = time.monotonic()
            # no hello before the orchestrator's scenario came: a hello's digest is never absent
            if digest is not None and now >= next_hello:
                hello = {"wire": self.wire, "waiting": [] if heard else ["orchestrator"],
                         "go": False, "digest": digest}
                self.schemas.check("hello", hello)
                self.session.put(f"cosim-hello/{self.run_id}/{self.name}", json.dumps(hello),
                                 attachment=self.nonce.encode())
                next_hello = now + HELLO_PERIOD_S
            if "orchestrator" not in self.peers and now - self.opened > NO_ORCHESTRATOR_S:
                raise Ended(3, f"no orchestrator after {NO_ORCHESTRATOR_S:g} s")
            try:
                wait = HELLO_PERIOD_S if digest is None else max(0.0, next_hello - time.monotonic())
                item = self.inbox.get(timeout=wait)
            except queue.Empty:
                continue
            kind, key, payload, sender = item
            if kind != "data":
                if self.note_token(kind, key) == "orchestrator" and kind == "gone":
                    raise Ended(3, "the orchestrator vanished before step 0")
                continue
            if not self.from_orchestrator(sender):
                parked.append(item)  # may be from before its token reached us
                continue
            event = json.loads(payload).get("kind") if start_ends_it and key == events else None
            if event == "end":
                raise Ended(1, "the run ended before step 0")
            if key.startswith("cosim-hello/"):
                message = json.loads(payload)
                heard = True
                if isinstance(message.get("scenario"), dict) and \
                        digest_of(message["scenario"]) == message.get("digest"):
                    scenario, digest = message["scenario"], message["digest"]
            elif not (event == "start" and scenario is not None):
                parked.append(item)  # a tick or torque before go's hello: kept for the steps
                continue
            if scenario is not None and (event == "start" or message.get("go")):
                for early in parked:
                    self.inbox.put(early)
                return scenario
