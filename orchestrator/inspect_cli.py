"""Command-line entries for traces: inspect, export, diff, repair."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

MAGIC = b"\x89MCAP0\r\n"


def check_trace(path: Path) -> None:
    """One-line UsageError unless `path` is an MCAP file."""
    from orchestrator.cli import UsageError

    if not path.is_file():
        raise UsageError(f"{path}: no such trace")
    with open(path, "rb") as stream:
        if stream.read(len(MAGIC)) != MAGIC:
            raise UsageError(f"{path}: not an MCAP file")


def _g(value: Any, fmt: str = ".4g") -> str:
    return "-" if value is None else format(value, fmt)


def format_report(r: dict[str, Any]) -> str:
    """The inspect report as a compact, readable text."""
    meta = r["metadata"]
    run, scenario = meta.get("run", {}), meta.get("scenario", {})
    out = [f"trace {r['trace']} ({r['bytes'] / 1e6:.1f} MB, {r['messages_read']} messages)"]
    if r["truncated"]:
        out.append(f"  CUT SHORT: read up to the last complete chunk, recovered "
                   f"{r['messages_read']} messages ({r['read_error']}); "
                   f"`cosim repair` rewrites it as a valid file")
    out.append(f"scenario {scenario.get('name', '?')}: {scenario.get('description', '')}")
    out.append(f"  mode {run.get('mode', '?')}, run id {run.get('run_id', '?')}, "
               f"{run.get('steps', '?')} steps of {run.get('step', '?')} s")
    graph = meta.get("graph")
    if graph:
        edges = " ".join(f"{e[0]}->{e[1]}" for e in graph.get("edges", []))
        pinned = [f"{i + 1} (b={b:g})" for i, b in enumerate(graph.get("pinning", [])) if b]
        out.append(f"graph: {graph.get('followers')} followers; edges {edges}; "
                   f"pinned {', '.join(pinned) or 'none'}")
    if "seeds" in meta:
        out.append("seeds: " + ", ".join(f"{k} {v}" for k, v in sorted(meta["seeds"].items())))
    if "versions" in meta:
        versions = sorted(meta["versions"].items())
        out.append("versions: " + ", ".join(f"{k} {v}" for k, v in versions))
    participants = meta.get("participants") or []
    if participants:
        names = [f"{p.get('name') or p.get('role')} (pid {p.get('pid')})" for p in participants]
        out.append(f"participants ({len(names)}): " + ", ".join(names))
    recording = meta.get("recording")
    if recording:
        state = "complete" if recording.get("complete") else "INCOMPLETE"
        out.append(f"recording: {recording.get('recorded')} of {recording.get('published')} "
                   f"published messages ({state})")
    sel = r["selection"]
    if sel["topic"] or sel["from_s"] is not None or sel["to_s"] is not None:
        out.append(f"selection: topic {sel['topic'] or '*'}, t in [{_g(sel['from_s'])}, "
                   f"{_g(sel['to_s'])}] s")
    out.append(f"topics ({len(r['topics'])}; rate per simulated second over "
               f"{_g(sel['span_s'])} s):")
    width = max((len(t["topic"]) for t in r["topics"]), default=5)
    for t in r["topics"]:
        out.append(f"  {t['topic']:<{width}}  {t['schema']:<20} {t['messages']:>8}  "
                   f"{_g(t['rate_per_s'], '.1f'):>8}/s")
    if r["links"]:
        out.append("links (sent, delivered, dropped, drop rate, longest drop burst, "
                   "mean age of the value used [steps]):")
        for edge, s in r["links"].items():
            out.append(f"  {edge:>6}  {s['sent']:>7} {s['delivered']:>7} {s['dropped']:>7}  "
                       f"{s['drop_rate']:6.1%}  {s['longest_drop_burst']:>4}  "
                       f"{_g(s['mean_age_steps'], '.3f')}")
    if r["foreign"]:
        out.append(f"foreign messages (on the run's keys, not from the key's owner; left out above): "
                   f"{sum(f['messages'] for f in r['foreign'])}")
        for f in r["foreign"]:
            out.append(f"  {f['topic']:<{width}}  {f['messages']:>8}")
    faults = r["faults"]
    out.append(f"faults and errors: {len(faults) or 'none'}")
    for f in faults:
        out.append(f"  t={_g(f.get('t'))} [{f.get('level')}] {f.get('source')} {f.get('kind')}: "
                   f"{f.get('message')}")
    m = r["metrics"]
    w, last = m["window_s"], m["last_5s"]
    out.append(f"sync metrics (recomputed; window t in [{_g(w[0])}, {_g(w[1])}] s, "
               f"{m['steps']} steps):")
    out.append(f"  max|q_i-q_0| {_g(last['max_abs_q_error'], '.3e')}  "
               f"rms {_g(last['rms_q_error'], '.3e')}  max|qd_i-qd_0| "
               f"{_g(last['max_abs_qd_error'], '.3e')}  rms {_g(last['rms_qd_error'], '.3e')}")
    out.append(f"  rms(f-f_hat) {_g(last['rms_f_error'])}  max|W| {_g(last['max_abs_W'])}  "
               f"max|u| {_g(last['max_abs_u'])}  (whole run: max|W| "
               f"{_g(m['whole_run']['max_abs_W'])}, max|u| {_g(m['whole_run']['max_abs_u'])})")
    return "\n".join(out)


def cmd_inspect(args: argparse.Namespace) -> int:
    from orchestrator.inspect import inspect_trace

    check_trace(args.trace)
    report = inspect_trace(args.trace, args.topic, args.t_from, args.t_to)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from orchestrator.cli import UsageError
    from orchestrator.export import export_csv, export_parquet

    check_trace(args.trace)
    if args.format == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise UsageError("--format parquet needs pyarrow: pip install pyarrow") from None
        result = export_parquet(args.trace, args.out)
    else:
        result = export_csv(args.trace, args.out)
    for name, path in sorted(result.tables.items()):
        print(f"{name}: {path}")
    note = " (the trace is cut short; exported what it holds)" if result.truncated else ""
    print(f"{result.messages} messages into {len(result.tables)} tables{note}")
    return 0


def cmd_diff(args: argparse.Namespace) -> int:
    from orchestrator.diff import diff_traces, format_diff

    check_trace(args.a)
    check_trace(args.b)
    result = diff_traces(args.a, args.b)
    print(json.dumps(result.as_dict(), indent=2) if args.json
          else format_diff(args.a, args.b, result))
    return 0 if result.identical else 1


def cmd_repair(args: argparse.Namespace) -> int:
    from orchestrator.cli import UsageError
    from orchestrator.repair import repair

    check_trace(args.trace)
    if args.out.resolve() == args.trace.resolve():
        raise UsageError("--out must be a new file, not the trace itself")
    if args.out.exists() and not args.force:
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


def _seconds(text: str) -> float:
    return float(text)


def add_commands(sub: Any) -> None:
    p = sub.add_parser("inspect", help="what a trace holds: metadata, topics, links, faults, "
                       "sync metrics recomputed from the trace")
    p.add_argument("trace", type=Path)
    p.add_argument("--json", action="store_true", help="one JSON document")
    p.add_argument("--topic", default=None, help="only topics matching (glob or exact; with or "
                   "without the cosim/<run>/ prefix)")
    p.add_argument("--from", dest="t_from", type=_seconds, default=None, metavar="S",
                   help="from this simulated time [s]")
    p.add_argument("--to", dest="t_to", type=_seconds, default=None, metavar="S",
                   help="up to this simulated time [s]")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("export", help="one table per message kind, CSV or Parquet")
    p.add_argument("trace", type=Path)
    p.add_argument("--format", choices=["csv", "parquet"], default="csv")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("diff", help="first step and topic at which two traces differ")
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_diff)

    p = sub.add_parser("repair", help="rewrite a trace cut short as a valid, indexed MCAP")
    p.add_argument("trace", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd_repair)
