"""`cosim reference`: the whole network in one process, no bus — the oracle.

The loop is DESIGN.md's lockstep step by step, with messages handed over in
memory instead of over Zenoh. It builds every message exactly as the agent,
leader and orchestrator processes do and writes them to the same trace
contract, so a lossless distributed run must reproduce it bit for bit.
"""

from __future__ import annotations

import time
from pathlib import Path

from agents.links import LEADER
from agents.node import FollowerNode, NumericalFault, build_node
from agents.protocol import State
from leader.generator import build_leader
from orchestrator.faults import PlantFault
from orchestrator.metadata import write_run_metadata
from orchestrator.scenario import Scenario
from orchestrator.trace import Topics, TraceWriter, encode
from plant_fmu.adapter import FMUError, PlantFMU, PlantOutputs


def open_plants(scenario: Scenario) -> dict[int, PlantFMU]:
    """One FMU instance per follower, through the swap-in adapter."""
    plants: dict[int, PlantFMU] = {}
    try:
        for i in scenario.followers:
            config = scenario.plant(i)
            plants[i] = PlantFMU(
                config.fmu, config.mapping, config.parameters, config.structural_parameters,
                instance_name=f"plant{i}",
            )
    except BaseException:
        for plant in plants.values():
            plant.close()
        raise
    return plants


def plant_messages(k: int, t: float, out: PlantOutputs) -> tuple[dict, dict | None]:
    """The state and truth messages of one plant at step k (no truth if the FMU has none)."""
    truth = None if out.f is None else {"step": k, "t": t, "f": out.f}
    return {"step": k, "t": t, "q": out.q, "qd": out.qd}, truth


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


def run_reference(scenario: Scenario, out_dir: Path, run_id: str) -> dict:
    """Run the scenario in-process; write trace.mcap; return wall time and steps."""
    topics = Topics(run_id)
    h, steps = scenario.h, scenario.steps
    nodes: dict[int, FollowerNode] = {i: build_node(scenario, i) for i in scenario.followers}
    leader = build_leader(scenario.data["leader"], h)
    horizon = 2 + max(
        (hi.model.spec.delay + hi.model.spec.jitter for n in nodes.values() for hi in n.inputs.values()),
        default=0,
    )
    history = History(horizon)
    writer = TraceWriter(out_dir / "trace.mcap")
    write_run_metadata(writer, scenario, run_id, mode="reference")
    plants = open_plants(scenario)
    outputs = {i: plant.outputs() for i, plant in plants.items()}
    started = time.perf_counter()
    error: str | None = None
    k = 0
    step_ns = round(h * 1e9)
    try:
        for k in range(steps):
            t = k * h
            stamp = k * step_ns
            writer.write(topics.clock, encode({"step": k, "t": t}), stamp)
            # 1. the plants' measured states and the leader's state at t_k
            for i, out in outputs.items():
                state, truth = plant_messages(k, t, out)
                writer.write(topics.plant_state(i), encode(state), stamp)
                if truth is not None:
                    writer.write(topics.plant_truth(i), encode(truth), stamp)
            leader_message = leader.message()
            writer.write(topics.leader_state, encode(leader_message), stamp)
            history.put(LEADER, k, (leader_message["q"], leader_message["qd"]))
            # 2. each agent forwards its own state to its out-neighbours
            for i, out in outputs.items():
                forwarded = {"step": k, "t": t, "q": out.q, "qd": out.qd}
                writer.write(topics.agent_state(i), encode(forwarded), stamp)
                history.put(i, k, (out.q, out.qd))
            # 3. each agent computes its control from what its links let through
            torques = {}
            for i, node in nodes.items():
                control = node.step(k, t, (outputs[i].q, outputs[i].qd), history.fetch)
                writer.write(topics.agent_control(i), encode(control), stamp)
                torques[i] = control["u"]
            # 4. zero-order hold over [t_k, t_k + h]
            for i, plant in plants.items():
                try:
                    outputs[i] = plant.do_step(torques[i], h)
                except FMUError as exc:
                    raise PlantFault(i, torques[i], exc) from None
            leader.advance()
    except NumericalFault as exc:
        error = str(exc)
    except PlantFault as exc:
        error = f"{exc} at step {k} (t = {k * h:g} s)"
    finally:
        for plant in plants.values():
            plant.close()
        wall = time.perf_counter() - started
        if error:
            writer.write(topics.events, encode({"t": k * h, "step": k, "level": "error",
                                                "source": "reference", "kind": "numerical",
                                                "message": error}), k * step_ns)
        writer.finish()
    return {"wall_time_s": wall, "error": error}
