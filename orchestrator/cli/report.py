"""What the commands print: run summaries and the inspect report, as text."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return path


def print_summary(summary: dict[str, Any]) -> None:
    m = summary["last_5s"]
    print(f"steps {summary['steps']}, simulated {summary['simulated_time_s']:g} s, "
          f"wall {summary['wall_time_s']:.2f} s")
    print(f"last 5 s: max|q_i-q_0| = {m['max_abs_q_error']:.3e} rad, "
          f"max|qd_i-qd_0| = {m['max_abs_qd_error']:.3e} rad/s, "
          f"rms(f-f_hat) = {m['rms_f_error'] or 0.0:.4g} N m, "
          f"max|W| = {m['max_abs_W']:.3g}, max|u| = {m['max_abs_u']:.3g} N m")


def print_recording(recording: dict[str, Any]) -> None:
    print(f"recording: {recording.get('recorded')} of {recording.get('published')} messages "
          f"({'complete' if recording.get('complete') else 'INCOMPLETE'})")


def print_error(command: str, message: str) -> None:
    print(f"cosim {command}: {message}", file=sys.stderr, flush=True)


def _g(value: Any, fmt: str = ".4g") -> str:
    return "-" if value is None else format(value, fmt)


def format_report(r: dict[str, Any]) -> str:
    """The inspect report as a compact, readable text, section by section."""
    width = max((len(t["topic"]) for t in r["topics"]), default=5)
    sections = [_header(r), _run_section(r["metadata"]), _selection(r), _topics(r, width),
                _links(r["links"]), _foreign(r["foreign"], width), _faults(r["faults"]),
                _sync_metrics(r["metrics"])]
    return "\n".join(line for section in sections for line in section)


def _header(r: dict[str, Any]) -> list[str]:
    out = [f"trace {r['trace']} ({r['bytes'] / 1e6:.1f} MB, {r['messages_read']} messages)"]
    if r["truncated"]:
        out.append(f"  CUT SHORT: read up to the last complete chunk, recovered "
                   f"{r['messages_read']} messages ({r['read_error']}); "
                   f"`cosim repair` rewrites it as a valid file")
    return out


def _run_section(meta: dict[str, Any]) -> list[str]:
    """Scenario, graph, seeds, versions, participants and the recording check."""
    run, scenario = meta.get("run", {}), meta.get("scenario", {})
    out = [f"scenario {scenario.get('name', '?')}: {scenario.get('description', '')}",
           f"  mode {run.get('mode', '?')}, run id {run.get('run_id', '?')}, "
           f"{run.get('steps', '?')} steps of {run.get('step', '?')} s"]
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
    return out


def _selection(r: dict[str, Any]) -> list[str]:
    sel = r["selection"]
    if sel["topic"] or sel["from_s"] is not None or sel["to_s"] is not None:
        return [f"selection: topic {sel['topic'] or '*'}, t in [{_g(sel['from_s'])}, "
                f"{_g(sel['to_s'])}] s"]
    return []


def _topics(r: dict[str, Any], width: int) -> list[str]:
    out = [f"topics ({len(r['topics'])}; rate per simulated second over "
           f"{_g(r['selection']['span_s'])} s):"]
    for t in r["topics"]:
        out.append(f"  {t['topic']:<{width}}  {t['schema']:<20} {t['messages']:>8}  "
                   f"{_g(t['rate_per_s'], '.1f'):>8}/s")
    return out


def _links(links: dict[str, Any]) -> list[str]:
    if not links:
        return []
    out = ["links (sent, delivered, dropped, drop rate, longest drop burst, "
           "mean age of the value used [steps]):"]
    for edge, s in links.items():
        out.append(f"  {edge:>6}  {s['sent']:>7} {s['delivered']:>7} {s['dropped']:>7}  "
                   f"{s['drop_rate']:6.1%}  {s['longest_drop_burst']:>4}  "
                   f"{_g(s['mean_age_steps'], '.3f')}")
    return out


def _foreign(foreign: list[dict[str, Any]], width: int) -> list[str]:
    if not foreign:
        return []
    out = [f"foreign messages (on the run's keys, not from the key's owner; left out above): "
           f"{sum(f['messages'] for f in foreign)}"]
    out += [f"  {f['topic']:<{width}}  {f['messages']:>8}" for f in foreign]
    return out


def _faults(faults: list[dict[str, Any]]) -> list[str]:
    out = [f"faults and errors: {len(faults) or 'none'}"]
    out += [f"  t={_g(f.get('t'))} [{f.get('level')}] {f.get('source')} {f.get('kind')}: "
            f"{f.get('message')}" for f in faults]
    return out


def _sync_metrics(m: dict[str, Any]) -> list[str]:
    w, last = m["window_s"], m["last_5s"]
    return [
        f"sync metrics (recomputed; window t in [{_g(w[0])}, {_g(w[1])}] s, {m['steps']} steps):",
        f"  max|q_i-q_0| {_g(last['max_abs_q_error'], '.3e')}  "
        f"rms {_g(last['rms_q_error'], '.3e')}  max|qd_i-qd_0| "
        f"{_g(last['max_abs_qd_error'], '.3e')}  rms {_g(last['rms_qd_error'], '.3e')}",
        f"  rms(f-f_hat) {_g(last['rms_f_error'])}  max|W| {_g(last['max_abs_W'])}  "
        f"max|u| {_g(last['max_abs_u'])}  (whole run: max|W| "
        f"{_g(m['whole_run']['max_abs_W'])}, max|u| {_g(m['whole_run']['max_abs_u'])})",
    ]
