"""`cosim reference`: the whole network in one process, no bus — the oracle.

The loop is the lockstep of docs/ARCHITECTURE.md step by step, with messages
handed over in memory instead of over Zenoh. It builds every message exactly
as the agent, leader and orchestrator processes do and writes them to the
same trace contract, so a lossless distributed run must reproduce it bit for
bit, and a lossy one too: the links are modelled by the receivers from the
same seeds (`agents.links`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.divergence import Diverged, check_states
from agents.links import LEADER
from agents.node import ControllerFault, FollowerNode
from agents.protocol import State
from leader.generator import CommandGenerator
from orchestrator.bus.codec import encode
from orchestrator.bus.topics import Topics
from orchestrator.errors import TRACE_FILE
from orchestrator.run.plants import PlantFault, open_plants, plant_messages, step_plant
from orchestrator.scenario import Scenario
from orchestrator.trace.metadata import write_run_metadata
from orchestrator.trace.writer import TraceWriter
from plant_fmu.adapter import PlantFMU, PlantOutputs

# Sees every message as it is made, (topic, message), besides or instead of the trace:
# `cosim sweep` computes a point's metrics with it and writes no trace.
Tap = Callable[[str, dict[str, Any]], None]


class History:
    """What each node has sent, by send step: the reference's stand-in for the bus."""

    def __init__(self, horizon: int) -> None:
        self.horizon = horizon
        self._sent: dict[tuple[int, int], State] = {}

    def put(self, source: int, step: int, state: State) -> None:
        self._sent[(source, step)] = state
        self._sent.pop((source, step - self.horizon), None)

    def fetch(self, source: int, step: int) -> State:
        return self._sent[(source, step)]


@dataclass
class Network:
    """Everything the reference steps: nodes, leader, plants, what was sent, and the trace."""

    scenario: Scenario
    topics: Topics
    writer: TraceWriter | None
    nodes: dict[int, FollowerNode]
    leader: CommandGenerator
    plants: dict[int, PlantFMU]
    history: History
    outputs: dict[int, PlantOutputs]
    step_ns: int
    tap: Tap | None = None

    def write(self, topic: str, message: dict, k: int) -> None:
        if self.writer is not None:
            # nothing is received in one process: publish time = log time = simulated time
            self.writer.write(topic, encode(message), k * self.step_ns, message=message)
        if self.tap is not None:
            self.tap(topic, message)


def link_horizon(nodes: dict[int, FollowerNode]) -> int:
    """How many steps back a receiver may still ask for: the longest delay plus jitter, plus 2."""
    return 2 + max((held.model.spec.delay + held.model.spec.jitter
                    for node in nodes.values() for held in node.inputs.values()), default=0)


def run_reference(scenario: Scenario, out_dir: Path | None, run_id: str, tap: Tap | None = None) -> dict:
    """Run the scenario in-process; write out_dir/trace.mcap (none if out_dir is None) and
    hand every message to ``tap``; return the wall time, the error if any, the step it
    happened at (None without an error), and the verdict if the run diverged
    (`agents.divergence`: a state beyond the bounds, a NaN or inf). A plant that fails
    otherwise is an error that ends the run too."""
    network = open_network(scenario, out_dir, run_id, tap)
    started = time.perf_counter()
    error: str | None = None
    diverged: Diverged | None = None
    k = 0
    try:
        for k in range(scenario.steps):
            step(network, k)
        k = scenario.steps
    except Diverged as exc:  # NumericalFault (a control) included
        diverged, error, k = exc, str(exc), exc.step
    except PlantFault as exc:
        error = f"{exc} at step {k} (t = {k * scenario.h:g} s)"
    except ControllerFault as exc:  # its message names the agent, the protocol and the step
        error = str(exc)
    finally:
        for plant in network.plants.values():
            plant.close()
        for node in network.nodes.values():
            node.close()
        wall = time.perf_counter() - started
        if error:
            network.write(network.topics.events("reference"),
                          {"t": k * scenario.h, "step": k, "level": "error", "source": "reference",
                           "kind": "diverged" if diverged else "numerical", "message": error}, k)
        if network.writer is not None:
            network.writer.metadata("end", end_record(k, error, diverged and diverged.record()))
            network.writer.finish()
    return {"wall_time_s": wall, "error": error, "error_step": k if error else None,
            "diverged": diverged.record() if diverged else None}


def end_record(steps: int, error: str | None, diverged: dict | None) -> dict:
    """The trace's "end" metadata record of a reference run, as a distributed run's recorder
    writes the orchestrator's end event: how many steps ran and how the run ended."""
    return {"ok": error is None, "steps": steps, "outcome": "ok" if error is None else error,
            **({"diverged": diverged} if diverged else {})}


def trace_records(scenario: Scenario, result: dict[str, Any]) -> dict[str, Any]:
    """What the metadata records of this run's trace would say that the metrics read
    (`SyncMetrics.result`), for a run that wrote no trace: so that its metrics are the trace's."""
    sim = scenario.simulation
    return {"run": {"step": scenario.h, "steps": scenario.steps},
            "scenario": {"simulation": {"divergence_bound": sim.divergence_bound,
                                        "divergence_velocity_bound": sim.divergence_velocity_bound}},
            "end": end_record(result["error_step"] if result["error"] else scenario.steps,
                              result["error"], result["diverged"])}


def open_network(scenario: Scenario, out_dir: Path | None, run_id: str, tap: Tap | None = None) -> Network:
    nodes = {i: scenario.follower_node(i) for i in scenario.followers}
    writer = None
    if out_dir is not None:
        writer = TraceWriter(out_dir / TRACE_FILE, scenario=scenario, run_id=run_id)
        write_run_metadata(writer, scenario, run_id, mode="reference")
    plants = open_plants(scenario)
    return Network(scenario, Topics(run_id), writer, nodes, scenario.leader_generator(), plants,
                   History(link_horizon(nodes)), {i: plant.outputs() for i, plant in plants.items()},
                   round(scenario.h * 1e9), tap)


def step(net: Network, k: int) -> None:
    """Step k of the lockstep, in the order the processes do it."""
    t = k * net.scenario.h
    topics = net.topics
    # 0. has the run left the bounds? Checked before anything of step k is said (as the lockstep)
    check_states(k, t, net.outputs, (net.leader.q, net.leader.qd), net.scenario.divergence_bounds)
    net.write(topics.clock, {"step": k, "t": t}, k)
    # 1. the plants' measured states and the leader's state at t_k
    for i, out in net.outputs.items():
        state, truth = plant_messages(k, t, out)
        net.write(topics.plant_state(i), state, k)
        if truth is not None:
            net.write(topics.plant_truth(i), truth, k)
    leader_message = net.leader.message()
    net.write(topics.leader_state, leader_message, k)
    net.history.put(LEADER, k, (leader_message["q"], leader_message["qd"]))
    # 2. each agent forwards its own state to its out-neighbours
    for i, out in net.outputs.items():
        net.write(topics.agent_state(i), {"step": k, "t": t, "q": out.q, "qd": out.qd}, k)
        net.history.put(i, k, (out.q, out.qd))
    # 3. each agent computes its control from what its links let through
    torques = {}
    for i, node in net.nodes.items():
        control = node.step(k, t, (net.outputs[i].q, net.outputs[i].qd), net.history.fetch)
        net.write(topics.agent_control(i), control, k)
        torques[i] = control["u"]
    # 4. zero-order hold over [t_k, t_k + h]
    for i, plant in net.plants.items():
        net.outputs[i] = step_plant(i, plant, torques[i], k, net.scenario.h)
    net.leader.advance()
