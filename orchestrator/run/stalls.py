"""Who a stalled step is blamed on: a process of the run, or the router that carries them all.

Every message of a run (but a mesh's) crosses the router: when it stops, each process hears
nothing, and the silence looks like a hung leader or agent. So before the orchestrator blames
one of them at a step deadline, it asks the router itself (`Participant.router_answers`). In
`cosim run` the router lives in the launcher, the orchestrator's parent: the line then names
that process and what the kernel says it is doing (stopped, say, by SIGSTOP).
"""

from __future__ import annotations

import os
from pathlib import Path

PROBE_TIMEOUT_S = 2.0  # a live router answers in well under a millisecond here
STATES = {"T": "stopped (SIGSTOP?)", "t": "stopped by a debugger", "D": "in uninterruptible sleep",
          "Z": "a zombie (it exited)", "R": "running", "S": "sleeping"}


def process_state(pid: int) -> str | None:
    """The kernel's one-letter state of ``pid`` (from /proc), or None if it cannot be read."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[0]  # after "pid (comm)", which may hold spaces


def launcher_pid() -> int | None:
    """The pid of this process's parent if it is a `cosim run` launcher, which hosts the router."""
    parent = os.getppid()
    try:
        argv = Path(f"/proc/{parent}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return None
    if "orchestrator.cli" in argv and argv.index("orchestrator.cli") + 1 < len(argv) \
            and argv[argv.index("orchestrator.cli") + 1] == "run":
        return parent
    return None


def launcher_note() -> str:
    """``; it lives in the launcher (cosim run, pid N), which is stopped (SIGSTOP?)``, or '' when
    this process's parent is no `cosim run` launcher."""
    pid = launcher_pid()
    if pid is None:
        return ""
    state = process_state(pid)
    doing = STATES.get(state, f"in state {state}") if state else "gone"
    return f"; it lives in the launcher (cosim run, pid {pid}), which is {doing}"


def silent_router(endpoint: str, k: int, deadline_s: float) -> str:
    """The one line for a step that stalled because the router answers nothing."""
    what = (f"step {k} got no control within the {deadline_s:g} s step deadline and the router "
            f"answered no query within {PROBE_TIMEOUT_S:g} s: the router is silent, not the leader "
            "or an agent")
    return what + (launcher_note() or f"; is the router's process ({endpoint}) stopped or hung?")
