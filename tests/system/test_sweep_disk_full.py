"""A sweep whose kept traces fill the disk resumes once there is room (issue 34, item 8).

Before: each point whose trace could not be written became a permanent `error: [Errno 28] ...`
row of the journal, so the same command, with room again, ran nothing and exited 1. Now such a
point is no row at all: the sweep ends with one line and exit 6, and the same command runs those
points. A real small tmpfs, made bigger by remounting it.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pandas as pd

from orchestrator.errors import EXIT_WRITE_FAILED
from tests.helpers.cosim import cosim
from tests.helpers.disks import small_tmpfs

SWEEP = ("sweep", "default", "--vary", "links.default.p=0,0.2,0.4,0.6", "--duration", "0.3",
         "--jobs", "1", "--keep-traces")


def journal(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "points.jsonl").read_text().splitlines()]


def test_points_whose_traces_hit_a_full_disk_run_again(tmp_path: Path, fmus: Path) -> None:
    with small_tmpfs(tmp_path / "small", "1m") as disk:  # a 0.3 s trace is about 0.5 MB
        out = disk / "sweep"
        full = cosim(*SWEEP, "--out", str(out), check=False, timeout=600)
        assert full.returncode == EXIT_WRITE_FAILED, full.stderr[-2000:]
        assert "Traceback" not in full.stderr
        lines = [line for line in full.stderr.splitlines() if line.startswith("cosim sweep: ")
                 and not line.startswith("cosim sweep: warning")]
        # the disk fills while a point writes its trace (those points run again), or while the
        # sweep writes its table (the sweep resumes): either way one line that says how to go on
        assert len(lines) == 1 and "disk full" in lines[0] and (
            "the same command runs them" in lines[0]
            or "the same command resumes the sweep" in lines[0]), full.stderr[-2000:]
        recorded = journal(out) if (out / "points.jsonl").exists() else []
        assert all(not r["outcome"].startswith("error") for r in recorded), recorded  # no false rows
        assert len(recorded) < 4
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        again = cosim(*SWEEP, "--out", str(out), check=False, timeout=600)
        assert again.returncode == 0, again.stderr[-2000:]
        assert "4/4 points in the table (4 ok)" in again.stdout, again.stdout
        assert len(journal(out)) == 4
        table = pd.read_csv(out / "results.csv")
        assert sorted(table["outcome"]) == ["ok"] * 4
        assert len(list((out / "traces").glob("point-*/trace.mcap"))) == 4
