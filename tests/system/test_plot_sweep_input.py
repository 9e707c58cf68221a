"""`cosim plot-sweep` on tables and folders that are not what it expects: one line, exit 2."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.helpers.cosim import REPO

COSIM = [sys.executable, "-m", "orchestrator.cli"]


def plot_sweep(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*COSIM, "plot-sweep", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


def refused(*args: str) -> str:
    done = plot_sweep(*args)
    assert "Traceback" not in done.stderr, done.stderr
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    out = tmp_path_factory.mktemp("plot") / "sweep"
    done = subprocess.run([*COSIM, "sweep", "--vary", "control.c=100,200", "--duration", "0.2", "--jobs", "1",
                           "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture
def copy(sweep_folder: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "copy"
    shutil.copytree(sweep_folder, folder)
    return folder


def test_a_sound_sweep_is_drawn(sweep_folder: Path, tmp_path: Path) -> None:
    done = plot_sweep(str(sweep_folder), "--out", str(tmp_path / "figures"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "figures" / "sweep-disagreement.png").stat().st_size > 0


def test_random_bytes_as_the_table_are_refused(copy: Path) -> None:
    (copy / "results.parquet").write_bytes(os.urandom(5000))
    assert "results.parquet: not a readable parquet table" in refused(str(copy))


def test_a_table_cut_short_is_refused(copy: Path) -> None:
    data = (copy / "results.parquet").read_bytes()
    (copy / "results.parquet").write_bytes(data[: len(data) // 2])
    assert "not a readable parquet table" in refused(str(copy))


def test_a_table_of_no_rows_is_refused(copy: Path) -> None:
    table = pq.read_table(copy / "results.parquet")
    pq.write_table(table.slice(0, 0), copy / "results.parquet")
    assert "the table has no rows" in refused(str(copy))


def test_a_parquet_table_of_something_else_is_refused(copy: Path) -> None:
    pq.write_table(pa.table({"a": [1, 2]}), copy / "results.parquet")
    assert "not a sweep's table (no text column 'outcome')" in refused(str(copy))


def test_a_table_that_is_a_folder_or_a_fifo_is_refused(copy: Path) -> None:
    (copy / "results.parquet").unlink()
    (copy / "results.parquet").mkdir()
    assert "results.parquet: is a folder, not a regular file" in refused(str(copy))
    (copy / "results.parquet").rmdir()
    os.mkfifo(copy / "results.parquet")
    assert "results.parquet: is a FIFO" in refused(str(copy))


def test_a_sweep_json_that_is_not_one_is_refused(copy: Path) -> None:
    (copy / "sweep.json").write_text('{"vary": 3}')
    assert "no readable sweep.json" in refused(str(copy))


def test_an_out_that_is_a_file_or_cannot_be_made_is_refused(sweep_folder: Path, tmp_path: Path) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    line = refused(str(sweep_folder), "--out", str(a_file))
    assert f"--out {a_file}: cannot write into this folder" in line
    assert "cannot write into this folder" in refused(str(sweep_folder), "--out", str(a_file / "below"))
    assert "not a folder" in refused(str(a_file))
