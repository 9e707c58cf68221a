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


STALL_S = 0.01  # a step of the lockstep longer than this is a stall (a 3 ms step is ~1 ms of work)
PHASES = ("publish", "controls", "plants")  # a step: its puts, the wait for every control, the FMUs


class StallLog:
    """Which part of a step each stall was spent in, and for a wait on controls, whose came
    last: what `summary.json` says under `realtime.stalls` (and the bench's stats.json)."""

    def __init__(self, threshold_s: float = STALL_S) -> None:
        self.threshold_s = threshold_s
        self.count = 0
        self.by_phase = dict.fromkeys(PHASES, 0)
        self.last_control: dict[str, int] = {}  # agent -> stalls its control was the last of
        self.worst: tuple[float, int, str] | None = None  # (seconds, step, phase)

    def note(self, k: int, phases: tuple[float, float, float], last_agent: int | None) -> None:
        """Step ``k`` took ``phases`` seconds in each of PHASES."""
        total = sum(phases)
        if total <= self.threshold_s:
            return
        self.count += 1
        phase = PHASES[max(range(len(PHASES)), key=lambda i: phases[i])]
        self.by_phase[phase] += 1
        if phase == "controls" and last_agent is not None:
            name = f"agent-{last_agent}"
            self.last_control[name] = self.last_control.get(name, 0) + 1
        if self.worst is None or total > self.worst[0]:
            self.worst = (total, k, phase)

    def report(self) -> dict[str, object]:
        worst = self.worst
        return {"threshold_ms": 1e3 * self.threshold_s, "count": self.count, "by_phase": self.by_phase,
                "last_control": self.last_control,
                "worst": None if worst is None else {"ms": 1e3 * worst[0], "step": worst[1],
                                                     "phase": worst[2]}}
