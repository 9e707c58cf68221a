"""`cosim bench`: where the time of a step goes, measured in one run on this machine.

(a) the bus floor: a 3-hop relay A → B → C → A between three processes;
(b) the in-process reference's steps/s, and the cost of one FMU call;
(c) for N = 5, 10, 20 and 50 followers on ring-plus-chords graphs, with and
    without recording: the distributed lockstep's steps/s and step times, and
    the bus's ceiling measured beside it (`orchestrator.bench.bare`: the same
    processes and messages without the work), so each row says what fraction
    of the bus's own speed the run keeps;
(d) for each N, the fastest --realtime period whose p99 lateness stays under
    20 % of the period;
(e) with --levers, each data-plane lever against its alternative, interleaved.
Figures go to stdout (or --json); `--write-docs` puts them into
docs/BENCHMARKS.md ("## Lockstep"), and only a full bench may do so.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from orchestrator.bench.cpu import SAMPLE_S, CpuSampler
from orchestrator.bus.mailbox import INBOX_ENV
from orchestrator.bus.participant import EXPRESS_ENV
from orchestrator.bus.session import CLIENT_RUNTIME, free_loopback_port, mesh_plan, open_router
from orchestrator.bus.truths import PER_PLANT_ENV
from orchestrator.errors import UsageError
from orchestrator.run import scheduling
from orchestrator.run.lineage import end_group
from orchestrator.scenario import REPO_ROOT
from orchestrator.trace.metadata import software_versions

FOLLOWERS = (5, 10, 20, 50)
# steps per lockstep measurement: fewer for larger N, whose steps are slower
STEPS = {5: 2000, 10: 1000, 20: 600, 50: 300}
QUICK_STEPS = {5: 600, 10: 300, 20: 150, 50: 80}
# the --realtime periods tried, fastest first [s]
PERIODS = (0.0005, 0.00075, 0.001, 0.0015, 0.002, 0.003, 0.004, 0.005, 0.0075, 0.01, 0.015, 0.02,
           0.03, 0.05, 0.075, 0.1)
# a full run does the bare run's work and more: a ratio above this means the pair was disturbed
MAX_CREDIBLE_RATIO = 1.05
REALTIME_LATENESS_FRACTION = 0.2  # sustainable: p99 lateness under 20 % of the period
ZENOH_DEFAULT_RUNTIME = "(app: (worker_threads: 1))"  # zenoh's own default, stated (overrides ours)


# the plants' map with no truth output: the orchestrator then publishes no plant/<i>/truth
MAP_WITHOUT_TRUTH = '[plants.default]\nmap = { torque = "u", position = "q", velocity = "qd" }\n'


def ring_with_chords(followers: int, truth: bool = True) -> str:
    """A scenario of N pendulums on a ring i → i+1 with chords i → i+3 every other node
    (without the truth messages f_i if not ``truth``)."""
    edges = [[i, i % followers + 1] for i in range(1, followers + 1)]
    if followers > 3:
        edges += [[i, (i + 2) % followers + 1] for i in range(1, followers + 1, 2)
                  if [i, (i + 2) % followers + 1] not in edges and (i + 2) % followers + 1 != i]
    plants = "\n".join(
        f"[plants.{i}]\nparameters = {{ J = {0.8 + 0.4 * (i % 5) / 4:.3f}, damping = 0.5, "
        f"m = 1.0, l = 0.5, q_start = {0.5 * ((i * 7) % 11 - 5) / 5:.3f} }}"
        for i in range(1, followers + 1)
    )
    return (f'name = "bench{followers}"\n[simulation]\nstep = 0.001\nduration = 1.0\n'
            f"[graph]\nfollowers = {followers}\nedges = {edges}\npinned = {{ 1 = 1.0 }}\n{plants}\n"
            + ("" if truth else MAP_WITHOUT_TRUTH))


def _cosim_process(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    """A process of a bench run, the leader of its own process group (orchestrator/run/lineage.py),
    dying with the bench (``--launcher-pid``)."""
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *argv,
                                 "--launcher-pid", str(os.getpid())], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)


def _failed_run(out: Path, followers: int, code: int,
                procs: dict[str, subprocess.Popen[bytes]]) -> BenchRunFailed:
    """A failed run's line: the orchestrator's last words and how each process that failed ended;
    its folder (trace, every process's log) is kept, outside the bench's temporary folder."""
    from orchestrator.run.lineage import exit_cause, last_words

    kept = Path(tempfile.mkdtemp(prefix=f"cosim-bench-failed-n{followers}-"))
    shutil.copytree(out, kept, dirs_exist_ok=True)
    ended = [f"{name} {exit_cause(proc.returncode)}: {last_words(out / f'{name}.log')}"
             for name, proc in procs.items()
             if name != "orchestrator" and proc.returncode not in (None, 0, -signal.SIGKILL)]
    return BenchRunFailed(f"a run of N = {followers} failed (exit {code}): "
                          f"{last_words(out / 'orchestrator.log')}"
                          + "".join(f"; {line}" for line in ended[:3])
                          + (f" (and {len(ended) - 3} more)" if len(ended) > 3 else "")
                          + f"; its logs are kept in {kept}")


class BenchRunFailed(Exception):
    """One of the bench's runs did not end well: the bench stops with its last line."""


@functools.lru_cache(maxsize=64)
def gains_for_period(scenario: Path, period: float) -> list[str]:
    """--set of the gains control.gains = "sampled" chooses for the probe's period (docs/PROTOCOL.md
    §7): the scenario's own diverge at the slower periods. Resolved once here and handed to every
    process as numbers (repr: the same doubles), so that N agents do not each measure all N plants.
    The duration is a whole number of periods: the scenario file's own need not be (1 s is not a
    whole number of 7.5 ms periods)."""
    from orchestrator.scenario import load

    chosen = load(str(scenario), [f"simulation.step={period!r}", "control.gains=sampled"],
                  duration=100 * period).control
    return [f"control.c={chosen.c!r}", f"control.lambda={chosen.lam!r}",
            f"control.adaptation_gain={chosen.adaptation_gain!r}"]


def lockstep(scenario: Path, steps: int, work: Path, recorder: str | None = "router", bare: bool = False,
             period: float | None = None, mesh: bool = False, sched: str | None = None) -> dict[str, Any]:
    """One distributed run of ``steps`` steps; the orchestrator's own step timings.

    ``recorder``: where the recorder runs: "router" (in the router's process, on its session),
    "process" (a client process of its own), None. ``bare``: the same processes
    and messages without FMUs, controller maths or MCAP writing (`orchestrator.bench.bare`).
    ``period``: --realtime at this control period [s] (else as fast as the bus allows).
    ``mesh``: the processes as loopback peers linked to each other (``--mesh``).
    ``sched``: --sched of every process and of the router's threads (orchestrator/run/scheduling.py).
    """
    from orchestrator.bench.bare import CountingWriter
    from orchestrator.run.recorder import RecorderThread
    from orchestrator.scenario import load

    h = period or 0.001
    # the gains chosen for the sampled loop at this period, free-running too: the default gains
    # are unstable at 1 ms on the rings of N = 10, 20, 50 (spectral radius 1.02-1.05; the full
    # bench's N = 20 run diverged at step 455)
    sets = [f"simulation.step={h!r}", *gains_for_period(scenario, h)]
    loaded = load(str(scenario), sets, duration=steps * h)
    followers = loaded.graph.followers
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint, mesh=mesh)
    # as the launcher of `cosim run` does: Zenoh's threads as --sched asks, ours normal (the
    # recorder's thread is started from this one, below)
    scheduling.apply_to_router(scheduling.asked(sched), keep_normal=[threading.get_native_id()])
    run_id = (f"bench{os.getpid()}n{followers}{recorder or 'none'}{'bare' if bare else ''}"
              f"{'mesh' if mesh else ''}").replace("-", "")
    common = [str(scenario), "--run-id", run_id, "--endpoint", endpoint, "--duration", repr(steps * h),
              *(arg for kv in sets for arg in ("--set", kv)), *(["--bare"] if bare else []),
              *(["--mesh"] if mesh else []), *(["--sched", sched] if sched else [])]
    out = work / run_id
    out.mkdir(parents=True, exist_ok=True)
    procs = []
    in_router = None
    try:
        if recorder == "router":
            in_router = RecorderThread(loaded, run_id, out, router,
                                       writer=CountingWriter() if bare else None)  # type: ignore[arg-type]
        names = [*(["recorder"] if recorder == "process" else []), "leader",
                 *(f"agent-{i}" for i in range(1, followers + 1)), "orchestrator"]
        links = mesh_plan(names) if mesh else dict.fromkeys(names, [])  # in starting order
        if recorder == "process":
            procs.append(_cosim_process(["record", *common, *links["recorder"], "--out", str(out)],
                                        out / "recorder.log"))
        procs.append(_cosim_process(["leader", *common, *links["leader"]], out / "leader.log"))
        for i in range(1, followers + 1):
            procs.append(_cosim_process(["agent", *common, *links[f"agent-{i}"], "--id", str(i)],
                                        out / f"agent-{i}.log"))
        stats = out / "stats.json"
        orchestrator = [*common, *links["orchestrator"], "--stats", str(stats),
                        *([] if recorder else ["--no-recorder"]),
                        *(["--realtime"] if period else [])]
        started = time.perf_counter()
        orchestrator_proc = _cosim_process(["orchestrator", *orchestrator], out / "orchestrator.log")
        sampler = CpuSampler({"launcher": os.getpid(), "orchestrator": orchestrator_proc.pid,
                              **{name: proc.pid for name, proc in zip(
                                  [n for n in names if n != "orchestrator"], procs, strict=True)}})
        code = _sample_until_exit(sampler, orchestrator_proc, procs)
        wall = time.perf_counter() - started
        for proc in procs:
            proc.wait(timeout=30)
        if in_router is not None:
            in_router.finish(30.0)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            end_group(proc.pid)  # with whatever it forked
        router.close()
        if scheduling.asked(sched):  # the next run starts from the normal scheduler
            scheduling.restore_normal(scheduling.process_threads())
    if code != 0:
        named = [n for n in names if n != "orchestrator"]
        raise _failed_run(out, followers, code, {**dict(zip(named, procs, strict=True)),
                                                 "orchestrator": orchestrator_proc})
    result = json.loads(stats.read_text())
    timing = result["step_time_us"]
    window = result.get("stepping_monotonic_s")
    cpu = sampler.per_step_us(window[0], window[1], steps) if window else {}
    return {"followers": followers, "record": recorder is not None, "recorder": recorder, "bare": bare,
            "mesh": mesh,
            "steps": steps, "steps_per_s": steps / timing["total_s"],  # lockstep only, start-up excluded
            "wall_s": wall, "step_p50_us": timing["p50"], "step_p99_us": timing["p99"],
            "period_s": period, "realtime": result.get("realtime"), "cpu_us_per_step": cpu}


def _sample_until_exit(sampler: CpuSampler, orchestrator: subprocess.Popen[bytes],
                       others: list[subprocess.Popen[bytes]]) -> int:
    """Sample every process's CPU until the orchestrator exits and a little after (the others
    outlive its last step by their end-of-run handshake); the orchestrator's exit code."""
    code = None
    after = 0
    while after < 3:  # three samples after the orchestrator's exit: past its last step for all
        sampler.sample()
        code = orchestrator.poll()
        if code is not None:
            after += 1
            if all(proc.poll() is not None for proc in others):
                break
        time.sleep(SAMPLE_S)
    return int(code) if code is not None else orchestrator.wait()


def bus_floor(samples: int, work: Path, express: bool = False) -> dict[str, float]:
    """Median and p99 of a 3-hop relay A → B → C → A, three processes."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    router = open_router(endpoint)
    flags = ["--express"] if express else []
    relays = [subprocess.Popen([sys.executable, "-m", "orchestrator.bench.relay", "relay", endpoint, src, dst,
                                *flags]) for src, dst in (("b", "c"), ("c", "a"))]
    try:
        result = subprocess.run([sys.executable, "-m", "orchestrator.bench.relay", "source", endpoint,
                                 "a", "b", str(samples), *flags], capture_output=True, text=True,
                                timeout=120, check=True)
    finally:
        for relay in relays:
            relay.terminate()
            relay.wait(timeout=10)
        router.close()
    return json.loads(result.stdout)


def reference_speed(steps: int, work: Path) -> float:
    from orchestrator.run.reference import run_reference
    from orchestrator.scenario import load

    scenario = load("default", duration=steps * 0.001)
    result = run_reference(scenario, work, "benchref")
    return steps / result["wall_time_s"]


def writer_cost(trace: Path, work: Path) -> dict[str, float]:
    """CPU µs per step the trace writer spends on one step's messages (those of ``trace``), bare
    (log time given, as the format tests write) and as runs write (the simulated timeline and the
    viewer's channels: decoding each message, deriving the scene at `simulation.viewer_rate`)."""
    from orchestrator.scenario import load
    from orchestrator.trace.reader import TraceContents, iter_records
    from orchestrator.trace.writer import TraceWriter

    records = [(topic, m.data, m.log_time) for topic, m in iter_records(trace, TraceContents())
               if "/viz/" not in topic]
    steps = 1 + max(ns for _, _, ns in records) // 1_000_000
    scenario = load("default", duration=steps * 0.001)
    cost = {}
    for name, options in (("bare", {}), ("timeline_and_viewer", {"scenario": scenario, "run_id": "bench"})):
        writer = TraceWriter(work / f"writer-{name}.mcap", **options)  # type: ignore[arg-type]
        started = time.process_time()
        for topic, data, ns in records:
            writer.write(topic, data, ns)
        writer.finish()
        cost[f"{name}_us_per_step"] = 1e6 * (time.process_time() - started) / steps
    cost["viewer_extra_us_per_step"] = cost["timeline_and_viewer_us_per_step"] - cost["bare_us_per_step"]
    return cost


def fmu_cost(steps: int) -> dict[str, float]:
    """µs per do_step (set u, doStep, read q, qd, f) of each shipped plant."""
    from plant_fmu.adapter import PlantFMU

    costs = {}
    mapping = {"torque": "u", "position": "q", "velocity": "qd", "truth": "f"}
    for name in ("fmi2/Pendulum", "fmi3/Pendulum", "fmi2/FrictionPendulum"):
        with PlantFMU(REPO_ROOT / "build" / "fmus" / f"{name}.fmu", mapping) as plant:
            started = time.perf_counter()
            for _ in range(steps):
                plant.do_step(0.1, 0.001)
            costs[name] = 1e6 * (time.perf_counter() - started) / steps
    return costs


def interleaved(runs: dict[str, Any], rounds: int) -> dict[str, list[dict[str, Any]]]:
    """Each named run, in turn, ``rounds`` times (A B A B ...): drifts of a shared machine's
    speed hit every variant alike, and ratios are taken pair by pair."""
    results: dict[str, list[dict[str, Any]]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            results[name].append(run())
    return results


def median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def lockstep_rows(scenario: Path, steps: int, work: Path, record: bool, rounds: int,
                  remeasure: int = 2) -> dict[str, Any]:
    """The full run and its ceiling (the bare run), interleaved; the row of the table.

    The full run does the bare run's work and more, so a pair whose ratio is above
    MAX_CREDIBLE_RATIO was disturbed (the machine is shared): it is measured again, up to
    ``remeasure`` more pairs, and left out. If no pair is credible, the row says so
    (``ratio_valid`` False) and no target is met on it.
    """
    recorder = "router" if record else None  # as `cosim run` places it
    runs = {"full": lambda: lockstep(scenario, steps, work, recorder),
            "bare": lambda: lockstep(scenario, steps, work, recorder, bare=True)}
    pairs = interleaved(runs, rounds)
    full, bare = pairs["full"], pairs["bare"]
    kept = [(f, b) for f, b in zip(full, bare, strict=True)
            if f["steps_per_s"] / b["steps_per_s"] <= MAX_CREDIBLE_RATIO]
    disturbed = [f["steps_per_s"] / b["steps_per_s"] for f, b in zip(full, bare, strict=True)
                 if f["steps_per_s"] / b["steps_per_s"] > MAX_CREDIBLE_RATIO]
    for _ in range(remeasure if disturbed else 0):
        if len(kept) >= rounds:
            break
        again = interleaved(runs, 1)
        f, b = again["full"][0], again["bare"][0]
        if f["steps_per_s"] / b["steps_per_s"] <= MAX_CREDIBLE_RATIO:
            kept.append((f, b))
        else:
            disturbed.append(f["steps_per_s"] / b["steps_per_s"])
    valid = bool(kept)
    if valid:
        full, bare = [f for f, _ in kept], [b for _, b in kept]
    ratios = [f["steps_per_s"] / b["steps_per_s"] for f, b in zip(full, bare, strict=True)]
    row = dict(full[len(full) // 2])
    row.update({"steps_per_s": median([r["steps_per_s"] for r in full]),
                "step_p50_us": median([r["step_p50_us"] for r in full]),
                "step_p99_us": median([r["step_p99_us"] for r in full]),
                "ceiling_steps_per_s": median([r["steps_per_s"] for r in bare]),
                "ratio_to_ceiling": median(ratios), "ratio_valid": valid,
                "disturbed_ratios": disturbed, "rounds": len(full),
                "cpu_us_per_step": median_cpu([r["cpu_us_per_step"] for r in full]),
                "ceiling_cpu_us_per_step": median_cpu([r["cpu_us_per_step"] for r in bare])})
    row["cpu_budget_us_per_step"] = (os.cpu_count() or 1) * 1e6 / row["steps_per_s"]
    return row


def median_cpu(runs: list[dict[str, float | None]]) -> dict[str, float | None]:
    """The CPU per step of the run whose total is the median (the lower of the middle two), so
    that its processes' figures add up to its total."""
    measured = sorted((run for run in runs if run.get("total") is not None), key=lambda r: r["total"])
    if not measured:
        return runs[0] if runs else {}
    return measured[(len(measured) - 1) // 2]


def sustainable_period(scenario: Path, steps_per_s: float, seconds: float, work: Path,
                       max_probes: int = 5) -> dict[str, Any]:
    """The fastest period of PERIODS whose --realtime run keeps p99 lateness under 20 % of it.

    A paced step is slower than a free-running one (every process wakes from idle at each
    step), so the search starts at twice the free-running step time. Until a period holds it
    gallops slower (1, 2, 4 ... places along PERIODS, the slowest always tried), then halves the
    gap between the fastest period held and the slowest not held; if the first period holds it
    tries faster ones. At most ``max_probes`` runs of ``seconds``.
    """
    start = next((i for i, p in enumerate(PERIODS) if p >= 2.0 / steps_per_s), len(PERIODS) - 1)
    probes: list[dict[str, Any]] = []

    def probe(i: int) -> bool:
        period = PERIODS[i]
        run = lockstep(scenario, max(50, round(seconds / period)), work, "router", period=period)
        rt = run["realtime"] or {}
        held = rt.get("lateness_p99_ms", float("inf")) < REALTIME_LATENESS_FRACTION * 1e3 * period
        probes.append({"period_s": period, "held": held, "overruns": rt.get("overruns"),
                       "lateness_p99_ms": rt.get("lateness_p99_ms"), "rtf": rt.get("rtf")})
        return held

    held = fastest_held(probe, start, len(PERIODS), max_probes)
    best = None if held is None else PERIODS[held]
    return {"realtime_sustainable_period_s": best, "probe_s": seconds, "probes": probes}


def fastest_held(probe: Callable[[int], bool], start: int, n: int, max_probes: int) -> int | None:
    """The index of the fastest period held among 0..n-1 (faster first), probing from ``start``
    (see `sustainable_period`); None if none held within ``max_probes`` probes."""
    probes = 0

    def tried(i: int) -> bool:
        nonlocal probes
        probes += 1
        return probe(i)

    not_held, held, i, jump = -1, None, start, 1
    while probes < max_probes:
        if tried(i):
            held = i
            break
        not_held = i
        if i == n - 1:
            break
        i, jump = min(i + jump, n - 1), 2 * jump
    if held is not None and not_held < 0:  # the first probe held: try faster ones
        while held > 0 and probes < max_probes and tried(held - 1):
            held -= 1
    while held is not None and held - not_held > 1 and not_held >= 0 and probes < max_probes:
        middle = (held + not_held) // 2
        if tried(middle):
            held = middle
        else:
            not_held = middle
    return held


def run_bench(quick: bool, levers: bool = False) -> dict[str, Any]:
    steps = QUICK_STEPS if quick else STEPS
    rounds = 1 if quick else 2
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        work = Path(tmp)
        floor = bus_floor(1000 if quick else 5000, work)
        report: dict[str, Any] = {
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": {"cores": os.cpu_count(), "platform": platform.platform(), **software_versions()},
            "quick": quick,
            "floor_3hop_us": floor["p50_us"],
            "floor_3hop_p99_us": floor["p99_us"],
            "reference_steps_per_s": reference_speed(steps[5], work),
            "fmu_step_us": fmu_cost(5000),
            "writer_cost": writer_cost(work / "trace.mcap", work),
            "lockstep": [],
            "realtime": [],
        }
        for followers in FOLLOWERS:
            scenario = work / f"ring{followers}.toml"
            scenario.write_text(ring_with_chords(followers))
            # the large N take minutes per run: one interleaved round, two realtime probes
            n_rounds = rounds if followers <= 10 else 1
            rows = [lockstep_rows(scenario, steps[followers], work, record, n_rounds)
                    for record in (True, False)]
            realtime = sustainable_period(scenario, rows[0]["steps_per_s"], 10.0 if quick else 60.0, work,
                                          max_probes=5 if followers <= 10 else 3)
            rows[0]["realtime_sustainable_period_s"] = realtime["realtime_sustainable_period_s"]
            report["lockstep"] += rows
            report["realtime"].append({"followers": followers, **realtime})
            print(f"bench: N = {followers} done", file=sys.stderr, flush=True)
        n5 = next(r for r in report["lockstep"] if r["followers"] == 5 and r["record"])
        for key in ("ceiling_steps_per_s", "ratio_to_ceiling", "ratio_valid", "cpu_us_per_step",
                    "cpu_budget_us_per_step", "realtime_sustainable_period_s"):
            report[key] = n5[key]  # N = 5 with recording, the headline row
        if levers:
            held = report["realtime_sustainable_period_s"]
            faster = [p for p in PERIODS if held is not None and p < held][-1:]
            report["levers"] = measure_levers(work / "ring5.toml", steps[5] // 2, work, 3,
                                              periods=[*faster, *([held] if held else [])],
                                              realtime_s=10.0 if quick else 20.0)
    return report


LEVERS: list[tuple[str, dict[str, Any], dict[str, Any], str]] = [
    # (name, kept variant, its alternative, what differs); N = 5, with recording
    ("recorder in the router's process, on its session", {"recorder": "router"}, {"recorder": "process"},
     "the recorder as a client process of its own, each message crossing one more socket"),
    ("every process drains its subscriptions' Zenoh channels in its main loop (orchestrator/bus/mailbox.py)",
     {"recorder": "router"}, {"recorder": "router", "env": {INBOX_ENV: "queue"}},
     "a Python callback on Zenoh's threads feeding one queue per process, as before"),
    ("the plants' truth values as one bundle per step (orchestrator/bus/truths.py)",
     {"recorder": "router"}, {"recorder": "router", "env": {PER_PLANT_ENV: "1"}},
     "one plant/<i>/truth message per plant and step, as before the bundle"),
    # what more any other way for the truth values could gain: no truth messages at all
    ("no truth values on the bus at all (the bound of any other way)",
     {"recorder": "router", "scenario": "ring5-no-truth.toml"}, {"recorder": "router"},
     "the bundle"),
    ("Zenoh runtimes of each client process handed over to one (ZENOH_RUNTIME, 3 threads)",
     {"recorder": "router", "env": {"ZENOH_RUNTIME": CLIENT_RUNTIME}},
     {"recorder": "router", "env": {"ZENOH_RUNTIME": ZENOH_DEFAULT_RUNTIME}},
     "zenoh's default runtimes (7 threads per process)"),
    ("publishers batch (express=False)", {"recorder": "router"},
     {"recorder": "router", "env": {EXPRESS_ENV: "1"}}, "express=True: every put sent at once"),
    ("loopback peer mesh with the step -1 handshake (--mesh)", {"recorder": "router", "mesh": True},
     {"recorder": "router"}, "clients of the router: every message between processes through the router"),
    # real-time rigs' scheduling, under --realtime at the period the bench found held at N = 5 and
    # at the next faster one: what each does to the lateness (orchestrator/run/scheduling.py)
    ("SCHED_FIFO priorities (--sched fifo)", {"recorder": "router", "realtime": True,
                                               "sched": "fifo"},
     {"recorder": "router", "realtime": True}, "the normal scheduler"),
    ("CPU affinity, processes spread over the CPUs (--sched pin)",
     {"recorder": "router", "realtime": True, "sched": "pin"},
     {"recorder": "router", "realtime": True}, "no pinning"),
    ("SCHED_FIFO and CPU affinity (--sched fifo,pin)",
     {"recorder": "router", "realtime": True, "sched": "fifo,pin"},
     {"recorder": "router", "realtime": True}, "the normal scheduler, no pinning"),
]


def measure_levers(scenario: Path, steps: int, work: Path, rounds: int,
                   periods: list[float] | None = None, realtime_s: float = 10.0) -> list[dict[str, Any]]:
    """Each lever against its alternative, interleaved, ``rounds`` pairs; ratio = with / without
    of steps/s, or, for the levers run under --realtime, of the p99 lateness at each of
    ``periods`` (runs of ``realtime_s`` seconds)."""

    (scenario.parent / "ring5-no-truth.toml").write_text(ring_with_chords(5, truth=False))

    def run(variant: dict[str, Any], period: float | None) -> Any:
        def go() -> dict[str, Any]:
            saved = {k: os.environ.get(k) for k in variant.get("env", {})}
            os.environ.update(variant.get("env", {}))  # the children inherit it
            try:
                return lockstep(scenario.parent / variant.get("scenario", scenario.name),
                                max(50, round(realtime_s / period)) if period else steps, work,
                                variant["recorder"], mesh=variant.get("mesh", False), period=period,
                                sched=variant.get("sched"))
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        return go

    results = []
    for name, kept, alternative, against in LEVERS:
        for period in (periods or []) if kept.get("realtime") else [None]:
            pairs = interleaved({"with": run(kept, period), "without": run(alternative, period)}, rounds)
            results.append(lever_result(name, against, period, pairs))
            print(f"bench: lever {name}{'' if period is None else f' at {1e3 * period:g} ms'}: "
                  f"{results[-1]['ratio']:.3f}", file=sys.stderr, flush=True)
    return results


def lever_result(name: str, against: str, period: float | None,
                 pairs: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """One lever's pairs: medians of each arm and the median of the pairs' ratios (steps/s, or p99
    lateness under --realtime), with the CPU per step of both arms."""
    def lateness(run: dict[str, Any]) -> float:
        return float((run.get("realtime") or {}).get("lateness_p99_ms", float("inf")))

    measure = lateness if period else (lambda run: run["steps_per_s"])
    ratios = [measure(a) / measure(b) if measure(b) else float("inf")
              for a, b in zip(pairs["with"], pairs["without"], strict=True)]
    result = {"lever": name, "against": against, "rounds": len(ratios), "period_s": period,
              "ratio_of": "lateness_p99" if period else "steps_per_s",
              "with_steps_per_s": median([r["steps_per_s"] for r in pairs["with"]]),
              "without_steps_per_s": median([r["steps_per_s"] for r in pairs["without"]]),
              "ratio": median(ratios), "ratios": ratios,
              "with_cpu_us_per_step": median_cpu([r["cpu_us_per_step"] for r in pairs["with"]]).get("total"),
              "without_cpu_us_per_step": median_cpu([r["cpu_us_per_step"]
                                                     for r in pairs["without"]]).get("total")}
    if period:
        for arm in ("with", "without"):
            result[f"{arm}_lateness_p99_ms"] = median([lateness(r) for r in pairs[arm]])
            result[f"{arm}_overruns"] = [(r.get("realtime") or {}).get("overruns") for r in pairs[arm]]
    return result


def main(quick: bool, as_json: bool, write_docs: bool, levers: bool = False) -> int:
    from orchestrator.bench.report import markdown, write_section

    if write_docs and quick:
        raise UsageError("--write-docs needs a full bench: a quick one never replaces it "
                         "in docs/BENCHMARKS.md")
    try:
        report = run_bench(quick, levers)
    except BenchRunFailed as failed:
        print(f"cosim bench: {failed}", file=sys.stderr)
        return 1
    print(json.dumps(report, indent=2) if as_json else markdown(report))
    if write_docs:
        write_section(markdown(report))
    return 0
