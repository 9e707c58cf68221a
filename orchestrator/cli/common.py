"""What several commands share: the scenario and output arguments, and loading a scenario."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from orchestrator.errors import TRACE_FILE, UsageError
from orchestrator.scenario import Scenario, load


def scenario_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default=None,
                   help="a scenario file, or the name of one in scenarios/ (default: default)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (simulation.duration)")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="seed of the NN input layers and the link models (simulation.seed)")
    p.add_argument("--metrics-window", type=float, default=None, metavar="S",
                   help="the summary's sync metrics are over the last S simulated seconds "
                        "(simulation.metrics_window, default 5)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario key, e.g. control.c=200 (repeatable)")


def loss_argument(p: argparse.ArgumentParser) -> None:
    """--loss, the same for every command that takes a scenario."""
    p.add_argument("--loss", type=float, default=None, metavar="P",
                   help="Bernoulli loss probability p of every Bernoulli link; delay, jitter and "
                        "per-link tables stay (refused if a link is gilbert_elliott)")


def out_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/<name>)")
    p.add_argument("--force", action="store_true", help=f"overwrite a trace already in --out ({TRACE_FILE})")


def run_id_of(name: str) -> str:
    """A scenario name made safe for a Zenoh key (one chunk of cosim/<run>/...)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", name) or "run"


def prepare_out(out: Path | None, name: str, force: bool, option: str = "--out") -> Path:
    """The output folder, made; one line if it holds a trace (without --force) or cannot be made."""
    out = out or Path("runs") / name
    if (out / TRACE_FILE).exists() and not force:
        raise UsageError(f"{out}: already holds a trace ({TRACE_FILE}); use --force to overwrite")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, no permission, a name too long
        raise UsageError(f"{option} {out}: cannot make this folder ({exc.strerror or exc})") from None
    return out


def load_scenario(args: argparse.Namespace, loss: float | None = None) -> Scenario:
    """The scenario of the command's arguments, with every check of it and its FMUs done."""
    if loss is not None and not 0.0 <= loss <= 1.0:
        raise UsageError(f"--loss {loss}: probability outside [0, 1]")
    from orchestrator.scenario.plants import check_plants  # loads fmpy: only for commands that run

    scenario = load(args.scenario, args.overrides, args.duration, args.seed, loss,
                    args.metrics_window)
    check_plants(scenario)
    return scenario
