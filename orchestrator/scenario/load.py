"""Scenario files: TOML, every key with a documented default, overrides by --set.

`load` reads a file, merges it over `DEFAULTS`, applies the overrides, checks
every key, type and value, and returns the typed `Scenario` every process
builds its part from. Errors are one line naming the file, the key and the
problem (`ScenarioError`); the command line turns them into exit code 2.
"""

from __future__ import annotations

import difflib
import math
import os
import tomllib
from pathlib import Path
from typing import Any

from agents import usercode
from agents.graph import Graph, GraphError, check_spanning_tree
from agents.interface import ControllerSpecError, Factory, check_settings, controller_class
from orchestrator.errors import ScenarioError
from orchestrator.scenario.defaults import (
    CHOICES,
    DEFAULTS,
    FREE_TABLES,
    LINK_KEYS,
    PLANT_KEYS,
    REPO_ROOT,
    SCENARIO_DIR,
    merge,
)
from orchestrator.scenario.model import Scenario, build_scenario
from plant_fmu.bounded_files import MIB, read_regular

MAX_FOLLOWERS = 1000  # each one an OS process with its own Zenoh session
MAX_NEURONS = 100_000  # per follower; each step is O(neurons)
MAX_DELAY_STEPS = 2**31  # the jitter is drawn as a 64-bit integer; no run is this long
MAX_STEP_DEADLINE_S = 86_400.0  # a day; wait timeouts overflow far beyond
MAX_SCENARIO_BYTES = 1 * MIB  # the largest shipped scenario is 2 KiB; /dev/zero never ends
MAX_NESTING = 16  # tables and arrays inside each other; the defaults go 4 deep (graph.edges)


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
    value = parse_toml_value(raw, f"--set {text}")
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ScenarioError(f"--set {text}: empty key")
    return parts, value


def nesting_depth(value: Any) -> int:
    """How many tables and arrays deep VALUE goes, without recursion (a hostile file nests 10**5)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            depth += 1
            deepest = max(deepest, depth)
            stack.extend((v, depth) for v in (item.values() if isinstance(item, dict) else item))
    return deepest


def _check_nesting(source: str, document: Any) -> None:
    if nesting_depth(document) > MAX_NESTING:
        raise ScenarioError(f"{source}: tables and arrays nested more than {MAX_NESTING} deep; "
                            "no scenario key holds that")


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """TOML text as a table, refused in one line if it is not TOML or nests too deep (tomllib
    recurses once per level: 1000 arrays deep end in RecursionError)."""
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: tables and arrays nested more than {MAX_NESTING} deep; "
                            "no scenario key holds that") from None
    _check_nesting(source, document)
    return document


def parse_toml_value(raw: str, source: str) -> Any:
    """The value of `--set key=RAW` or `--vary key=RAW`: read as TOML, else as a string."""
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw
    except RecursionError:
        raise ScenarioError(f"{source}: nested more than {MAX_NESTING} deep") from None
    _check_nesting(source, value)
    return value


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


def _build_graph(source: str, g: dict[str, Any]) -> Graph:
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


def _check_values(source: str, data: dict[str, Any], graph: Graph) -> None:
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
    if not 0 < sim["join_timeout"] <= 24 * 3600:  # NaN included
        raise ScenarioError(f"{source}: simulation.join_timeout: must be > 0 and at most 86400 s, "
                            f"got {sim['join_timeout']}")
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


def _resolve_fmus(table: dict[str, Any], base: Path) -> None:
    """Make every relative `plants.*.fmu` of ``table`` absolute against ``base``, in place.

    A path is relative to where it was written: a scenario file's folder for the file
    (so a scenario and its FMU can live together anywhere), the current directory for
    --set. The built-in default is not passed here and stays relative to the
    repository (`model._plant_config`).
    """
    for entry in (table.get("plants") or {}).values():
        for key in ("fmu", "parameter_set"):  # an SSV file is relative like its FMU
            if isinstance(entry, dict) and isinstance(entry.get(key), str) and entry[key]:
                fmu = Path(entry[key]).expanduser()
                if not fmu.is_absolute():
                    # the folder resolved as the OS would walk it (so "../build" reads cleanly
                    # in messages and metadata), the file's own name kept as written
                    joined = base / fmu
                    entry[key] = str(joined.parent.resolve() / joined.name)


def read_document(path: Path, extended_by: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A scenario file as written, laid over the scenario it `extends`, if any.

    ``extends = "NAME"`` names a scenario of scenarios/; ``extends = "PATH.toml"``
    (or any value with a "/") is a file, relative to the folder of the file that
    says it, like an FMU path. The file's own keys win, table by table, as over
    the defaults (`merge`). The result has no ``extends`` key: it is whole.
    """
    source = str(path)
    if path.resolve() in extended_by:
        chain = " -> ".join(p.name for p in (*extended_by, path.resolve()))
        raise ScenarioError(f"{source}: extends itself ({chain})")
    try:
        text = read_regular(path, MAX_SCENARIO_BYTES).decode("utf-8")  # a FIFO or /dev/zero: refused
    except UnicodeDecodeError as exc:  # TOML is UTF-8; Latin-1 and UTF-16 files end here
        raise ScenarioError(f"{source}: not UTF-8 text (byte {exc.start}); save the scenario "
                            "as UTF-8") from None
    except OSError as exc:  # plant_fmu.bounded_files.FileRefused included
        raise ScenarioError(f"{source}: cannot read: {exc.strerror}") from None
    raw = parse_toml(text, source)
    parent = raw.pop("extends", None)
    _check_keys(source, raw, DEFAULTS, "")
    _resolve_fmus(raw, path.absolute().parent)
    if parent is None:
        return raw
    if not isinstance(parent, str) or not parent.strip():
        raise ScenarioError(f"{source}: extends: expected the name or path of a scenario, "
                            f"got {parent!r}")
    if parent.endswith(".toml") or "/" in parent:
        parent_path = Path(parent).expanduser()
        if not parent_path.is_absolute():
            parent_path = Path(os.path.normpath(path.absolute().parent / parent_path))
        if not parent_path.exists():
            raise ScenarioError(f"{source}: extends: {parent_path}: no such scenario file")
    else:
        try:
            parent_path = resolve_path(parent)
        except ScenarioError as exc:
            raise ScenarioError(f"{source}: extends: {exc}") from None
    base = read_document(parent_path, (*extended_by, path.resolve()))
    _forget_swapped_plants(base, raw)
    if "description" not in raw and (raw.get("control") or {}).get("protocol") not in (
            None, (base.get("control") or {}).get("protocol", DEFAULTS["control"]["protocol"])):
        base.pop("description", None)  # it describes the parent's law ("NN on"), not this one
    return merge(base, raw)


FMU_OWNED = ("parameters", "structural_parameters", "map")  # a plant's keys that name its FMU's variables


def _effective_fmu(plants: dict[str, Any], name: str) -> str:
    """The FMU plant table ``name`` runs: its own, else the default table's, else the built-in."""
    fmu = (plants.get(name) or {}).get("fmu") or (plants.get("default") or {}).get("fmu") \
        or DEFAULTS["plants"]["default"]["fmu"]
    return os.path.realpath(REPO_ROOT / fmu)  # an absolute path stays itself, links followed


def _forget_swapped_plants(base: dict[str, Any], over: dict[str, Any]) -> None:
    """Where ``over`` (a file that extends ``base``) gives a plant another FMU, drop the
    parameters, structural parameters and map that ``base`` wrote for the FMU it had: they name
    that FMU's variables, and TOML cannot delete a key. This holds for a plant table that names
    the new FMU itself and for one that had the default's, when ``over`` changes the default's."""
    base_plants, over_plants = base.get("plants") or {}, over.get("plants") or {}
    if not over_plants:
        return
    merged = merge(base_plants, over_plants)
    for name, table in base_plants.items():
        if isinstance(table, dict) and _effective_fmu(merged, name) != _effective_fmu(base_plants, name):
            for key in FMU_OWNED:
                table.pop(key, None)


def _apply_loss(source: str, links: dict[str, Any], loss: float) -> None:
    """--loss P: the Bernoulli probability p of every Bernoulli link, nothing else.

    Delay, jitter and per-link tables stay. A Gilbert-Elliott link has no single
    loss probability, so --loss is refused rather than silently turning it into a
    Bernoulli link or leaving it as it was.
    """
    default_model = links["default"]["model"]
    for name, table in links.items():
        model = table.get("model", default_model)  # a per-link table inherits the default's model
        if model == "gilbert_elliott":
            raise ScenarioError(
                f"{source}: --loss {loss:g}: links.{name} is a gilbert_elliott link, which has no "
                "single loss probability; set its loss_good/loss_bad with --set instead"
            )
    for table in links.values():
        table["p"] = float(loss)


def load(
    name_or_path: str | None = None,
    overrides: list[str] | None = None,
    duration: float | None = None,
    seed: int | None = None,
    loss: float | None = None,
    metrics_window: float | None = None,
    document: dict[str, Any] | None = None,
    sampled_gains: tuple[float, float, float] | None = None,
) -> Scenario:
    """Read, merge with the defaults, apply overrides, check, resolve.

    The shortcut arguments each set one key, over the file and --set: `duration` and
    `metrics_window` their simulation.* key, `seed` simulation.seed, and `loss` the p of
    every Bernoulli link (`_apply_loss`). ``document``: the file's `read_document`, read once
    by a caller that loads it many times (a sweep's points); it is not changed here.
    ``sampled_gains``: (c, λ, Π) that `cosim run` chose once for control.gains = "sampled" and
    hands its children, which then skip the search (a large network's takes minutes).
    """
    path = resolve_path(name_or_path)
    source = str(path)
    data = merge(DEFAULTS, read_document(path) if document is None else document)
    sets_given = set()  # the plants whose parameter set the command line gives: it wins
    for text in overrides or []:
        keys, value = parse_override(text)
        if len(keys) == 3 and keys[0] == "plants" and keys[2] == "parameter_set":
            sets_given.add(keys[1])
        patch: dict[str, Any] = {}
        cursor = patch
        for key in keys[:-1]:
            cursor = cursor.setdefault(key, {})
        cursor[keys[-1]] = value
        _check_keys(f"--set {text}", patch, DEFAULTS, "")
        _resolve_fmus(patch, Path.cwd())
        data = merge(data, patch)
    if duration is not None:
        data["simulation"]["duration"] = float(duration)
    if seed is not None:
        data["simulation"]["seed"] = int(seed)
    if metrics_window is not None:
        data["simulation"]["metrics_window"] = float(metrics_window)
    if loss is not None:
        if not 0.0 <= loss <= 1.0:  # NaN included
            raise ScenarioError(f"{source}: --loss {loss}: probability outside [0, 1]")
        _apply_loss(source, data["links"], loss)
    graph = _build_graph(source, data["graph"])
    _check_values(source, data, graph)
    usercode.set_deadline(float(data["simulation"]["step_deadline"]))  # from the import on
    usercode.set_info(protocol=data["control"].get("protocol"))
    _apply_parameter_sets(source, data["plants"], graph.followers, sets_given)
    folder = path.absolute().parent
    scenario = build_scenario(source, data, graph, _controller_factory(source, data["control"], folder),
                              folder)
    from leader.generator import period_problem

    if (problem := period_problem(scenario.leader_generator().params, scenario.h)) is not None:
        raise ScenarioError(f"{scenario.source}: simulation.step = {scenario.h:g} s: {problem}")
    if scenario.control.gains == "sampled":  # every process resolves them alike, from the FMUs
        from orchestrator.scenario.sampling import resolve_sampled_gains

        scenario = resolve_sampled_gains(scenario, sampled_gains)
    elif sampled_gains is not None:
        raise ScenarioError(f"{source}: --sampled-gains: only for control.gains = \"sampled\", "
                            f"not \"{scenario.control.gains}\"")
    return scenario


def _apply_parameter_sets(source: str, plants: dict[str, Any], followers: int,
                          given: set[str]) -> None:
    """Each follower's `parameter_set` (an SSV file) read, once, into its `parameters`, so the
    resolved scenario that every process and the trace see holds the values themselves (and
    its digest covers them). A set the scenario file names lies below the `parameters` the
    file writes; one the command line gives (``--parameters``, ``--set ...parameter_set=``,
    for follower N or "default") lies above them, as every command-line value does."""
    from plant_fmu.errors import FMUError
    from plant_fmu.ssp.description import read_parameter_set

    sets: dict[str, dict[str, Any]] = {}
    for i in range(1, followers + 1):
        entry = merge(plants["default"], plants.get(str(i), {}))
        path = entry.get("parameter_set") or ""
        if not path:
            continue
        if path not in sets:
            try:
                sets[path] = {v.name: v.value for v in read_parameter_set(Path(path))}
            except FMUError as exc:
                raise ScenarioError(f"{source}: plants.{i}.parameter_set: {exc}") from None
        own = plants.setdefault(str(i), {})
        wins = str(i) in given or ("default" in given and "parameter_set" not in own)
        own["parameters"] = ({**entry["parameters"], **sets[path]} if wins
                             else {**sets[path], **entry["parameters"]})


def _controller_factory(source: str, control: dict[str, Any], folder: Path) -> Factory:
    """The class control.protocol names, imported and checked now, before anything starts."""
    try:
        factory = controller_class(control["protocol"], folder)
        check_settings(factory, control, folder)
        return factory
    except ControllerSpecError as exc:
        raise ScenarioError(f"{source}: control.protocol: {exc}") from None
