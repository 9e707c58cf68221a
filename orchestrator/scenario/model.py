"""The typed scenario every process builds its part from.

`build_scenario` turns a checked, resolved scenario document (defaults,
file, overrides) into typed settings, once, at load. Nothing outside the
scenario package reads the document itself; it is kept whole only to be
written into the trace's metadata.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents import usercode
from agents.divergence import DivergenceBounds
from agents.graph import Graph, lyapunov_p, theorem_gains
from agents.interface import ControllerSetup, Factory
from agents.links import LEADER, HeldInput, LinkModel, LinkSpec
from agents.node import ControllerFault, FollowerNode, exception_line
from leader.generator import CommandGenerator, LeaderSettings, build_leader
from orchestrator.scenario.defaults import REPO_ROOT, merge
from orchestrator.scenario.fingerprint import scenario_leaves


@dataclass(frozen=True)
class PlantConfig:
    """One follower's plant: its FMU, the role -> variable map and the values to set.

    The values are as the scenario wrote them: only the FMU's model description
    says which type and shape each must have (plant_fmu.validate checks them).
    """

    fmu: Path
    mapping: dict[str, Any]  # role -> variable name, or {name, scale, offset}
    parameters: dict[str, Any]
    structural_parameters: dict[str, Any]
    solver: dict[str, Any]  # model exchange only: method, relative_tolerance, max_step
    algorithm: str = "gauss-seidel"  # an SSP system's master: "gauss-seidel" | "jacobi"
    device: bool = False  # served over the bus by a device process (docs/WIRE.md §8)
    device_deadline: float = 0.0  # [s] a device's state later than this is a missed deadline; 0: h


@dataclass(frozen=True)
class SimulationSettings:
    """[simulation]: the control period, the length of the run and the fault policy."""

    step: float  # h [s]
    duration: float  # [s]
    seed: int
    on_agent_loss: str  # "abort" | "hold" | "zero"
    step_deadline: float  # [s] wall time a lockstep step may wait for a message
    metrics_window: float = 5.0  # [s] the summary's sync metrics: the last this many seconds
    viewer_rate: float = 50.0  # [Hz] of the trace's 3D scene; 0: none
    divergence_bound: float = 100.0  # [rad] on |q_i - q_0|: beyond it the run has diverged
    divergence_velocity_bound: float = 1e4  # [rad/s] on |qd_i - qd_0|
    sampling_check: str = "refuse"  # "refuse" | "warn" | "off" (docs/PROTOCOL.md §7)
    join_timeout: float = 60.0  # [s] the orchestrator's wait for every participant before step 0


@dataclass(frozen=True)
class ControlSettings:
    """[control]: the constants of the distributed adaptive protocol (28)-(30)."""

    c: float
    lam: float  # "lambda" in the file
    kappa: float
    adaptation_gain: float
    neurons: int
    slope: float
    input_scale: float
    gains: str  # "scenario" | "theorem" | "sampled" (c, lam, adaptation_gain resolved at load)
    lyapunov_weights: str  # "corrected" | "chapter" | "local"
    protocol: str  # control.protocol as written (docs/PROTOCOL.md §C1)
    factory: Factory  # the class it names, resolved and checked at load
    table: dict[str, Any]  # the whole resolved [control] table, for the controller's setup
    folder: Path | None  # the scenario file's folder (a user's controller imports from it)


@dataclass(frozen=True)
class Scenario:
    """A scenario as resolved and checked."""

    source: str
    name: str
    description: str
    simulation: SimulationSettings
    control: ControlSettings
    leader: LeaderSettings
    graph: Graph
    plants: dict[int, PlantConfig]
    links: dict[tuple[int, int], LinkSpec]  # (src, dst) of every link, the leader's as src 0
    document: dict[str, Any]  # the resolved document, for the trace's metadata only

    @property
    def h(self) -> float:
        return self.simulation.step

    @functools.cached_property
    def leaves(self) -> dict[str, Any]:
        """The resolved scenario key by key, as the step −1 hellos carry it (`fingerprint`).

        With control.gains "theorem" or "sampled", the gains in force are not the file's keys:
        they are added as ``control.resolved.*`` (docs/WIRE.md §5.1), so that a participant that
        adopts the orchestrator's scenario uses the run's gains without searching for them
        (the sampled search is this code's, to 1e-4: another one would not give the same bits)."""
        leaves = scenario_leaves(self.document, REPO_ROOT)
        if self.control.gains != "scenario":
            lam, c = self.gains()
            leaves |= {"control.resolved.c": c, "control.resolved.lambda": lam,
                       "control.resolved.adaptation_gain": self.control.adaptation_gain}
        return leaves

    @property
    def steps(self) -> int:
        return round(self.simulation.duration / self.h)

    @property
    def seed(self) -> int:
        return self.simulation.seed

    @property
    def followers(self) -> list[int]:
        return list(range(1, self.graph.followers + 1))

    def plant(self, i: int) -> PlantConfig:
        return self.plants[i]

    @property
    def devices(self) -> list[int]:
        """The followers whose plant a device serves over the bus (plants.N.device)."""
        return [i for i in self.followers if self.plants[i].device]

    def device_deadline(self, i: int) -> float:
        """[s] plant i's device deadline per step: its key, or the control period."""
        return self.plants[i].device_deadline or self.h

    def link(self, src: int, dst: int) -> LinkSpec:
        """Model of link src -> dst (src 0: the leader), the default overridden per edge."""
        return self.links[(src, dst)]

    def gains(self) -> tuple[float, float]:
        """(λ, c) in force: the scenario's (for "sampled", as resolved at load for h,
        orchestrator.scenario.sampling), or those of Theorem 1 (31)-(32)."""
        if self.control.gains == "theorem":
            form = "chapter" if self.control.lyapunov_weights == "chapter" else "corrected"
            tg = theorem_gains(self.graph, form)
            return tg.lam, tg.c
        return self.control.lam, self.control.c

    def lyapunov_weights(self) -> np.ndarray:
        """p_i for every follower, as the scenario chooses them."""
        if self.control.lyapunov_weights == "local":
            return np.ones(self.graph.followers)
        p = lyapunov_p(self.graph.A, np.asarray(self.graph.pinning), self.control.lyapunov_weights)
        return np.diag(p).copy()

    def controller_setup(self, i: int) -> ControllerSetup:
        """What follower i's controller is built from (docs/PROTOCOL.md §C1)."""
        lam, c = self.gains()
        return ControllerSetup(
            node=i, h=self.h, seed=self.seed, in_edges=tuple(self.graph.in_neighbours(i)),
            pinning_gain=self.graph.pinning_gain(i), control=self.control.table,
            folder=self.control.folder,
            derived={"lambda": lam, "c": c,
                     "lyapunov_weight": float(self.lyapunov_weights()[i - 1])},
        )

    def follower_node(self, i: int) -> FollowerNode:
        """Follower i's controller and in-links, as this scenario configures them."""
        in_edges = self.graph.in_neighbours(i)
        sources = [j for j, _ in in_edges]
        if self.graph.pinning_gain(i) > 0:
            sources.append(LEADER)
        inputs = {src: HeldInput(LinkModel(self.link(src, i), self.seed, src, i)) for src in sources}
        setup = self.controller_setup(i)
        usercode.enter(usercode.AGENT, i, usercode.INIT, usercode.BEFORE_START)  # timed: it may hang
        try:
            controller = self.control.factory(setup)
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - a user's __init__ may raise anything
            raise ControllerFault(f"agent {i}: protocol {self.control.protocol} failed in __init__: "
                                  f"{exception_line(exc)}") from exc
        finally:
            usercode.leave()
        return FollowerNode(controller, in_edges, inputs, node=i, h=self.h,
                            pinning_gain=self.graph.pinning_gain(i), protocol=self.control.protocol)

    def leader_generator(self) -> CommandGenerator:
        return build_leader(self.leader, self.h)

    @property
    def divergence_bounds(self) -> DivergenceBounds:
        sim = self.simulation
        return DivergenceBounds(sim.divergence_bound, sim.divergence_velocity_bound)


def build_scenario(source: str, document: dict[str, Any], graph: Graph, factory: Factory,
                   folder: Path | None) -> Scenario:
    """The typed scenario of a checked document; ``factory`` is the class control.protocol names."""
    sim, control = document["simulation"], document["control"]
    return Scenario(
        source=source,
        name=str(document["name"]),
        description=str(document["description"]),
        simulation=SimulationSettings(
            step=float(sim["step"]), duration=sim["duration"], seed=int(sim["seed"]),
            on_agent_loss=sim["on_agent_loss"], step_deadline=float(sim["step_deadline"]),
            join_timeout=float(sim["join_timeout"]),
            metrics_window=float(sim["metrics_window"]),
            viewer_rate=float(sim["viewer_rate"]), sampling_check=sim["sampling_check"],
            divergence_bound=float(sim["divergence_bound"]),
            divergence_velocity_bound=float(sim["divergence_velocity_bound"]),
        ),
        control=ControlSettings(
            c=float(control["c"]), lam=float(control["lambda"]), kappa=float(control["kappa"]),
            adaptation_gain=float(control["adaptation_gain"]), neurons=int(control["neurons"]),
            slope=float(control["slope"]), input_scale=float(control["input_scale"]),
            gains=control["gains"], lyapunov_weights=control["lyapunov_weights"],
            protocol=control["protocol"], factory=factory, table=control, folder=folder,
        ),
        leader=LeaderSettings.from_table(document["leader"]),
        graph=graph,
        plants={i: _plant_config(source, document["plants"], i)
                for i in range(1, graph.followers + 1)},
        links=_link_specs(document["links"], graph),
        document=document,
    )


def _plant_config(source: str, plants: dict[str, Any], i: int) -> PlantConfig:
    entry = merge(plants["default"], plants.get(str(i), {}))
    fmu = Path(entry["fmu"])
    if not fmu.is_absolute():  # only the built-in default is still relative here (load._resolve_fmus)
        fmu = REPO_ROOT / fmu
    return PlantConfig(fmu=fmu, mapping=dict(entry["map"]), parameters=dict(entry["parameters"]),
                       structural_parameters=dict(entry["structural_parameters"]),
                       solver=dict(entry["solver"]), algorithm=entry["algorithm"],
                       device=bool(entry["device"]), device_deadline=float(entry["device_deadline"]))


def _link_specs(links: dict[str, Any], graph: Graph) -> dict[tuple[int, int], LinkSpec]:
    pairs = [(j, i) for j, i, _ in graph.edges]
    pairs += [(LEADER, i) for i in range(1, graph.followers + 1) if graph.pinning_gain(i) > 0]
    return {(src, dst): LinkSpec(**merge(links["default"], links.get(f"{src}->{dst}", {})))
            for src, dst in pairs}
