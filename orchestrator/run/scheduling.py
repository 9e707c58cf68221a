"""Scheduling a run's processes as real-time rigs do: SCHED_FIFO priorities and CPU affinity.

What a process does is asked for on its command line (``--sched``: `cosim run --sched` and
the bench hand it to every child explicitly; nothing in the environment turns it on), a
comma-separated list of

- ``fifo``: the process's threads run under SCHED_FIFO, at the priority of its role
  (`PRIORITY`): the orchestrator highest (every step waits on it), then the router's threads
  (every message crosses them), then the leader and the agents. The recorder stays under the
  normal scheduler: the trace is not on the step's path, and at a real-time priority a
  recorder that falls behind would take the CPU the step needs.
- ``pin``: the process is pinned to one CPU, the processes spread over the CPUs in turn
  (`cpu_of`).

Where the OS refuses (no root, no CAP_SYS_NICE, a container's limits), nothing happens and the
run goes on as it would without: `apply` returns what it could not do and says nothing
itself. docs/BENCHMARKS.md ("Levers") has what each does to the step and its lateness.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

OLD_ENV = "COSIM_SCHED"  # read by earlier versions; now only named in a warning (cosim run)
CHOICES = ("fifo", "pin")
PRIORITY = {"orchestrator": 50, "router": 45, "leader": 40, "agent": 40}
ALL_CPUS = os.sched_getaffinity(0)  # what this process may run on, before anything pins it


def asked(value: str | None) -> set[str]:
    """What a ``--sched`` value asks for (``off``, None and unknown words ask for nothing)."""
    return {word.strip() for word in (value or "").split(",")} & set(CHOICES)


def role_of(name: str) -> str:
    """``agent-3`` -> ``agent``; the other participants are their own role."""
    return "agent" if name.startswith("agent-") else name


def cpu_of(name: str, cpus: list[int]) -> int:
    """The CPU a pinned process gets: the orchestrator (and the router) the first, the leader the
    second, agent i the i-th in turn."""
    if name.startswith("agent-"):
        return cpus[int(name.split("-")[1]) % len(cpus)]
    return cpus[0] if name in ("orchestrator", "router") else cpus[1 % len(cpus)]


def _set_fifo(tid: int, priority: int) -> str | None:
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return f"SCHED_FIFO {priority}: {exc.strerror or exc}"
    return None


def apply(name: str, wanted: set[str], threads: Iterable[int] | None = None) -> list[str]:
    """Apply ``wanted`` (`asked`) to this process as participant ``name``; what could not be done.

    ``threads``: the thread ids to raise to SCHED_FIFO (default: the calling thread, whose
    later threads inherit it: call it before the process opens its Zenoh session)."""
    failed: list[str] = []
    if "fifo" in wanted:
        priority = PRIORITY.get(role_of(name), PRIORITY["agent"])
        for tid in [0] if threads is None else threads:
            if (problem := _set_fifo(tid, priority)) is not None:
                failed.append(problem)
                break
    if "pin" in wanted:
        cpus = sorted(ALL_CPUS)
        try:
            for tid in [0] if threads is None else threads:
                os.sched_setaffinity(tid, {cpu_of(name, cpus)})
        except OSError as exc:
            failed.append(f"CPU affinity: {exc.strerror or exc}")
    return failed


def process_threads() -> list[int]:
    """The ids of every thread of this process."""
    try:
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        return []


def apply_to_router(wanted: set[str], keep_normal: Iterable[int] = ()) -> list[str]:
    """Raise every thread of this process but ``keep_normal`` (the recorder's, the supervisor's)
    as the router's: Zenoh's runtime threads are the process's own and outlive any one session,
    so they are found in /proc rather than inherited."""
    skip = set(keep_normal)
    return apply("router", wanted, [tid for tid in process_threads() if tid not in skip])


def restore_normal(threads: Iterable[int]) -> None:
    """Every thread of ``threads`` back to the normal scheduler, on any CPU (the bench between
    its runs)."""
    for tid in threads:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            os.sched_setaffinity(tid, ALL_CPUS)
        except OSError:
            pass
