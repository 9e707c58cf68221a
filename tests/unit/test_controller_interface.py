"""The controller interface (docs/PROTOCOL.md §C1): resolution, checks, observations, signals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.controller import DasLewis
from agents.divergence import Diverged
from agents.interface import ControllerSpecError, Held, Observation, check_interface, controller_class
from agents.links import LEADER, HeldInput, LinkModel, LinkSpec
from agents.node import ControllerFault, FollowerNode, NumericalFault
from orchestrator.errors import ScenarioError
from orchestrator.scenario import load


class Echo:
    """Returns what it is told to, and keeps the observations it saw."""

    def __init__(self, setup: object) -> None:
        self.reply: object = {"u": 1.0}
        self.seen: list[Observation] = []

    def step(self, observation: Observation) -> object:
        self.seen.append(observation)
        return self.reply


def _node(controller: object, delay: int = 0) -> FollowerNode:
    spec = LinkSpec(delay=delay)
    inputs = {src: HeldInput(LinkModel(spec, 1, src, 2)) for src in (1, LEADER)}
    return FollowerNode(controller, [(1, 0.5)], inputs, node=2, h=0.01, pinning_gain=2.0,  # type: ignore[arg-type]
                        protocol="echo")


def _fetch(source: int, step: int) -> tuple[float, float]:
    return (float(source), float(step))


def test_the_observation_holds_each_value_with_its_weight_and_age() -> None:
    echo = Echo(None)
    node = _node(echo, delay=2)
    for k in range(4):
        node.step(k, k * 0.01, (9.0, 8.0), _fetch)
    first, _second, third, fourth = echo.seen
    assert first.neighbours == () and first.leader is None  # nothing has arrived yet
    assert third.neighbours == (Held(1, 0.5, (1.0, 0.0), 2),)  # sent at step 0, held at 2
    assert fourth.leader == Held(LEADER, 2.0, (0.0, 1.0), 2)
    assert (fourth.step, fourth.t, fourth.h, fourth.own) == (3, 0.03, 0.01, (9.0, 8.0))


def test_signals_are_recorded_in_order_and_numpy_scalars_become_plain() -> None:
    echo = Echo(None)
    echo.reply = {"u": np.float64(2.5), "gain": np.int64(3), "v": (1.0, np.float32(0.5))}
    message = _node(echo).step(0, 0.0, (0.0, 0.0), _fetch)
    assert list(message) == ["step", "t", "u", "gain", "v", "links"]
    assert type(message["u"]) is float and message["u"] == 2.5
    assert type(message["gain"]) is int and message["v"] == [1.0, 0.5]


@pytest.mark.parametrize("reply, named", [
    ({"u": math.nan}, "agent 2's control u = nan is not finite (protocol echo"),
    ({"u": 1.0, "s": math.inf}, "agent 2's signal s = inf is not finite (protocol echo)"),
    ({"u": 1.0, "s": [1.0, math.nan]}, "agent 2's signal s = [1.0, nan] is not finite (protocol echo)"),
])
def test_a_control_not_finite_is_the_divergence_verdict_naming_agent_protocol_and_step(
        reply: object, named: str) -> None:
    echo = Echo(None)
    echo.reply = reply
    with pytest.raises(NumericalFault) as fault:  # a Diverged: the run's outcome is "diverged"
        _node(echo).step(0, 0.0, (0.0, 0.0), _fetch)
    assert isinstance(fault.value, Diverged) and fault.value.step == 0
    assert str(fault.value).startswith("diverged at step 0 (t = 0 s): ") and named in str(fault.value)


@pytest.mark.parametrize("reply, named", [
    ({"u": "1"}, "control u is '1' (type str) at step 0"),
    ({"u": [1.0]}, "control u is [1.0] (type list) at step 0"),
    ({"e1": 1.0}, "without a torque 'u' at step 0"),
    (3.0, "returned float without a torque 'u' at step 0"),
    ({"u": 1.0, "links": 1.0}, "signal name 'links' at step 0"),
])
def test_a_bad_control_is_a_fault_naming_the_agent_protocol_and_step(reply: object, named: str) -> None:
    echo = Echo(None)
    echo.reply = reply
    with pytest.raises(ControllerFault, match="agent 2: protocol echo") as fault:
        _node(echo).step(0, 0.0, (0.0, 0.0), _fetch)
    assert named in str(fault.value)


def test_a_controller_that_raises_is_a_fault_in_one_line() -> None:
    class Raises(Echo):
        def step(self, observation: Observation) -> object:
            raise ZeroDivisionError("division by zero\nsecond line")

    with pytest.raises(ControllerFault) as fault:
        _node(Raises(None)).step(0, 0.0, (0.0, 0.0), _fetch)
    # one line, ending with where in the user's file it raised
    raised_at = Raises.step.__code__.co_firstlineno + 1
    assert str(fault.value) == ("agent 2: protocol echo failed at step 0 (t = 0 s): "
                                f"ZeroDivisionError: division by zero ({__file__}:{raised_at})")


def test_the_interface_check_names_what_is_missing() -> None:
    class NoStep:
        def __init__(self, setup: object) -> None: ...

    class TwoArgs:
        def __init__(self, setup: object, extra: object) -> None: ...

        def step(self, observation: object) -> None: ...

    class StepNoArg:
        def __init__(self, setup: object) -> None: ...

        def step(self) -> None: ...

    check_interface("echo", Echo)
    for cls, words in ((NoStep, "no method step"), (TwoArgs, "__init__(setup)"),
                       (StepNoArg, "step(observation)"), (Echo({}), "not a class")):
        with pytest.raises(ControllerSpecError, match=words.replace("(", r"\(").replace(")", r"\)")):
            check_interface("x", cls)


def test_names_resolve_to_classes_or_one_line_errors(tmp_path) -> None:  # noqa: ANN001
    assert controller_class("das-lewis", None) is DasLewis
    (tmp_path / "mine_ctl.py").write_text("class C:\n    def __init__(self, s): ...\n"
                                          "    def step(self, o): return {'u': 0.0}\n")
    assert controller_class("mine_ctl:C", tmp_path).__name__ == "C"
    for spec, words in (("nope", "not a built-in"), (":C", "expected 'package.module:Class'"),
                        ("mine_ctl:D", "has no D"), ("no_such_mod_xyz:C", "does not import")):
        with pytest.raises(ControllerSpecError, match=words):
            controller_class(spec, tmp_path)


def test_an_unknown_protocol_is_a_scenario_error_naming_the_key() -> None:
    with pytest.raises(ScenarioError, match=r"control\.protocol: 'nope' is not a built-in"):
        load("default", ["control.protocol=nope"])


def test_das_lewis_through_the_interface_is_the_law_of_theorem_1() -> None:
    scenario = load("default", ["simulation.duration=0.01"])
    node = scenario.follower_node(3)  # pinned
    law = DasLewis(scenario.controller_setup(3)).law
    observation = Observation(0, 0.0, 0.001, (0.1, -0.2), (Held(2, 1.0, (0.3, 0.4), 0),),
                              Held(LEADER, 1.0, (0.5, 0.6), 0))
    assert node.controller.step(observation) == law.step((0.1, -0.2), [(1.0, (0.3, 0.4))], (0.5, 0.6))


def test_a_class_checks_its_own_settings_in_one_line() -> None:
    from agents.interface import check_settings

    class Picky(Echo):
        @staticmethod
        def check_settings(control: dict, folder: object) -> None:
            if "k" not in control["options"]:
                raise ValueError("control.options.k: needed by Picky")
            control["options"]["k"] + "x"  # a TypeError: a user's bug, reported in one line

    with pytest.raises(ControllerSpecError, match=r"^control\.options\.k: needed by Picky$"):
        check_settings(Picky, {"options": {}}, None)
    with pytest.raises(ControllerSpecError, match=r"^check_settings failed: TypeError: "):
        check_settings(Picky, {"options": {"k": 1}}, None)
    check_settings(Echo, {}, None)  # none to call: nothing to check
