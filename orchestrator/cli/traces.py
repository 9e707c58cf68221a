"""Command-line entries for traces: inspect, export, diff, repair, filter, plot, layout.

A trace with parts that failed the reader's checks (a chunk's CRC, its zstd data)
is read from the parts that passed; the command says so in one line on stderr
and exits EXIT_DAMAGED (4) after doing its work, `repair` excepted: mending is
its job, and it says what it dropped.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from orchestrator.cli.common import folder_lock, make_folder, writable_file
from orchestrator.cli.report import format_report, print_error
from orchestrator.errors import EXIT_DAMAGED, TRACE_FILE, UsageError, is_disk_full
from orchestrator.outputs import replace_file
from plant_fmu.bounded_files import FileRefused, open_regular

MAGIC = b"\x89MCAP0\r\n"
PLOT_FOLDER = "figures"  # `cosim plot` without --out: next to the trace, in its run folder
FIGURES = "fig[0-9]_*.png"  # what `cosim plot` writes (orchestrator/trace/figures.py)


def trace_path(text: str) -> Path:
    """A trace argument: a run's folder stands for the trace in it (DIR/trace.mcap), as the
    run printed it; anything else is itself, checked by `check_trace`."""
    path = Path(text)
    return path / TRACE_FILE if path.is_dir() and (path / TRACE_FILE).exists() else path


def check_trace(path: Path) -> None:
    """One-line UsageError unless `path` is an MCAP file (a regular file: a FIFO would block
    every reader after this one, /dev/zero never end)."""
    if not path.exists():
        raise UsageError(f"{path}: no such trace")
    try:
        with open_regular(path, None) as stream:
            if stream.read(len(MAGIC)) != MAGIC:
                raise UsageError(f"{path}: not an MCAP file")
    except FileRefused as exc:
        raise UsageError(f"{exc} (a trace is an MCAP file)") from None


def damaged_exit(command: str, path: Path, note: str | None, code: int = 0) -> int:
    """`code`, or EXIT_DAMAGED with one line on stderr if the trace had damaged parts."""
    if note is None:
        return code
    print_error(command, f"{path}: {note}")
    return EXIT_DAMAGED


def check_new_trace_file(out: Path, source: Path, force: bool) -> None:
    """One-line UsageError unless `out` may be written: a writable file, not the source (by
    inode, not by name: a hard or symbolic link to the trace is the trace), not there (or --force)."""
    exists = writable_file(out)
    if exists and out.samefile(source):
        raise UsageError(f"--out {out}: is the trace itself (the same file); give a new file")
    if exists and not force:
        raise UsageError(f"{out}: exists; use --force to overwrite")


def refuse_outputs(folder: Path, pattern: str, force: bool, what: str) -> None:
    """One-line UsageError if FOLDER already holds files a command would replace (the rule
    of every command that writes: an existing output is replaced only with --force)."""
    try:
        found = sorted(folder.glob(pattern)) if not force and folder.is_dir() else []
    except OSError:  # a name too long, say: make_folder says so in its own line
        return
    if found:
        raise UsageError(f"--out {folder}: already holds {what} ({found[0].name}"
                         f"{f' and {len(found) - 1} more' if len(found) > 1 else ''}); "
                         f"use --force to overwrite")


def write_whole(out: Path, text: str) -> None:
    """OUT written whole or not at all (under a temporary name, then renamed): a disk that
    fills up leaves no file cut short; "disk full" is then main's one line."""
    try:
        replace_file(out, text.encode())
    except OSError as exc:
        if is_disk_full(exc):
            raise OSError(exc.errno, exc.strerror, str(out)) from None
        raise UsageError(f"--out {out}: {exc.strerror}") from None


def cmd_inspect(args: argparse.Namespace) -> int:
    from orchestrator.trace.inspect import inspect_trace
    from orchestrator.trace.reader import Damage, damage_note

    check_trace(args.trace)
    report = inspect_trace(args.trace, args.topic, args.t_from, args.t_to)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    note = damage_note([Damage(**d) for d in report["damaged"]])
    return damaged_exit("inspect", args.trace, note)


def cmd_export(args: argparse.Namespace) -> int:
    from orchestrator.trace.export import export_csv, export_parquet

    check_trace(args.trace)
    if args.format == "rosbag2":
        return _export_rosbag2(args)
    if args.format == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise UsageError("--format parquet needs pyarrow: pip install pyarrow") from None
    refuse_outputs(args.out, f"*.{args.format}", args.force, "tables")
    out = make_folder(args.out)
    with folder_lock(out):
        refuse_outputs(out, f"*.{args.format}", args.force, "tables")  # again, under the lock
        result = (export_parquet if args.format == "parquet" else export_csv)(args.trace, out)
    for name, path in sorted(result.tables.items()):
        print(f"{name}: {path} ({result.rows.get(name, 0)} rows)")
    note = " (the trace is cut short; exported what it holds)" if result.truncated else ""
    rows = sum(result.rows.values())
    print(f"{result.messages} messages read, {rows} exported as rows of {len(result.tables)} "
          f"tables (one row per message){note}")
    if left_out := result.left_out_note():
        print(f"left out: {left_out}")
    return damaged_exit("export", args.trace, result.damage)


def _refuse_bag_files(out: Path, trace: Path, force: bool) -> None:
    """One line unless the bag's files may be written into OUT: not the trace itself (an MCAP
    named as the bag's, under any name), not there already (or --force)."""
    from orchestrator.trace.rosbag2 import bag_files

    try:
        files = bag_files(out)
        there = [f for f in files if f.exists() or f.is_symlink()]
        if any(f.exists() and f.samefile(trace) for f in there):
            raise UsageError(f"--out {out}: its bag would replace the trace itself "
                             f"({files[0].name}); choose another folder")
    except OSError as exc:  # a name too long, say
        raise UsageError(f"--out {out}: cannot write into this folder ({exc.strerror or exc})") from None
    if there and not force:
        raise UsageError(f"--out {out}: already holds a bag ({there[0].name}); use --force to overwrite")


def _export_rosbag2(args: argparse.Namespace) -> int:
    try:
        from orchestrator.trace.rosbag2 import export_rosbag2
    except ImportError:
        raise UsageError("--format rosbag2 needs rosbags: pip install 'cosim[ros2]'") from None
    _refuse_bag_files(args.out, args.trace, args.force)
    out = make_folder(args.out)
    with folder_lock(out):
        _refuse_bag_files(out, args.trace, args.force)  # again, under the lock
        result = export_rosbag2(args.trace, out)
    for topic, count in sorted(result.topics.items()):
        print(f"{topic}: {count} messages")
    note = " (the trace is cut short; exported what it holds)" if result.truncated else ""
    print(f"bag: {out} ({', '.join(f.name for f in result.files)}): {sum(result.topics.values())} "
          f"messages on {len(result.topics)} topics from {result.messages} messages read{note}")
    if left_out := result.left_out_note():
        print(f"left out: {left_out}")
    return damaged_exit("export", args.trace, result.damage)


def cmd_diff(args: argparse.Namespace) -> int:
    from orchestrator.trace.diff import diff_traces, format_diff

    check_trace(args.a)
    check_trace(args.b)
    result = diff_traces(args.a, args.b)
    print(json.dumps(result.as_dict(), indent=2) if args.json
          else format_diff(args.a, args.b, result))
    code = 0 if result.identical else 1
    for path, note in result.damaged.items():
        code = damaged_exit("diff", Path(path), note, code)
    return code


def cmd_repair(args: argparse.Namespace) -> int:
    from orchestrator.trace.repair import repair, source_state

    check_trace(args.trace)
    check_new_trace_file(args.out, args.trace, args.force)
    with folder_lock(args.out.parent):
        check_new_trace_file(args.out, args.trace, args.force)  # again, under the lock
        result = repair(args.trace, args.out)
    print(f"{args.trace}: {source_state(result)}")
    print(f"{args.out}: {result.messages} messages in the trace, {result.channels} channels, "
          f"{result.schemas} schemas, {result.metadata} metadata records, "
          f"{result.compression or 'no'} compression, indexed")
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    from orchestrator.trace.layout import make_layout

    check_trace(args.trace)
    check_new_trace_file(args.out, args.trace, args.force)
    try:
        layout = make_layout(args.trace)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    with folder_lock(args.out.parent):
        check_new_trace_file(args.out, args.trace, args.force)  # again, under the lock
        write_whole(args.out, json.dumps(layout, indent=2) + "\n")
    print(f"{args.out}: Foxglove layout (Layouts > Import from file) for {len(layout['configById'])} panels")
    return damaged_exit("layout", args.trace, _checked(args.trace).damage_note())


def _checked(path: Path) -> Any:
    """What one checked pass over every record finds (damaged parts): for a command that
    reads only part of the trace, so that it sees damage where the others do."""
    from orchestrator.trace.reader import TraceContents, iter_records

    contents = TraceContents()
    for _record in iter_records(path, contents, include_foreign=True):
        pass
    return contents


def cmd_filter(args: argparse.Namespace) -> int:
    from orchestrator.trace.cut import cut_trace

    check_trace(args.trace)
    if args.t_from is not None and args.t_to is not None and args.t_from > args.t_to:
        raise UsageError(f"--from {args.t_from:g} --to {args.t_to:g}: the selection is empty "
                         f"(--from is after --to)")
    check_new_trace_file(args.out, args.trace, args.force)
    with folder_lock(args.out.parent):
        check_new_trace_file(args.out, args.trace, args.force)  # again, under the lock
        result = cut_trace(args.trace, args.out, args.topic, args.t_from, args.t_to)
    print(f"{args.out}: {result.messages} of {result.source.messages} messages in the trace, "
          f"{result.channels} channels, {result.metadata} metadata records "
          f"(the source's and `cut`), indexed")
    return damaged_exit("filter", args.trace, result.source.damage_note())


def cmd_plot(args: argparse.Namespace) -> int:
    from orchestrator.trace.figures import plot_trace

    check_trace(args.trace)
    from orchestrator.trace.series import read_trace

    out = args.out if args.out is not None else args.trace.parent / PLOT_FOLDER
    refuse_outputs(out, FIGURES, args.force, "figures")
    data = read_trace(args.trace)
    with folder_lock(make_folder(out)):
        refuse_outputs(out, FIGURES, args.force, "figures")  # again, under the lock
        paths = plot_trace(args.trace, out, data)
    for path in paths:
        print(path)
    if data.skipped:
        print(f"note: {data.skipped}")
    if data.clipped:
        print(f"note: {data.clipped}")
    return damaged_exit("plot", args.trace, data.damage)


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
    trace_help = "an MCAP trace, or a run folder DIR (its DIR/trace.mcap)"
    p = sub.add_parser("plot", help="draw the chapter's Figs 2-6 from a trace")
    p.add_argument("trace", type=trace_path, help=trace_help)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help=f"folder for the PNGs (default: {PLOT_FOLDER}/ next to the trace)")
    p.add_argument("--force", action="store_true", help="overwrite the figures already in DIR")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("layout", help="a Foxglove layout for a trace: Figs 2-6, the arms in 3D, "
                       "the Log panel, link fates")
    p.add_argument("trace", type=trace_path, help=trace_help)
    p.add_argument("--out", type=Path, required=True, metavar="LAYOUT.json", help="the layout file")
    p.add_argument("--force", action="store_true", help="overwrite LAYOUT.json if it exists")
    p.set_defaults(func=cmd_layout)

    p = sub.add_parser("inspect", help="what a trace holds: metadata, topics, links, faults, "
                       "sync metrics recomputed from the trace")
    p.add_argument("trace", type=trace_path, help=trace_help)
    p.add_argument("--json", action="store_true", help="one JSON document")
    p.add_argument("--topic", default=None, help="only topics matching (glob or exact; with or "
                   "without the cosim/<run>/ prefix)")
    p.add_argument("--from", dest="t_from", type=_seconds, default=None, metavar="S",
                   help="from this simulated time [s]")
    p.add_argument("--to", dest="t_to", type=_seconds, default=None, metavar="S",
                   help="up to this simulated time [s]")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("export", help="one table per message kind, CSV or Parquet; or a ROS 2 bag")
    p.add_argument("trace", type=trace_path, help=trace_help)
    p.add_argument("--format", choices=["csv", "parquet", "rosbag2"], default="csv",
                   help="csv (default), parquet (needs pyarrow) or rosbag2: a ROS 2 bag folder "
                   "(metadata.yaml and an MCAP of standard ROS 2 messages; needs rosbags)")
    p.add_argument("--out", type=Path, required=True, help="output folder (for rosbag2: the bag)")
    p.add_argument("--force", action="store_true", help="overwrite the tables or bag already in --out")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("diff", help="first step and topic at which two traces differ")
    p.add_argument("a", type=trace_path, help="the first trace (or a run folder)")
    p.add_argument("b", type=trace_path, help="the second trace (or a run folder)")
    p.add_argument("--json", action="store_true", help="one JSON document")
    p.set_defaults(func=cmd_diff)

    p = sub.add_parser("repair", help="rewrite a trace cut short or damaged as a valid, indexed "
                       "MCAP of every part that passes its check")
    p.add_argument("trace", type=trace_path, help="the trace cut short or damaged")
    p.add_argument("--out", type=Path, required=True, metavar="FIXED",
                   help="the repaired trace (a new file)")
    p.add_argument("--force", action="store_true", help="overwrite FIXED if it exists")
    p.set_defaults(func=cmd_repair)

    p = sub.add_parser("filter", help="cut a trace down to some topics and a time span: a valid, "
                       "indexed MCAP with the metadata kept")
    p.add_argument("trace", type=trace_path, help=trace_help)
    p.add_argument("--topic", default=None, metavar="PATTERN",
                   help="only topics matching (glob or exact; with or without the cosim/<run>/ prefix)")
    p.add_argument("--from", dest="t_from", type=_seconds, default=None, metavar="S",
                   help="only messages with simulated time t >= S [s]")
    p.add_argument("--to", dest="t_to", type=_seconds, default=None, metavar="S",
                   help="only messages with simulated time t <= S [s]")
    p.add_argument("--out", type=Path, required=True, metavar="CUT",
                   help="the cut trace (a new file)")
    p.add_argument("--force", action="store_true", help="overwrite CUT if it exists")
    p.set_defaults(func=cmd_filter)
