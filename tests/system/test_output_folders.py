"""Nobody can make a command write where they choose (issue 34, item 1).

Another local user (made with useradd, acting through runuser) prepares a folder in a sticky,
world-writable folder like /tmp: `logs/leader.log`, `logs/agent-1.log`, `.cosim.lock` and
`trace.mcap` as symlinks to files root owns. Before, root's `cosim run --out` into it emptied
those files and wrote its pid into the lock's target, and `cosim reference --force` wrote the
trace through the link. Now the folder is refused in one line, and the files are as they were.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from orchestrator.errors import EXIT_BAD_INPUT
from tests.helpers.cosim import REPO
from tests.helpers.outsider import as_user, other_user

PRECIOUS = b"root's own file\n"


def cosim(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *argv], cwd=REPO,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture
def shared() -> Iterator[Path]:
    """A folder like /tmp (mode 1777) that the other user can reach."""
    folder = Path(tempfile.mkdtemp(prefix="cosim-shared-", dir="/tmp"))
    folder.chmod(0o1777)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def refused(argv: list[str], folder: Path) -> None:
    done = cosim(*argv)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == EXIT_BAD_INPUT, (argv, done.stderr)
    assert len(lines) == 1 and "owned by another user" in lines[0] and str(folder) in lines[0], lines


def victims(tmp_path: Path) -> dict[str, Path]:
    """Files of root's that the other user cannot write, only point a symlink at."""
    found = {}
    for name in ("leader.log", "agent-1.log", "lock", "trace"):
        path = tmp_path / f"victim-{name}"
        path.write_bytes(PRECIOUS)
        found[name] = path
    return found


def test_a_folder_another_user_prepared_is_refused(tmp_path: Path, shared: Path, reference: Path) -> None:
    user = other_user()
    files = victims(tmp_path)
    run_sym = shared / "run-sym"
    said = as_user(user, f"mkdir -p {run_sym}/logs && "
                         f"ln -s {files['leader.log']} {run_sym}/logs/leader.log && "
                         f"ln -s {files['agent-1.log']} {run_sym}/logs/agent-1.log && "
                         f"ln -s {files['lock']} {run_sym}/.cosim.lock && ls -la {run_sym} {run_sym}/logs")
    assert (run_sym / "logs" / "leader.log").is_symlink(), said  # the trap is laid
    refused(["run", "--duration", "0.2", "--out", str(run_sym)], run_sym)
    as_user(user, f"ln -s {files['trace']} {run_sym}/trace.mcap")
    for argv in (["reference", "--duration", "0.2", "--out", str(run_sym), "--force"],
                 ["repair", str(reference), "--out", str(run_sym / "fixed.mcap")],
                 ["export", str(reference), "--out", str(run_sym)]):
        refused(argv, run_sym)
    for path in files.values():
        assert path.read_bytes() == PRECIOUS, path


def test_a_parent_another_user_can_write_is_refused_unless_sticky(tmp_path: Path, shared: Path,
                                                                  fmus: Path) -> None:
    other_user()
    open_parent = shared / "open"
    open_parent.mkdir()
    open_parent.chmod(0o777)  # everyone may write, and rename what is made in it: not sticky
    done = cosim("reference", "--duration", "0.1", "--out", str(open_parent / "mine"))
    assert done.returncode == EXIT_BAD_INPUT, done.stderr
    assert "writable by every user and not sticky" in done.stderr, done.stderr
    assert not (open_parent / "mine").exists()
    # in a sticky folder (/tmp) a folder of one's own is made and written
    done = cosim("reference", "--duration", "0.1", "--out", str(shared / "mine"))
    assert done.returncode == 0, done.stderr
    assert (shared / "mine" / "trace.mcap").stat().st_uid == os.geteuid()


def test_force_keeps_the_old_trace_until_the_new_one_ends(tmp_path: Path, fmus: Path) -> None:
    """--force wrote the new trace over the old at once: a run killed then lost both. Now the
    new one is written as trace.partial.mcap and renamed when it ends; a writer killed outright
    leaves the old trace whole and its own cut short under that name, for `cosim repair`."""
    out = tmp_path / "run"
    assert cosim("reference", "--duration", "0.2", "--out", str(out)).returncode == 0
    old = (out / "trace.mcap").read_bytes()
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "reference", "--duration", "60",
                             "--out", str(out), "--force"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    partial = out / "trace.partial.mcap"
    try:
        while not (partial.exists() and partial.stat().st_size > 2 * 1024 * 1024):  # some chunks in
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert (out / "trace.mcap").read_bytes() == old
    fixed = tmp_path / "fixed.mcap"
    done = cosim("repair", str(partial), "--out", str(fixed))
    assert done.returncode == 0, done.stderr
    assert "cut short" in done.stdout, done.stdout


def test_a_symlink_at_the_trace_is_replaced_not_followed(tmp_path: Path, fmus: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    victim = tmp_path / "victim"
    victim.write_bytes(PRECIOUS)
    (out / "trace.mcap").symlink_to(victim)
    done = cosim("reference", "--duration", "0.1", "--out", str(out), "--force")
    assert done.returncode == 0, done.stderr
    assert victim.read_bytes() == PRECIOUS
    assert not (out / "trace.mcap").is_symlink()
