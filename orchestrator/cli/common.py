"""What several commands share: the scenario and output arguments, and loading a scenario."""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from orchestrator.errors import TRACE_FILE, UsageError
from orchestrator.outputs import APPEND, OutputRefused, make_folder_for, make_own_folder, open_output
from orchestrator.scenario import Scenario, load


def scenario_arguments(p: argparse.ArgumentParser, seed: bool = True) -> None:
    p.add_argument("scenario", nargs="?", default=None,
                   help="a scenario file, or the name of one in scenarios/ (default: default)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (simulation.duration)")
    if seed:
        p.add_argument("--seed", type=int, default=None, metavar="N",
                       help="seed of the NN input layers and the link models (simulation.seed)")
    p.add_argument("--metrics-window", type=float, default=None, metavar="S",
                   help="the summary's sync metrics are over the last S simulated seconds "
                        "(simulation.metrics_window, default 5)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario key, e.g. control.c=200 (repeatable)")
    p.add_argument("--parameters", dest="overrides", action="append", type=parameter_set_override,
                   metavar="[N=]FILE.ssv",
                   help="set the plants' parameters from an SSV parameter set (SSP), every "
                        "follower's or follower N's: plants.[N|default].parameter_set "
                        "(repeatable; over the scenario file's own parameters)")
    # what `cosim run` chose for control.gains = "sampled", handed to its children (not for users)
    p.add_argument("--sampled-gains", type=sampled_gains_argument, default=None,
                   help=argparse.SUPPRESS)


def parameter_set_override(text: str) -> str:
    """``--parameters [N=]FILE`` as the --set override it stands for, the path made absolute
    (relative to the current directory, as every path --set gives)."""
    head, eq, tail = text.partition("=")
    follower, path = (head, tail) if eq and head.isdigit() else ("default", text)
    if not path:
        raise argparse.ArgumentTypeError(f"{text!r}: expected [N=]FILE.ssv")
    return f"plants.{follower}.parameter_set={json.dumps(str(Path(path).expanduser().absolute()))}"


def sampled_gains_argument(text: str) -> tuple[float, float, float]:
    """--sampled-gains C,LAMBDA,PI: three finite numbers, c and λ positive, Π not negative."""
    try:
        c, lam, pi = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not C,LAMBDA,PI") from None
    if not all(math.isfinite(v) for v in (c, lam, pi)) or c <= 0 or lam <= 0 or pi < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: c and lambda > 0, adaptation gain >= 0, finite")
    return c, lam, pi


def loss_argument(p: argparse.ArgumentParser) -> None:
    """--loss, the same for every command that takes a scenario."""
    p.add_argument("--loss", type=float, default=None, metavar="P",
                   help="Bernoulli loss probability p of every Bernoulli link; delay, jitter and "
                        "per-link tables stay (refused if a link is gilbert_elliott)")


def out_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: runs/<name>, the scenario name with anything but "
                        "letters, digits, _ and - written _)")
    p.add_argument("--force", action="store_true", help=f"overwrite a trace already in --out ({TRACE_FILE})")


RUN_ID_CHARS = "A-Za-z0-9_-"  # one chunk of the Zenoh key cosim/<run>/...: no / * $ # ?
LOCK_FILE = ".cosim.lock"  # in a run's output folder; held (flock) while a run writes there


def run_id_of(name: str) -> str:
    """A scenario name made safe for a Zenoh key (one chunk of cosim/<run>/...)."""
    return re.sub(f"[^{RUN_ID_CHARS}]", "_", name) or "run"


def run_id_argument(text: str) -> str:
    """--run-id: refused unless it is one plain chunk of a Zenoh key."""
    if not re.fullmatch(f"[{RUN_ID_CHARS}]+", text):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a run id: letters, digits, '_' and '-' only (it becomes one chunk "
            "of the bus's key cosim/<run>/...)")
    return text


def port_argument(text: str) -> int:
    """--port, --live-port: a TCP port 1..65535."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a port: ports are 1..65535")
    return port


def make_folder(out: Path, option: str = "--out") -> Path:
    """OUT made (with its parents) and shown writable; one line if it cannot be."""
    try:  # where no other user can arrange it (orchestrator/outputs.py)
        make_own_folder(out)
        with tempfile.TemporaryFile(dir=out):  # mkdir succeeds on a folder we cannot write into
            pass
    except OutputRefused as exc:
        raise UsageError(f"{option} {exc}") from None
    except OSError as exc:  # a file in the way, no permission, a read-only mount, a name too long
        raise UsageError(f"{option} {out}: cannot write into this folder ({exc.strerror or exc})") from None
    return out


def writable_file(path: Path, option: str = "--out") -> bool:
    """Whether PATH exists, once shown writable as a file (its folder made, an existing file
    opened for appending, so not cut; a new one left absent); one line if it is not."""
    try:
        existed = path.exists()  # a name too long fails here already
        if path.is_dir():
            raise UsageError(f"{option} {path}: is a folder; give the name of a file")
        make_folder_for(path)
        if not path.is_symlink():  # a symlink there is replaced by the rename, never followed
            with open_output(path, "ab", APPEND):
                pass
        if not existed:
            path.unlink()
    except OutputRefused as exc:
        raise UsageError(f"{option} {exc}") from None
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write this file ({exc.strerror or exc})") from None
    return existed


def default_out(out: Path | None, name: str) -> Path:
    """--out, or runs/<name> with the name made safe as a folder ('..' or '/' stay inside runs/)."""
    return out if out is not None else Path("runs") / run_id_of(name)


def _refuse_a_trace(out: Path, force: bool) -> None:
    if (out / TRACE_FILE).exists() and not force:
        raise UsageError(f"{out}: already holds a trace ({TRACE_FILE}); use --force to overwrite")


def prepare_out(out: Path | None, name: str, force: bool, option: str = "--out") -> Path:
    """The output folder, made; one line if it holds a trace (without --force) or cannot be made."""
    out = make_folder(default_out(out, name), option)  # first: a name too long fails any stat
    _refuse_a_trace(out, force)
    return out


@contextmanager
def claim_out(out: Path | None, name: str, force: bool, option: str = "--out") -> Iterator[Path]:
    """The output folder, made and locked for one run while the block runs.

    A second run into the same folder (even with --force) is refused with one line instead
    of replacing the first one's trace under it. The lock is flock(2) on LOCK_FILE: the
    kernel drops it when this process ends, however it ends, so a killed run leaves no
    stale lock. Children do not inherit it (subprocess closes their descriptors).
    """
    out = prepare_out(out, name, force, option)
    with folder_lock(out, option):
        _refuse_a_trace(out, force)  # again, now that no other run can be writing one
        yield out


@contextmanager
def folder_lock(folder: Path, option: str = "--out") -> Iterator[None]:
    """FOLDER locked for this command while the block runs: every command that writes (a run,
    a reference, repair, filter, export, plot, layout) takes it on the folder it writes into,
    so that two never write into one folder at once; the second is refused in one line.

    The lock is flock(2) on LOCK_FILE, which the kernel drops however the process ends. A
    lock file this command made is removed at the end, so a refused or finished command
    leaves nothing behind; a lock taken on a file removed meanwhile is not a lock (its inode
    is no longer the name's), so it is taken again on the file now there.
    """
    path = folder / LOCK_FILE
    made = not path.exists()
    for _attempt in range(10):
        try:
            lock = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise UsageError(f"{option} {folder}: cannot write into this folder "
                             f"({exc.strerror or exc})") from None
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(lock, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(lock)
            raise UsageError(f"{option} {folder}: another cosim command is writing into this folder "
                             f"(pid {holder}); wait for it to end or choose another --out") from None
        try:
            if os.fstat(lock).st_ino == os.stat(path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(lock)  # its holder removed it as we took it: take the one there now
    else:
        raise UsageError(f"{option} {folder}: its lock file keeps being replaced; try again")
    try:
        try:  # the pid is for the refusal's message only: a full disk must not stop us here
            os.ftruncate(lock, 0)
            os.pwrite(lock, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass
        yield
    finally:
        if made:
            path.unlink(missing_ok=True)  # while still held: see above
        os.close(lock)  # releases the lock


def load_scenario(args: argparse.Namespace, loss: float | None = None,
                  check_period: bool = False) -> Scenario:
    """The scenario of the command's arguments, with every check of it and its FMUs done;
    with ``check_period`` (the commands a user starts a run with: validate, reference, run) also
    the sampling-period check, simulation.sampling_check (docs/PROTOCOL.md §7). The processes
    `cosim run` starts load after it checked, and skip it."""
    if loss is not None and not 0.0 <= loss <= 1.0:
        raise UsageError(f"--loss {loss}: probability outside [0, 1]")
    from orchestrator.scenario.plants import check_plants  # loads fmpy: only for commands that run

    scenario = load(args.scenario, args.overrides, args.duration, args.seed, loss,
                    args.metrics_window, sampled_gains=getattr(args, "sampled_gains", None))
    check_plants(scenario)
    if check_period:
        from orchestrator.scenario.sampling import check_sampling

        args.sampling_report = check_sampling(scenario)
    return scenario
