"""The viewer's frames are made from each step's own messages, whatever order they arrive in.

A distributed run's recorder hears each process on its own path: with a delayed
pinning link the leader's state of step k came after the clock of k + 1 (the
leader is not waited for), and in the peer mesh the leader's state of step 0
came before the clock of step 0 and controls after the next clock (issue 28,
item 4). The messages here are those `cosim reference` makes, fed in the order
the reference writes them and in those orders of arrival: the frames must be the same.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from orchestrator.bus.topics import parse_topic
from orchestrator.run.reference import run_reference
from orchestrator.scenario import Scenario, load
from orchestrator.trace.viewer import SCENE, TRANSFORMS, ViewerChannels, frame_window

Message = tuple[str, dict]
GREY = {"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.6}


def reference_messages(scenario: Scenario) -> list[Message]:
    """Every message of a reference run, in the order it writes them."""
    made: list[Message] = []
    run_reference(scenario, None, "default", tap=lambda topic, message: made.append((topic, message)))
    return made


def frames(scenario: Scenario, messages: list[Message]) -> list[tuple[str, dict, int]]:
    """The scene and frame messages a ViewerChannels makes of ``messages``, end included."""
    viewer = ViewerChannels(scenario, "default")
    step_ns = round(scenario.h * 1e9)
    out = []
    for topic, message in messages:
        out += viewer.on_message(topic, message, message.get("step", 0) * step_ns)
    out += viewer.flush()
    return [item for item in out if item[0] in (SCENE, TRANSFORMS)]


def kind(item: Message) -> str | None:
    ref = parse_topic(item[0])
    return None if ref is None else ref.kind


def step_of(item: Message) -> int:
    return item[1]["step"]


def later(messages: list[Message], which: str, steps: int) -> list[Message]:
    """``which`` messages of step k moved to just after the clock of step k + ``steps``."""
    held: dict[int, list[Message]] = {}
    out: list[Message] = []
    for item in messages:
        if kind(item) == which:
            held.setdefault(step_of(item) + steps, []).append(item)
            continue
        out.append(item)
        if kind(item) == "clock":
            out += held.pop(step_of(item), [])
    return out + [item for _k, items in sorted(held.items()) for item in items]


def leader_before_its_clock(messages: list[Message]) -> list[Message]:
    """The leader's state of step k just before the clock of step k."""
    leaders = {step_of(item): item for item in messages if kind(item) == "leader_state"}
    out: list[Message] = []
    for item in messages:
        if kind(item) == "clock" and step_of(item) in leaders:
            out.append(leaders[step_of(item)])
        if kind(item) != "leader_state":
            out.append(item)
    return out


def shuffled_nearby(messages: list[Message], seed: int, span: int = 60) -> list[Message]:
    """Every message of the clock and the plants in its place, the others moved up to
    ``span`` places later at random: paths of their own."""
    rng = random.Random(seed)
    keyed = [(i + (rng.uniform(0, span) if kind(item) not in ("clock", "plant_state") else 0), i, item)
             for i, item in enumerate(messages)]
    return [item for _at, _i, item in sorted(keyed, key=lambda entry: entry[:2])]


@pytest.fixture(scope="module")
def delayed(fmus: Path) -> tuple[Scenario, list[Message]]:
    scenario = load("default", ["links.default.delay=25"], duration=0.3, loss=0.2)
    return scenario, reference_messages(scenario)


def test_reference_order_draws_every_arm_and_every_fate(delayed: tuple[Scenario, list[Message]]) -> None:
    scenario, messages = delayed
    made = frames(scenario, messages)
    assert len(made) == 2 * 15  # 0.3 s at 50 Hz: steps 0, 20, ..., 280; a scene and frames each
    for name, message, _ns in made:
        if name == TRANSFORMS:
            assert [tf["child_frame_id"] for tf in message["transforms"]] == [
                "leader", "arm_1", "arm_2", "arm_3", "arm_4", "arm_5"]
        else:  # every control of the step was in: no link is grey
            graph = next(e for e in message["entities"] if e["id"] == "graph")
            assert GREY not in [arrow["color"] for arrow in graph["arrows"]]


@pytest.mark.parametrize("arrival", [
    "leader after the clock of k + 20",  # the delayed pinning link: 16 of 1000 frames were wrong
    "leader before its clock, controls after the next clock",  # the mesh: step 0 had no leader
    "shuffled 1", "shuffled 2", "shuffled 3",
])
def test_frames_do_not_depend_on_the_order_messages_arrive_in(
        delayed: tuple[Scenario, list[Message]], arrival: str) -> None:
    scenario, messages = delayed
    if arrival.startswith("leader after"):
        arrived = later(messages, "leader_state", 20)
    elif arrival.startswith("leader before"):
        arrived = later(leader_before_its_clock(messages), "agent_control", 1)
    else:
        arrived = shuffled_nearby(messages, int(arrival.split()[1]))
    assert sorted(map(id, arrived)) == sorted(map(id, messages))  # the same messages, reordered
    assert arrived != messages
    assert frames(scenario, arrived) == frames(scenario, messages)


def test_a_lost_agent_holds_no_frame_back(delayed: tuple[Scenario, list[Message]]) -> None:
    """Once the orchestrator declares an agent lost, frames are made without its controls (its
    links grey) as the run goes, not all at the end."""
    scenario, messages = delayed
    gone = [item for item in messages if not (kind(item) == "agent_control" and item[0].endswith("/2/control")
                                              and step_of(item) >= 100)]
    at = next(i for i, item in enumerate(gone) if kind(item) == "clock" and step_of(item) == 101)
    lost = ("cosim/default/events/orchestrator",
            {"t": 0.1, "step": 100, "level": "error", "source": "orchestrator", "kind": "agent_lost",
             "message": "agent 2 lost: no control", "agent": 2, "policy": "zero"})
    gone.insert(at, lost)
    viewer = ViewerChannels(scenario, "default")
    made_during = [name for topic, message in gone
                   for name, _m, _ns in viewer.on_message(topic, message, message["step"] * 1_000_000)
                   if name == SCENE]
    assert len(made_during) == 15  # every scene made as the run went, the last at its last control
    assert viewer.flush() == []
    scenes = [message for name, message, _ns in frames(scenario, gone) if name == SCENE]
    graph = [next(e for e in scene["entities"] if e["id"] == "graph") for scene in scenes]
    into_2 = [k for k, (j, i, _w) in enumerate(scenario.graph.edges) if i == 2]
    assert all(g["arrows"][k]["color"] == GREY for g in graph[5:] for k in into_2)  # steps 100 on
    assert not any(g["arrows"][k]["color"] == GREY for g in graph[:5] for k in into_2)


def test_a_message_that_never_comes_holds_its_frame_back_only_so_long(
        delayed: tuple[Scenario, list[Message]]) -> None:
    """A state missing for good (a recording that is not complete): the frame is made once the
    clock is the links' longest delay plus FRAME_WAIT_STEPS past it, the arm where it was."""
    scenario = load("default", ["links.default.delay=25"], duration=3.0)
    window = frame_window(scenario)
    assert window == 25 + 2000
    viewer = ViewerChannels(scenario, "default")
    state = {"t": 0.0, "q": 0.1, "qd": 0.0}
    made: list[tuple[str, dict, int]] = []
    for k in range(0, scenario.steps, 20):  # a clock and every state and control, but the leader's
        made += viewer.on_message("cosim/default/clock", {"step": k, "t": 0.0}, k)
        for i in scenario.followers:
            made += viewer.on_message(f"cosim/default/plant/{i}/state", {**state, "step": k}, k)
            made += viewer.on_message(f"cosim/default/agent/{i}/control",
                                      {"step": k, "t": 0.0, "u": 0.0, "links": []}, k)
        if k <= window:
            assert made == [], k
    first = made[1][1]
    assert made[0][2] == 0 and {e["id"] for e in first["entities"]} == {
        "arm_1", "arm_2", "arm_3", "arm_4", "arm_5", "graph"}
