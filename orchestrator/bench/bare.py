"""The bare lockstep: the run's own processes, topics and message sizes, without the work.

`cosim bench` measures the bus's ceiling on this machine by running the real
process loops (orchestrator, agents, leader, recorder) with stand-ins for the
work they do between messages: no FMU (`BarePlant`), no controller maths or
link model (`BareNode`), no leader dynamics (`BareLeader`), no MCAP writing
(`CountingWriter`). The messages keep their fields and their sizes, so what
is left is the cost of moving them. A full run's steps/s divided by this
ceiling says how much of the bus's speed the project's own work leaves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agents.node import FollowerNode
from agents.protocol import State
from leader.generator import CommandGenerator
from orchestrator.scenario import Scenario
from plant_fmu.adapter import PlantOutputs

# Numbers with as many digits as a real run's, so that every payload keeps its size.
_Q, _QD, _F, _U = 0.12345678901234567, -0.9876543210987654, 3.141592653589793, -12.345678901234567


class BarePlant:
    """In place of a PlantFMU: the same outputs every step."""

    def __init__(self) -> None:
        self._outputs = PlantOutputs(q=_Q, qd=_QD, f=_F)

    def outputs(self) -> PlantOutputs:
        return self._outputs

    def do_step(self, _torque: float, _h: float) -> PlantOutputs:
        return self._outputs

    def close(self) -> None:
        pass


def bare_plants(scenario: Scenario) -> dict[int, Any]:
    return {i: BarePlant() for i in scenario.followers}


class BareNode(FollowerNode):
    """In place of a follower's node: waits for every in-neighbour's state of this step (as a
    lossless link would deliver it), then returns a control message of the real shape."""

    def __init__(self, node: FollowerNode) -> None:
        super().__init__(node.controller, node.in_edges, node.inputs, node.node, node.h,
                         node.pinning_gain, node.protocol)
        self._weights = [_U] * int(node.controller.law.basis.size)

    def step(self, k: int, t: float, own: State, fetch: Any) -> dict[str, Any]:
        for source in self.inputs:
            fetch(source, k)
        return {"step": k, "t": t, "u": _U, "e1": _Q, "e2": _QD, "r": _F, "f_hat": _U,
                "W": self._weights,
                "links": [{"from": source, "fate": "delivered", "age": 0} for source in self.inputs]}


class BareLeader(CommandGenerator):
    """In place of the leader's generator: the same message fields, no dynamics."""

    def message(self) -> dict[str, float | int]:
        return {"step": self.step_index, "t": self.step_index * self.h, "q": _Q, "qd": _QD,
                "u0": _U, "reference": _F}

    def advance(self) -> None:
        self.step_index += 1


def bare_leader(scenario: Scenario) -> BareLeader:
    real = scenario.leader_generator()
    return BareLeader(real.params, real.reference, scenario.h)


class CountingWriter:
    """In place of the MCAP TraceWriter: counts what it is given, writes nothing."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self.counts: dict[str, int] = {}
        self.foreign = 0
        self.messages = 0
        self.finished = False

    def write(self, topic: str, _data: bytes, _log_time_ns: int, foreign: bool = False,
              message: dict[str, Any] | None = None) -> None:  # TraceWriter.write's signature
        self.messages += 1
        if foreign:
            self.foreign += 1
        else:
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def metadata(self, _name: str, _value: Any) -> None:
        pass

    def finish(self) -> None:
        self.finished = True
