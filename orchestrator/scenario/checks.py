"""Every key, type and value of a scenario checked against the defaults (the schema) and the
limits of a run, each refusal one line naming the source and the key; the graph built from it."""

from __future__ import annotations

import difflib
import math
from typing import Any

from agents.graph import Graph, GraphError, check_spanning_tree
from orchestrator.errors import ScenarioError
from orchestrator.scenario.defaults import CHOICES, FREE_TABLES, LINK_KEYS, PLANT_KEYS

MAX_FOLLOWERS = 1000  # each one an OS process with its own Zenoh session
MAX_NEURONS = 100_000  # per follower; each step is O(neurons)
MAX_DELAY_STEPS = 2**31  # the jitter is drawn as a 64-bit integer; no run is this long
MAX_STEP_DEADLINE_S = 86_400.0  # a day; wait timeouts overflow far beyond


def _is_number(value: Any) -> bool:
    """An int or float (not a bool) that is finite as a float: what every numeric key holds."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


def is_follower_key(key: Any, followers: int | None = None) -> bool:
    """'3' names follower 3; ASCII digits only ('³' is a digit to str.isdigit, not to int)."""
    text = str(key)
    ok = text.isascii() and text.isdigit()
    return ok and (followers is None or 1 <= int(text) <= followers)


def _did_you_mean(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def check_keys(source: str, table: dict[str, Any], schema: dict[str, Any], prefix: str) -> None:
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
                check_keys(source, sub, template, f"{dotted}.{entry}.")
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
                check_keys(source, value, expected, f"{dotted}.")
            elif key == "map":
                for role, name in value.items():  # { name, scale, offset } is checked with the FMU
                    if not isinstance(name, str | dict):
                        raise ScenarioError(f"{source}: {dotted}.{role}: expected the name of an FMU "
                                            f"variable (a string) or {{ name, scale, offset }}, "
                                            f"got {name!r}")
            continue
        _check_type(source, dotted, value, expected)
        if isinstance(expected, float) and isinstance(value, int):
            table[key] = float(value)  # `c = 101` is the real 101.0: one type per key in every record


def _check_type(source: str, dotted: str, value: Any, expected: Any) -> None:
    """VALUE has the type of the default EXPECTED; numbers are finite, lists hold what the default's do."""
    numeric = isinstance(value, int | float) and not isinstance(value, bool)
    if isinstance(expected, float) and numeric and not _is_number(value):  # NaN, ±inf, 10**400
        raise ScenarioError(f"{source}: {dotted}: must be a finite number, got {value!r}")
    numbers = isinstance(expected, list) and bool(expected) and isinstance(expected[0], float)
    if dotted.endswith("weights") and isinstance(value, list):  # one weight per edge
        expected, numbers = [1.0], True
    what = "a list of finite numbers" if numbers else type(expected).__name__
    if isinstance(expected, bool):
        ok = isinstance(value, bool)
    elif isinstance(expected, int):
        ok = numeric and isinstance(value, int)
    elif isinstance(expected, float):
        ok = _is_number(value)
    elif isinstance(expected, str):
        ok = isinstance(value, str)
    elif isinstance(expected, list):
        ok = isinstance(value, list) and (not numbers or all(_is_number(v) for v in value))
    else:
        ok = True
    if not ok:
        raise ScenarioError(f"{source}: {dotted}: expected {what}, got {value!r}")


def build_graph(source: str, g: dict[str, Any]) -> Graph:
    n = g["followers"]
    if not 1 <= n <= MAX_FOLLOWERS:
        raise ScenarioError(f"{source}: graph.followers: must be 1..{MAX_FOLLOWERS} (one OS process "
                            f"each), got {n}")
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
        if not weight > 0:  # NaN and ±inf never reach here: _check_type refused them
            raise ScenarioError(f"{source}: graph.weights: edge [{j}, {i}] has weight {weight} ≤ 0")
        seen.add((j, i))
        triples.append((j, i, float(weight)))
    pinning = [0.0] * n
    for key, gain in g["pinned"].items():
        if not is_follower_key(key, n):
            raise ScenarioError(f"{source}: graph.pinned: {key!r} is not a follower 1..{n}")
        if not _is_number(gain) or gain < 0:
            raise ScenarioError(f"{source}: graph.pinned.{key}: expected a finite gain ≥ 0, "
                                f"got {gain!r}")
        pinning[int(key) - 1] = float(gain)
    graph = Graph(followers=n, edges=tuple(triples), pinning=tuple(pinning))
    try:
        check_spanning_tree(graph)
    except GraphError as exc:
        raise ScenarioError(f"{source}: graph: {exc}") from None
    return graph


def check_values(source: str, data: dict[str, Any], graph: Graph) -> None:
    sim = data["simulation"]
    h, duration = sim["step"], sim["duration"]
    # finite first: an infinite duration would overflow round() below, an infinite step
    # would make a run of zero steps
    if not (math.isfinite(h) and h > 0):
        raise ScenarioError(f"{source}: simulation.step: the control period must be finite "
                            f"and > 0, got {h}")
    if not (math.isfinite(duration) and duration > 0):
        raise ScenarioError(f"{source}: simulation.duration: must be finite and > 0, got {duration}")
    if not (math.isfinite(sim["metrics_window"]) and sim["metrics_window"] > 0):
        raise ScenarioError(f"{source}: simulation.metrics_window: must be finite and > 0, "
                            f"got {sim['metrics_window']}")
    if not (math.isfinite(sim["viewer_rate"]) and sim["viewer_rate"] >= 0):
        raise ScenarioError(f"{source}: simulation.viewer_rate: must be finite and >= 0 "
                            f"(0: no 3D scene), got {sim['viewer_rate']}")
    for key in ("divergence_bound", "divergence_velocity_bound"):
        if not (math.isfinite(sim[key]) and sim[key] > 0):
            raise ScenarioError(f"{source}: simulation.{key}: must be finite and > 0, got {sim[key]}")
    periods = duration / h
    if not math.isfinite(periods):  # 1e300 s in 1e-300 s periods
        raise ScenarioError(f"{source}: simulation.duration: {duration} s is too many {h} s periods")
    if abs(periods - round(periods)) > 1e-9 * max(1.0, periods):
        raise ScenarioError(
            f"{source}: simulation.duration: {duration} s is not a whole number of "
            f"{h} s periods ({periods:.6g})"
        )
    if not 0 < sim["step_deadline"] <= MAX_STEP_DEADLINE_S:  # NaN included
        raise ScenarioError(f"{source}: simulation.step_deadline: must be > 0 and at most "
                            f"{MAX_STEP_DEADLINE_S:g} s, got {sim['step_deadline']}")
    if sim["seed"] < 0:  # numpy's seed sequences take non-negative integers only
        raise ScenarioError(f"{source}: simulation.seed: must be ≥ 0, got {sim['seed']}")
    for dotted, allowed in CHOICES.items():
        section, key = dotted.split(".")
        tables = (
            [(f"links.{name}", t) for name, t in data["links"].items()]
            if section == "links" else
            [(f"plants.{name}", t) for name, t in data["plants"].items()]
            if section == "plants" else [(section, data[section])]
        )
        for where, table in tables:
            if key in table and table[key] not in allowed:
                raise ScenarioError(
                    f"{source}: {where}.{key}: {table[key]!r} is not one of {', '.join(allowed)}"
                )
    control = data["control"]
    for key in ("c", "lambda", "adaptation_gain", "kappa", "slope", "input_scale",
                "adapt_max_age", "consensus_gain", "consensus_gamma"):
        if not math.isfinite(control[key]) or control[key] < 0:
            raise ScenarioError(f"{source}: control.{key}: must be finite and ≥ 0")
    if not 1 <= control["neurons"] <= MAX_NEURONS:
        raise ScenarioError(f"{source}: control.neurons: must be 1..{MAX_NEURONS}, "
                            f"got {control['neurons']}")
    _check_leader(source, data["leader"])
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
            if key in link and not 0 <= link[key] <= MAX_DELAY_STEPS:
                raise ScenarioError(f"{source}: links.{name}.{key}: must be ≥ 0 and ≤ {MAX_DELAY_STEPS} "
                                    f"steps, got {link[key]}")
    for name, entry in data["plants"].items():
        if name != "default" and not is_follower_key(name, graph.followers):
            raise ScenarioError(
                f"{source}: plants.{name}: not a follower (use 'default' or 1..{graph.followers})"
            )
        if "device_deadline" in entry and not 0 <= entry["device_deadline"] <= MAX_STEP_DEADLINE_S:
            raise ScenarioError(f"{source}: plants.{name}.device_deadline: must be ≥ 0 and at most "
                                f"{MAX_STEP_DEADLINE_S:g} s, got {entry['device_deadline']}")
        if "\0" in entry.get("fmu", ""):
            raise ScenarioError(f"{source}: plants.{name}.fmu: a path cannot hold a NUL character")


def _check_leader(source: str, leader: dict[str, Any]) -> None:
    """[leader]: what (64)-(65) and the reference signals divide by, and the sines' lists."""
    for key in ("m0", "period", "sharpness"):  # q̈_0 = (...)/m_0; ω = 2π/period; A/tanh σ
        if not leader[key] > 0:
            raise ScenarioError(f"{source}: leader.{key}: must be > 0, got {leader[key]}")
    lengths = {key: len(leader[key]) for key in ("amplitudes", "frequencies", "phases")}
    if len(set(lengths.values())) > 1:
        raise ScenarioError(f"{source}: leader: amplitudes, frequencies and phases must be as long "
                            f"as each other (one of each per sine), got lengths "
                            f"{', '.join(map(str, lengths.values()))}")
