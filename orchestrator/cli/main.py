"""The `cosim` command line. Every bad input ends in one line and exit code 2."""

from __future__ import annotations

import argparse
import sys

from agents.graph import GraphError
from orchestrator.cli import processes, traces
from orchestrator.cli.common import load_scenario, out_arguments, prepare_out, run_id_of, scenario_arguments
from orchestrator.cli.report import print_error, print_summary, write_summary
from orchestrator.errors import EXIT_BAD_INPUT, TRACE_FILE, UsageError, interrupted_exit_code
from plant_fmu.errors import FMUError


def cmd_build_fmu(args: argparse.Namespace) -> int:
    from plant_fmu.build import build_all

    for path in build_all(force=args.force):
        print(path)
    return 0


def cmd_reference(args: argparse.Namespace) -> int:
    from orchestrator.run.reference import run_reference
    from orchestrator.trace.metadata import gains_report
    from orchestrator.trace.metrics import trace_metrics

    scenario = load_scenario(args)
    out = prepare_out(args.out, scenario.name, args.force)
    result = run_reference(scenario, out, run_id_of(scenario.name))
    metrics, _ = trace_metrics(out / TRACE_FILE)
    summary = {"mode": "reference", "scenario": scenario.name, **metrics,
               "wall_time_s": result["wall_time_s"], "gains": gains_report(scenario),
               "error": result["error"]}
    summary_path = write_summary(out, summary)
    print_summary(summary)
    print(f"trace: {out / TRACE_FILE}\nsummary: {summary_path}")
    if result["error"]:
        print_error("reference", result["error"])
        return 1
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args)
    lam, c = scenario.gains()
    print(f"{scenario.source}: ok ({scenario.graph.followers} followers, "
          f"{len(scenario.graph.edges)} edges, {scenario.steps} steps of {scenario.h:g} s, "
          f"lambda = {lam:g}, c = {c:g})")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from orchestrator.bench.measure import main as bench_main

    return bench_main(quick=args.quick, as_json=args.json, write=not args.no_write)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cosim", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build-fmu", help="build the plant FMUs (FMI 2.0 and 3.0) and print their paths")
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.set_defaults(func=cmd_build_fmu)

    p = sub.add_parser("reference", help="run the whole network in one process (the oracle)")
    scenario_arguments(p)
    out_arguments(p)
    p.set_defaults(func=cmd_reference)

    p = sub.add_parser("validate", help="check a scenario and its FMUs without running it")
    scenario_arguments(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bench", help="measure the bus floor, the reference and the lockstep")
    p.add_argument("--quick", action="store_true", help="short runs (under two minutes)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    p.add_argument("--no-write", action="store_true", help="do not update docs/BENCHMARKS.md")
    p.set_defaults(func=cmd_bench)

    traces.add_commands(sub)
    processes.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, GraphError, FMUError) as exc:  # ScenarioError is a UsageError
        print_error(args.command, str(exc))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM (errors.Terminated)
        return interrupted_exit_code(interrupt)


if __name__ == "__main__":
    sys.exit(main())
