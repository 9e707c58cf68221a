"""A run's processes and their own: who dies with whom, and what an exit says.

Each child of a launcher (`cosim run`, `cosim bench`) is the leader of a process group of its
own (``start_new_session``), which holds whatever its user code forks or spawns; the launcher
ends the whole group, never the pid alone (`end_group`). A child dies with its launcher
(`die_with_launcher`): the kernel sends it LAUNCHER_GONE when the launcher's thread that
started it dies (prctl PR_SET_PDEATHSIG), and a thread checks its parent every
WATCH_PERIOD_S in case the signal cannot be handled (the main thread inside a C call). The
child then says so in its log, removes the run's socket folder, which its launcher can no
longer remove, and kills its own group, itself included: nothing of the run is left, and no
process orphaned at SCHED_FIFO spins on.

Every child dumps the Python stack of each of its threads into its log on a fatal signal
(SIGSEGV, SIGABRT...) and on STACK_SIGNAL (`faulthandler`), which the launcher sends a child
that it is about to stop while it hangs: the log then says where it hung (`stack_of`).
`cosim reference` and `cosim sweep`, whose user code runs in the command's own process (or in
its pool's), end what that code leaves of its own children when they exit
(`adopt_orphans`, `end_descendants`).
"""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import os
import re
import shutil
import signal
import sys
import sysconfig
import threading
import time
from pathlib import Path

from orchestrator.errors import UNCLEAN_CLOSE

PR_SET_PDEATHSIG = 1
PR_SET_CHILD_SUBREAPER = 36
LAUNCHER_GONE = signal.SIGHUP  # the kernel's word to a child whose launcher died
STACK_SIGNAL = signal.SIGUSR1  # a child dumps every thread's stack into its log
WATCH_PERIOD_S = 0.5
LOG_TAIL_BYTES = 64 * 1024  # what is read of a log for its last words: a log may be huge
DUMP_HEADER = "(most recent call first):"


def _prctl(option: int, value: int) -> bool:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(option, value, 0, 0, 0)) == 0
    except (OSError, AttributeError):  # not Linux
        return False


def dump_stacks_on_signals() -> None:
    """A stack in the log on a crash and on STACK_SIGNAL (into stderr, the child's log)."""
    # stderr, or the real one when stderr is not a file (a command called in-process with its
    # output captured: faulthandler needs a file descriptor)
    try:
        sys.stderr.fileno()
        stacks = sys.stderr
    except (AttributeError, OSError, ValueError):
        stacks = sys.__stderr__
    faulthandler.enable(file=stacks, all_threads=True)
    with contextlib.suppress(RuntimeError, ValueError):
        faulthandler.register(STACK_SIGNAL, file=stacks, all_threads=True, chain=False)


def socket_folder_of(endpoint: str, key: Path | None = None) -> Path | None:
    """The run's private folder (bus/session.py `private_socket_folder`), if ``endpoint`` is a
    Unix socket in one, or else the peer's TLS ``key`` is (`cosim run --mesh`)."""
    scheme, _, where = endpoint.partition("/")
    if scheme == "unixsock-stream" and where:
        folder = Path(where).parent
    elif key is not None:
        folder = Path(key).parent
    else:
        return None
    try:
        mine = folder.stat().st_uid == os.getuid()
    except OSError:
        return None
    return folder if folder.name.startswith("cosim-") and mine else None


def die_with_launcher(name: str, launcher_pid: int, endpoint: str, key: Path | None = None) -> None:
    """Child side: when the launcher ``launcher_pid`` dies, say so in one line, remove the run's
    socket folder and end this process's group (this process included)."""
    gone = threading.Lock()

    def launcher_gone(*_: object) -> None:
        if not gone.acquire(blocking=False):
            return  # the signal and the watching thread: once is enough
        print(f"{name}: the launcher of this run (pid {launcher_pid}) is gone (killed?); "
              "exiting, with this process's own children", file=sys.stderr, flush=True)
        if (folder := socket_folder_of(endpoint, key)) is not None:
            shutil.rmtree(folder, ignore_errors=True)
        if os.getpgrp() == os.getpid():
            os.killpg(os.getpgrp(), signal.SIGKILL)
        os._exit(3)  # EXIT_PEER_LOST, where this process leads no group of its own

    def watch() -> None:
        while os.getppid() == launcher_pid:
            time.sleep(WATCH_PERIOD_S)
        launcher_gone()

    signal.signal(LAUNCHER_GONE, launcher_gone)
    _prctl(PR_SET_PDEATHSIG, LAUNCHER_GONE)
    if os.getppid() != launcher_pid:  # it died before the kernel was asked to tell us
        launcher_gone()
    threading.Thread(target=watch, name="cosim-launcher-watch", daemon=True).start()


def end_group(pid: int, signum: int = signal.SIGKILL) -> None:
    """Signal the process group led by ``pid`` (its leader and everything it forked)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signum)


def adopt_orphans() -> None:
    """Make this process the one that orphaned descendants are re-parented to (a subreaper),
    so that `end_descendants` finds what user code spawned and left."""
    _prctl(PR_SET_CHILD_SUBREAPER, 1)


def _children_of() -> dict[int, list[int]]:
    tree: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        tree.setdefault(ppid, []).append(int(entry.name))
    return tree


def _is_resource_tracker(pid: int) -> bool:
    """multiprocessing's own helper: it exits by itself once this process is gone, and
    unlinks what it tracks then."""
    try:
        return b"resource_tracker" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return True


def end_descendants() -> list[int]:
    """SIGKILL every process below this one (but multiprocessing's resource tracker); their pids."""
    tree, found, todo = _children_of(), [], [os.getpid()]
    while todo:
        for child in tree.get(todo.pop(), []):
            if not _is_resource_tracker(child):
                found.append(child)
                todo.append(child)
    for pid in found:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    return found


def exit_cause(code: int) -> str:
    """``exited with code 3`` or ``was killed by signal 11 (SIGSEGV)``."""
    if code >= 0:
        return f"exited with code {code}"
    try:
        name = signal.Signals(-code).name
    except ValueError:
        name = "unknown"
    return f"was killed by signal {-code} ({name})"


def log_tail(log: Path, offset: int = 0) -> str:
    """The end of a log (at most LOG_TAIL_BYTES of it, from ``offset`` on)."""
    try:
        with open(log, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(offset, size - LOG_TAIL_BYTES))
            return f.read(LOG_TAIL_BYTES).decode(errors="replace")
    except OSError:
        return ""


def _main_thread_block(dump: str) -> list[str]:
    """The frames (most recent first) of the main thread in a faulthandler dump: the block whose
    outermost frame is the module run as the program."""
    blocks = [block.splitlines() for block in re.split(r"\n(?=\S.*" + re.escape(DUMP_HEADER) + ")",
                                                        dump)]
    frames = [[line.strip() for line in block[1:] if line.strip().startswith("File ")]
              for block in blocks if block and block[0].endswith(DUMP_HEADER)]
    for block in frames:
        if block and ("_run_module_as_main" in block[-1] or "<module>" in block[-1]):
            return block
    return frames[-1] if frames else []


def where(frame: str) -> str:
    """``File "/x/hang.py", line 7 in step`` -> ``step (hang.py:7)``."""
    found = re.match(r'File "(.*)", line (\d+) in (.*)', frame)
    if found is None:
        return frame
    return f"{found.group(3)} ({Path(found.group(1)).name}:{found.group(2)})"


LIBRARIES = (sysconfig.get_paths()["stdlib"], sysconfig.get_paths()["purelib"],
             sysconfig.get_paths()["platlib"], "<frozen ")


def innermost(frames: list[str]) -> str:
    """The innermost frame of code that is neither Python's nor an installed library's (the
    user's own or cosim's), else the innermost: a segfault inside ctypes is said where the
    user's code called it."""
    for frame in frames:
        path = frame.split('"')[1] if frame.count('"') >= 2 else ""
        if not path.startswith(LIBRARIES):
            return frame
    return frames[0]


def stack_of(dump: str) -> str | None:
    """Where a process was, from a faulthandler dump: ``waiting for a message`` if its main
    thread waited on the bus, else its innermost frame; None if there is no dump."""
    frames = _main_thread_block(dump)
    if not frames:
        return None
    if any(" in _receive_one" in frame or " in receive" in frame for frame in frames):
        return "waiting for a message on the bus"
    return f"in {where(innermost(frames))}"


def last_words(log: Path) -> str:
    """What a process said last, in one line: a crash's ``Fatal Python error`` with the frame it
    happened in, else the last line of its log."""
    text = log_tail(log)
    if (fatal := text.rfind("Fatal Python error:")) >= 0:
        said = text[fatal:].splitlines()[0].strip()
        frames = _main_thread_block(text[fatal:])
        return f"{said}, {where(innermost(frames))}" if frames else said
    lines = [line for line in text.splitlines() if line.strip()]
    # a session that did not close cleanly is said after the process's verdict: not its cause
    said = [line for line in lines if not line.startswith(UNCLEAN_CLOSE)] or lines
    return said[-1].strip() if said else "(no output)"
