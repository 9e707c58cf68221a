"""The recorder: every message of the run, as it arrived, into one MCAP trace.

It subscribes to cosim/<run>/** and writes each sample as it arrives: at the
simulated time of its step, with its arrival time as publish time, and the
viewer's channels derived from them (orchestrator/trace/writer.py).
`cosim run` (and `cosim router --record`) run it in the router's own process,
on the router's own session, so that its copy of each message never crosses a
socket (`RecorderThread`); `cosim record` runs it as a client process of its
own, for a recorder on another machine.
At the end of the run every process publishes how many messages it sent per
topic; the recorder compares them with what it recorded and writes the result
into the trace (metadata "recording") and into recording.json beside it. On
SIGTERM/SIGINT it finishes the file (summary and index) before exiting.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from orchestrator.bus import collector
from orchestrator.bus.codec import counts_of, decode
from orchestrator.bus.handshake import Handshake
from orchestrator.bus.mailbox import Received
from orchestrator.bus.participant import Participant, rss_kb
from orchestrator.bus.topics import is_viewer_topic, participant_of_token, topic_owner
from orchestrator.bus.truths import expand_truths
from orchestrator.errors import EXIT_WRITE_FAILED, TRACE_FILE, write_failure
from orchestrator.outputs import replace_file
from orchestrator.scenario import Scenario
from orchestrator.trace.metadata import write_run_metadata
from orchestrator.trace.writer import TraceWriter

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
    def __init__(self, scenario: Scenario, run_id: str, out: Path, endpoint: str | None = None,
                 session: zenoh.Session | None = None, writer: TraceWriter | None = None) -> None:
        """``writer``: a stand-in for the MCAP writer, only to measure the bus's ceiling."""
        self.scenario = scenario
        self.run_id = run_id
        self.out = out
        self.me = Participant("recorder", run_id, endpoint, session=session)
        self._stop = threading.Event()
        self.writer = writer or TraceWriter(out / TRACE_FILE, scenario=scenario, run_id=run_id)
        self.published: dict[str, dict[str, int]] = {}
        self.participants: dict[str, Any] = {}
        self.external: set[str] = set()  # rows of the process table marked external
        self.end_event: dict[str, Any] | None = None
        self.parked: dict[bytes, list[tuple[Received, int]]] = {}  # unknown sender -> (sample, ns)
        self.truth_bundles = 0  # received and written as the plants' truth messages
        self.vanished_at: dict[str, float] = {}  # participant -> when its liveliness token went away
        self.end_seen = 0.0
        self.last_sample_at = 0.0  # monotonic time of the last data sample taken from the inbox
        self.backlog_max = 0  # the most samples waiting in the inbox, sampled every 1000
        # step −1: we hear everyone
        self.handshake = Handshake(self.me, self.expected_publishers(), scenario.leaves)
        self.write_error: OSError | None = None  # the trace could not be written (disk full)
        self.settled = False  # the garbage collector settled for stepping (at the orchestrator's go)

    def expected_publishers(self) -> set[str]:
        return {"orchestrator", "leader", *(f"agent-{i}" for i in self.scenario.followers),
                *(f"plant-{i}" for i in self.scenario.devices)}  # devices: docs/WIRE.md §8

    def _file(self, received: Received, arrival_ns: int) -> None:
        """Write one sample, on its topic's channel if its owner sent it, else as foreign.

        A sample whose sender's token has not arrived yet waits (with its arrival
        time) until the token does, or until the end, when it is written as foreign.
        """
        sender = self.me.names.get(received.sender)
        if sender is None:
            self.parked.setdefault(received.sender, []).append((received, arrival_ns))
            return
        key, payload = received.key, received.payload
        owner = topic_owner(key)
        # the viewer's channels are the writer's own: nobody else's message goes on them
        foreign = (owner is not None and owner != sender) or is_viewer_topic(key)
        message = None if foreign else decode(payload)
        topics = self.me.topics
        if message is None:
            pass  # foreign, or not a JSON object: filed as it came
        elif key == topics.plant_truths:
            records = expand_truths(topics, message)
            if records is not None:  # the trace holds each plant's truth, not the bundle
                for truth_key, truth_payload, truth in records:
                    self.writer.write(truth_key, truth_payload, arrival_ns, message=truth)
                self.truth_bundles += 1
                return
        # `topics.is_count(key)` and `me.is_end`'s key test written out: asked of every sample
        elif key.startswith(topics.count_head):
            if (counts := counts_of(message)) is not None:
                self.published[sender] = {t: n for t, n in counts.items() if "/count/" not in t}
                self.participants[sender] = {k: v for k, v in message.items() if k != "counts"}
                self.me.acknowledge_counts(sender)
        elif key == topics.end and (event := self.me.is_end(received)) is not None:
            self.end_event = event
            self.end_seen = time.monotonic()
        self.writer.write(key, payload, arrival_ns, foreign=foreign, message=message)

    def _release(self, received: Received) -> None:
        """A token arrived: file what its sender published before we knew it."""
        nonce = participant_of_token(received.key)[1] or b""
        for sample, arrival_ns in self.parked.pop(nonce, []):
            self._file(sample, arrival_ns)

    def run(self) -> int:
        me = self.me
        try:  # whatever happens from here on, the trace is finished and the session closed
            me.inbox.subscribe(me.topics.all, hot=True)
            self.handshake.subscribe(everyone=True)
            me.watch_peers()
            write_run_metadata(self.writer, self.scenario, self.run_id, mode="distributed")
            me.announce()
            hello_head = me.topics.hello_head  # the step −1 handshake's keys
            # the loop's tests for every sample: none is a call while the run steps
            while not (self.end_event is not None and self._all_reported()) and not self._stop.is_set():
                stepping = self.handshake.go and self.end_event is None and not self.vanished_at
                # every sample, foreign too
                received = me.inbox.get(timeout=1.0 if stepping else self._wait_budget())
                if received is None:
                    if self._given_up():
                        break  # some publisher never reported; the check in finish() says who
                    continue
                if received.alive is not None:
                    name = me.track(received)
                    if received.alive:
                        try:
                            self._release(received)
                        except OSError as exc:  # disk full, as below
                            self.write_error = exc
                            break
                    else:
                        self.vanished_at.setdefault(name, time.monotonic())
                elif received.key.startswith(hello_head) and self.handshake.note(received):
                    if self.handshake.go and not self.settled:
                        collector.settle()  # step 0 is on its way (orchestrator/bus/collector.py)
                        self.settled = True
                else:
                    self.last_sample_at = time.monotonic()
                    try:
                        self._file(received, time.time_ns())
                    except OSError as exc:  # disk full: recording on would record nothing
                        self.write_error = exc
                        break
                    if self.writer.messages % 1000 == 0:
                        self.backlog_max = max(self.backlog_max, me.inbox.backlog())
        finally:
            self.finish()
        if self.write_error is not None:
            return EXIT_WRITE_FAILED
        if self.end_event is None:
            print("recorder: the orchestrator vanished before the end of the run; "
                  "trace finished", file=sys.stderr)
            return 3
        return 0

    def _gone(self, name: str, grace: float = VANISHED_GRACE_S) -> bool:
        """Vanished, and the bus silent for ``grace`` since, so that whatever it sent before
        has been filed: a liveliness change can overtake the last data a process published
        (and more so when the data waits in a channel behind others)."""
        vanished = self.vanished_at.get(name)
        return vanished is not None and time.monotonic() - max(vanished, self.last_sample_at) > grace

    def _all_reported(self) -> bool:
        if self.end_event is None:
            return False
        return all(n in self.published or self._gone(n) for n in self.expected_publishers())

    def _given_up(self) -> bool:
        if self.me.orchestrator_never_came():  # a run that never started: do not wait for ever
            return True
        if self.end_event is not None:
            return time.monotonic() - self.end_seen > COUNTS_TIMEOUT_S
        if not self._gone("orchestrator", ORCHESTRATOR_LOSS_GRACE_S):
            return False
        # gone without an end event: the others still send their counts on their way out
        others = self.expected_publishers() - {"orchestrator"}
        return (all(n in self.published or self._gone(n) for n in others)
                or time.monotonic() - self.vanished_at["orchestrator"] > COUNTS_TIMEOUT_S)

    def _wait_budget(self) -> float:
        """Block (waking each second to see if asked to stop) while the run is on; poll
        briefly once it is ending."""
        if not self.handshake.go and self.end_event is None:
            return min(1.0, self.handshake.say())  # step −1: until the orchestrator says go
        if self.end_event is None and "orchestrator" not in self.vanished_at:
            return 1.0
        return 0.2

    def stop(self) -> None:
        """Finish the trace with what was recorded so far (from another thread)."""
        self._stop.set()

    def failure(self) -> str | None:
        """One line if the trace could not be written, else None."""
        if self.write_error is None:
            return None
        return write_failure(self.write_error, self.writer.path)

    def finish(self) -> None:
        if self.writer.finished:
            return
        if self.write_error is None:
            try:
                self._finish_trace()
            except OSError as exc:  # the disk filled up as the summary and index went in
                self.write_error = exc
        if self.write_error is not None:
            self.writer.abandon()
        self.me.publish_counts()
        self.me.close()

    def _finish_trace(self) -> None:
        for samples in self.parked.values():  # senders that never announced themselves
            for sample, arrival_ns in samples:
                self.writer.write(sample.key, sample.payload, arrival_ns, foreign=True)
        self.parked.clear()
        recorded = dict(self.writer.counts)  # what arrived: the bundles count as themselves
        bundles = self.me.topics.plant_truths
        recorded[bundles] = recorded.get(bundles, 0) + self.truth_bundles
        check = recording_check(self.published, recorded)
        # on the run's keys but not from the key's owner; recorded on channels marked foreign
        check["foreign_messages"] = self.writer.foreign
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
                                         "rss_end_kb": rss_kb(), "cpu_s": time.process_time(),
                                         "inbox_backlog_max": self.backlog_max,
                                         "gc": collector.watch().report()}
        for name in self.external & set(self.participants):
            self.participants[name]["external"] = True  # --external: it joined by itself
        self.writer.metadata("participants", sorted(self.participants.values(),
                                                    key=lambda p: str(p.get("name"))))
        if self.end_event is not None:
            self.writer.metadata("end", self.end_event)
        self.writer.finish()
        replace_file(self.out / "recording.json", (json.dumps(check, indent=2) + "\n").encode())


class RecorderThread:
    """A recorder on the router's own session, in a thread of the process that hosts the router."""

    def __init__(self, scenario: Scenario, run_id: str, out: Path, session: zenoh.Session,
                 writer: TraceWriter | None = None, external: set[str] | None = None) -> None:
        """``external``: the participants `cosim run --external` did not start (their rows of
        the process table say so)."""
        self.recorder = Recorder(scenario, run_id, out, session=session, writer=writer)
        self.recorder.external = set(external or ())
        self.code: int | None = None
        self._thread = threading.Thread(target=self._run, name="cosim-recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self.code = self.recorder.run()  # a write failure is the owner's to say (failure())
        except BaseException as exc:  # a recorder fault must not pass unseen in another thread
            print(f"recorder: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            self.code = 1

    def running(self) -> bool:
        return self._thread.is_alive()

    def failure(self) -> str | None:
        """One line once the recording has failed to write its trace, else None."""
        return None if self._thread.is_alive() else self.recorder.failure()

    def finish(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` for the recorder to finish by itself, then make it finish."""
        self._thread.join(timeout)
        if self._thread.is_alive():
            self.recorder.stop()
            self._thread.join(10.0)
        return self.code
