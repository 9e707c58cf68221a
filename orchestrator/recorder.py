"""`cosim record`: every message of the run, as it arrived, into one MCAP trace.

It subscribes to cosim/<run>/** and writes each sample with its arrival time.
At the end of the run every process publishes how many messages it sent per
topic; the recorder compares them with what it recorded and writes the result
into the trace (metadata "recording") and into recording.json beside it. On
SIGTERM/SIGINT it finishes the file (summary and index) before exiting.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from orchestrator.bus import Received
from orchestrator.metadata import write_run_metadata
from orchestrator.participant import Participant, rss_kb
from orchestrator.trace import TraceWriter
from orchestrator.wire import decode

COUNTS_TIMEOUT_S = 10.0  # after the end event, how long to wait for every publisher's counts
ORCHESTRATOR_LOSS_GRACE_S = 2.0  # after its token vanished, how long to wait for its end event
VANISHED_GRACE_S = 1.0  # after a publisher's token vanished, how long its counts may still take


def recording_check(published: dict[str, dict[str, int]], recorded: dict[str, int]) -> dict[str, Any]:
    """Per topic: what publishers say they sent against what was recorded."""
    totals: dict[str, int] = {}
    for counts in published.values():
        for topic, n in counts.items():
            totals[topic] = totals.get(topic, 0) + n
    short = {topic: {"published": n, "recorded": recorded.get(topic, 0)}
             for topic, n in totals.items() if recorded.get(topic, 0) != n}
    n_published = sum(totals.values())
    n_recorded = sum(recorded.get(topic, 0) for topic in totals)
    return {"published": n_published, "recorded": n_recorded,
            "complete": n_published == n_recorded and not short,
            "mismatched_topics": short, "publishers": sorted(published)}


class Recorder:
    def __init__(self, scenario: Any, run_id: str, endpoint: str, out: Path) -> None:
        self.scenario = scenario
        self.run_id = run_id
        self.out = out
        self.me = Participant("recorder", run_id, endpoint)
        self.writer = TraceWriter(out / "trace.mcap")
        self.published: dict[str, dict[str, int]] = {}
        self.participants: dict[str, Any] = {}
        self.end_event: dict[str, Any] | None = None
        self.received: dict[str, dict[bytes, int]] = {}  # topic -> sender nonce -> messages
        self.vanished_at: dict[str, float] = {}  # participant -> when its liveliness token went away
        self.end_seen = 0.0

    def expected_publishers(self) -> set[str]:
        return {"orchestrator", "leader", *(f"agent-{i}" for i in self.scenario.followers)}

    def _file(self, received: Received) -> None:
        key, payload = received.key, received.payload
        if key.startswith(f"{self.me.topics.prefix}/count/"):
            message = decode(payload) or {}
            counts = message.get("counts")
            name = str(message.get("process"))
            if isinstance(counts, dict) and self.me.sent_by(received, name):
                self.published[name] = {t: n for t, n in counts.items() if "/count/" not in t}
                self.participants[name] = {k: v for k, v in message.items() if k != "counts"}
        elif (event := self.me.is_end(received)) is not None:
            self.end_event = event
            self.end_seen = time.monotonic()
        self.writer.write(key, payload, time.time_ns())
        by_sender = self.received.setdefault(key, {})
        by_sender[received.sender] = by_sender.get(received.sender, 0) + 1

    def run(self) -> int:
        me = self.me
        me.inbox.subscribe(me.topics.all)
        me.watch_peers()
        write_run_metadata(self.writer, self.scenario, self.run_id, mode="distributed")
        me.announce()
        try:
            while not self._all_reported():
                received = me.inbox.get(timeout=self._wait_budget())  # every sample, foreign too
                if received is None:
                    if self._given_up():
                        break  # some publisher never reported; the check in finish() says who
                    continue
                if received.alive is not None:
                    name = me.track(received)
                    if received.alive is False:
                        self.vanished_at.setdefault(name, time.monotonic())
                else:
                    self._file(received)
        finally:
            self.finish()
        if self.end_event is None:
            print("recorder: the orchestrator vanished before the end of the run; "
                  "trace finished", file=sys.stderr)
            return 3
        return 0

    def _gone(self, name: str, grace: float = VANISHED_GRACE_S) -> bool:
        """Vanished long enough ago that messages it sent before must have arrived.

        A liveliness change can overtake the last data a process published.
        """
        vanished = self.vanished_at.get(name)
        return vanished is not None and time.monotonic() - vanished > grace

    def _all_reported(self) -> bool:
        if self.end_event is None:
            return False
        return all(n in self.published or self._gone(n) for n in self.expected_publishers())

    def _given_up(self) -> bool:
        if self.end_event is not None:
            return time.monotonic() - self.end_seen > COUNTS_TIMEOUT_S
        return self._gone("orchestrator", ORCHESTRATOR_LOSS_GRACE_S)

    def _wait_budget(self) -> float | None:
        """Block for good while the run is on; poll briefly once it is ending."""
        if self.end_event is None and "orchestrator" not in self.vanished_at:
            return None
        return 0.2

    def recorded_from_participants(self) -> tuple[dict[str, int], int]:
        """Messages recorded per topic whose sender is a participant of the run, and the rest."""
        known = set().union(*self.me.peers.values()) if self.me.peers else set()
        known.add(self.me.nonce.encode())
        recorded: dict[str, int] = {}
        foreign = 0
        for topic, by_sender in self.received.items():
            for sender, n in by_sender.items():
                if sender in known:
                    recorded[topic] = recorded.get(topic, 0) + n
                else:
                    foreign += n
        return recorded, foreign

    def finish(self) -> None:
        if self.writer.finished:
            return
        recorded, foreign = self.recorded_from_participants()
        check = recording_check(self.published, recorded)
        check["foreign_messages"] = foreign  # on the run's keys, not from a participant
        lost = set()
        if self.end_event is not None:
            lost = {f"agent-{i}" for i in self.end_event.get("lost_agents", [])}
        missing = sorted(self.expected_publishers() - set(self.published) - lost)
        if lost:
            check["lost_publishers"] = sorted(lost)  # declared lost by the orchestrator
        if missing:
            check["complete"] = False
            check["missing_publishers"] = missing
        self.writer.metadata("recording", check)
        self.participants["recorder"] = {**self.me.identity, "ended": time.time(),
                                         "rss_end_kb": rss_kb(), "cpu_s": time.process_time()}
        self.writer.metadata("participants", sorted(self.participants.values(),
                                                    key=lambda p: str(p.get("name"))))
        if self.end_event is not None:
            self.writer.metadata("end", self.end_event)
        self.writer.finish()
        (self.out / "recording.json").write_text(json.dumps(check, indent=2) + "\n")
        self.me.publish_counts()
        self.me.close()
