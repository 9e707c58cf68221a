"""The step −1 handshake: before step 0, every publisher–subscriber pair of the run has carried a message.

A participant declares its data subscriptions first, then its handshake
subscriptions (`Handshake.subscribe`), then its liveliness token. From then on
it says hello on ``cosim-hello/<run>/<name>`` every HELLO_PERIOD_S, naming the
sources it has not heard a hello from yet: its sources are the participants
whose data it subscribes to (an agent: the orchestrator, its in-neighbours and,
if pinned, the leader; the leader: the orchestrator; the orchestrator and the
recorder: everyone). A subscriber's declarations reach a publisher in the order
they were made, so a hello that got through says the data subscriptions before
it are in place on the same path. The orchestrator starts step 0 only once
every participant has said it is waiting for nobody; it then says go, and
everyone stops saying hello.

In the peer mesh the router forwards nothing between two peers
(`orchestrator.bus.session.open_router`), so a hello between two processes
travels their direct link and nothing else: the handshake proves each needed
link is up before step 0, and a pair that never links up is named at start-up
instead of stalling the run at step 0.

Every hello also carries the digest of the sender's resolved scenario, and every
FULL_EVERY-th hello (the first included) the scenario itself, key by key (``scenario``: the
leaves of `orchestrator.scenario.fingerprint`). Each process resolves it from its own
command line, so the orchestrator starts step 0 only with participants whose digest
equals its own, and otherwise names the participant and the keys that differ
(`disagreement`) once a hello with the leaves has come. Only the digest in every hello: at
N = 50, 52 participants' full leaves 20 times a second kept the orchestrator decoding and
comparing for over ten minutes (and 7 GB of hellos queued) before step 0.

Hellos are sent with ``session.put``, outside the recorded prefix and outside
the outbox's counts: the trace of steps ≥ 0 is the same with or without them.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Iterable
from typing import Any

from orchestrator.bus.codec import decode, encode
from orchestrator.bus.collector import settle
from orchestrator.bus.mailbox import Received
from orchestrator.bus.participant import Participant

# The version of the wire (docs/WIRE.md) every hello says it speaks: a participant that says
# another, or none, is refused before step 0, by name. Raise it with every change to a key,
# a field or the lifecycle that a participant written from docs/WIRE.md would notice.
WIRE_VERSION = 1
HELLO_PERIOD_S = 0.05  # how often a participant says hello until the orchestrator says go
FULL_EVERY = 10  # every this many hellos (0.5 s) carry the whole scenario, the others its digest
NAMED_KEYS = 3  # keys a disagreement names with their values
LISTED_KEYS = 8  # and the next ones it names without; the rest are only counted


def scenario_digest(leaves: dict[str, Any]) -> str:
    """What every hello carries of the sender's scenario: the digest of its leaves (sorted JSON:
    1 and 1.0 differ, as in `scenario_differences`)."""
    return "sha256:" + hashlib.sha256(json.dumps(leaves, sort_keys=True).encode()).hexdigest()[:16]


class Handshake:
    """One participant's side of the step −1 handshake."""

    def __init__(self, me: Participant, sources: Iterable[str],
                 scenario: dict[str, Any] | None = None) -> None:
        """``scenario``: this process's resolved scenario, key by key (`Scenario.leaves`)."""
        self.me = me
        self.sources = set(sources)
        self.scenario = scenario
        self.digest = None if scenario is None else scenario_digest(scenario)
        self.digests: dict[str, Any] = {}  # participant -> the digest its last hello carried
        self.wires: dict[str, Any] = {}  # participant -> the wire version its last hello said
        self.scenarios: dict[str, Any] = {}  # participant -> the scenario its last full hello carried
        self._differences: dict[tuple[str, str], str] = {}  # (participant, digest) -> the keys
        self._said = 0  # hellos said
        self.heard: set[str] = set()  # sources whose hello reached us
        self.waiting: dict[str, list[str]] = {}  # participant -> the sources it last said it waits for
        self.go = False  # the orchestrator said go: step 0 is on its way
        self.began = time.monotonic()
        self._next_hello = 0.0
        self._subscribers: list[object] = []

    def subscribe(self, everyone: bool = False) -> None:
        """Declared after the data subscriptions, before the token (see the module's docstring)."""
        topics = self.me.topics
        for key in [topics.hello("*")] if everyone else sorted(map(topics.hello, self.sources)):
            self._subscribers.append(self.me.inbox.subscribe(key))

    def finish(self) -> None:
        """Step 0 is on: stop listening to hellos, and drop those still on their way. The number
        of direct links to other peers goes into the participant's row of the trace's process
        table (0 for a client of the router)."""
        self.me.identity["peer_links_at_step0"] = len(list(self.me.session.info.peers_zid()))
        settle()  # the garbage collector's start-up heap frozen (orchestrator/bus/collector.py)
        for subscriber in self._subscribers:
            self.me.inbox.unsubscribe(subscriber)
        self._subscribers.clear()
        self.me.dropped_prefixes += (self.me.topics.hello(""),)

    def missing(self) -> list[str]:
        return sorted(self.sources - self.heard)

    def say(self, go: bool = False) -> float:
        """Say hello if one is due (at once with ``go``); seconds until the next one is due."""
        now = time.monotonic()
        if go or now >= self._next_hello:
            hello: dict[str, Any] = {"wire": WIRE_VERSION, "waiting": self.missing(), "go": go,
                                     "digest": self.digest}
            if self._said % FULL_EVERY == 0 and self.scenario is not None:
                hello["scenario"] = self.scenario  # absent, never null (docs/WIRE.md)
            self.me.session.put(self.me.topics.hello(self.me.name), encode(hello),
                                attachment=self.me.nonce.encode())
            self._next_hello = now + HELLO_PERIOD_S
            self._said += 1
        return max(0.0, self._next_hello - now)

    def note(self, received: Received) -> bool:
        """File ``received`` if it is a hello; whether it was one.

        A hello counts only from the nonce of its sender's token; one that came
        before the token (or from anyone else) is ignored: the next will do.
        """
        name = self.me.topics.hello_sender(received.key)
        if name is None or received.alive is not None:
            return False
        message = decode(received.payload)
        if not self.me.sent_by(received, name) or not isinstance(message, dict):
            return True
        self.heard.add(name)
        self.wires[name] = message.get("wire")
        self.digests[name] = message.get("digest")
        if isinstance(message.get("scenario"), dict):
            self.scenarios[name] = message["scenario"]
        waiting = message.get("waiting")
        if isinstance(waiting, list):
            self.waiting[name] = [str(source) for source in waiting]
        if name == "orchestrator" and message.get("go") is True:
            self.go = True
        return True

    def ready(self, names: Iterable[str]) -> bool:
        """Whether each of ``names`` has said it waits for nobody with our scenario's digest, and
        we have heard all our sources."""
        names = list(names)
        same = self.digest is None or all(self.digests.get(name) == self.digest for name in names)
        return not self.missing() and same and all(self.waiting.get(name) == [] for name in names)

    def disagreement(self) -> str | None:
        """The first participant heard whose scenario is not ours, and how, in one line (None
        while the one that differs has not yet sent a hello with its keys: `ready` waits)."""
        for name in sorted(self.wires):
            theirs = self.wires[name]
            if theirs != WIRE_VERSION:
                said = f"wire version {theirs}" if isinstance(theirs, int) and not isinstance(
                    theirs, bool) else "no wire version"
                return (f"{name} speaks {said}, the {self.me.name} wire version {WIRE_VERSION} "
                        f"(docs/WIRE.md); run every participant at the same version")
        if self.digest is None:
            return None
        for name in sorted(self.digests):
            theirs = self.digests[name]
            if theirs == self.digest:
                continue
            if not isinstance(theirs, str):
                return f"{name}'s hello carried no scenario to compare (another version of cosim?)"
            if (name, theirs) not in self._differences and name in self.scenarios:
                self._differences[(name, theirs)] = scenario_differences(self.scenario or {},
                                                                         self.scenarios[name])
            if differing := self._differences.get((name, theirs)):
                return (f"{name} resolved another scenario than the {self.me.name}: "
                        f"{differing}; start every process with the same scenario and options")
        return None

    def unmatched(self, names: Iterable[str]) -> str:
        """Who has not heard from whom, in one line (for the start-up fault)."""
        gaps = [f"{self.me.name} from {', '.join(self.missing())}"] if self.missing() else []
        for name in sorted(names):
            waiting = self.waiting.get(name)
            if waiting is None:
                gaps.append(f"{name} said no hello")
            elif waiting:
                gaps.append(f"{name} from {', '.join(waiting)}")
        return "; ".join(gaps) or "nobody"

    def until_go(self) -> None:
        """Say hello until the orchestrator says go, sends anything else (the run has begun, or
        ended), or vanishes. What arrives meanwhile is given back to the participant's
        `receive`, in order, for the process's own loop."""
        kept: list[Received] = []
        try:
            while not self.go:
                received = self.me.receive(timeout=self.say())
                if received is None:
                    if self.me.orchestrator_never_came():
                        return
                    continue
                if self.note(received):
                    continue
                kept.append(received)
                if received.alive is None and self.me.sent_by(received, "orchestrator"):
                    return
                if received.alive is False and received.key.startswith(
                        self.me.topics.alive_of("orchestrator")[:-1]):
                    return
        finally:
            self.me.give_back(kept)
            self.finish()


def _shown(value: Any) -> str:
    return "(absent)" if value is None else json.dumps(value)


def scenario_differences(mine: dict[str, Any], theirs: dict[str, Any]) -> str:
    """The keys on which two resolved scenarios differ, the first few with both values
    (``links.default.p = 0.0 there, 0.1 here``); '' if none."""
    keys = sorted(key for key in mine.keys() | theirs.keys()
                  if json.dumps(mine.get(key)) != json.dumps(theirs.get(key)))
    named = [f"{key} = {_shown(theirs.get(key))} there, {_shown(mine.get(key))} here"
             for key in keys[:NAMED_KEYS]]
    rest = keys[NAMED_KEYS:]
    listed = ", ".join(rest[:LISTED_KEYS]) + (", ..." if len(rest) > LISTED_KEYS else "")
    more = f" (and {len(rest)} more keys: {listed})" if rest else ""
    return "; ".join(named) + more
