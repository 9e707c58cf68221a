"""`cosim leader`: the command generator as its own process, stepped by the orchestrator's clock."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

from leader.generator import CommandGenerator
from orchestrator.bus.codec import clock_message, encode
from orchestrator.bus.handshake import Handshake
from orchestrator.bus.participant import Participant
from orchestrator.errors import EXIT_PEER_LOST

if TYPE_CHECKING:
    from orchestrator.scenario import Scenario


def run_leader(scenario: Scenario, run_id: str, endpoint: str,
               generator: CommandGenerator | None = None) -> int:
    """``generator``: a stand-in for the scenario's, only to measure the bus's ceiling."""
    leader = generator or scenario.leader_generator()
    me = Participant("leader", run_id, endpoint)
    topics = me.topics
    code = 0
    try:
        me.inbox.subscribe(topics.clock, hot=True)
        me.inbox.subscribe(topics.end)
        me.watch_peers()
        handshake = Handshake(me, {"orchestrator"}, scenario.leaves)
        handshake.subscribe()
        me.announce()
        handshake.until_go()  # step −1: the orchestrator's messages reach us
        while True:
            received = me.receive(timeout=5.0)
            if received is None:
                if me.orchestrator_never_came():
                    print("leader: no orchestrator appeared; exiting", file=sys.stderr)
                    code = EXIT_PEER_LOST
                    break
                continue
            if received.alive is not None:
                if me.track(received) == "orchestrator" and received.alive is False:
                    if me.end_after_loss() is None:
                        print("leader: the orchestrator vanished; exiting", file=sys.stderr)
                        code = EXIT_PEER_LOST
                    break
                continue
            if not me.sent_by(received, "orchestrator"):
                me.reject(received.key, "not sent by the orchestrator")
                continue
            if received.key == topics.end:
                if me.is_end(received):
                    break
                continue
            tick = clock_message(received.payload)
            if tick is None or tick["step"] != leader.step_index:
                me.reject(received.key, "not the next clock tick")
                continue
            # x_0(t_k) is published at tick k, then the generator moves on to t_k + h.
            me.outbox.put(topics.leader_state, encode(leader.message()))
            leader.advance()
    finally:
        me.publish_counts()
        me.close()
    return code
