"""Where the points run: a local pool of processes, or a Dask distributed cluster.

Both hand each finished point to ``on_done`` as it finishes, in whatever order
that is; the table puts the rows back in the grid's order. On Ctrl-C (or
SIGTERM) both stop the points still running and let the interrupt through:
what finished is already in the journal.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable
from typing import Any

from orchestrator.errors import UsageError
from orchestrator.sweep.point import PointJob, first_line, run_point

OnDone = Callable[[dict[str, Any]], None]
CONNECT_TIMEOUT_S = 10.0


def _leave_interrupts_to_the_parent() -> None:
    # Ctrl-C reaches the whole process group; the parent alone decides, and terminates the pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_local(jobs: list[PointJob], processes: int, on_done: OnDone) -> None:
    """Run in this process with one job at a time, else in a pool of spawned processes
    (spawned, not forked: a distributed point opens Zenoh sessions, which must not be forked)."""
    if processes <= 1:
        for job in jobs:
            on_done(run_point(job))
        return
    pool = multiprocessing.get_context("spawn").Pool(processes, initializer=_leave_interrupts_to_the_parent)
    try:
        for record in pool.imap_unordered(run_point, jobs):
            on_done(record)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def connect(address: str) -> Any:
    """A Dask client of the scheduler at ADDRESS; one line if it cannot be reached."""
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--scheduler: Dask is not installed (pip install 'cosim[sweep]')") from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"--scheduler {address}: cannot reach the scheduler ({first_line(exc)})") from None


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
