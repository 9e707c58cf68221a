"""The `cosim` command line. Every bad input ends in one line and exit code 2."""

from __future__ import annotations

import argparse
import importlib
import json
import re
import sys
from pathlib import Path
from typing import Any

EXIT_BAD_INPUT = 2

# Modules that add their own subcommands with add_commands(subparsers).
COMMAND_MODULES = ["orchestrator.processes_cli", "orchestrator.inspect_cli"]


class UsageError(Exception):
    """Bad input found by a command itself; printed as one line, exit code 2."""


def _scenario_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default=None,
                   help="a scenario file, or the name of one in scenarios/ (default: default)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario key, e.g. control.c=200 (repeatable)")


def _out_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/<name>)")
    p.add_argument("--force", action="store_true", help="overwrite a trace already in --out")


def _run_id(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", name) or "run"


def _prepare_out(out: Path | None, name: str, force: bool) -> Path:
    out = out or Path("runs") / name
    if (out / "trace.mcap").exists() and not force:
        raise UsageError(f"{out}: already holds a trace (trace.mcap); use --force to overwrite")
    out.mkdir(parents=True, exist_ok=True)
    return out


def load_scenario(args: argparse.Namespace, loss: float | None = None) -> Any:
    from orchestrator.scenario import load
    from orchestrator.validate import check_plants

    scenario = load(args.scenario, args.overrides, args.duration, args.seed, loss)
    check_plants(scenario)
    return scenario


def write_summary(out: Path, summary: dict[str, Any]) -> None:
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def print_summary(summary: dict[str, Any]) -> None:
    m = summary["last_5s"]
    print(f"steps {summary['steps']}, simulated {summary['simulated_time_s']:g} s, "
          f"wall {summary['wall_time_s']:.2f} s")
    print(f"last 5 s: max|q_i-q_0| = {m['max_abs_q_error']:.3e} rad, "
          f"max|qd_i-qd_0| = {m['max_abs_qd_error']:.3e} rad/s, "
          f"rms(f-f_hat) = {m['rms_f_error'] or 0.0:.4g} N m, "
          f"max|W| = {m['max_abs_W']:.3g}, max|u| = {m['max_abs_u']:.3g} N m")


def cmd_build_fmu(args: argparse.Namespace) -> int:
    from plant_fmu.build import build_all

    for path in build_all(force=args.force):
        print(path)
    return 0


def cmd_reference(args: argparse.Namespace) -> int:
    from orchestrator.metadata import gains_report
    from orchestrator.metrics import trace_metrics
    from orchestrator.reference import run_reference

    scenario = load_scenario(args)
    out = _prepare_out(args.out, scenario.name, args.force)
    result = run_reference(scenario, out, _run_id(scenario.name))
    metrics, _ = trace_metrics(out / "trace.mcap")
    summary = {"mode": "reference", "scenario": scenario.name, **metrics,
               "wall_time_s": result["wall_time_s"], "gains": gains_report(scenario),
               "error": result["error"]}
    write_summary(out, summary)
    print_summary(summary)
    print(f"trace: {out / 'trace.mcap'}\nsummary: {out / 'summary.json'}")
    if result["error"]:
        print(f"cosim reference: {result['error']}", file=sys.stderr)
        return 1
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args)
    lam, c = scenario.gains()
    print(f"{scenario.source}: ok ({scenario.graph.followers} followers, "
          f"{len(scenario.graph.edges)} edges, {scenario.steps} steps of {scenario.h:g} s, "
          f"lambda = {lam:g}, c = {c:g})")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from orchestrator.plot import plot_trace

    if not args.trace.exists():
        raise UsageError(f"{args.trace}: no such trace")
    for path in plot_trace(args.trace, args.out):
        print(path)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from orchestrator.bench import main as bench_main

    return bench_main(quick=args.quick, as_json=args.json, write=not args.no_write)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cosim", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build-fmu", help="build the plant FMUs (FMI 2.0 and 3.0) and print their paths")
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.set_defaults(func=cmd_build_fmu)

    p = sub.add_parser("reference", help="run the whole network in one process (the oracle)")
    _scenario_arguments(p)
    _out_arguments(p)
    p.set_defaults(func=cmd_reference)

    p = sub.add_parser("validate", help="check a scenario and its FMUs without running it")
    _scenario_arguments(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="measure the bus floor, the reference and the lockstep")
    p.add_argument("--quick", action="store_true", help="short runs (under two minutes)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    p.add_argument("--no-write", action="store_true", help="do not update docs/BENCHMARKS.md")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("plot", help="draw the chapter's Figs 2-6 from a trace")
    p.add_argument("trace", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_plot)

    for module in COMMAND_MODULES:
        importlib.import_module(module).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from agents.graph import GraphError
    from orchestrator.scenario import ScenarioError
    from plant_fmu.adapter import FMUError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, ScenarioError, GraphError, FMUError) as exc:
        print(f"cosim {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM via processes_cli.Terminated
        return 143 if type(interrupt).__name__ == "Terminated" else 130


if __name__ == "__main__":
    # Run the module's canonical copy: under `python -m`, this file is __main__, and the
    # exception classes other modules raise (orchestrator.cli.UsageError) would not match.
    from orchestrator.cli import main as canonical_main

    sys.exit(canonical_main())
