"""Command-line entries of parameter sweeps: `cosim sweep` and `cosim plot-sweep`."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from orchestrator.cli.report import print_error
from orchestrator.errors import (
    EXIT_FAILED,
    EXIT_WRITE_FAILED,
    UsageError,
    interrupted_exit_code,
    write_failure,
)


def cmd_sweep(args: argparse.Namespace) -> int:
    from orchestrator.sweep.grid import parse_axes
    from orchestrator.sweep.runner import SweepRequest, overhead_fraction, refuse_bad_request, run_sweep
    from orchestrator.sweep.table import CSV_FILE, PARQUET_FILE

    request = SweepRequest(args.scenario, tuple(args.overrides), tuple(parse_axes(args.vary)), args.seeds,
                           args.duration, args.metrics_window, args.mode, args.out.absolute(),
                           jobs=args.jobs, scheduler=args.scheduler, keep_traces=args.keep_traces)
    refuse_bad_request(request)
    try:
        outcome = run_sweep(request)
    except OSError as exc:  # the journal, the tables, sweep.json: a full disk, mostly
        print_error("sweep", f"{write_failure(exc, args.out)}; the points already recorded are kept, "
                    "and the same command resumes the sweep once it can write again")
        return EXIT_WRITE_FAILED
    counts = ", ".join(f"{n} {kind}" for kind, n in sorted(outcome.counts.items())) or "none finished"
    print(f"{outcome.done}/{outcome.total} points in the table ({counts}); "
          f"{outcome.ran} run now in {outcome.wall_s:.1f} s")
    if outcome.ran and outcome.wall_s:
        speed = f"{60 * outcome.ran / outcome.wall_s:.2f} points per minute"
        # not after an interrupt: the wall time then holds the points that were cut short
        whole = args.scheduler is None and outcome.interrupt is None
        overhead = overhead_fraction(outcome, outcome.jobs) if whole else None
        print(speed + (f", sweep overhead {100 * overhead:.1f} % of the pool's time"
                       if overhead is not None else ""))
    print(f"results: {args.out / PARQUET_FILE}, {args.out / CSV_FILE}")
    if outcome.interrupt is not None:
        print_error("sweep", f"interrupted after {outcome.done} of {outcome.total} points; "
                    "the same command resumes it")
        return interrupted_exit_code(outcome.interrupt)
    if outcome.unwritten:  # no rows for them: they are not results, the disk was
        print_error("sweep", f"{len(outcome.unwritten)} point{'s' if len(outcome.unwritten) > 1 else ''} "
                    f"could not write {'their traces' if len(outcome.unwritten) > 1 else 'its trace'} "
                    f"({outcome.unwritten[0]}) and {'are' if len(outcome.unwritten) > 1 else 'is'} not in "
                    "the table; the same command runs them once there is room")
        return EXIT_WRITE_FAILED
    return EXIT_FAILED if outcome.counts.get("error") else 0


def cmd_plot_sweep(args: argparse.Namespace) -> int:
    from orchestrator.sweep.plot import plot_sweep, summary_table

    if args.summary:
        print("\n".join(summary_table(args.folder, args.metric)))
        return 0
    from orchestrator.cli.common import make_folder

    if not args.folder.is_dir():
        raise UsageError(f"{args.folder}: not a folder (give the sweep's --out folder)")
    out = make_folder(args.out) if args.out is not None else make_folder(args.folder, "the sweep's folder")
    for path in plot_sweep(args.folder, out, threshold=args.threshold, metric=args.metric):
        print(path)
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: at least 1")
    return value


def add_commands(sub: Any) -> None:
    from orchestrator.cli.common import scenario_arguments

    p = sub.add_parser("sweep", help="run every combination of scenario values for N seeds, into one table")
    scenario_arguments(p, seed=False)
    p.add_argument("--vary", action="append", default=[], required=True, metavar="KEY=VALUES",
                   help="a scenario key (any --set accepts) and its values: V1,V2,... or START:STOP:STEP "
                        "(STOP included); K1+K2=A1+B1,A2+B2 varies two keys together (repeatable)")
    p.add_argument("--seeds", type=_positive_int, default=1, metavar="N",
                   help="run every combination with simulation.seed = 1..N (default 1)")
    p.add_argument("--mode", choices=("reference", "distributed"), default="reference",
                   help="reference: in-process, no bus (default); distributed: `cosim run` per point")
    p.add_argument("--jobs", type=_positive_int, default=os.cpu_count() or 1, metavar="J",
                   help=f"points at once in the local pool (default: the CPU count, {os.cpu_count()})")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the points on the Dask cluster of this scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--out", type=Path, required=True,
                   help="the sweep's folder: the table, the journal; the same command resumes it")
    p.add_argument("--keep-traces", action="store_true",
                   help="keep every point's trace.mcap under OUT/traces/ (default: none is kept)")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("plot-sweep", help="figures of a sweep's table: disagreement against one "
                       "varied key, or a heat map over two")
    p.add_argument("folder", type=Path, help="the sweep's folder (its results.parquet)")
    p.add_argument("--out", type=Path, default=None, help="folder for the PNGs (default: the sweep's)")
    p.add_argument("--metric", default="disagreement",
                   help="the column to draw (default disagreement: max |q_i - q_0| over the last window)")
    p.add_argument("--threshold", type=float, default=0.05, metavar="RAD",
                   help="tracking counts as broken above this (default 0.05), drawn as a line")
    p.add_argument("--summary", action="store_true",
                   help="print the figure's numbers as a Markdown table instead of drawing it")
    p.set_defaults(func=cmd_plot_sweep)
