"""One rule for every trace command that writes (issue 24 item 23): an existing output is
replaced only with --force, and the command holds the folder lock (.cosim.lock, as `cosim run`
does) while it writes, so that a second writer into the same folder is refused in one line.

Before: `export` and `plot` replaced the tables and figures already there without a word,
`layout` overwrote LAYOUT.json and took no --force, and none of the trace tools took the lock.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.cli.common import LOCK_FILE


def commands(trace: Path, tmp: Path) -> dict[str, tuple[list[str], Path, Path]]:
    """name -> (argv without --force, the folder it writes into, a file it writes)."""
    return {
        "repair": (["repair", str(trace), "--out", str(tmp / "fixed.mcap")], tmp, tmp / "fixed.mcap"),
        "filter": (["filter", str(trace), "--topic", "clock", "--out", str(tmp / "cut.mcap")], tmp,
                   tmp / "cut.mcap"),
        "layout": (["layout", str(trace), "--out", str(tmp / "layout.json")], tmp, tmp / "layout.json"),
        "export": (["export", str(trace), "--out", str(tmp / "tables")], tmp / "tables",
                   tmp / "tables" / "clock.csv"),
        "plot": (["plot", str(trace), "--out", str(tmp / "figures")], tmp / "figures",
                 tmp / "figures" / "fig2_states.png"),
    }


@contextmanager
def held_lock(folder: Path) -> Iterator[None]:
    """The folder's lock, held as another cosim command holds it (flock, its pid inside)."""
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.pwrite(fd, b"4242\n", 0)
        yield
    finally:
        os.close(fd)


def refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("name", ["repair", "filter", "layout", "export", "plot"])
def test_an_existing_output_is_replaced_only_with_force(name: str, reference: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    argv, _folder, output = commands(reference, tmp_path)[name]
    assert main(argv) == 0
    first = output.read_bytes()
    output.write_bytes(b"mine")  # what a user put there since
    assert "use --force to overwrite" in refused(argv, capsys)
    assert output.read_bytes() == b"mine"  # untouched
    assert main([*argv, "--force"]) == 0
    assert output.read_bytes() != b"mine" and len(output.read_bytes()) > 0
    if name != "plot":  # (a PNG's bytes may hold the drawing library's own state)
        assert output.read_bytes() == first


@pytest.mark.parametrize("name", ["repair", "filter", "layout", "export", "plot"])
def test_a_folder_another_command_writes_into_is_refused(name: str, reference: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    argv, folder, output = commands(reference, tmp_path)[name]
    with held_lock(folder):
        line = refused([*argv, "--force"], capsys)
    assert "another cosim command is writing into this folder (pid 4242)" in line, line
    assert not output.exists()
    assert main(argv) == 0  # once the lock is given back


def test_run_and_reference_follow_the_same_rule(reference: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["reference", "default", "--duration", "0.05", "--out", str(tmp_path / "ref")]
    assert main(argv) == 0
    capsys.readouterr()
    assert "use --force to overwrite" in refused(argv, capsys)
    with held_lock(tmp_path / "ref"):
        line = refused([*argv, "--force"], capsys)
    assert "another cosim command is writing into this folder" in line
