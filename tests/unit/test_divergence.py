"""The divergence verdict (agents/divergence.py): what crosses which bound, and its one line."""

from __future__ import annotations

import math

import pytest

from agents import divergence
from agents.divergence import Diverged, DivergenceBounds, check_states, crossing, outcome_of, verdict_step
from orchestrator.run import lockstep, reference
from orchestrator.scenario import ScenarioError, load
from plant_fmu.adapter import PlantOutputs

BOUNDS = DivergenceBounds(position=100.0, velocity=1e4)
LEADER = (0.5, -0.2)


def states(*pairs: tuple[float, float]) -> dict[int, PlantOutputs]:
    return {i: PlantOutputs(q, qd, None) for i, (q, qd) in enumerate(pairs, start=1)}


def test_within_the_bounds_nothing_is_said() -> None:
    assert crossing(states((0.5 + 99.9, 0.0), (0.5 - 99.9, -0.2 + 9999.0)), LEADER, BOUNDS) is None
    check_states(3, 0.003, states((1.0, 2.0)), LEADER, BOUNDS)  # does not raise


def test_the_first_follower_beyond_a_bound_is_named_with_the_bound() -> None:
    what = crossing(states((0.0, 0.0), (0.5 + 100.5, 0.0), (1e6, 0.0)), LEADER, BOUNDS)
    assert what == "|q_2 - q_0| = 100.5 rad is beyond simulation.divergence_bound = 100 rad"
    what = crossing(states((0.5, -0.2 - 2e4)), LEADER, BOUNDS)
    assert what == ("|qd_1 - qd_0| = 2e+04 rad/s is beyond simulation.divergence_velocity_bound "
                    "= 10000 rad/s")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_value_not_finite_is_divergence(bad: float) -> None:
    assert crossing(states((0.0, 0.0), (bad, 0.0)), LEADER, BOUNDS) == (
        f"follower 2's state (q, qd) = ({bad}, 0.0) is not finite")
    assert crossing(states((0.0, bad)), LEADER, BOUNDS) == (
        f"follower 1's state (q, qd) = (0.0, {bad}) is not finite")
    assert "the leader's state" in str(crossing(states((0.0, 0.0)), (bad, 0.0), BOUNDS))


def test_the_verdict_is_one_line_with_step_and_time_and_parses_back() -> None:
    with pytest.raises(Diverged) as raised:
        check_states(7, 0.07, states((0.0, 0.0), (500.0, 0.0)), LEADER, BOUNDS)
    line = str(raised.value)
    assert line == ("diverged at step 7 (t = 0.07 s): |q_2 - q_0| = 499.5 rad is beyond "
                    "simulation.divergence_bound = 100 rad")
    assert "\n" not in line
    assert raised.value.record() == {"step": 7, "t": 0.07, "what": raised.value.what}
    assert verdict_step(line) == 7 and outcome_of(line) == line
    assert verdict_step("ok") is None and verdict_step("error: diverged at step 3") is None
    assert outcome_of(None) == "ok"
    assert outcome_of("plant of agent 2 failed\nmore") == "error: plant of agent 2 failed"


def test_both_modes_call_the_one_check() -> None:
    # cosim reference and the distributed lockstep stop on the same function, not on copies
    assert reference.check_states is divergence.check_states
    assert lockstep.check_states is divergence.check_states


def test_the_bounds_are_scenario_keys_with_their_defaults() -> None:
    scenario = load("default")
    assert scenario.divergence_bounds == DivergenceBounds(100.0, 1e4)
    chosen = load("default", ["simulation.divergence_bound=3.5",
                              "simulation.divergence_velocity_bound=70"])
    assert chosen.divergence_bounds == DivergenceBounds(3.5, 70.0)
    for key in ("divergence_bound", "divergence_velocity_bound"):
        for value in ("0", "-1"):
            with pytest.raises(ScenarioError, match=rf"simulation\.{key}: must be finite and > 0"):
                load("default", [f"simulation.{key}={value}"])


def _metrics_of(q1: float, metadata: dict) -> dict:
    """SyncMetrics of 3 steps of one follower at q1 against a leader at 0."""
    from orchestrator.trace.metrics import SyncMetrics

    metrics = SyncMetrics(window_s=5.0)
    for k in range(3):
        metrics.add("cosim/r/leader/state", {"step": k, "t": k * 0.01, "q": 0.0, "qd": 0.0})
        metrics.add("cosim/r/plant/1/state", {"step": k, "t": k * 0.01, "q": q1, "qd": 0.0})
    return metrics.result(metadata)


def test_a_trace_without_a_verdict_whose_values_are_beyond_the_bounds_is_diverged() -> None:
    # a trace from before divergence was a verdict: no end record, no bound in its scenario
    legacy = {"run": {"step": 0.01, "steps": 3}}
    assert _metrics_of(0.5, legacy)["completion"]["state"] == "complete"
    for q1, said in ((2e254, "max|q_i - q_0| = 2e+254 rad"), (math.nan, "max|q_i - q_0| = nan rad")):
        ended = _metrics_of(q1, legacy)["completion"]
        assert ended["state"] == "diverged"
        assert ended["outcome"] == (f"no verdict recorded, but {said} is beyond "
                                    "simulation.divergence_bound = 100 rad")
    # the trace's own bound, when its scenario record holds one
    raised = {**legacy, "scenario": {"simulation": {"divergence_bound": 1e300}}}
    assert _metrics_of(2e254, raised)["completion"]["state"] == "complete"
