"""`cosim bench`'s figures against the data-plane targets, as the "## Lockstep" section of
docs/BENCHMARKS.md."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from orchestrator.scenario import REPO_ROOT

BENCHMARKS_MD = REPO_ROOT / "docs" / "BENCHMARKS.md"
SECTION = "## Lockstep"
TARGET_STEPS_PER_S = 1000.0  # N = 5 with recording
TARGET_CEILING_RATIO = 0.9  # of the bus's ceiling measured in the same run
TARGET_PERIOD_S = 0.002  # the minimum: --realtime at N = 5, p99 lateness under 20 % of it
GOAL_PERIOD_S = 0.001  # 1 kHz real time at N = 5, and no overrun
TARGET_CPU_US_PER_STEP = 1500.0  # every process of the run together, N = 5 with recording
GOAL_PERIOD_US = 1000.0  # the scenario's period, for the machine's CPU budget per step


def _row(report: dict[str, Any], followers: int, record: bool) -> dict[str, Any] | None:
    return next((r for r in report["lockstep"] if r["followers"] == followers and r["record"] == record),
                None)


def check_targets(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Each target with the measured number, whether it is met, and by how much it is missed."""
    n5 = _row(report, 5, True)
    assert n5 is not None
    period = n5.get("realtime_sustainable_period_s")
    valid = n5.get("ratio_valid", True)
    disturbed = ", ".join(f"{x:.2f}" for x in n5.get("disturbed_ratios", []))
    total_cpu = (n5.get("cpu_us_per_step") or {}).get("total")
    targets = [
        {"target": f"N=5 with recording: steps/s >= {TARGET_STEPS_PER_S:g}", "measured": n5["steps_per_s"],
         "met": n5["steps_per_s"] >= TARGET_STEPS_PER_S,
         "short_by": f"{TARGET_STEPS_PER_S / n5['steps_per_s']:.2f}x"},
        {"target": "N=5 with recording: >= 0.9 of the ceiling measured in the same run",
         "measured": n5["ratio_to_ceiling"] if valid else None,
         "met": valid and n5["ratio_to_ceiling"] >= TARGET_CEILING_RATIO,
         "short_by": (f"{TARGET_CEILING_RATIO - n5['ratio_to_ceiling']:.2f}" if valid else
                      f"invalid: every pair disturbed (full/bare {disturbed} > 1.05)")},
        {"target": f"N=5 with recording: CPU per step, all processes <= {TARGET_CPU_US_PER_STEP:g} µs",
         "measured": total_cpu, "met": total_cpu is not None and total_cpu <= TARGET_CPU_US_PER_STEP,
         "short_by": "not measured" if total_cpu is None else f"{total_cpu / TARGET_CPU_US_PER_STEP:.2f}x"},
    ]
    biggest = max(r["followers"] for r in report["lockstep"])
    n_big = _row(report, biggest, True)
    if n_big is not None and biggest > 5:
        growth = n_big["step_p50_us"] / n5["step_p50_us"]
        targets.append({"target": f"step time grows no worse than linearly in N: p50(N={biggest}) / "
                                  f"p50(N=5) <= {biggest / 5:g}", "measured": growth,
                        "met": growth <= biggest / 5, "short_by": f"{growth / (biggest / 5):.2f}x"})
    probes = next((rt["probes"] for rt in report["realtime"] if rt["followers"] == 5), [])
    at_best = next((p for p in probes if p["period_s"] == period), {})
    no_overrun = at_best.get("overruns") == 0
    for goal, limit, also in (("minimum", TARGET_PERIOD_S, True), ("goal", GOAL_PERIOD_S, no_overrun)):
        targets.append({"target": f"{goal}: --realtime at N=5 sustains a period <= {1e3 * limit:g} ms"
                                  + (", no overrun" if goal == "goal" else ""),
                        "measured": None if period is None else 1e3 * period,
                        "met": period is not None and period <= limit and also,
                        "short_by": "no period held" if period is None else
                        f"{period / limit:.2f}x" if period > limit else
                        f"{at_best.get('overruns')} overruns"})
    return targets


def _g(value: Any, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def markdown(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        SECTION, "",
        f"Measured by `cosim bench{' --quick' if report['quick'] else ''}` on {report['date']}: "
        f"{m['cores']} cores, {m['platform']}, Python {m['python']}, eclipse-zenoh {m['eclipse-zenoh']}, "
        f"fmpy {m['fmpy']}, numpy {m['numpy']}, mcap {m['mcap']}. Shared machine: figures are medians "
        "of interleaved runs; the ceiling is the bare lockstep (same processes, topics and message "
        "sizes; no FMUs, controller maths or MCAP writing) measured beside each full run.", "",
        f"- bus floor, 3-hop relay between three processes: p50 {report['floor_3hop_us']:.0f} µs, "
        f"p99 {report['floor_3hop_p99_us']:.0f} µs",
        f"- in-process reference (`default`, 5 followers): {report['reference_steps_per_s']:.0f} steps/s",
        "- FMU call per step (set u, doStep over 1 ms, read q, qd, f): "
        + ", ".join(f"{k} {v:.1f} µs" for k, v in report["fmu_step_us"].items()),
        *writer_cost_line(report), "",
        "| followers | recording | steps/s | ceiling steps/s | ratio to ceiling | step p50 [µs] | "
        "step p99 [µs] | sustainable --realtime period [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in report["lockstep"]:
        period = r.get("realtime_sustainable_period_s")
        lines.append(f"| {r['followers']} | {'yes' if r['record'] else 'no'} | {r['steps_per_s']:.0f} | "
                     f"{r['ceiling_steps_per_s']:.0f} | {r['ratio_to_ceiling']:.2f} | "
                     f"{r['step_p50_us']:.0f} | {r['step_p99_us']:.0f} | "
                     f"{'-' if not r['record'] else _g(None if period is None else 1e3 * period, 'g')} |")
    lines += cpu_lines(report)
    lines += ["", "--realtime probes (with recording; held = p99 lateness under 20 % of the period):", ""]
    for rt in report["realtime"]:
        probes = ", ".join(f"{1e3 * p['period_s']:g} ms {'held' if p['held'] else 'not held'} "
                           f"(p99 {_g(p['lateness_p99_ms'], '.3g')} ms, {p['overruns']} overruns)"
                           for p in rt["probes"])
        lines.append(f"- N = {rt['followers']}, {rt['probe_s']:g} s each: {probes}")
    lines += ["", "| target | measured | met | short by |", "|---|---|---|---|"]
    for t in check_targets(report):
        lines.append(f"| {t['target']} | {_g(t['measured'], '.3g')} | {'yes' if t['met'] else 'NO'} | "
                     f"{'' if t['met'] else t['short_by']} |")
    lines += skeleton_lines(report)
    lines += probe_lines(report.get("realtime_probes") or [])
    lines += lever_lines(report.get("levers") or [])
    return "\n".join(lines) + "\n"


def skeleton_lines(report: dict[str, Any]) -> list[str]:
    """The bare run beside the minimal pattern (orchestrator/bench/minimal.py), and each part."""
    skeleton, parts = report.get("skeleton"), report.get("part_costs")
    if not skeleton:
        return []
    ratios = ", ".join(f"{x:.2f}" for x in skeleton["ratios"])
    cpu = skeleton["cpu_us_per_step"]
    lines = ["", f"The minimal pattern (plain zenoh-python, the bare run's keys and payloads, N = 5; "
                 f"{skeleton['rounds']} interleaved rounds of {skeleton['steps']} steps): bare / minimal "
                 f"= {skeleton['bare_over_minimal']:.2f} of steps/s ({ratios}).", "",
             "| variant | steps/s | CPU per step, total [µs] | launcher | orchestrator | leader | "
             "agents (sum) |",
             "|---|---|---|---|---|---|---|"]
    for name, speed in skeleton["steps_per_s"].items():
        row = cpu.get(name) or {}
        agents = [v for k, v in row.items() if k.startswith("agent-") and v is not None]
        lines.append(f"| {name} | {speed:.0f} | {_g(row.get('total'), '.0f')} | "
                     f"{_g(row.get('launcher'), '.0f')} | {_g(row.get('orchestrator'), '.0f')} | "
                     f"{_g(row.get('leader'), '.0f')} | {_g(sum(agents) if agents else None, '.0f')} |")
    lines += ["", "What each part costs, CPU µs per step (differences of the variants' totals, medians "
                  "of the rounds):", ""]
    lines += [f"- {part}: {_g(us, '.0f')}" for part, us in skeleton["parts_us_per_step"].items()]
    if parts:
        lines += ["", f"Timed alone in one process (least of 5 tries; per step at N = 5: "
                      f"{parts['puts_per_step']} puts, {parts['takes_per_step']} takes): our inbox's take "
                      f"{parts['inbox_take_us']:.2f} µs against a FIFO channel's "
                      f"{parts['channel_take_us']:.2f} "
                      f"(mailbox {parts['mailbox_per_step_us']:.0f} µs per step); attachment "
                      f"{parts['attachment_per_step_us']:.0f} µs per step; counts "
                      f"{parts['counts_per_step_us']:.1f} µs per step; codec: encode a control "
                      f"{parts['encode_control_us']:.2f} µs, decode and check it "
                      f"{parts['decode_control_checked_us']:.2f} µs, a state "
                      f"{parts['decode_state_checked_us']:.2f} µs."]
    return lines


def probe_lines(probes: list[dict[str, Any]]) -> list[str]:
    """The real-time probes of `default` at 2, 3 and 5 ms, with and without SCHED_FIFO."""
    if not probes:
        return []
    mesh = probes[0].get("mesh")  # absent from a report made before the probes said it
    links = "" if mesh is None else ", the peer mesh" if mesh else ", through the router"
    lines = ["", f"Real-time probes: `default` (N = 5, recorded, `control.gains = \"sampled\"`{links}), "
                 f"{probes[0]['seconds']:g} s each; step 0 is the unpaced warm-up; stalls: steps over "
                 "10 ms, by the part of the step they were spent in:", "",
             "| period | scheduler | held | rtf | p50 / p99 / p99.9 / max lateness [ms] | overruns | "
             "steps 1-100: overruns, max [ms] | warm-up step [ms] | stalls (controls, publish, plants) | "
             "CPU per step [µs] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for p in probes:
        first, stalls = p.get("first_100") or {}, p.get("stalls") or {}
        phases = stalls.get("by_phase") or {}
        lines.append(
            f"| {1e3 * p['period_s']:g} ms | {'SCHED_FIFO' if p['sched'] == 'fifo' else 'normal'} | "
            f"{'yes' if p['held'] else 'no'} | {_g(p.get('rtf'), '.3f')} | "
            f"{_g(p.get('lateness_p50_ms'), '.3g')} / {_g(p.get('lateness_p99_ms'), '.3g')} / "
            f"{_g(p.get('lateness_p999_ms'), '.3g')} / {_g(p.get('lateness_max_ms'), '.3g')} | "
            f"{_g(p.get('overruns'), 'd')} | {_g(first.get('overruns'), 'd')}, "
            f"{_g(first.get('max_ms'), '.3g')} | "
            f"{_g(p.get('warmup_step_ms'), '.3g')} | {_g(stalls.get('count'), 'd')} "
            f"({phases.get('controls', 0)}, {phases.get('publish', 0)}, {phases.get('plants', 0)}) | "
            f"{_g((p.get('cpu_us_per_step') or {}).get('total'), '.0f')} |")
    return lines


def write_section(text: str, path: Path = BENCHMARKS_MD) -> None:
    """Replace the "## Lockstep" section of docs/BENCHMARKS.md, leaving the others."""
    old = path.read_text() if path.exists() else "# Benchmarks\n\n"
    start = old.find(SECTION)
    if start < 0:
        new = old.rstrip("\n") + "\n\n" + text
    else:
        end = old.find("\n## ", start + len(SECTION))
        new = old[:start] + text.rstrip("\n") + "\n" + (old[end:] if end >= 0 else "")
    path.write_text(new)


def writer_cost_line(report: dict[str, Any]) -> list[str]:
    """The trace writer's CPU per step (N = 5), bare and with the timeline and viewer channels."""
    cost = report.get("writer_cost")
    if not cost:  # a report from before the viewer's channels
        return []
    return [f"- trace writer per step (N = 5, CPU): {cost['bare_us_per_step']:.0f} µs bare, "
            f"{cost['timeline_and_viewer_us_per_step']:.0f} µs with the simulated timeline and the "
            f"viewer's channels at 50 Hz (+{cost['viewer_extra_us_per_step']:.0f} µs)"]


def cpu_lines(report: dict[str, Any]) -> list[str]:
    """CPU µs per step of each process while the lockstep steps (/proc), with recording, beside
    the machine's budget: cores × the scenario's 1 ms period, and cores × the step's own time."""
    rows = [r for r in report["lockstep"] if r["record"] and r.get("cpu_us_per_step")]
    if not rows:
        return []
    cores = report["machine"]["cores"]
    lines = ["", f"CPU per step [µs] while stepping, with recording (utime + stime from /proc; agents: "
                 f"mean of N, and their sum); budget = {cores} cores × the period:", "",
             "| followers | launcher (router + recorder) | orchestrator | leader | agent (mean) | "
             "agents (sum) | total | budget at 1 ms | budget at the measured step |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cpu = r["cpu_us_per_step"]
        agents = [v for k, v in cpu.items() if k.startswith("agent-") and v is not None]
        lines.append(f"| {r['followers']} | {_g(cpu.get('launcher'), '.0f')} | "
                     f"{_g(cpu.get('orchestrator'), '.0f')} | {_g(cpu.get('leader'), '.0f')} | "
                     f"{_g(sum(agents) / len(agents) if agents else None, '.0f')} | "
                     f"{_g(sum(agents) if agents else None, '.0f')} | {_g(cpu.get('total'), '.0f')} | "
                     f"{cores * GOAL_PERIOD_US:.0f} | {_g(r.get('cpu_budget_us_per_step'), '.0f')} |")
    return lines


def lever_lines(levers: list[dict[str, Any]]) -> list[str]:
    """The levers table: steps/s of each arm, their CPU per step, and the ratio of the pairs (of
    the p99 lateness for the levers measured under --realtime)."""
    if not levers:
        return []
    lines: list[str] = []
    lines += ["", "| lever (N = 5, recording) | against | with [steps/s] | without [steps/s] | "
                  "CPU per step with / without [µs] | ratio (median of pairs) |",
              "|---|---|---|---|---|---|"]
    for lever in levers:
        cpu = (f"{_g(lever.get('with_cpu_us_per_step'), '.0f')} / "
               f"{_g(lever.get('without_cpu_us_per_step'), '.0f')}")
        ratios = ", ".join(f"{x:.2f}" for x in lever["ratios"])
        if lever.get("period_s"):  # under --realtime: the ratio is of the p99 lateness
            name = f"{lever['lever']}, --realtime at {1e3 * lever['period_s']:g} ms"
            ratio = (f"p99 lateness {lever['with_lateness_p99_ms']:.3g} against "
                     f"{lever['without_lateness_p99_ms']:.3g} ms: {lever['ratio']:.3f} ({ratios}); "
                     f"overruns {lever['with_overruns']} against {lever['without_overruns']}")
            if min(lever["with_lateness_p99_ms"], lever["without_lateness_p99_ms"]) > 1e3 * lever["period_s"]:
                # lateness that accumulates is a lag: its p99 says how far behind, not how steady
                ratio += "; both arms fell behind (p99 over the period): a ratio of lags, not of jitter"
        else:
            name, ratio = lever["lever"], f"{lever['ratio']:.3f} ({ratios})"
        lines.append(f"| {name} | {lever['against']} | {lever['with_steps_per_s']:.0f} | "
                     f"{lever['without_steps_per_s']:.0f} | {cpu} | {ratio} |")
    return lines
