"""Who is named when agents miss a step's deadline (orchestrator/run/late_agents.py)."""

from __future__ import annotations

from agents.graph import Graph
from orchestrator.run.late_agents import abort_line, hung_agents, loss_reasons

# 1 -> 2 -> 3: agent 2 waits on 1's state, 3 on 2's
CHAIN = Graph(followers=3, edges=((1, 2, 1.0), (2, 3, 1.0)), pinning=(1.0, 0.0, 0.0))
# 1 -> 2 -> 3 -> 1: each waits on another
RING = Graph(followers=3, edges=((1, 2, 1.0), (2, 3, 1.0), (3, 1, 1.0)), pinning=(1.0, 0.0, 0.0))


def test_an_agent_waiting_on_a_late_one_is_not_blamed() -> None:
    assert hung_agents(CHAIN, [2, 3]) == [2]
    assert loss_reasons(CHAIN, 7, [2, 3], 10.0) == [
        (2, "no control for step 7 within the 10 s step deadline (hung?); agent(s) 3 missed it "
            "too, maybe only waiting on it")]
    assert abort_line(CHAIN, 7, [2, 3], 10.0) == (
        "agent 2 lost: no control for step 7 within the 10 s step deadline (hung?); agent(s) 3 "
        "missed it too, maybe only waiting on it")


def test_two_unrelated_late_agents_are_both_named() -> None:
    assert hung_agents(CHAIN, [1, 3]) == [1, 3]
    assert [i for i, _ in loss_reasons(CHAIN, 4, [1, 3], 2.5)] == [1, 3]
    assert abort_line(CHAIN, 4, [1, 3], 2.5) == (
        "agents 1, 3 lost: none sent its control for step 4 within the 2.5 s step deadline (hung?)")


def test_a_cycle_of_late_agents_says_which_hang_is_not_known() -> None:
    assert hung_agents(RING, [1, 2, 3]) == [1, 2, 3]
    assert abort_line(RING, 9, [1, 2, 3], 10.0) == (
        "agents 1, 2, 3 lost: none sent its control for step 9 within the 10 s step deadline "
        "(each also waits on another of them, so which of them hang is not known from here)")
