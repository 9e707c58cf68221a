"""das-lewis-age (docs/PROTOCOL.md §C2): (A1) and (A3) by hand, and Das–Lewis's controls at age 0."""

from __future__ import annotations

import pytest

from agents.controller import DasLewis
from agents.das_lewis_age import AgeAwareController, carried_forward, fresh_enough
from agents.interface import Held, Observation
from agents.links import LEADER
from orchestrator.scenario import load


def test_a1_moves_the_position_over_the_age_at_the_reported_velocity() -> None:
    assert carried_forward((1.0, -2.0), 25, 0.001) == pytest.approx((0.95, -2.0))
    assert carried_forward((0.3, -0.7), 0, 0.001) == (0.3, -0.7)  # age 0: the value to the bit


def test_a3_adapts_only_while_every_value_is_fresh() -> None:
    fresh, stale = Held(1, 1.0, (0.0, 0.0), 2), Held(2, 1.0, (0.0, 0.0), 3)
    assert fresh_enough((fresh,), None, 2)
    assert not fresh_enough((fresh, stale), None, 2)
    assert not fresh_enough((fresh,), Held(LEADER, 1.0, (0.0, 0.0), 3), 2)  # the leader counts


def _pair(*overrides: str) -> tuple[DasLewis, AgeAwareController]:
    scenario = load("default", ["simulation.duration=0.01", *overrides])
    return (DasLewis(scenario.controller_setup(3)),
            AgeAwareController(scenario.controller_setup(3)))


def _observation(age: int) -> Observation:
    return Observation(5, 0.005, 0.001, (0.1, -0.2), (Held(2, 1.0, (0.3, 0.4), age),),
                       Held(LEADER, 1.0, (0.5, -0.6), age))


def test_at_age_0_it_is_das_lewis_to_the_bit_step_after_step() -> None:
    das_lewis, age_aware = _pair()
    for _ in range(3):  # the weights move: Ŵ after the first step is not 0
        expected = das_lewis.step(_observation(0))
        got = age_aware.step(_observation(0))
        assert got.pop("adapting") == 1
        assert got == expected
    assert any(w != 0.0 for w in got["W"])


def test_with_aged_values_it_uses_them_carried_forward_and_holds_the_weights() -> None:
    das_lewis, age_aware = _pair("control.adapt_max_age=4")
    got = age_aware.step(_observation(10))
    # e1 = (0.3 + 0.010·0.4 − 0.1) + (0.5 − 0.010·0.6 − 0.1), e2 = (0.4 + 0.2) + (−0.6 + 0.2)
    assert got["e1"] == pytest.approx(0.598)
    assert got["e2"] == pytest.approx(0.2)
    assert got["adapting"] == 0
    assert age_aware.law.weights == [0.0] * len(got["W"])  # (A3): held, not tuned
    assert age_aware.step(_observation(4))["adapting"] == 1  # at the threshold it adapts
    assert age_aware.law.weights != [0.0] * len(got["W"])
    assert das_lewis.step(_observation(10))["e1"] == pytest.approx(0.6)  # the raw held values
