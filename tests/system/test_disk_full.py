"""A disk that fills up, on a real small filesystem (a 2 MiB tmpfs): every command that writes
says "disk full" in one line and exits EXIT_WRITE_FAILED, and a run stops at once.

Before: the recorder printed `recorder: OSError: [Errno 28] ...` at t = 1.2 s, the run went on
to t = 20 s recording nothing, and the launcher crashed with a traceback writing summary.json
(left at 0 bytes); `repair` onto a full disk gave an OSError traceback.
"""

from __future__ import annotations

import json
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from orchestrator.errors import EXIT_WRITE_FAILED
from tests.helpers.cosim import cosim
from tests.helpers.disks import small_tmpfs

SIZE = "2m"  # a 20 s run of default writes about 30 MB: this fills up after about 1 s


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    with small_tmpfs(tmp_path / "small", SIZE) as mount:
        yield mount


def fill(folder: Path) -> None:
    """Fill the filesystem of FOLDER to the last byte."""
    with open(folder / "ballast", "wb") as ballast:
        try:
            while True:
                ballast.write(b"\0" * 65536)
                ballast.flush()
        except OSError:
            pass


def one_disk_full_line(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == EXIT_WRITE_FAILED, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("cosim ")]
    assert len(lines) == 1 and "disk full" in lines[0], proc.stderr[-2000:]
    return lines[0]


def test_a_run_whose_disk_fills_up_stops_at_once_and_says_so(small_disk: Path, fmus: Path,
                                                              tmp_path: Path) -> None:
    out = small_disk / "run"
    proc = cosim("run", "default", "--duration", "20", "--out", str(out), check=False, timeout=600)
    line = one_disk_full_line(proc)
    assert f"writing {out / 'trace.mcap'}" in line and "the run was stopped" in line, line
    assert "recorder: OSError" not in proc.stderr
    steps = int(re.search(r"^(\d+) steps?,", proc.stdout, re.M).group(1))  # type: ignore[union-attr]
    assert 0 < steps < 20_000 // 2, proc.stdout  # stopped where the disk filled, not at t = 20 s
    assert "recording: FAILED (disk full" in proc.stdout
    # no summary.json cut short: whole or none (whole where the stopped writer left room for it)
    assert not list(out.glob(".summary*"))
    if (out / "summary.json").exists():
        assert json.loads((out / "summary.json").read_text())["recording"]["complete"] is False
    # what reached the disk is mended elsewhere, everything it holds kept
    fixed = cosim("repair", str(out / "trace.mcap"), "--out", str(tmp_path / "fixed.mcap"))
    assert "cut short" in fixed.stdout

    # `repair` onto the full disk: one line, nothing left behind
    onto = cosim("repair", str(tmp_path / "fixed.mcap"), "--out", str(small_disk / "again.mcap"),
                 check=False)
    assert f"writing {small_disk / 'again.mcap'}" in one_disk_full_line(onto)
    assert not (small_disk / "again.mcap").exists() and not list(small_disk.glob(".again*"))


def test_every_trace_tool_says_disk_full_in_one_line(small_disk: Path, reference: Path) -> None:
    fill(small_disk)
    one_disk_full_line(cosim("filter", str(reference), "--topic", "clock", "--out",
                             str(small_disk / "cut.mcap"), check=False))
    one_disk_full_line(cosim("export", str(reference), "--out", str(small_disk / "tables"),
                             check=False))
    one_disk_full_line(cosim("layout", str(reference), "--out", str(small_disk / "layout.json"),
                             check=False))
    line = one_disk_full_line(cosim("reference", "default", "--duration", "0.2", "--out",
                                    str(small_disk / "ref"), check=False))
    assert f"writing {small_disk / 'ref'}" in line, line
