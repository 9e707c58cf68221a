"""Scenario files: TOML, every key with a documented default, overrides by --set.

`load` reads a file, merges it over `DEFAULTS`, applies the overrides, checks
every key, type and value, and returns the typed `Scenario` every process
builds its part from. Errors are one line naming the file, the key and the
problem (`ScenarioError`); the command line turns them into exit code 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agents import usercode
from agents.interface import ControllerSpecError, Factory, check_settings, controller_class
from orchestrator.errors import ScenarioError
from orchestrator.scenario.checks import build_graph, check_keys, check_values
from orchestrator.scenario.defaults import DEFAULTS, merge
from orchestrator.scenario.document import read_document, resolve_fmus, resolve_path
from orchestrator.scenario.model import Scenario, build_scenario
from orchestrator.scenario.toml_text import parse_override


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
        check_keys(f"--set {text}", patch, DEFAULTS, "")
        resolve_fmus(patch, Path.cwd())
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
    graph = build_graph(source, data["graph"])
    check_values(source, data, graph)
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
