"""Who is to blame when agents miss a step's deadline: the lines the orchestrator says.

An agent forwards its own state before it waits for its in-neighbours', so when agent j hangs,
only j and its out-neighbours miss the step: of the late agents, those not merely waiting on
another late one are the ones that hang (`hung_agents`). Pure functions of the graph and the
late agents; orchestrator/run/lockstep.py says the lines and ends or goes on.
"""

from __future__ import annotations

from agents.graph import Graph


def hung_agents(graph: Graph, missing: list[int]) -> list[int]:
    """Of the agents late with their control, those not merely waiting on another late one
    (all of them, when each waits on another: a cycle of late agents)."""
    blocked = {i for j in missing for i in graph.out_neighbours(j) if i in missing}
    roots = [i for i in missing if i not in blocked]
    return roots or missing


def _also(waiting: list[int]) -> str:
    return (f"; agent(s) {', '.join(map(str, waiting))} missed it too, maybe only waiting on it"
            if waiting else "")


def loss_reasons(graph: Graph, k: int, missing: list[int], deadline_s: float) -> list[tuple[int, str]]:
    """Each hung agent with the reason it is lost, for its `agent_lost` event."""
    hung = hung_agents(graph, missing)
    deadline = f"within the {deadline_s:g} s step deadline"
    return [(i, f"no control for step {k} {deadline} (hung?)"
             + _also([j for j in missing if j not in hung and j in graph.out_neighbours(i)]))
            for i in hung]


def abort_line(graph: Graph, k: int, missing: list[int], deadline_s: float) -> str:
    """The one line that ends a run under abort: it names every hung agent, and when every late
    agent also waits on another (a cycle of them) it says that which of them hang is not known
    from here, rather than blame the first (the launcher adds where each one's stack was)."""
    hung = hung_agents(graph, missing)
    deadline = f"within the {deadline_s:g} s step deadline"
    if len(hung) == 1:
        waiting = [j for j in missing if j not in hung]
        return f"agent {hung[0]} lost: no control for step {k} {deadline} (hung?){_also(waiting)}"
    names = ", ".join(map(str, hung))
    cycle = all(any(j in missing for j, _w in graph.in_neighbours(i)) for i in missing)
    why = ("each also waits on another of them, so which of them hang is not known from "
           "here" if cycle else "hung?")
    return f"agents {names} lost: none sent its control for step {k} {deadline} ({why})"
