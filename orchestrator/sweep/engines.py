"""Where the points run: a local pool of processes, or a Dask distributed cluster.

Both hand each finished point to ``on_done`` as it finishes, in whatever order
that is; the table puts the rows back in the grid's order. On Ctrl-C (or
SIGTERM) both stop the points still running and let the interrupt through:
what finished is already in the journal.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from orchestrator.errors import UsageError
from orchestrator.sweep.point import PointJob, first_line, run_point

OnDone = Callable[[dict[str, Any]], None]
CONNECT_TIMEOUT_S = 10.0  # the scheduler's connection, handshake and first answer, all told
HANDSHAKE_EXTRA_S = 5.0
WORKER_DIED = "the pool process running this point died (killed, or crashed) twice"


def _leave_interrupts_to_the_parent() -> None:
    # Ctrl-C reaches the whole process group; the parent alone decides, and terminates the pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity, which a container or taskset narrows)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def pool_size(asked: int, points: int) -> tuple[int, str | None]:
    """The local pool's processes for ``asked`` (--jobs) and ``points`` to run: at most one per
    usable CPU (each point keeps one busy: more only adds processes that wait for a CPU, and
    memory) and never more than there are points; and the line that says so, if it is fewer."""
    cpus = usable_cpus()
    size = max(1, min(asked, cpus, points))
    note = None
    if asked > cpus:
        note = (f"cosim sweep: --jobs {asked}: this machine runs {cpus} points at once (its usable CPUs); "
                f"using {cpus}")
    return size, note


def _lost_record(job: PointJob) -> dict[str, Any]:
    return {"key": job.point.key, "outcome": f"error: {WORKER_DIED}", "metrics": None,
            "timing": {"point_s": 0.0, "point_cpu_s": 0.0}}


def _new_pool(processes: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_leave_interrupts_to_the_parent)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop the pool's processes now (points still running included); Python 3.11's executor
    has no public call for it, and shutdown() alone waits for the running points."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _run_pool(jobs: list[PointJob], processes: int, on_done: OnDone) -> list[PointJob]:
    """Run ``jobs`` in one pool; the jobs left unfinished if one of its processes died."""
    pool = _new_pool(processes)
    futures = {pool.submit(run_point, job): job for job in jobs}
    finished: set[str] = set()
    try:
        for future in as_completed(futures):
            try:
                record = future.result()
            except BrokenProcessPool:
                break  # a worker died (SIGKILL, the OOM killer, a crash): every future fails now
            finished.add(record["key"])
            on_done(record)
        pool.shutdown(wait=True)
    except BaseException:
        _stop(pool)
        raise
    return [job for job in jobs if job.point.key not in finished]


def run_local(jobs: list[PointJob], processes: int, on_done: OnDone) -> None:
    """Run in this process with one job at a time, else in a pool of spawned processes
    (spawned, not forked: a distributed point opens Zenoh sessions, which must not be forked).

    A pool process that dies (SIGKILL, the OOM killer, a crash in an FMU) would leave its point
    unanswered for ever; here the pool breaks instead, and its unfinished points run again in a
    new pool. If that pool breaks too, the rest run one at a time, each in a pool of one process,
    so that a point whose process dies is known for sure: it becomes an error row
    (WORKER_DIED), and the sweep goes on."""
    if processes <= 1:
        for job in jobs:
            on_done(run_point(job))
        return
    left = _run_pool(jobs, processes, on_done)
    if left:
        print(f"cosim sweep: a pool process died; running its {len(left)} unfinished points again",
              file=sys.stderr, flush=True)
        left = _run_pool(left, processes, on_done)
    if left:
        print(f"cosim sweep: a pool process died again; running the {len(left)} points left one at a "
              "time, to find the one whose process dies", file=sys.stderr, flush=True)
    for job in left:
        if _run_pool([job], 1, on_done):
            on_done(_lost_record(job))


def connect(address: str) -> Any:
    """A Dask client of the scheduler at ADDRESS; one line if it cannot be reached."""
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--scheduler: Dask is not installed (pip install 'cosim[sweep]')") from None
    _check_scheduler(address)
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"--scheduler {address}: cannot reach the scheduler ({first_line(exc)})") from None


def _check_scheduler(address: str) -> None:
    """One line unless a Dask scheduler answers at ADDRESS within CONNECT_TIMEOUT_S, all told.

    distributed's own connect timeout covers opening the connection only: against something
    else that listens there (an HTTP server, a silent socket) its handshake waits for a reply
    for ever. Here the connection, the handshake and one `identity` request are bounded."""
    from distributed.comm import connect as open_comm

    async def identity() -> Any:
        comm = await open_comm(address, timeout=CONNECT_TIMEOUT_S)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        # a little over distributed's own timeout, so that a refused connection says so itself
        answer = asyncio.run(asyncio.wait_for(identity(), CONNECT_TIMEOUT_S + HANDSHAKE_EXTRA_S))
    except TimeoutError:
        raise UsageError(f"--scheduler {address}: cannot reach the scheduler (something accepts "
                         f"connections there, but no Dask scheduler answered within "
                         f"{CONNECT_TIMEOUT_S + HANDSHAKE_EXTRA_S:g} s)") from None
    except Exception as exc:  # noqa: BLE001 - whatever a stranger sends: bad frames, huge lengths
        raise UsageError(f"--scheduler {address}: cannot reach the scheduler ({first_line(exc)})") from None
    if not isinstance(answer, dict) or answer.get("type") != "Scheduler":
        raise UsageError(f"--scheduler {address}: cannot reach the scheduler (what answers there is "
                         "not a Dask scheduler)")


def run_dask(jobs: list[PointJob], client: Any, on_done: OnDone) -> None:
    """Run every point as a task on the cluster behind ``client``; each is run once
    (pure=False: two equal points of different sweeps are still two tasks)."""
    from distributed import as_completed

    futures = client.map(run_point, jobs, pure=False)
    try:
        for future in as_completed(futures):
            on_done(future.result())
    except BaseException:
        client.cancel(futures)
        raise
