"""`cosim sweep` against what has no bound: too many points, too many jobs, a stranger at the
scheduler's address, a pool process killed, a journal torn by a kill, a full disk.

Every subprocess has a timeout: a regression (a sweep that waits for ever) fails, never hangs.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from orchestrator.errors import EXIT_WRITE_FAILED
from orchestrator.sweep.engines import usable_cpus
from orchestrator.sweep.grid import MAX_POINTS
from tests.helpers.cosim import REPO
from tests.helpers.disks import small_tmpfs

COSIM = [sys.executable, "-m", "orchestrator.cli"]


def sweep(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*COSIM, "sweep", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def one_line(done: subprocess.CompletedProcess[str], code: int) -> str:
    assert "Traceback" not in done.stderr, done.stderr
    assert done.returncode == code, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


def rows(folder: Path) -> list[dict]:
    return pq.read_table(folder / "results.parquet").to_pylist()


def test_too_many_points_are_refused_at_once(tmp_path: Path) -> None:
    out = tmp_path / "s"
    line = one_line(sweep("--vary", "control.c=1:1000000:1", "--out", str(out), timeout=60), 2)
    assert f"1000000 values, more than the {MAX_POINTS} points a sweep may have" in line
    line = one_line(sweep("--vary", "control.c=1:200:1", "--vary", "control.lambda=1:100:1",
                          "--out", str(out), timeout=60), 2)
    assert "200 x 100 values x 1 seeds = 20000 points" in line
    assert not out.exists()


def test_jobs_beyond_the_cpus_are_capped_with_one_line(tmp_path: Path, fmus: Path) -> None:
    done = sweep("--vary", "control.c=200,100", "--duration", "0.2", "--jobs", "10000",
                 "--out", str(tmp_path / "s"))
    assert done.returncode == 0, done.stderr
    cpus = usable_cpus()
    assert f"--jobs 10000: this machine runs {cpus} points at once (its usable CPUs); using {cpus}" \
        in done.stderr
    assert json.loads((tmp_path / "s" / "timing.json").read_text())["engine"] == f"local, {min(cpus, 2)} jobs"
    assert len(rows(tmp_path / "s")) == 2


@pytest.fixture(params=["silent", "talking"])
def stranger(request: pytest.FixtureRequest) -> Iterator[str]:
    """A TCP listener that is not a Dask scheduler: one that accepts and says nothing, or one
    that answers every connection with an HTTP response."""
    server = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            held.append(conn)
            if request.param == "talking":
                conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Length: 5\r\n\r\nhello")

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    stop.set()
    thread.join()
    for conn in held:
        conn.close()
    server.close()


def test_a_scheduler_address_where_something_else_listens_is_one_line(tmp_path: Path, stranger: str) -> None:
    line = one_line(sweep("--vary", "control.c=200", "--duration", "0.2", "--scheduler", stranger,
                          "--out", str(tmp_path / "s"), timeout=120), 2)
    assert f"--scheduler {stranger}: cannot reach the scheduler" in line
    assert not (tmp_path / "s").exists()


def pool_workers(pid: int) -> list[int]:
    """The pool processes among PID's children (not multiprocessing's resource tracker)."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []
    found = []
    for child in map(int, children):
        try:
            argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(b"spawn_main" in arg for arg in argv) and not any(b"resource_tracker" in a for a in argv):
            found.append(child)
    return found


needs_a_pool = pytest.mark.skipif(usable_cpus() < 2, reason="one usable CPU: --jobs 2 runs in-process")


@needs_a_pool
def test_a_pool_process_killed_does_not_leave_the_sweep_waiting(tmp_path: Path, fmus: Path) -> None:
    out = tmp_path / "s"
    proc = subprocess.Popen([*COSIM, "sweep", "--vary", "control.c=140:190:10", "--duration", "2",
                             "--jobs", "2", "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not (workers := pool_workers(proc.pid)):
            assert proc.poll() is None and time.monotonic() < deadline, "no pool process appeared"
            time.sleep(0.05)
        os.kill(workers[0], signal.SIGKILL)
        _out, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert "a pool process died; running its" in err
    table = rows(out)
    assert len(table) == 6 and {row["outcome"] for row in table} == {"ok"}


def test_a_torn_last_journal_line_is_cut_off_on_resume(tmp_path: Path, fmus: Path) -> None:
    out = tmp_path / "s"
    argv = ["--vary", "control.c=200,100,150", "--duration", "0.2", "--jobs", "1", "--out", str(out)]
    assert sweep(*argv).returncode == 0
    journal = out / "points.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    assert len(lines) == 3
    journal.write_text("".join(lines[:2]) + lines[2][: len(lines[2]) // 2])  # killed mid-write
    done = sweep(*argv)
    assert done.returncode == 0, done.stderr
    assert "1 run now" in done.stdout
    again = journal.read_text().splitlines()
    assert len(again) == 3  # the torn line gone, the rerun point's record on a line of its own
    assert all(json.loads(line)["outcome"] == "ok" for line in again)
    assert len(rows(out)) == 3


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 64 KiB tmpfs: a disk that fills up for real (ENOSPC)."""
    with small_tmpfs(tmp_path / "disk", "64k") as mount:
        yield mount


def test_a_sweep_onto_a_full_disk_is_one_line_and_resumes(small_disk: Path, fmus: Path) -> None:
    filler = small_disk / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        with pytest.raises(OSError, match="No space left"):
            while True:  # fill the disk to its last byte
                os.write(fd, b"\0" * 4096)
    finally:
        os.close(fd)
    out = small_disk / "s"
    argv = ["--vary", "control.c=200,100", "--duration", "0.2", "--jobs", "1", "--out", str(out)]
    line = one_line(sweep(*argv), EXIT_WRITE_FAILED)
    assert line.startswith("cosim sweep: disk full writing ") and "No space left on device" in line
    assert "the same command resumes the sweep" in line
    filler.unlink()
    done = sweep(*argv)  # the sweep that failed at its start resumes in the same folder
    assert done.returncode == 0, done.stderr
    assert len(rows(out)) == 2


@needs_a_pool
def test_a_point_whose_process_dies_every_time_is_an_error_row(tmp_path: Path, fmus: Path) -> None:
    """A point whose FMU kills the process it runs in: its pool breaks twice, then the points
    left run one at a time, and that point alone becomes an error row; the others are rows too."""
    from pythonfmu.builder import FmuBuilder

    fmu = Path(FmuBuilder.build_FMU(REPO / "tests" / "helpers" / "killer_arm.py", dest=tmp_path))
    scenario = tmp_path / "killer.toml"
    # unchecked: the sampling check steps each plant's FMU in the sweep's own process, and this one
    # would kill it there (docs/PROTOCOL.md §7)
    scenario.write_text(f'name = "killer"\n[simulation]\nsampling_check = "off"\n[plants.default]\n'
                        f'fmu = "{fmu}"\nmap = {{ torque = "tau", position = "q", velocity = "qd" }}\n')
    out = tmp_path / "s"
    done = sweep(str(scenario), "--vary", "plants.default.parameters.die=0.0,1.0,2.0,3.0",
                 "--duration", "0.2", "--jobs", "2", "--out", str(out))
    assert done.returncode == 1, done.stderr  # a point that could not run: exit 1, as documented
    assert "Traceback" not in done.stderr
    table = {row["plants.default.parameters.die"]: row["outcome"] for row in rows(out)}
    # the point runs in a supervised child of the pool's process (orchestrator/run/supervision.py):
    # the child dies, named, and the pool goes on; before, the pool broke twice ({WORKER_DIED})
    assert table[0.0] == table[2.0] == table[3.0] == "ok", table
    assert table[1.0].startswith("error: ") and "plant of agent" in table[1.0], table
