"""One distributed run of the bench: its scenario, its processes, and every process's CPU per step.

`lockstep` starts a run's processes as `cosim run` does (the router and the recorder in this
process, the others as children) and returns the orchestrator's own step timings with the CPU
per step of each process over the stepping window (orchestrator/bench/cpu.py).
"""

from __future__ import annotations

import functools
import gc
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from orchestrator.bench.cpu import SAMPLE_S, CpuSampler
from orchestrator.bus.session import free_loopback_port, mesh_plan, open_router
from orchestrator.run import scheduling
from orchestrator.run.lineage import end_group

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


def _cosim_process(argv: list[str], log: Path, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """A process of a bench run, the leader of its own process group (orchestrator/run/lineage.py),
    dying with the bench (``--launcher-pid``)."""
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *argv,
                                 "--launcher-pid", str(os.getpid())], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=None if env is None else {**os.environ, **env},
                                start_new_session=True)


class BenchRunFailed(Exception):
    """One of the bench's runs did not end well: the bench stops with its last line."""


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
             period: float | None = None, mesh: bool = False,
             router_env: dict[str, str] | None = None,
             router_in_orchestrator: bool = False, sched: str | None = None) -> dict[str, Any]:
    """One distributed run of ``steps`` steps; the orchestrator's own step timings.

    ``recorder``: where the recorder runs: "router" (in the router's process, on its session),
    "process" (a client process of its own), None. ``bare``: the same processes
    and messages without FMUs, controller maths or MCAP writing (`orchestrator.bench.bare`).
    ``period``: --realtime at this control period [s] (else as fast as the bus allows).
    ``mesh``: the processes as loopback peers linked to each other (``--mesh``).
    ``router_env``: the router (and the recorder, on its session) as a `cosim router` process of
    its own with these variables in its environment (a lever's; its CPU is then "router"), since
    Zenoh reads ZENOH_RUNTIME once per process, when its first session opens.
    ``router_in_orchestrator``: the orchestrator's process hosts the router (recorder "router":
    on its session there), started first (`orchestrator.run.lockstep.HOST_ROUTER_ENV`).
    ``sched``: --sched of every process and of the router's threads (orchestrator/run/scheduling.py).
    """
    from orchestrator.bench.bare import CountingWriter
    from orchestrator.run.lockstep import HOST_ROUTER_ENV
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
    router = None if router_env is not None or router_in_orchestrator else open_router(endpoint, mesh=mesh)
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
    in_router = router_proc = None
    try:
        if router_env is not None:
            router_proc = _router_process(endpoint, scenario, run_id, sets, steps * h, router_env,
                                          out if recorder == "router" else None, out / "router.log")
        elif recorder == "router" and not router_in_orchestrator:
            in_router = RecorderThread(loaded, run_id, out, router,
                                       writer=CountingWriter() if bare else None)  # type: ignore[arg-type]
        names = [*(["recorder"] if recorder == "process" else []), "leader",
                 *(f"agent-{i}" for i in range(1, followers + 1)), "orchestrator"]
        links = mesh_plan(names) if mesh else dict.fromkeys(names, [])  # in starting order
        if mesh:  # each peer with a certificate of its name, as `cosim run --mesh` gives
            from orchestrator.bus.certs import run_certificates

            for name, identity in run_certificates(out, names).items():
                links[name] = [*links[name], *identity.options()]
        stats = out / "stats.json"
        orchestrator = [*common, *links["orchestrator"], "--stats", str(stats),
                        *([] if recorder else ["--no-recorder"]),
                        *(["--realtime"] if period else [])]
        orchestrator_proc = None
        if router_in_orchestrator:  # the others connect to its router: it comes first
            orchestrator_proc = _cosim_process(["orchestrator", *orchestrator], out / "orchestrator.log",
                                               env={HOST_ROUTER_ENV: str(out)})
            _await_listening(endpoint, orchestrator_proc, 60.0)
        if recorder == "process":
            procs.append(_cosim_process(["record", *common, *links["recorder"], "--out", str(out)],
                                        out / "recorder.log"))
        procs.append(_cosim_process(["leader", *common, *links["leader"]], out / "leader.log"))
        for i in range(1, followers + 1):
            procs.append(_cosim_process(["agent", *common, *links[f"agent-{i}"], "--id", str(i)],
                                        out / f"agent-{i}.log"))
        started = time.perf_counter()
        if orchestrator_proc is None:
            orchestrator_proc = _cosim_process(["orchestrator", *orchestrator], out / "orchestrator.log")
        host = ({"router": router_proc.pid} if router_proc is not None else {} if router_in_orchestrator
                else {"launcher": os.getpid()})
        sampler = CpuSampler({**host, "orchestrator": orchestrator_proc.pid,
                              **{name: proc.pid for name, proc in zip(
                                  [n for n in names if n != "orchestrator"], procs, strict=True)}})
        code = _sample_until_exit(sampler, orchestrator_proc, procs)
        wall = time.perf_counter() - started
        for proc in procs:
            proc.wait(timeout=30)
        if in_router is not None:
            in_router.finish(30.0)
        if router_proc is not None and recorder == "router":
            _await_line(out / "router.log", "recorded:", 120.0)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            end_group(proc.pid)  # with whatever it forked
        if router is not None:
            router.close()
        if router_proc is not None:
            router_proc.terminate()
            try:
                router_proc.wait(timeout=60)
            except subprocess.TimeoutExpired:  # its recorder's trace is finished by now
                router_proc.kill()
                router_proc.wait()
        gc.unfreeze()  # a recorder in this process froze its heap (orchestrator/bus/collector.py)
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


def _router_process(endpoint: str, scenario: Path, run_id: str, sets: list[str], duration: float,
                    env: dict[str, str], record: Path | None, log: Path) -> subprocess.Popen[bytes]:
    """`cosim router` on ``endpoint`` with ``env`` (recording into ``record``), once it listens."""
    argv = ["router", "--listen", endpoint, str(scenario), "--run-id", run_id, "--duration",
            repr(duration), *(arg for kv in sets for arg in ("--set", kv)),
            *(["--record", str(record)] if record is not None else [])]
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *argv], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**os.environ, **env})
    if not _await_line(log, "listening on", 60.0):
        proc.kill()
        raise BenchRunFailed(f"the router process did not listen: {log.read_text(errors='replace')[-300:]}")
    return proc


def _await_listening(endpoint: str, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    """Until a TCP connection to ``endpoint`` (tcp/HOST:PORT) is accepted."""
    import socket

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    until = time.monotonic() + timeout_s
    while time.monotonic() < until and proc.poll() is None:
        try:
            with socket.create_connection((host, int(port)), timeout=1.0):
                return
        except OSError:
            time.sleep(0.05)
    raise BenchRunFailed(f"the orchestrator's router did not listen on {endpoint}")


def _await_line(log: Path, text: str, timeout_s: float) -> bool:
    """Whether ``text`` appears in ``log`` within ``timeout_s``."""
    until = time.monotonic() + timeout_s
    while time.monotonic() < until:
        if text in log.read_text(errors="replace"):
            return True
        time.sleep(0.05)
    return False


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
