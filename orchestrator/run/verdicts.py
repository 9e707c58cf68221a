"""Who a failed `cosim run` is blamed on: what the launcher saw of its children first.

The orchestrator sees its peers through the bus only: a process that exits is, to it, a
liveliness token that vanished, and a process that hangs is a control that did not come. The
launcher sees more: each child's exit status (its code, or the signal that killed it) and its
log. So a token that vanished is said with the process's own end (`Progress.lost_line`), a
child that exits before step 0 ends the run at once instead of after the orchestrator's
start-up timeout (`startup_exit`), and the agents late at a step deadline are each asked for
their stack (`blame`), which says whether each was in its own code or waiting for a message.
"""

from __future__ import annotations

from orchestrator.errors import EXIT_PEER_LOST
from orchestrator.run.children import Children, Progress


def startup_exit(children: Children, progress: Progress) -> str | None:
    """A child other than the orchestrator that exited before step 0, named at once with its
    code or signal and its last words (the orchestrator would wait its whole start-up
    timeout for it)."""
    if progress.last_step >= 0 or progress.ended or "orchestrator" in children.exited():
        return None  # an orchestrator that ended the run, or exited, says why itself
    for name in children.exited():
        if name == "orchestrator":
            continue
        cause = children.cause(name)
        # it saw the orchestrator vanish (which the next look sees, and its verdict): no cause
        if children.procs[name].returncode == EXIT_PEER_LOST and "orchestrator" in cause:
            continue
        return f"startup: {name} {cause} (before step 0)"
    return None


def blame(children: Children, progress: Progress, problem: str) -> str:
    """The line for a run whose orchestrator failed with ``problem``: a participant whose
    token vanished, said with how its process ended; agents late at a step deadline, with
    where each one's stack was (written into its log)."""
    progress.settle()
    for name in progress.vanished:
        # only the one the orchestrator failed on: under hold, one lost earlier is not the cause
        blamed = ("the leader process vanished" if name == "leader"
                  else f"{name.replace('-', ' ')} lost: its liveliness token vanished")
        if blamed in problem and (said := progress.said.get(name)) is not None:
            return said
    late = [name for name in progress.late if name in children.procs]
    if not late:
        return problem
    places = children.dump_stacks(late)
    where = [f"{name} {place}" for name, place in places.items() if place is not None]
    if not where:
        return problem
    return (f"{problem}; where each one was: {', '.join(where)} "
            "(the stacks are in their logs)")
