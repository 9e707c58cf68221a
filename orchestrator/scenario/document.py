"""A scenario file found (a name in scenarios/ or a path) and read, bounded, laid over the
scenario it `extends`, its FMU paths made absolute against the folder that names them."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from orchestrator.errors import ScenarioError
from orchestrator.scenario.checks import check_keys
from orchestrator.scenario.defaults import DEFAULTS, REPO_ROOT, SCENARIO_DIR, merge
from orchestrator.scenario.toml_text import parse_toml
from plant_fmu.bounded_files import MIB, read_regular

MAX_SCENARIO_BYTES = 1 * MIB  # the largest shipped scenario is 2 KiB; /dev/zero never ends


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


def resolve_fmus(table: dict[str, Any], base: Path) -> None:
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
    check_keys(source, raw, DEFAULTS, "")
    resolve_fmus(raw, path.absolute().parent)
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
