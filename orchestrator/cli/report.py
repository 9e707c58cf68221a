"""What the commands print: run summaries and the inspect report, as text."""

from __future__ import annotations

import sys
from typing import Any

from orchestrator.run.summary import why_incomplete


def window_label(metrics: dict[str, Any], scope: str = "run") -> str:
    """What the sync metrics' window really is: the steady state (the last seconds of a
    longer span), or the whole ``scope`` when it is no longer than the window."""
    window = metrics.get("window")
    if window is None:  # a summary written before the window was a setting
        return "last 5 s"
    if window["from_s"] is None:  # no step to measure: no window either
        return f"no step in the {scope}"
    bounds = f"t in [{window['from_s']:g}, {window['to_s']:g}] s"
    ended = metrics.get("completion") or {}
    if ended.get("state") == "diverged":
        return f"diverged, not a steady state ({ended.get('outcome')}); window {bounds}"
    if ended.get("state") == "incomplete":
        total = "?" if ended.get("of") is None else ended["of"]
        return (f"incomplete: {ended.get('steps')} of {total} steps ({ended.get('why')}), "
                f"not a steady state; window {bounds}")
    if metrics.get("steady_state"):
        return f"steady state, {bounds}"
    span = window["to_s"] - window["from_s"]
    length = window.get("setting_s", window["length_s"])  # older summaries: length_s, the setting
    relation = "shorter than" if span < length - 1e-9 else "no longer than"
    # only a span from the run's start is known to hold the transient (the initial offset)
    transient = ": transient, not steady state" if window["from_s"] == 0 else ""
    return f"whole {scope} {bounds} ({relation} the {length:g} s window{transient})"


def print_summary(summary: dict[str, Any]) -> None:
    m = summary["last_5s"]
    print(f"{summary['steps']} {plural(summary['steps'], 'step')}, simulated "
          f"{summary['simulated_time_s']:g} s, {wall_text(summary)}")
    if not summary["steps"]:
        print("no step was recorded: no sync metrics")
        return
    # None when the plants publish no truth output, or the protocol no estimate: no number
    # rather than a perfect 0, and the reason that holds
    f_error = (f"n/a ({f_missing(summary)})" if m["rms_f_error"] is None
               else f"{m['rms_f_error']:.4g} N m")
    f_error += f_coverage(summary)
    print(f"{window_label(summary)}: max|q_i-q_0| = {_g(m['max_abs_q_error'], '.3e')} rad, "
          f"max|qd_i-qd_0| = {_g(m['max_abs_qd_error'], '.3e')} rad/s, "
          f"rms(f-f_hat) = {f_error}, "
          f"max|W| = {_g(m['max_abs_W'], '.3g')}, max|u| = {_g(m['max_abs_u'], '.3g')} N m")


def plural(count: object, noun: str) -> str:
    return noun if count == 1 else noun + "s"


def wall_text(summary: dict[str, Any]) -> str:
    """The wall time, and what it holds, with the steps' own time when the summary has it: a
    --realtime run paces the steps, while the processes' start-up comes before step 0."""
    wall = summary["wall_time_s"]
    stepping = summary.get("stepping_s")
    if not isinstance(stepping, int | float):
        return f"wall {wall:.2f} s"
    return (f"wall {wall:.2f} s (steps {stepping:.2f} s, start-up and shutdown "
            f"{max(0.0, wall - stepping):.2f} s)")


def _followers(nodes: list[int]) -> str:
    return f"follower{'' if len(nodes) == 1 else 's'} {', '.join(map(str, nodes))}"


def f_missing(metrics: dict[str, Any]) -> str:
    """Why rms(f - f_hat) has no value: no follower sent an estimate f_hat, or no plant has
    a truth output f."""
    without_estimate = metrics.get("followers_without_f_hat")
    followers = (metrics.get("f_error_followers") or []) + (metrics.get("followers_without_truth") or [])
    if without_estimate and sorted(without_estimate) == sorted(followers):
        return "no NN estimate from this protocol"
    return "no truth output"


def f_coverage(metrics: dict[str, Any]) -> str:
    """Which followers rms(f - f_hat) covers, when some plant has no truth output; else ""."""
    missing = metrics.get("followers_without_truth") or []
    covered = metrics.get("f_error_followers") or []
    if not missing or not covered:
        return ""
    verb = "has" if len(missing) == 1 else "have"
    return f" over {_followers(covered)} only ({_followers(missing)} {verb} no truth output)"


def print_recording(recording: dict[str, Any]) -> None:
    # bus messages: a truth bundle is one, written to the trace as one message per plant
    if recording.get("failed"):
        print(f"recording: FAILED ({recording['failed']}); the trace is cut short where it failed")
        return
    if recording.get("published") is None:
        print("recording: not checked (the recorder did not finish the trace)")
        return
    state = "complete" if recording.get("complete") else f"INCOMPLETE: {why_incomplete(recording)}"
    print(f"recording: {recording.get('recorded')} of {recording.get('published')} messages "
          f"published on the bus ({state})")


def print_realtime(realtime: dict[str, Any]) -> None:
    """Whether a --realtime run kept real time, in one line."""
    tail = (f"real-time factor {_g(realtime['rtf'], '.3f')}, lateness p99 "
            f"{_g(realtime['lateness_p99_ms'], '.3g')} ms, "
            f"p99.9 {_g(realtime.get('lateness_p999_ms'), '.3g')} "
            f"ms, max {realtime['lateness_max_ms']:.3g} ms, period {realtime['period_ms']:g} ms")
    first, rest = realtime.get("first_100"), realtime.get("after_100")
    if first:  # the first steps after the warm-up apart from the rest (docs/REALTIME.md)
        tail += (f"; steps 1-{first['steps']}: max {first['max_ms']:.3g} ms, {first['overruns']} "
                 f"overruns; after them: max {_g(rest and rest['max_ms'], '.3g')} ms, "
                 f"{rest['overruns'] if rest else 0} overruns; warm-up step "
                 f"{_g(realtime.get('warmup_step_ms'), '.3g')} ms")
    if stalls := realtime.get("stalls"):
        phases = ", ".join(f"{phase} {n}" for phase, n in stalls["by_phase"].items() if n)
        tail += (f"; steps over {stalls['threshold_ms']:g} ms: {stalls['count']}"
                 + (f" ({phases})" if phases else ""))
    if realtime.get("kept"):
        print(f"real time: kept ({tail})")
    else:
        print(f"real time: LOST from step {realtime['first_overrun_step']} "
              f"({realtime['overruns']} {plural(realtime['overruns'], 'step')} started more than one "
              "period late, policy "
              f"{realtime['policy']}; {tail})")


def one_line(text: str) -> str:
    """TEXT with every unprintable character escaped: a key or value written with a newline
    (or any other line break Python knows) must not split the one line of an error."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def print_error(command: str, message: str) -> None:
    print(f"cosim {command}: {one_line(message)}", file=sys.stderr, flush=True)


def _g(value: Any, fmt: str = ".4g") -> str:
    return "-" if value is None else format(value, fmt)


def device_lines(devices: Any) -> list[str]:
    """One line per device-served plant (docs/WIRE.md §8): its latency and missed deadlines, from
    the orchestrator's end of the run (summary.json's and the trace's "devices")."""
    out = []
    for d in devices if isinstance(devices, list) else []:
        if not isinstance(d, dict):
            continue
        latency = d.get("latency_us") or {}
        steps = latency.get("steps", 0)
        missed, deadline = d.get("missed", 0), d.get("deadline_s")
        first = f" (first at step {d['missed_steps'][0]})" if d.get("missed_steps") else ""
        timing = (f"latency p50 {_g(latency.get('p50', 0) / 1e3, '.3g')} ms, p99 "
                  f"{_g(latency.get('p99', 0) / 1e3, '.3g')} ms, max "
                  f"{_g(latency.get('max', 0) / 1e3, '.3g')} ms" if steps else "no step answered")
        out.append(f"device {d.get('name')}: {timing}; {missed} of {steps} "
                   f"{plural(steps, 'step')} missed the {_g(1e3 * deadline if deadline else None, 'g')}"
                   f" ms deadline{first}")
    return out


def format_report(r: dict[str, Any]) -> str:
    """The inspect report as a compact, readable text, section by section."""
    width = max((len(t["topic"]) for t in r["topics"]), default=5)
    sections = [_header(r), _run_section(r["metadata"]), _selection(r), _topics(r, width),
                _links(r["links"]), _foreign(r["foreign"], width), _faults(r["faults"]),
                device_lines((r["metadata"].get("end") or {}).get("devices")), _sync_metrics(r)]
    return "\n".join(line for section in sections for line in section)


def _header(r: dict[str, Any]) -> list[str]:
    out = [f"trace {r['trace']} ({r['bytes'] / 1e6:.1f} MB, {r['messages_read']} messages in the trace)"]
    if r["truncated"]:
        out.append(f"  CUT SHORT: read up to the last complete chunk, recovered "
                   f"{r['messages_read']} messages ({r['read_error']}); "
                   f"`cosim repair` rewrites it as a valid file")
    for d in r.get("damaged", []):
        lost = "" if d["messages"] is None else (
            ", no message lost" if d["messages"] == 0 else f", {d['messages']} messages lost")
        out.append(f"  DAMAGED {d['record']} at bytes {d['start']}-{d['end']} ({d['error']}{lost}): "
                   f"skipped; `cosim repair` keeps every part that passes its check")
    skipped = r.get("skipped") or {}
    if skipped.get("malformed_messages"):
        out.append(f"  skipped {skipped['malformed_messages']} messages that do not fit their "
                   f"kind's schema (left out of every count and metric)")
    if skipped.get("orphan_messages"):
        out.append(f"  skipped {skipped['orphan_messages']} messages on channels declared nowhere "
                   f"readable")
    if skipped.get("malformed_metadata"):
        out.append(f"  skipped malformed metadata records: {', '.join(skipped['malformed_metadata'])}")
    return out


def _run_section(meta: dict[str, Any]) -> list[str]:
    """Scenario, graph, seeds, versions, participants and the recording check."""
    run, scenario = meta.get("run", {}), meta.get("scenario", {})
    out = [f"scenario {scenario.get('name', '?')}: {scenario.get('description', '')}",
           f"  mode {run.get('mode', '?')}, run id {run.get('run_id', '?')}, "
           f"{run.get('steps', '?')} {plural(run.get('steps'), 'step')} of {run.get('step', '?')} s"]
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
    cut = meta.get("cut")
    if isinstance(cut, dict):  # a `cosim filter` output: what it holds is what was selected
        start = "start" if cut.get("from_s") is None else _g(cut.get("from_s"))
        end = "end" if cut.get("to_s") is None else _g(cut.get("to_s"))
        out.append(f"cut of {cut.get('source')}: topic {cut.get('topic') or '*'}, t in "
                   f"[{start}, {end}] s, {cut.get('messages')} messages kept")
    recording = meta.get("recording")
    if recording:
        state = "complete" if recording.get("complete") else f"INCOMPLETE: {why_incomplete(recording)}"
        whose = " of the source run, before the cut" if isinstance(cut, dict) else ""
        out.append(f"recording{whose}: {recording.get('recorded')} of {recording.get('published')} "
                   f"messages published on the bus ({state})")
    return out


def _selection(r: dict[str, Any]) -> list[str]:
    sel = r["selection"]
    if sel["topic"] or sel["from_s"] is not None or sel["to_s"] is not None:
        start = "start" if sel["from_s"] is None else _g(sel["from_s"])
        end = "end" if sel["to_s"] is None else _g(sel["to_s"])
        return [f"selection: topic {sel['topic'] or '*'}, t in [{start}, {end}] s"]
    return []


def _topics(r: dict[str, Any], width: int) -> list[str]:
    out = [f"topics ({len(r['topics'])}; rate per simulated second over "
           f"{_g(r['selection']['span_s'])} s):"]
    schema_width = max((len(t["schema"]) for t in r["topics"]), default=0)
    for t in r["topics"]:
        out.append(f"  {t['topic']:<{width}}  {t['schema']:<{schema_width}} {t['messages']:>8}  "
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


def _sync_metrics(r: dict[str, Any]) -> list[str]:
    m, sel = r["metrics"], r["selection"]
    timed = sel["from_s"] is not None or sel["to_s"] is not None
    scope = "selection" if timed else "cut" if "cut" in r["metadata"] else "run"
    last = m["last_5s"]
    # the sync metrics need the leader and every plant: --topic does not narrow them
    followers = "; every follower, whatever --topic" if sel["topic"] else ""
    steps = m["window"]["steps"]
    if not m["steps"]:  # no leader state in the selection: no window, nothing to measure
        return [f"sync metrics: none (no step in the {scope}: it holds no leader states{followers}; "
                f"whole {scope}: max|W| {_g(m['whole_run']['max_abs_W'])}, "
                f"max|u| {_g(m['whole_run']['max_abs_u'])})"]
    return [
        f"sync metrics (recomputed; {window_label(m, scope)}, {steps} step{'' if steps == 1 else 's'}"
        f"{followers}):",
        f"  max|q_i-q_0| {_g(last['max_abs_q_error'], '.3e')}  "
        f"rms {_g(last['rms_q_error'], '.3e')}  max|qd_i-qd_0| "
        f"{_g(last['max_abs_qd_error'], '.3e')}  rms {_g(last['rms_qd_error'], '.3e')}",
        f"  rms(f-f_hat) {_g(last['rms_f_error'])}{f_coverage(m)}  max|W| {_g(last['max_abs_W'])}  "
        f"max|u| {_g(last['max_abs_u'])}  (whole {scope}: max|W| "
        f"{_g(m['whole_run']['max_abs_W'])}, max|u| {_g(m['whole_run']['max_abs_u'])})",
    ]
