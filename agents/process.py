"""`cosim agent --id I`: follower I's controller as its own process.

Per step k (docs/ARCHITECTURE.md, "One step"): receive the own plant's state from the orchestrator,
forward it to the out-neighbours, take the in-neighbours' (and, if pinned,
the leader's) states as the links let them through, publish the control.
Everything that arrives early is buffered by source and step; the wait for a
message blocks on the inbox, so a waiting agent uses no CPU.
"""

from __future__ import annotations

import sys
import time
import traceback
from typing import TYPE_CHECKING

from agents.links import LEADER
from agents.node import ControllerFault, FollowerNode, NumericalFault
from agents.protocol import State
from orchestrator.bus.codec import decode, encode, state_message
from orchestrator.bus.handshake import Handshake
from orchestrator.bus.participant import Participant
from orchestrator.errors import EXIT_DIVERGED, EXIT_PEER_LOST

if TYPE_CHECKING:
    from orchestrator.scenario import Scenario
FAULT_LINGER_S = 10.0  # after a numerical fault, how long to wait for the end of the run


def log_traceback(fault: BaseException) -> None:
    """The traceback of what the user's code raised (its file and line), before the one line;
    this process's stderr is its log (DIR/logs/agent-N.log)."""
    if fault.__cause__ is not None:
        traceback.print_exception(fault.__cause__, file=sys.stderr)


class RunOver(Exception):
    """The run ended (normally or not) while this agent was waiting."""

    def __init__(self, reason: str, code: int) -> None:
        super().__init__(reason)
        self.code = code


class AgentProcess:
    def __init__(self, scenario: Scenario, node_id: int, run_id: str, endpoint: str,
                 node: FollowerNode | None = None) -> None:
        """``node``: a stand-in for the scenario's node, only to measure the bus's ceiling."""
        self.scenario = scenario
        self.node = node or scenario.follower_node(node_id)
        self.id = node_id
        self.me = Participant(f"agent-{node_id}", run_id, endpoint)
        self.deadline = scenario.simulation.step_deadline
        topics = self.me.topics
        self.own_key = topics.plant_state(node_id)
        self.source_of: dict[str, int] = {topics.agent_state(j): j for j, _ in self.node.in_edges}
        if LEADER in self.node.inputs:
            self.source_of[topics.leader_state] = LEADER
        self.key_of = {source: key for key, source in self.source_of.items()}
        # key -> the participant that may publish on it, for the nonce check of every sample
        self.owner_of = {key: self._sender_of(key) for key in (self.own_key, *self.source_of)}
        self.buffer: dict[int, dict[int, State]] = {src: {} for src in self.source_of.values()}
        self.own: dict[int, tuple[float, State]] = {}
        self.lost: set[int] = set()  # in-neighbours the orchestrator declared lost
        horizon = max((hi.model.spec.delay + hi.model.spec.jitter for hi in self.node.inputs.values()),
                      default=0)
        self.horizon = horizon + 2

    def _subscribe(self) -> None:
        inbox, topics = self.me.inbox, self.me.topics
        inbox.subscribe(self.own_key, hot=True)
        for key in self.source_of:
            inbox.subscribe(key, hot=True)
        inbox.subscribe(topics.end)  # the orchestrator's events: the end, lost agents
        self.me.watch_peers()

    def _sources(self) -> set[str]:
        """Every participant whose data this agent subscribes to (the step −1 handshake's)."""
        return {"orchestrator", *(self._sender_of(key) for key in self.source_of)}

    def _sender_of(self, key: str) -> str:
        """The participant that may publish on ``key`` (for the nonce check)."""
        source = self.source_of.get(key)
        if source is None:
            return "orchestrator"  # own plant state and the events we act on
        return "leader" if source == LEADER else f"agent-{source}"

    def _receive_one(self, expect: str | None = None) -> None:
        """File one message from the inbox (``expect``: the key awaited); raise RunOver when the
        run is over."""
        received = self.me.receive(timeout=self.deadline, expect=expect)
        if received is None:
            if self.me.orchestrator_never_came():
                raise RunOver("no orchestrator appeared", EXIT_PEER_LOST)
            return  # keep waiting: the orchestrator's deadline decides about faults
        if received.alive is not None:
            name = self.me.track(received)
            if received.alive is False and name == "orchestrator":
                if self.me.end_after_loss() is None:
                    raise RunOver("the orchestrator vanished", EXIT_PEER_LOST)
                raise RunOver("end of run", 0)
            return
        key = received.key
        # `self.me.sent_by` written out: this runs for every sample of every step
        if received.sender not in self.me.peers.get(self.owner_of.get(key) or self._sender_of(key), ()):
            self.me.reject(key, "not sent by the participant that owns this key")
            return
        if key == self.me.topics.end:
            if self.me.is_end(received):
                raise RunOver("end of run", 0)
            event = decode(received.payload) or {}
            if event.get("kind") == "agent_lost" and isinstance(event.get("agent"), int):
                self.lost.add(event["agent"])
            return
        message = state_message(received.payload)
        if message is None:
            self.me.reject(key, "not a state message")
            return
        state = (message["q"], message["qd"])
        step = message["step"]
        if key == self.own_key:
            self.own.setdefault(step, (message["t"], state))
        else:
            self.buffer[self.source_of[key]].setdefault(step, state)

    def _fetch(self, source: int, step: int) -> State | None:
        """The state ``source`` sent at ``step``; None once the source is lost (hold the last)."""
        while step not in self.buffer[source]:
            if source in self.lost:
                return None
            self._receive_one(self.key_of[source])
        return self.buffer[source][step]

    def _wait_for_end(self, seconds: float) -> None:
        until = time.monotonic() + seconds
        while time.monotonic() < until:
            try:
                self._receive_one()
            except RunOver:
                return

    def _prune(self, k: int) -> None:
        for sent in self.buffer.values():
            if len(sent) > self.horizon:  # only then can a step be older than the horizon
                for step in [s for s in sent if s < k - self.horizon]:
                    del sent[step]

    def run(self) -> int:
        topics = self.me.topics
        k, code = 0, 1
        try:
            self._subscribe()
            handshake = Handshake(self.me, self._sources(), self.scenario.leaves)
            handshake.subscribe()
            self.me.announce()
            handshake.until_go()  # step −1: every in-link has carried a hello
            while True:
                while k not in self.own:
                    self._receive_one(self.own_key)
                t, own = self.own.pop(k)
                self.me.outbox.put(topics.agent_state(self.id),
                                   encode({"step": k, "t": t, "q": own[0], "qd": own[1]}))
                control = self.node.step(k, t, own, self._fetch)
                self.me.outbox.put(topics.agent_control(self.id), encode(control))
                self._prune(k)
                if self.own:  # a state of a step already done (it came twice): dropped
                    for stale in [s for s in self.own if s <= k]:
                        del self.own[stale]
                k += 1
        except RunOver as over:
            code = over.code
            if code == EXIT_PEER_LOST:
                print(f"agent {self.id}: {over}; exiting", file=sys.stderr)
        except NumericalFault as fault:
            # report, then stay until the orchestrator ends the run, so that it stops the
            # run with this reason rather than with "agent vanished"
            self.me.event("error", "numerical", str(fault), step=fault.step, t=fault.t,
                          what=fault.what)
            print(f"cosim agent: {fault}", file=sys.stderr)
            self._wait_for_end(FAULT_LINGER_S)
            code = EXIT_DIVERGED
        except ControllerFault as fault:  # the controller itself failed: an error, not a divergence
            self.me.event("error", "controller", str(fault), step=k, t=k * self.scenario.h)
            log_traceback(fault)
            print(f"cosim agent: {fault}", file=sys.stderr)
            self._wait_for_end(FAULT_LINGER_S)
            code = 1
        finally:
            try:
                self.node.close()
            except ControllerFault as fault:  # a close() that raised: said, the run's counts kept
                log_traceback(fault)
                print(f"cosim agent: {fault}", file=sys.stderr)
                code = code or 1
            self.me.publish_counts()
            self.me.close()
        return code
