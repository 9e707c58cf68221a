"""Scenario files: TOML, every key with a documented default, overrides by --set.

A scenario resolves to plain data (`Scenario`) from which every process builds
its part: the graph, each follower's controller constants, the link models,
the plants and the leader. Errors are one line naming the file, the key and
the problem (`ScenarioError`); the command line turns them into exit code 2.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.graph import Graph, GraphError, check_spanning_tree, lyapunov_p, theorem_gains
from agents.links import LinkSpec

REPO_ROOT = Path(__file__).resolve().parent.parent
SCENARIO_DIR = REPO_ROOT / "scenarios"

# Every key a scenario may set, with its default and meaning. The loader checks
# types against these defaults, so this table is also the schema.
DEFAULTS: dict[str, Any] = {
    "name": "unnamed",  # run name, used in the run id
    "description": "",
    "simulation": {
        "step": 0.001,  # control period h [s]; FMUs step by it, controllers hold u over it
        "duration": 20.0,  # [s], a whole number of periods
        "seed": 1,  # NN input layers and link models derive their seeds from it
        "on_agent_loss": "abort",  # "abort" | "hold" | "zero"
        "step_deadline": 5.0,  # [s] wall time a lockstep step may wait for a message
    },
    "graph": {
        "followers": 5,  # N, numbered 1..N; the leader is 0
        "edges": [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1], [3, 1], [4, 2]],  # [j, i]: i receives from j
        "weights": 1.0,  # a_ij: one number for all edges or one per edge
        "pinned": {"3": 1.0},  # follower -> pinning gain b_i
    },
    "control": {
        "c": 100.0,  # coupling gain of (28)
        "lambda": 10.0,  # λ of (14)
        "kappa": 0.001,  # κ of (30)
        "adaptation_gain": 5000.0,  # Π_i, F_i = Π_i I, of (30)
        "neurons": 10,  # η_i, log-sigmoid units
        "slope": 1.0,  # k of 1/(1+e^{-k s})
        "input_scale": 1.0,  # input weights and biases ~ U(-s, s), seeded
        "gains": "scenario",  # "scenario" or "theorem" (λ, c from (31)-(32))
        "lyapunov_weights": "corrected",  # p_i: "corrected" (SPEC §1), "chapter", or "local" (p_i = 1)
    },
    "leader": {
        "signal": "sine",  # "sine" | "step" | "square" | "sines"
        "beta": 1.0,  # [rad/s] sine: ρ = amplitude sin βt
        "amplitude": 1.0,  # [rad] sine, step, square
        "step_time": 1.0,  # [s] step
        "period": 4.0,  # [s] square
        "sharpness": 5.0,  # square: tanh steepness
        "amplitudes": [0.6, 0.3],  # [rad] sines
        "frequencies": [1.0, 2.7],  # [rad/s] sines
        "phases": [0.0, 0.5],  # [rad] sines
        "m0": 1.0,  # (64)
        "d0": 0.5,
        "k0": 1.0,
        "K1": 100.0,  # (65)
        "K2": 20.0,
    },
    "plants": {
        "default": {
            "fmu": "build/fmus/fmi2/Pendulum.fmu",  # relative to the repository root or absolute
            "map": {"torque": "u", "position": "q", "velocity": "qd", "truth": "f"},
            "parameters": {},
            "structural_parameters": {},
        }
    },
    "links": {
        "default": {
            "model": "bernoulli",  # "bernoulli" | "gilbert_elliott"
            "p": 0.0,
            "p_good_bad": 0.0,
            "p_bad_good": 1.0,
            "loss_good": 0.0,
            "loss_bad": 1.0,
            "delay": 0,  # [steps]
            "jitter": 0,  # [steps], uniform extra delay 0..jitter
        }
    },
}

PLANT_KEYS = DEFAULTS["plants"]["default"]
LINK_KEYS = DEFAULTS["links"]["default"]
FREE_TABLES = {"pinned", "map", "parameters", "structural_parameters"}  # keys chosen by the user
CHOICES = {
    "simulation.on_agent_loss": ("abort", "hold", "zero"),
    "control.gains": ("scenario", "theorem"),
    "control.lyapunov_weights": ("corrected", "chapter", "local"),
    "leader.signal": ("sine", "step", "square", "sines"),
    "links.model": ("bernoulli", "gilbert_elliott"),
}


class ScenarioError(ValueError):
    """One line: file, key, problem."""


def resolve_path(name_or_path: str | None) -> Path:
    """A scenario path, or the name of a file in scenarios/ (default: default)."""
    name = name_or_path or "default"
    path = Path(name)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ScenarioError(f"{path}: no such scenario file")
        return path
    candidate = SCENARIO_DIR / f"{name}.toml"
    if candidate.exists():
        return candidate
    known = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    raise ScenarioError(f"{name}: no such scenario (known: {', '.join(known)})")


def parse_override(text: str) -> tuple[list[str], Any]:
    """'control.c=200' -> (['control', 'c'], 200); the value is read as TOML, else as a string."""
    if "=" not in text:
        raise ScenarioError(f"--set {text}: expected key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ScenarioError(f"--set {text}: empty key")
    return parts, value


REPLACED_WHOLE = {"pinned", "map"}  # tables a scenario states in full, not key by key


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key not in REPLACED_WHOLE:
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _did_you_mean(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _check_keys(source: str, table: dict[str, Any], schema: dict[str, Any], prefix: str) -> None:
    """Unknown keys and wrong types, against the defaults table."""
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if prefix == "" and key in ("plants", "links"):
            if not isinstance(value, dict):
                raise ScenarioError(f"{source}: {dotted}: expected a table")
            template = PLANT_KEYS if key == "plants" else LINK_KEYS
            for entry, sub in value.items():
                if not isinstance(sub, dict):
                    raise ScenarioError(f"{source}: {dotted}.{entry}: expected a table")
                _check_keys(source, sub, template, f"{dotted}.{entry}.")
            continue
        if key not in schema:
            raise ScenarioError(
                f"{source}: {dotted}: unknown key{_did_you_mean(key, list(schema))}"
            )
        expected = schema[key]
        if isinstance(expected, dict):
            if not isinstance(value, dict):
                raise ScenarioError(f"{source}: {dotted}: expected a table, got {value!r}")
            if key not in FREE_TABLES:
                _check_keys(source, value, expected, f"{dotted}.")
            continue
        _check_type(source, dotted, value, expected)


def _check_type(source: str, dotted: str, value: Any, expected: Any) -> None:
    if isinstance(expected, bool):
        ok = isinstance(value, bool)
    elif isinstance(expected, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(expected, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if dotted.endswith("weights") and isinstance(value, list):
            ok = all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    elif isinstance(expected, str):
        ok = isinstance(value, str)
    elif isinstance(expected, list):
        ok = isinstance(value, list)
    else:
        ok = True
    if not ok:
        raise ScenarioError(
            f"{source}: {dotted}: expected {type(expected).__name__}, got {value!r}"
        )


@dataclass(frozen=True)
class PlantConfig:
    fmu: Path
    mapping: dict[str, str]
    parameters: dict[str, float]
    structural_parameters: dict[str, float]


@dataclass(frozen=True)
class Scenario:
    """A scenario as resolved: the raw table plus what every process derives from it."""

    source: str
    data: dict[str, Any]
    graph: Graph

    @property
    def name(self) -> str:
        return str(self.data["name"])

    @property
    def h(self) -> float:
        return float(self.data["simulation"]["step"])

    @property
    def steps(self) -> int:
        return round(self.data["simulation"]["duration"] / self.h)

    @property
    def seed(self) -> int:
        return int(self.data["simulation"]["seed"])

    @property
    def followers(self) -> list[int]:
        return list(range(1, self.graph.followers + 1))

    def plant(self, i: int) -> PlantConfig:
        plants = self.data["plants"]
        entry = _merge(plants["default"], plants.get(str(i), {}))
        fmu = Path(entry["fmu"])
        if not fmu.is_absolute():
            fmu = REPO_ROOT / fmu
        return PlantConfig(
            fmu=fmu,
            mapping=dict(entry["map"]),
            parameters={k: float(v) for k, v in entry["parameters"].items()},
            structural_parameters=dict(entry["structural_parameters"]),
        )

    def link(self, src: int, dst: int) -> LinkSpec:
        """Model of link src -> dst (src 0: the leader), the default overridden per edge."""
        links = self.data["links"]
        entry = _merge(links["default"], links.get(f"{src}->{dst}", {}))
        return LinkSpec(**entry)

    def gains(self) -> tuple[float, float]:
        """(λ, c) in force: the scenario's, or those of Theorem 1 (31)-(32)."""
        control = self.data["control"]
        if control["gains"] == "theorem":
            form = "chapter" if control["lyapunov_weights"] == "chapter" else "corrected"
            tg = theorem_gains(self.graph, form)
            return tg.lam, tg.c
        return float(control["lambda"]), float(control["c"])

    def lyapunov_weights(self) -> np.ndarray:
        """p_i for every follower, as the scenario chooses them."""
        form = self.data["control"]["lyapunov_weights"]
        if form == "local":
            return np.ones(self.graph.followers)
        p = lyapunov_p(self.graph.A, np.asarray(self.graph.pinning), form)
        return np.diag(p).copy()


def _build_graph(source: str, g: dict[str, Any]) -> Graph:
    n = g["followers"]
    if n < 1:
        raise ScenarioError(f"{source}: graph.followers: must be at least 1, got {n}")
    edges = g["edges"]
    weights = g["weights"]
    if isinstance(weights, list):
        if len(weights) != len(edges):
            raise ScenarioError(
                f"{source}: graph.weights: {len(weights)} weights for {len(edges)} edges"
            )
    else:
        weights = [weights] * len(edges)
    seen: set[tuple[int, int]] = set()
    triples = []
    for edge, weight in zip(edges, weights, strict=True):
        if (not isinstance(edge, list) or len(edge) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in edge)):
            raise ScenarioError(f"{source}: graph.edges: {edge!r} is not a pair [j, i] of nodes")
        j, i = edge
        for node in (j, i):
            if not 1 <= node <= n:
                raise ScenarioError(
                    f"{source}: graph.edges: edge [{j}, {i}] names node {node}, "
                    f"but the followers are 1..{n}"
                )
        if j == i:
            raise ScenarioError(f"{source}: graph.edges: self loop [{j}, {i}]")
        if (j, i) in seen:
            raise ScenarioError(f"{source}: graph.edges: duplicate edge [{j}, {i}]")
        if weight <= 0:
            raise ScenarioError(f"{source}: graph.weights: edge [{j}, {i}] has weight {weight} ≤ 0")
        seen.add((j, i))
        triples.append((j, i, float(weight)))
    pinning = [0.0] * n
    for key, gain in g["pinned"].items():
        if not str(key).isdigit() or not 1 <= int(key) <= n:
            raise ScenarioError(f"{source}: graph.pinned: {key!r} is not a follower 1..{n}")
        if not isinstance(gain, int | float) or isinstance(gain, bool) or gain < 0:
            raise ScenarioError(f"{source}: graph.pinned.{key}: expected a gain ≥ 0, got {gain!r}")
        pinning[int(key) - 1] = float(gain)
    graph = Graph(followers=n, edges=tuple(triples), pinning=tuple(pinning))
    try:
        check_spanning_tree(graph)
    except GraphError as exc:
        raise ScenarioError(f"{source}: graph: {exc}") from None
    return graph


def _check_values(source: str, data: dict[str, Any], graph: Graph) -> None:
    sim = data["simulation"]
    h, duration = sim["step"], sim["duration"]
    if not h > 0:
        raise ScenarioError(f"{source}: simulation.step: the control period must be > 0, got {h}")
    if not duration > 0:
        raise ScenarioError(f"{source}: simulation.duration: must be > 0, got {duration}")
    periods = duration / h
    if abs(periods - round(periods)) > 1e-9 * max(1.0, periods):
        raise ScenarioError(
            f"{source}: simulation.duration: {duration} s is not a whole number of "
            f"{h} s periods ({periods:.6g})"
        )
    if sim["step_deadline"] <= 0:
        raise ScenarioError(f"{source}: simulation.step_deadline: must be > 0")
    for dotted, allowed in CHOICES.items():
        section, key = dotted.split(".")
        tables = (
            [(f"links.{name}", t) for name, t in data["links"].items()]
            if section == "links" else [(section, data[section])]
        )
        for where, table in tables:
            if key in table and table[key] not in allowed:
                raise ScenarioError(
                    f"{source}: {where}.{key}: {table[key]!r} is not one of {', '.join(allowed)}"
                )
    control = data["control"]
    for key in ("c", "lambda", "adaptation_gain", "kappa", "slope", "input_scale"):
        if not math.isfinite(control[key]) or control[key] < 0:
            raise ScenarioError(f"{source}: control.{key}: must be finite and ≥ 0")
    if control["neurons"] < 1:
        raise ScenarioError(f"{source}: control.neurons: must be at least 1")
    known_links = {f"{j}->{i}" for j, i, _ in graph.edges}
    known_links |= {f"0->{i}" for i in range(1, graph.followers + 1) if graph.pinning_gain(i) > 0}
    for name, link in data["links"].items():
        if name != "default" and name not in known_links:
            raise ScenarioError(
                f"{source}: links.{name}: no such link{_did_you_mean(name, sorted(known_links))}"
                " (write 'j->i' for edge [j, i], '0->i' for the leader)"
            )
        for key in ("p", "p_good_bad", "p_bad_good", "loss_good", "loss_bad"):
            if key in link and not 0.0 <= link[key] <= 1.0:
                raise ScenarioError(
                    f"{source}: links.{name}.{key}: probability {link[key]} is outside [0, 1]"
                )
        for key in ("delay", "jitter"):
            if key in link and link[key] < 0:
                raise ScenarioError(f"{source}: links.{name}.{key}: must be ≥ 0, got {link[key]}")
    for name in data["plants"]:
        if name != "default" and (not name.isdigit() or not 1 <= int(name) <= graph.followers):
            raise ScenarioError(
                f"{source}: plants.{name}: not a follower (use 'default' or 1..{graph.followers})"
            )


def load(
    name_or_path: str | None = None,
    overrides: list[str] | None = None,
    duration: float | None = None,
    seed: int | None = None,
    loss: float | None = None,
) -> Scenario:
    """Read, merge with the defaults, apply overrides, check, resolve."""
    path = resolve_path(name_or_path)
    source = str(path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot read: {exc.strerror}") from None
    _check_keys(source, raw, DEFAULTS, "")
    data = _merge(DEFAULTS, raw)
    for text in overrides or []:
        keys, value = parse_override(text)
        patch: dict[str, Any] = {}
        cursor = patch
        for key in keys[:-1]:
            cursor = cursor.setdefault(key, {})
        cursor[keys[-1]] = value
        _check_keys(f"--set {text}", patch, DEFAULTS, "")
        data = _merge(data, patch)
    if duration is not None:
        data["simulation"]["duration"] = float(duration)
    if seed is not None:
        data["simulation"]["seed"] = int(seed)
    if loss is not None:
        data["links"] = {"default": _merge(LINK_KEYS, {"model": "bernoulli", "p": float(loss)})}
    graph = _build_graph(source, data["graph"])
    _check_values(source, data, graph)
    return Scenario(source=source, data=data, graph=graph)
