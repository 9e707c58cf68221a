"""Soak: 10 minutes of simulated time under 10 % loss, with every process's memory flat.

Run with `make soak` (or `pytest -m soak tests/system/test_soak.py`). The run's folder
is COSIM_SOAK_OUT when set (kept afterwards), else a pytest tmp folder; it is
printed, and `soak.json` in it holds the measured table.

Memory is judged two ways:
- from the count messages in the trace: each participant reports its RSS when
  it started (``rss_start_kb``, after its imports, before the run) and when it
  ended (``rss_end_kb``);
- from /proc, sampled by this test every few seconds for every process of the
  run (the recorder too, which publishes no count message): the growth from
  the first sample after the run is stepping to the last.

Bounds (from the measured run in docs/BENCHMARKS.md "## Soak"): start→end
growth below 20 MiB and below 25 % of the start for every participant, and
the /proc growth while stepping, after a minute of warm-up, below 10 MiB for
every process (the launcher then computes summary.json: its peak after the run
is reported, not bounded). The
recorder's used to grow ~19 KiB per 1000 steps with mcap's in-memory chunk
index; it keeps that index on disk now (orchestrator/trace/writer.py ChunkIndexSpill).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from orchestrator.trace.reader import TraceContents, iter_messages, read_metadata
from tests.helpers.cosim import REPO, summary
from tests.helpers.runs import pids_of, wait_until_stepping

DURATION_S = 600
LOSS = 0.1
MAX_GROWTH_KB = 20 * 1024  # start -> end, per participant
MAX_GROWTH_FRACTION = 0.25
MAX_STEPPING_GROWTH_KB = 10 * 1024  # /proc sample after WARM_UP_S of stepping -> last while stepping
SAMPLE_EVERY_S = 5.0
# Growth is judged from the first sample this long after stepping began: the recorder's
# chunk and compression buffers and inbox fill in the first minute (measured: 67 -> 84 MiB,
# then 82-89 MiB for the remaining 32 minutes, docs/BENCHMARKS.md "## Soak").
WARM_UP_S = 60.0


def rss_of(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def stepping_rss(samples: list[tuple[float, int]], stepping_until: float) -> dict[str, Any]:
    """RSS while the run stepped: first, after the warm-up, last, max; and the max after the
    run (the launcher computing summary.json)."""
    stepping = [(t, r) for t, r in samples if t <= stepping_until] or samples[:1]
    warm = [r for t, r in stepping if t >= stepping[0][0] + WARM_UP_S] or [stepping[-1][1]]
    after = [r for t, r in samples if t > stepping_until]
    return {"first_kb": stepping[0][1], "warm_kb": warm[0], "last_kb": stepping[-1][1],
            "max_kb": max(r for _, r in stepping), "after_run_max_kb": max(after, default=None),
            "n": len(stepping), "every_minute_kb": [r for _, r in stepping[::round(60 / SAMPLE_EVERY_S)]]}


@pytest.fixture(scope="module")
def soak(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> dict[str, Any]:
    """One soak run, measured; its table is also written to OUT/soak.json."""
    out = Path(os.environ.get("COSIM_SOAK_OUT") or tmp_path_factory.mktemp("soak") / "run")
    print(f"soak run folder: {out}", flush=True)
    run_id = "soak-" + str(os.getpid())
    started = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    # into a file, not a pipe read only at the end: on a slow machine the progress lines of a
    # 2-hour soak (one per 5 s) filled the pipe and blocked the launcher after the run
    console = open(out.parent / f"{out.name}-console.log", "w+")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", str(DURATION_S),
         "--loss", str(LOSS), "--run-id", run_id, "--out", str(out), "--force"],
        cwd=REPO, stdout=console, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL,
    )
    samples: dict[str, list[tuple[float, int]]] = {}
    try:
        wait_until_stepping(out, run_id, timeout=120)
        while proc.poll() is None:
            now = time.monotonic() - started
            for name, pid in pids_of(run_id).items():
                if (rss := rss_of(pid)) is not None:
                    samples.setdefault(name, []).append((now, rss))
            time.sleep(SAMPLE_EVERY_S)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        console.seek(0)
        stderr = console.read()
        console.close()
    wall = time.monotonic() - started
    # the run steps while the orchestrator lives; the launcher goes on to compute summary.json
    stepping_until = max(t for t, _ in samples.get("orchestrator", [(wall, 0)]))
    counts = [m for topic, m in iter_messages(out / "trace.mcap", TraceContents()) if "/count/" in topic]
    result = summary(out)
    table = {
        "nproc": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "exit": proc.returncode,
        "stderr_tail": stderr[-2000:], "wall_s": wall, "steps": result.get("steps"),
        "steps_per_s": (result.get("steps") or 0) / wall, "recording": result["recording"],
        "count_rss": {m["process"]: {"start_kb": m.get("rss_start_kb"), "end_kb": m.get("rss_end_kb"),
                                     "rejected": m.get("rejected")} for m in counts},
        "recorder": next((p for p in read_metadata(out / "trace.mcap").get("participants", [])
                          if p.get("name") == "recorder"), None),
        "proc_rss": {name: stepping_rss(s, stepping_until) for name, s in samples.items()},
    }
    (out / "soak.json").write_text(json.dumps(table, indent=2, default=str))
    print(json.dumps(table, indent=2, default=str))
    return table


@pytest.mark.soak
def test_ten_minutes_with_loss_completes_and_records_everything(soak: dict[str, Any]) -> None:
    assert soak["exit"] == 0, soak["stderr_tail"]
    assert soak["steps"] == DURATION_S * 1000
    assert soak["recording"]["complete"] is True


@pytest.mark.soak
def test_ten_minutes_with_loss_participants_memory_flat(soak: dict[str, Any]) -> None:
    expected = {"orchestrator", "leader", *(f"agent-{i}" for i in range(1, 6))}
    assert set(soak["count_rss"]) == expected
    for name, rss in soak["count_rss"].items():
        start, end = rss["start_kb"], rss["end_kb"]
        assert start and end, f"{name} reported no RSS"
        assert end - start < MAX_GROWTH_KB, f"{name}: {start} -> {end} KiB"
        assert end - start < MAX_GROWTH_FRACTION * start, f"{name}: {start} -> {end} KiB"
    for name, rss in soak["proc_rss"].items():
        if name != "run":
            assert rss["last_kb"] - rss["warm_kb"] < MAX_STEPPING_GROWTH_KB, f"{name}: {rss}"


@pytest.mark.soak
def test_ten_minutes_with_loss_recorder_memory_flat(soak: dict[str, Any]) -> None:
    # the recorder runs in the launcher (`cosim run`), on the router's own session
    rss = soak["proc_rss"]["run"]
    assert rss["last_kb"] - rss["warm_kb"] < MAX_STEPPING_GROWTH_KB, rss
