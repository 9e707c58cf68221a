"""Files that are not what a command expects: a FIFO (which blocks its reader for ever), /dev/zero
(which never ends), a folder, a file too large, TOML nested 1000 deep.

Each is refused before it is read, in one line and exit code 2. Every subprocess has a timeout,
so that a regression (a reader that blocks on the FIFO or reads /dev/zero into memory) fails
the test instead of hanging it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from plant_fmu.bounded_files import FileRefused, read_regular
from tests.helpers.cosim import REPO, write_scenario

TIMEOUT_S = 60.0  # a refusal takes well under a second; a hang is killed here and fails


def refused(*args: str) -> str:
    """`cosim ARGS`: exit 2, one line on stderr, no traceback; that line."""
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=TIMEOUT_S, stdin=subprocess.DEVNULL)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    path = tmp_path / "pipe.toml"
    os.mkfifo(path)
    return path


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


def test_a_scenario_that_is_a_fifo_or_a_device_is_refused(fifo: Path) -> None:
    assert "is a FIFO (named pipe), not a regular file" in refused("validate", str(fifo))
    assert "/dev/zero: cannot read: is a character device" in refused("validate", "/dev/zero")
    assert "is a folder" in refused("validate", str(fifo.parent))


def test_extends_a_fifo_or_dev_zero_is_refused(tmp_path: Path, fifo: Path) -> None:
    at_zero = write_scenario(tmp_path / "zero.toml", 'extends = "/dev/zero"\n')
    assert "/dev/zero: cannot read: is a character device" in refused("validate", str(at_zero))
    at_fifo = write_scenario(tmp_path / "fifo.toml", f'extends = "{fifo}"\n')
    line = refused("run", str(at_fifo), "--out", str(tmp_path / "out"))
    assert f"{fifo}: cannot read: is a FIFO" in line
    assert not (tmp_path / "out").exists()


def test_a_scenario_too_large_is_refused(tmp_path: Path) -> None:
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * 200_000)  # 2 MB of comments: valid TOML, past the 1 MiB cap
    assert "more than the 1 MiB this file may hold" in refused("validate", str(big))


def test_users_and_password_files_that_are_fifos_or_devices_are_refused(tmp_path: Path, fifo: Path) -> None:
    out = tmp_path / "out"
    assert "users file /dev/zero: is a character device" in refused(
        "run", "--users", "/dev/zero", "--duration", "0.1", "--out", str(out))
    assert "is a FIFO" in refused("run", "--users", str(fifo), "--duration", "0.1", "--out", str(out))
    assert not (out / "trace.mcap").exists()
    assert "password file /dev/zero: is a character device" in refused(
        "leader", "--password-file", "/dev/zero", "--run-id", "x", "--endpoint", "tcp/127.0.0.1:1")
    assert "password file" in refused(
        "leader", "--password-file", str(fifo), "--run-id", "x", "--endpoint", "tcp/127.0.0.1:1")


def test_a_trace_that_is_a_fifo_or_a_device_is_refused(fifo: Path) -> None:
    for command in ("inspect", "plot"):
        assert "is a FIFO" in refused(command, str(fifo))
        assert "is a character device" in refused(command, "/dev/zero")


def test_toml_nested_1000_deep_is_refused_by_validate_run_and_sweep(tmp_path: Path) -> None:
    deep = write_scenario(tmp_path / "deep.toml", f'name = "deep"\nx = {nested(1000)}\n')
    for argv in (["validate", str(deep)], ["run", str(deep), "--out", str(tmp_path / "run")],
                 ["sweep", str(deep), "--vary", "control.c=1,2", "--out", str(tmp_path / "sweep")]):
        assert "nested more than 16 deep" in refused(*argv)
    assert not (tmp_path / "run").exists() and not (tmp_path / "sweep").exists()
    assert "nested more than 16 deep" in refused("validate", "--set", f"control.c={nested(1000)}")
    assert "nested more than 16 deep" in refused("sweep", "--vary", f"control.c={nested(1000)},2",
                                                 "--out", str(tmp_path / "sweep"))
    # deep enough to refuse, yet shallow enough for tomllib to parse: the depth check itself
    assert "nested more than 16 deep" in refused("validate", "--set", f"control.c={nested(40)}")


def test_read_regular_checks_before_it_reads(tmp_path: Path, fifo: Path) -> None:
    small = tmp_path / "small"
    small.write_bytes(b"x" * 10)
    assert read_regular(small, 10) == b"x" * 10
    with pytest.raises(FileRefused, match="more than the 9 bytes"):
        read_regular(small, 9)
    with pytest.raises(FileRefused, match="FIFO"):
        read_regular(fifo, 10)  # returns at once: the FIFO is opened without waiting for a writer
    with pytest.raises(FileRefused, match="No such file"):
        read_regular(tmp_path / "absent", 10)


def test_json_nested_100000_deep_in_a_sweep_folder_or_a_trace_is_no_traceback(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    from mcap.writer import Writer

    deep = nested(100_000)
    folder = tmp_path / "sweep"
    folder.mkdir()
    (folder / "sweep.json").write_text(f'{{"vary": {deep}}}')
    (folder / "points.jsonl").write_text(deep + "\n")
    assert "sweep.json cannot be read" in refused("sweep", "--vary", "control.c=200", "--out", str(folder))
    pq.write_table(pa.table({"outcome": ["ok"], "control.c": [1]}), folder / "results.parquet")
    assert "no readable sweep.json" in refused("plot-sweep", str(folder))
    trace = tmp_path / "deep.mcap"
    with open(trace, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        writer.add_metadata("scenario", {"json": deep})
        writer.finish()
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "inspect", str(trace)], cwd=REPO,
                          capture_output=True, text=True, timeout=TIMEOUT_S, stdin=subprocess.DEVNULL)
    assert "Traceback" not in done.stderr and "RecursionError" not in done.stderr, done.stderr


def test_a_password_on_stdin_that_never_ends_is_refused() -> None:
    with open("/dev/zero", "rb") as zeros:
        done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "leader", "--run-id", "x",
                               "--endpoint", "tcp/127.0.0.1:1", "--password-file", "-"], cwd=REPO,
                              capture_output=True, text=True, timeout=TIMEOUT_S, stdin=zeros)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == ("cosim leader: --password-file -: what stdin holds is not one line "
                                   "of a password")
