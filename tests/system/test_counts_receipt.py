"""The end-of-run handshake: a process closes only once the recorder has its counts.

On a real router, with two participants: "agent-1" publishes its counts, and a
participant named "recorder" either acknowledges them (as `Recorder` does when it
files a count message) or stays silent (a recorder that is gone).
"""

from __future__ import annotations

import threading
import time

import pytest

from orchestrator.bus.participant import COUNTS_ACK_TIMEOUT_S, COUNTS_RESEND_S, Participant
from orchestrator.bus.session import free_loopback_port, open_router

pytestmark = pytest.mark.system


def _meet(a: Participant, b: Participant) -> None:
    """Until each has seen the other's liveliness token."""
    deadline = time.monotonic() + 10.0
    while not (a.peers.get(b.name) and b.peers.get(a.name)):
        assert time.monotonic() < deadline, "the two participants never saw each other"
        for p in (a, b):
            p.receive(timeout=0.05)


@pytest.fixture()
def pair():
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint)
    agent = Participant("agent-1", "receipt", endpoint)
    recorder = Participant("recorder", "receipt", endpoint)
    for p in (agent, recorder):
        p.inbox.subscribe(p.topics.all)
        p.watch_peers()
        p.announce()
    _meet(agent, recorder)
    yield agent, recorder
    agent.close()
    recorder.close()
    router.close()


def _counts_seen(recorder: Participant, acknowledge: bool, stop: threading.Event) -> list[float]:
    seen: list[float] = []
    while not stop.is_set():
        received = recorder.receive(timeout=0.05)
        if received is not None and received.alive is None and recorder.topics.is_count(received.key):
            seen.append(time.monotonic())
            if acknowledge:
                recorder.acknowledge_counts("agent-1")
    return seen


@pytest.mark.parametrize("acknowledge", [True, False])
def test_counts_are_sent_until_the_recorder_acknowledges(pair, acknowledge: bool) -> None:
    agent, recorder = pair
    stop = threading.Event()
    seen: list[float] = []
    listener = threading.Thread(target=lambda: seen.extend(_counts_seen(recorder, acknowledge, stop)))
    listener.start()
    started = time.monotonic()
    agent.publish_counts()
    took = time.monotonic() - started
    time.sleep(2 * COUNTS_RESEND_S)  # anything sent late would arrive by now
    stop.set()
    listener.join()
    if acknowledge:
        assert len(seen) == 1, "acknowledged counts must not be sent again"
        assert took < COUNTS_ACK_TIMEOUT_S
    else:
        # sent once, then again every COUNTS_RESEND_S until the timeout
        assert len(seen) >= COUNTS_ACK_TIMEOUT_S / COUNTS_RESEND_S - 1, seen
        assert took >= COUNTS_ACK_TIMEOUT_S


def test_an_acknowledgement_from_anyone_but_the_recorder_is_ignored(pair) -> None:
    agent, recorder = pair
    impostor = Participant("agent-2", "receipt", endpoint=None, session=recorder.session)
    stop = threading.Event()

    def forge() -> None:
        while not stop.is_set():
            impostor.acknowledge_counts("agent-1")
            time.sleep(0.05)

    forger = threading.Thread(target=forge)
    forger.start()
    started = time.monotonic()
    agent.publish_counts()
    stop.set()
    forger.join()
    assert time.monotonic() - started >= COUNTS_ACK_TIMEOUT_S


def test_a_recorder_that_leaves_is_not_waited_for(pair) -> None:
    """Its token going away (it finished, or died) ends the wait at once."""
    agent, recorder = pair
    def leave() -> None:
        recorder._token.undeclare()
        recorder._token = None

    threading.Timer(0.3, leave).start()
    started = time.monotonic()
    agent.publish_counts()
    assert time.monotonic() - started < COUNTS_ACK_TIMEOUT_S - 1.0
