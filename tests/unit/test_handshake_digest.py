"""The step −1 handshake compares scenarios by digest: every hello carries the digest of the
sender's scenario and only every FULL_EVERY-th its leaves. A participant that differs is named,
with its keys, once its leaves have come, and until then step 0 waits for it; each
(participant, digest) is compared key by key once. Before, every hello carried the leaves and
was compared with every other participant's: at N = 50 the orchestrator spent over ten minutes
(and 7 GB of queued hellos) before step 0."""

from __future__ import annotations

from types import SimpleNamespace

import orjson

from orchestrator.bus import handshake as handshake_module
from orchestrator.bus.codec import encode
from orchestrator.bus.handshake import FULL_EVERY, WIRE_VERSION, Handshake, scenario_digest
from orchestrator.bus.mailbox import Received
from orchestrator.bus.topics import Topics

MINE = {"links.default.p": 0.1, "simulation.step": 0.001, "graph.followers": 5}


def _me() -> SimpleNamespace:
    return SimpleNamespace(topics=Topics("hs"), name="orchestrator", sent_by=lambda received, name: True)


def _hello(name: str, leaves: dict, full: bool, wire: int | None = WIRE_VERSION) -> Received:
    hello = {"waiting": [], "go": False, "digest": scenario_digest(leaves)}
    if wire is not None:
        hello["wire"] = wire
    if full:
        hello["scenario"] = leaves
    return Received(Topics("hs").hello(name), encode(hello))


def test_the_same_scenario_is_ready_without_comparing_keys(monkeypatch) -> None:
    compared = []
    monkeypatch.setattr(handshake_module, "scenario_differences", lambda *a: compared.append(a) or "")
    hs = Handshake(_me(), {"agent-1", "agent-2"}, MINE)
    for _ in range(3 * FULL_EVERY):
        for name in ("agent-1", "agent-2"):
            assert hs.note(_hello(name, dict(MINE), full=False))
            assert hs.disagreement() is None
    assert hs.ready({"agent-1", "agent-2"}) and compared == []


def test_one_that_differs_is_held_until_its_keys_come_then_named_once(monkeypatch) -> None:
    real, compared = handshake_module.scenario_differences, []
    monkeypatch.setattr(handshake_module, "scenario_differences",
                        lambda *a: compared.append(a) or real(*a))
    other = {**MINE, "links.default.p": 0.0}
    hs = Handshake(_me(), {"agent-1", "agent-2"}, MINE)
    hs.note(_hello("agent-1", dict(MINE), full=False))
    hs.note(_hello("agent-2", other, full=False))  # its digest differs, its keys not here yet
    assert hs.disagreement() is None
    assert not hs.ready({"agent-1", "agent-2"})  # step 0 waits for the keys
    for _ in range(5):
        hs.note(_hello("agent-2", other, full=True))
        line = hs.disagreement()
        assert line is not None and "agent-2 resolved another scenario" in line
        assert "links.default.p = 0.0 there, 0.1 here" in line
    assert len(compared) == 1


def test_every_tenth_hello_carries_the_leaves() -> None:
    said = []
    me = _me()
    me.nonce = "n"
    me.session = SimpleNamespace(put=lambda key, payload, attachment: said.append(payload))
    me.missing = lambda: []
    hs = Handshake(me, set(), MINE)
    for _ in range(2 * FULL_EVERY):
        hs.say(go=True)
    full = [i for i, payload in enumerate(said) if "scenario" in orjson.loads(payload)]
    assert full == [0, FULL_EVERY]  # absent from the others, never null (docs/WIRE.md)
    assert all(orjson.loads(p)["digest"] == scenario_digest(MINE) for p in said)
    assert all(orjson.loads(p)["wire"] == WIRE_VERSION for p in said)


def test_another_wire_version_or_none_is_named() -> None:
    """docs/WIRE.md: a participant of another wire version is refused by name before step 0,
    whatever its scenario; so is one whose hello says no version (an older cosim)."""
    for wire, said in ((2, "wire version 2"), (None, "no wire version")):
        hs = Handshake(_me(), {"agent-1"}, MINE)
        hs.note(_hello("agent-1", dict(MINE), full=True, wire=wire))
        line = hs.disagreement()
        assert line is not None and line.startswith(f"agent-1 speaks {said}, the orchestrator "
                                                    f"wire version {WIRE_VERSION}"), line
