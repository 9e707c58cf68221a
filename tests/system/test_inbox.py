"""The inbox on a real Zenoh bus (a router and a client session on loopback): the main loop pulls
its hot subscriptions' channels itself; a cold subscription's sample or a liveliness change wakes
it while it waits on a hot channel; a deadline ends the wait with None."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from orchestrator.bus.mailbox import Inbox, QueueInbox, Received, wake_key
from orchestrator.bus.session import free_loopback_port, open_router, open_session

WAIT_S = 30.0  # generous: a loaded CI machine


@pytest.fixture()
def bus() -> Iterator[tuple[Any, Any]]:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint)
    listener, talker = open_session(endpoint), open_session(endpoint)
    try:
        yield listener, talker
    finally:
        listener.close()
        talker.close()
        router.close()


def _get_until(inbox: Inbox, wanted: Any, overall: float = WAIT_S) -> Received:
    until = time.monotonic() + overall
    while time.monotonic() < until:
        received = inbox.get(timeout=1.0)
        if received is not None and wanted(received):
            return received
    raise AssertionError("nothing wanted came")


def test_hot_samples_come_in_order_with_their_sender(bus: tuple[Any, Any]) -> None:
    listener, talker = bus
    inbox = Inbox(listener)
    assert not isinstance(inbox, QueueInbox)
    inbox.subscribe("inbox-test/a", hot=True)
    inbox.subscribe("inbox-test/b", hot=True)
    publisher = talker.declare_publisher("inbox-test/a")
    # the subscription reaches the talker through the router: send until the first one arrives
    first = None
    until = time.monotonic() + WAIT_S
    while first is None and time.monotonic() < until:
        publisher.put(b"probe", attachment=b"nonce-1")
        first = inbox.get(timeout=0.2, expect="inbox-test/a")
    assert first is not None and first.sender == b"nonce-1"
    while inbox.get(timeout=0.2) is not None:
        pass  # the other probes
    for i in range(100):
        publisher.put(str(i).encode(), attachment=b"nonce-1")
    got = [_get_until(inbox, lambda r: r.key == "inbox-test/a").payload for _ in range(100)]
    assert got == [str(i).encode() for i in range(100)]
    inbox.close()


def test_a_deadline_ends_the_wait_on_a_silent_channel(bus: tuple[Any, Any]) -> None:
    listener, _ = bus
    inbox = Inbox(listener)
    inbox.subscribe("inbox-test/silent", hot=True)
    assert inbox.get(timeout=0.3) is None
    assert inbox.get(timeout=0.0) is None
    inbox.close()


@pytest.mark.parametrize("cold", ["liveliness", "subscription"])
def test_a_cold_sample_wakes_a_wait_on_a_hot_channel(bus: tuple[Any, Any], cold: str) -> None:
    """The main loop blocks on a hot channel with no deadline; only a wake-up can end that wait."""
    listener, talker = bus
    inbox = Inbox(listener)
    inbox.subscribe("inbox-test/hot", hot=True)
    if cold == "liveliness":
        inbox.watch_liveliness("inbox-test-alive/**")
    else:
        inbox.subscribe("inbox-test/cold")
    got: list[Received | None] = []
    waiter = threading.Thread(target=lambda: got.append(inbox.get(timeout=None, expect="inbox-test/hot")),
                              daemon=True)
    waiter.start()
    token = None
    until = time.monotonic() + WAIT_S
    if cold == "liveliness":
        token = talker.liveliness().declare_token("inbox-test-alive/someone")
    while waiter.is_alive() and time.monotonic() < until:
        if cold == "subscription":
            talker.put("inbox-test/cold", b"cold")
        waiter.join(0.2)
    assert not waiter.is_alive(), "the wait on the hot channel was never woken"
    assert got and got[0] is not None
    assert got[0].alive is True if cold == "liveliness" else got[0].payload == b"cold"
    if token is not None:
        token.undeclare()
    inbox.close()


def test_a_wake_key_is_matched_by_its_subscription() -> None:
    assert wake_key("cosim/r/**") == "cosim/r/_wake"
    assert wake_key("cosim/r/agent/*/control") == "cosim/r/agent/_wake/control"
    assert wake_key("cosim/r/plant/3/state") == "cosim/r/plant/3/state"
