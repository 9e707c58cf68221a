"""ren-beard (docs/PROTOCOL.md §C3): (RB1) by hand, and its gains from the scenario."""

from __future__ import annotations

import pytest

from agents.interface import Held, Observation
from agents.links import LEADER
from agents.ren_beard import RenBeardController, consensus_pd
from orchestrator.scenario import load


def test_rb1_by_hand() -> None:
    assert consensus_pd(0.5, -2.0, 1000.0, 0.1) == pytest.approx(1000.0 * (0.5 - 0.2))


def test_the_controller_couples_to_neighbours_and_leader_as_held() -> None:
    scenario = load("default", ["simulation.duration=0.01", "control.protocol=ren-beard",
                                "control.consensus_gain=200", "control.consensus_gamma=0.5"])
    controller = scenario.follower_node(3).controller
    assert isinstance(controller, RenBeardController)
    observation = Observation(0, 0.0, 0.001, (0.1, -0.2), (Held(2, 1.0, (0.3, 0.4), 7),),
                              Held(LEADER, 1.0, (0.5, -0.6), 7))
    out = controller.step(observation)
    # e1 = (0.3 − 0.1) + (0.5 − 0.1) = 0.6, e2 = (0.4 + 0.2) + (−0.6 + 0.2) = 0.2; ages ignored
    assert out == pytest.approx({"u": 200.0 * (0.6 + 0.5 * 0.2), "e1": 0.6, "e2": 0.2})
    assert list(out) == ["u", "e1", "e2"]
