"""Command-line entries for traces: inspect, export, diff, repair, plot, layout."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from orchestrator.cli.common import make_folder, writable_file
from orchestrator.cli.report import format_report
from orchestrator.errors import UsageError

MAGIC = b"\x89MCAP0\r\n"
PLOT_FOLDER = "figures"  # `cosim plot` without --out: next to the trace, in its run folder


def check_trace(path: Path) -> None:
    """One-line UsageError unless `path` is an MCAP file."""
    if not path.is_file():
        raise UsageError(f"{path}: no such trace")
    with open(path, "rb") as stream:
        if stream.read(len(MAGIC)) != MAGIC:
            raise UsageError(f"{path}: not an MCAP file")


def cmd_inspect(args: argparse.Namespace) -> int:
    from orchestrator.trace.inspect import inspect_trace

    check_trace(args.trace)
    report = inspect_trace(args.trace, args.topic, args.t_from, args.t_to)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from orchestrator.trace.export import export_csv, export_parquet

    check_trace(args.trace)
    if args.format == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise UsageError("--format parquet needs pyarrow: pip install pyarrow") from None
        result = export_parquet(args.trace, make_folder(args.out))
    else:
        result = export_csv(args.trace, make_folder(args.out))
    for name, path in sorted(result.tables.items()):
        print(f"{name}: {path}")
    note = " (the trace is cut short; exported what it holds)" if result.truncated else ""
    print(f"{result.messages} messages into {len(result.tables)} tables{note}")
    return 0


def cmd_diff(args: argparse.Namespace) -> int:
    from orchestrator.trace.diff import diff_traces, format_diff

    check_trace(args.a)
    check_trace(args.b)
    result = diff_traces(args.a, args.b)
    print(json.dumps(result.as_dict(), indent=2) if args.json
          else format_diff(args.a, args.b, result))
    return 0 if result.identical else 1


def cmd_repair(args: argparse.Namespace) -> int:
    from orchestrator.trace.repair import repair

    check_trace(args.trace)
    exists = writable_file(args.out)
    # by inode, not by name: a hard link or a symbolic link to the trace is the trace
    if exists and args.out.samefile(args.trace):
        raise UsageError(f"--out {args.out}: is the trace itself (the same file); give a new file")
    if exists and not args.force:
        raise UsageError(f"{args.out}: exists; use --force to overwrite")
    try:
        result = repair(args.trace, args.out)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    state = (f"cut short ({result.error}); kept everything up to the last complete chunk"
             if result.truncated else "was complete")
    print(f"{args.trace}: {state}")
    print(f"{args.out}: {result.messages} messages, {result.channels} channels, "
          f"{result.schemas} schemas, {result.metadata} metadata records, "
          f"{result.compression or 'no'} compression, indexed")
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    from orchestrator.trace.layout import make_layout

    check_trace(args.trace)
    try:
        layout = make_layout(args.trace)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        args.out.write_text(json.dumps(layout, indent=2) + "\n")
    except OSError as exc:
        raise UsageError(f"--out {args.out}: {exc.strerror}") from None
    print(f"{args.out}: Foxglove layout (Layouts > Import from file) for {len(layout['configById'])} panels")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from orchestrator.trace.figures import plot_trace

    if not args.trace.exists():
        raise UsageError(f"{args.trace}: no such trace")
    out = args.out if args.out is not None else args.trace.parent / PLOT_FOLDER
    for path in plot_trace(args.trace, make_folder(out)):
        print(path)
    return 0


def _seconds(text: str) -> float:
    """A simulated time; NaN or infinity would select everything or nothing, silently."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number of seconds")
    return value


def add_commands(sub: Any) -> None:
    trace_help = "an MCAP trace (a run's DIR/trace.mcap)"
    p = sub.add_parser("plot", help="draw the chapter's Figs 2-6 from a trace")
    p.add_argument("trace", type=Path, help=trace_help)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help=f"folder for the PNGs (default: {PLOT_FOLDER}/ next to the trace)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("layout", help="a Foxglove layout for a trace: Figs 2-6, the arms in 3D, "
                       "the Log panel, link fates")
    p.add_argument("trace", type=Path, help=trace_help)
    p.add_argument("--out", type=Path, required=True, metavar="LAYOUT.json", help="the layout file")
    p.set_defaults(func=cmd_layout)

    p = sub.add_parser("inspect", help="what a trace holds: metadata, topics, links, faults, "
                       "sync metrics recomputed from the trace")
    p.add_argument("trace", type=Path, help=trace_help)
    p.add_argument("--json", action="store_true", help="one JSON document")
    p.add_argument("--topic", default=None, help="only topics matching (glob or exact; with or "
                   "without the cosim/<run>/ prefix)")
    p.add_argument("--from", dest="t_from", type=_seconds, default=None, metavar="S",
                   help="from this simulated time [s]")
    p.add_argument("--to", dest="t_to", type=_seconds, default=None, metavar="S",
                   help="up to this simulated time [s]")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("export", help="one table per message kind, CSV or Parquet")
    p.add_argument("trace", type=Path, help=trace_help)
    p.add_argument("--format", choices=["csv", "parquet"], default="csv",
                   help="csv (default) or parquet (needs pyarrow)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("diff", help="first step and topic at which two traces differ")
    p.add_argument("a", type=Path, help="the first trace")
    p.add_argument("b", type=Path, help="the second trace")
    p.add_argument("--json", action="store_true", help="one JSON document")
    p.set_defaults(func=cmd_diff)

    p = sub.add_parser("repair", help="rewrite a trace cut short as a valid, indexed MCAP")
    p.add_argument("trace", type=Path, help="the trace cut short")
    p.add_argument("--out", type=Path, required=True, metavar="FIXED",
                   help="the repaired trace (a new file)")
    p.add_argument("--force", action="store_true", help="overwrite FIXED if it exists")
    p.set_defaults(func=cmd_repair)
