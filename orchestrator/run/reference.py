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

from agents import usercode
from agents.divergence import Diverged, check_states
from agents.links import LEADER
from agents.node import ControllerFault, FollowerNode
from agents.protocol import State
from leader.generator import CommandGenerator
from orchestrator.bus.codec import encode
from orchestrator.bus.topics import Topics
from orchestrator.errors import TRACE_FILE, Terminated
from orchestrator.run.plants import (
    PlantFault,
    close_plants,
    open_plants,
    plant_messages,
    plant_names,
    step_plant,
)
from orchestrator.run.supervision import on_hang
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


def run_reference(scenario: Scenario, out_dir: Path | None, run_id: str, tap: Tap | None = None,
                  log: Callable[[BaseException], None] | None = None) -> dict:
    """Run the scenario in-process; write out_dir/trace.mcap (none if out_dir is None) and
    hand every message to ``tap``; return the wall time, the error if any, the step it
    happened at (None without an error), and the verdict if the run diverged
    (`agents.divergence`: a state beyond the bounds, a NaN or inf). A plant that fails
    otherwise, or a controller, is an error that ends the run too; ``log`` is given the
    exception of a failure of user code (its traceback, the user's file and line).

    Whatever ends the run, the trace is finished with an `end` record that says how: an
    interrupt (SIGTERM, Ctrl-C) is recorded as such and returned (``interrupt``), an error of
    ours recorded and raised."""
    network = open_network(scenario, out_dir, run_id, tap)
    started = time.perf_counter()
    error: str | None = None
    diverged: Diverged | None = None
    uncaught: BaseException | None = None
    k = 0

    def finish_on_hang(line: str, call: usercode.Call) -> None:  # the watchdog's: main thread hung
        _finish(network, call.step if call.step >= 0 else k, line, "hung")
        usercode.set_info(trace_finished=True)

    with on_hang(finish_on_hang):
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
            if log is not None:
                log(exc)
        except BaseException as exc:  # an interrupt, or a fault of ours: recorded as it is
            uncaught = exc
            error = f"{interruption(exc)} at step {k} (t = {k * scenario.h:g} s)"
            if not isinstance(exc, KeyboardInterrupt):
                raise  # ours: its traceback is the report, once the trace is finished
        finally:
            wall = time.perf_counter() - started
            closing = _close_all(network)
            if closing is not None:
                if log is not None:
                    log(closing)
                error = error or str(closing)
            kind = "diverged" if diverged else "interrupted" if uncaught else "numerical"
            _finish(network, k, error, kind, diverged)
    return {"wall_time_s": wall, "error": error, "error_step": k if error else None,
            "diverged": diverged.record() if diverged else None,
            "interrupt": uncaught}  # the caller raises it once it has said what was recorded


def _finish(network: Network, k: int, error: str | None, kind: str,
            diverged: Diverged | None = None) -> None:
    """The error event if any, the `end` record and the trace's summary; once."""
    if network.writer is not None and network.writer.finished:
        return
    h = network.scenario.h
    if error:
        network.write(network.topics.events("reference"),
                      {"t": k * h, "step": k, "level": "error", "source": "reference",
                       "kind": kind, "message": error}, k)
    if network.writer is not None:
        network.writer.metadata("end", end_record(k, error, diverged and diverged.record()))
        network.writer.finish()


def interruption(exc: BaseException) -> str:
    """How an exception that is no fault of the run's user code ended it, in a few words."""
    if isinstance(exc, Terminated):
        return "interrupted (SIGTERM)"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    return f"failed: {type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"


def _close_all(network: Network) -> ControllerFault | None:
    """Close every plant and controller, whichever fails; the first controller's failure."""
    close_plants(network.plants)
    failed = None
    for node in network.nodes.values():
        try:
            node.close()
        except ControllerFault as exc:
            failed = failed or exc
    return failed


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
    usercode.set_deadline(scenario.simulation.step_deadline)
    usercode.set_info(protocol=scenario.control.protocol, plants=plant_names(scenario), h=scenario.h)
    nodes = build_nodes(scenario)
    writer = None
    if out_dir is not None:
        writer = TraceWriter(out_dir / TRACE_FILE, scenario=scenario, run_id=run_id)
        write_run_metadata(writer, scenario, run_id, mode="reference")
    try:
        plants = open_plants(scenario)
    except BaseException:
        if writer is not None:
            writer.finish()
        raise
    return Network(scenario, Topics(run_id), writer, nodes, scenario.leader_generator(), plants,
                   History(link_horizon(nodes)), {i: plant.outputs() for i, plant in plants.items()},
                   round(scenario.h * 1e9), tap)


def build_nodes(scenario: Scenario) -> dict[int, FollowerNode]:
    """Every follower's node, its controller built; those built are closed if one fails."""
    nodes: dict[int, FollowerNode] = {}
    try:
        for i in scenario.followers:
            nodes[i] = scenario.follower_node(i)
    except BaseException:
        for node in nodes.values():
            try:
                node.close()
            except ControllerFault:
                pass  # the first failure is the one to say
        raise
    return nodes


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
