"""What a viewer needs, derived from the messages a run already sends: Foxglove's well-known schemas.

Nothing here travels on the bus. The trace writer (and the live view) hand
every message they record to `ViewerChannels`, which answers with messages of
Foxglove's own schemas on the `viz/*` topics (docs/TRACES.md, "Foxglove"):

- `viz/scene` (`foxglove.SceneUpdate`): each arm as a link of length l_i from
  its joint, the leader as a ghost arm in the middle, the arms on a circle;
  the communication graph as arrows between the joints, coloured by the fate
  of that link at that step, the pinning arrows from the leader thicker and
  labelled with their gain b_i.
- `viz/tf` (`foxglove.FrameTransforms`): one frame per arm (`arm_<i>`,
  `leader`), rotated by q about the joint's axis.
- `viz/log` (`foxglove.Log`): the run's start and end with its outcome (in
  every mode, so that the Log panel of a clean run is not empty), every event,
  the traffic the recorder marked foreign and the messages a process rejected.

Scene and frames are decimated to `simulation.viewer_rate` (Hz of simulated
time; 0: none); the log is never decimated. The messages are plain dicts in
the JSON form of Foxglove's schemas (times as {sec, nsec}).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from agents.links import LEADER
from orchestrator.bus.topics import Topics, parse_topic, short_topic
from orchestrator.scenario import Scenario
from plant_fmu.plant import link_length

SCENE, TRANSFORMS, LOG = "scene", "tf", "log"
# viz/<name> -> the well-known Foxglove schema of its messages
FOXGLOVE_SCHEMAS = {SCENE: "foxglove.SceneUpdate", TRANSFORMS: "foxglove.FrameTransforms",
                    LOG: "foxglove.Log"}
WORLD = "world"
FATE_COLOURS = {  # RGBA: what the link did at that step
    "delivered": (0.2, 0.75, 0.3, 1.0),
    "delayed": (1.0, 0.7, 0.1, 1.0),
    "dropped": (0.9, 0.15, 0.15, 1.0),
    None: (0.5, 0.5, 0.5, 0.6),  # no control message of that step from the receiver (lost agent)
}
ARM_COLOUR = (0.25, 0.45, 0.9, 1.0)
GHOST_COLOUR = (0.8, 0.8, 0.8, 0.35)
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}  # foxglove.LogLevel
FOREIGN_LOGGED = 20  # foreign messages logged one by one; after that every 1000th
JOINT_HEIGHT = 1.5  # [m] the joints hang this high above the ground plane
# how far behind the clock, beyond the links' longest delay, a frame still waits for a message
# of its step: a distributed run's recorder hears each process on its own path (frame_window)
FRAME_WAIT_STEPS = 2000


@dataclass(frozen=True)
class Arm:
    frame: str
    pivot: tuple[float, float, float]
    length: float


def arm_frame(node: int) -> str:
    return "leader" if node == LEADER else f"arm_{node}"


def _drawn_length(scenario: Scenario, i: int) -> float:
    """The plant's own link length (an SSP system's too), 1 m for a model that has none."""
    plant = scenario.plant(i)
    length = link_length(plant.fmu, plant.mapping, plant.parameters)
    return length if length is not None and math.isfinite(length) and length > 0 else 1.0


def arm_layout(scenario: Scenario) -> dict[int, Arm]:
    """Joints on a circle wide enough that neighbouring arms never touch; the leader in the middle."""
    lengths = {i: _drawn_length(scenario, i) for i in scenario.followers}
    n = len(lengths)
    longest = max(lengths.values(), default=1.0)
    radius = max(2.5 * longest, 1.3 * longest * n / math.pi)
    arms = {LEADER: Arm(arm_frame(LEADER), (0.0, 0.0, JOINT_HEIGHT), sum(lengths.values()) / max(n, 1))}
    for i, length in lengths.items():
        phi = 2 * math.pi * (i - 1) / n
        arms[i] = Arm(arm_frame(i), (radius * math.cos(phi), radius * math.sin(phi), JOINT_HEIGHT), length)
    return arms


def stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def colour(rgba: tuple[float, float, float, float]) -> dict[str, float]:
    return dict(zip("rgba", rgba, strict=True))


def point(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": x, "y": y, "z": z}


def about_axis(axis: tuple[float, float, float], angle: float) -> dict[str, float]:
    """The unit quaternion of a rotation by ``angle`` about a unit ``axis``."""
    s = math.sin(angle / 2)
    return {"x": axis[0] * s, "y": axis[1] * s, "z": axis[2] * s, "w": math.cos(angle / 2)}


def pose(position: dict[str, float], orientation: dict[str, float] | None = None) -> dict[str, Any]:
    return {"position": position, "orientation": orientation or about_axis((0.0, 0.0, 1.0), 0.0)}


def arm_transform(arm: Arm, q: float, ns: int) -> dict[str, Any]:
    """The arm's frame at its joint, turned by q: q = 0 hangs straight down (the FMU's m g l sin q)."""
    return {"timestamp": stamp(ns), "parent_frame_id": WORLD, "child_frame_id": arm.frame,
            "translation": point(*arm.pivot), "rotation": about_axis((0.0, 1.0, 0.0), -q)}


def arm_entity(arm: Arm, label: str, rgba: tuple[float, float, float, float], ns: int) -> dict[str, Any]:
    """The link from the joint to the tip, in the arm's own frame (the transform moves it)."""
    tip = point(0.0, 0.0, -arm.length)
    return entity(arm.frame, arm.frame, ns,
                  lines=[line([point(0.0, 0.0, 0.0), tip], rgba, 0.07)],
                  spheres=[{"pose": pose(tip), "size": point(0.16, 0.16, 0.16), "color": colour(rgba)},
                           {"pose": pose(point(0.0, 0.0, 0.0)), "size": point(0.08, 0.08, 0.08),
                            "color": colour(rgba)}],
                  texts=[text(point(0.0, 0.0, 0.25), label, rgba)])


def entity(entity_id: str, frame: str, ns: int, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """A foxglove.SceneEntity; every primitive list it does not name is empty."""
    kinds = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")
    return {"timestamp": stamp(ns), "frame_id": frame, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [],
            **{kind: primitives.get(kind, []) for kind in kinds}}


def line(points: list[dict[str, float]], rgba: tuple[float, float, float, float],
         thickness: float) -> dict[str, Any]:
    return {"type": 0, "pose": pose(point(0.0, 0.0, 0.0)), "thickness": thickness,
            "scale_invariant": False, "points": points, "color": colour(rgba), "colors": [],
            "indices": []}


def text(position: dict[str, float], words: str, rgba: tuple[float, float, float, float]) -> dict[str, Any]:
    return {"pose": pose(position), "billboard": True, "font_size": 14.0, "scale_invariant": True,
            "color": colour((rgba[0], rgba[1], rgba[2], 1.0)), "text": words}


def link_arrow(source: Arm, target: Arm, fate: str | None, pinning: bool) -> dict[str, Any]:
    """An arrow from joint to joint, set off to its left so that j->i and i->j both show."""
    (x0, y0, z0), (x1, y1, _) = source.pivot, target.pivot
    dx, dy = x1 - x0, y1 - y0
    length = math.hypot(dx, dy) or 1.0
    offset = 0.0 if pinning else 0.08
    start = point(x0 - dy / length * offset, y0 + dx / length * offset, z0)
    return {"pose": pose(start, about_axis((0.0, 0.0, 1.0), math.atan2(dy, dx))),
            "shaft_length": max(length - 0.35, 0.05), "shaft_diameter": 0.08 if pinning else 0.04,
            "head_length": 0.25, "head_diameter": 0.18 if pinning else 0.12,
            "color": colour(FATE_COLOURS.get(fate, FATE_COLOURS[None]))}


def log_message(ns: int, level: str, name: str, message: str) -> dict[str, Any]:
    return {"timestamp": stamp(ns), "level": LOG_LEVELS.get(level, 0), "message": message,
            "name": name, "file": "", "line": 0}


def event_log(event: dict[str, Any], ns: int) -> dict[str, Any]:
    """An event of the run as the Log panel shows it: the kind first, then the event's own words."""
    step = event.get("step")
    where = f" (step {step})" if isinstance(step, int) else ""
    return log_message(ns, str(event.get("level", "")), str(event.get("source", "")),
                       f"{event.get('kind', '')}: {event.get('message', '')}{where}")


def link_fates(links: Any) -> dict[int, str]:
    """source -> fate of a control message's `links`; whatever is malformed is left out (the
    recorder hands over what the key's owner sent, and checks nothing else)."""
    if not isinstance(links, list):
        return {}
    return {link["from"]: link["fate"] for link in links
            if isinstance(link, dict) and isinstance(link.get("from"), int)
            and link.get("fate") in FATE_COLOURS}


def viewer_every(scenario: Scenario) -> int:
    """Steps between two scenes at `simulation.viewer_rate` Hz; 0: no scenes."""
    rate = scenario.simulation.viewer_rate
    if rate <= 0:
        return 0
    return max(1, round(1.0 / (rate * scenario.h)))


@dataclass
class StepInputs:
    """What the frame of one step is made of: that step's messages, whatever order they came in."""

    ns: int  # the step's simulated time, the frame's log time and stamp
    q: dict[int, float] = field(default_factory=dict)  # node (0: the leader) -> q at this step
    fates: dict[int, dict[int, str]] = field(default_factory=dict)  # receiver -> source -> fate

    def complete(self, nodes: set[int], controls: set[int]) -> bool:
        return self.q.keys() >= nodes and self.fates.keys() >= controls


def frame_window(scenario: Scenario) -> int:
    """Steps a frame waits for its last message once the clock has moved past it.

    The lockstep waits for every control of step k before the clock of k + 1,
    but the leader is not waited for: its state of step k is needed only by the
    pinned agents, d + jitter steps later (d the pinning link's delay), so it
    may come that much after the clock; and the recorder hears each process on
    its own path. A message that has not come by then never will (a lost
    process, a recording that is not complete): the frame is made without it.
    """
    longest = max((spec.delay + spec.jitter for spec in scenario.links.values()), default=0)
    return longest + FRAME_WAIT_STEPS


class ViewerChannels:
    """Fed every recorded message; answers with the viewer's messages ``(name, message, ns)``.

    The scene and frames of step k are made from step k's messages alone, by
    step and not in the order they arrived (a distributed run's recorder hears
    each process on its own path, so the leader's state of step k may come
    after the clock of k + 1, or before the clock of k): its plant states, the
    leader's state and the link fates of its controls. A frame is made once all
    of them are in (an agent the orchestrator declared lost is not waited for),
    in step order, or once the clock is `frame_window` steps past it, or at the
    end; an arm whose state of step k never came stays where the previous frame
    drew it. So a distributed run draws what `cosim reference` draws.
    """

    def __init__(self, scenario: Scenario, run_id: str) -> None:
        self.topics = Topics(run_id)
        self.every = viewer_every(scenario)
        self.arms = arm_layout(scenario)
        self.pinning = {i: scenario.graph.pinning_gain(i) for i in scenario.followers
                        if scenario.graph.pinning_gain(i)}
        self.edges = [(j, i) for j, i, _w in scenario.graph.edges]
        self.q: dict[int, float] = {}  # node -> q as the last frame made drew it
        self.frames: dict[int, StepInputs] = {}  # step -> its inputs so far, of frames not yet made
        self.made = -1  # the step of the last frame made: anything of it or before comes too late
        self.clock = -1  # the latest clock step seen
        self.window = frame_window(scenario)
        self.nodes = set(self.arms)
        self.controllers = set(scenario.followers)  # those whose controls a frame waits for
        self.foreign = 0
        self.steps, self.h = scenario.steps, scenario.h
        self.last_step = -1  # the latest step of a message seen: how far the run got
        self.end: dict[str, Any] | None = None  # the orchestrator's end event, if seen
        self.first_error: str | None = None  # the first error event, "source: message"
        self.start_line: tuple[str, dict, int] | None = None  # held until the first later time

    def started(self, run: dict[str, Any], ns: int) -> list[tuple[str, dict, int]]:
        """The Log panel's first line: which run, in which mode, for how long. Held, and given
        after the other lines of its time: a viewer that opens a trace at its start shows the
        last line of that time only (Foxglove's seek gives one message per topic), and plays
        from after it."""
        self.start_line = (LOG, log_message(ns, "info", "trace",
                                            f"start: run {run.get('run_id')} ({run.get('mode')}), "
                                            f"{self.steps} steps of {self.h:g} s, "
                                            f"{sum(i != LEADER for i in self.arms)} followers"), ns)
        return []

    def _start_line_before(self, ns: int | None) -> list[tuple[str, dict, int]]:
        """The held start line, once a message of a later time (None: the end) comes."""
        if self.start_line is None or (ns is not None and ns <= self.start_line[2]):
            return []
        line, self.start_line = self.start_line, None
        return [line]

    def ended(self, ns: int) -> list[tuple[str, dict, int]]:
        """The Log panel's last line: how far the run got and how it ended."""
        done = self.last_step + 1
        reached = f"{done} of {self.steps} steps (t = {done * self.h:g} s)"
        if self.first_error is not None:
            level, outcome = "error", f"failed at {reached}: {self.first_error}"
        elif self.end is not None and not self.end.get("ok", False):
            level, outcome = "error", f"aborted at {reached}: {self.end.get('message')}"
        elif done < self.steps:
            level, outcome = "warning", f"stopped at {reached}, before its end"
        else:
            level, outcome = "info", f"completed: {reached}"
        return [*self._start_line_before(None), (LOG, log_message(ns, level, "trace", f"end: {outcome}"), ns)]

    def on_message(self, topic: str, message: dict[str, Any], ns: int) -> list[tuple[str, dict, int]]:
        ref = parse_topic(topic)
        if ref is None:
            return []
        # `_start_line_before`'s first test here: this runs for every message recorded
        out: list[tuple[str, dict, int]] = [] if self.start_line is None else self._start_line_before(ns)
        step = message.get("step")
        if type(step) is not int:  # a bool is no step; decoded JSON has exact ints
            step = None
        if step is not None and ref.kind != "event" and step > self.last_step:
            self.last_step = step
        if ref.kind == "event":
            out.append((LOG, event_log(message, ns), ns))
            if message.get("kind") == "end" and message.get("source") == "orchestrator":
                self.end = message
            elif message.get("level") == "error" and self.first_error is None:
                self.first_error = f"{message.get('source')}: {message.get('message')}"
            if (message.get("kind") == "agent_lost" and message.get("source") == "orchestrator"
                    and isinstance(agent := message.get("agent"), int)):
                self.controllers.discard(agent)  # no frame waits for its controls any more
                out += self._make_ready()
        elif ref.kind == "count" and isinstance(rejected := message.get("rejected"), int) and rejected:
            out.append((LOG, log_message(ns, "warning", str(ref.process),
                                         f"rejected: {rejected} messages it could not use"), ns))
        elif self.every and step is not None:
            ticked = ref.kind == "clock" and step > self.clock
            if ticked:
                self.clock = step
            # a frame step's, not too late, not further ahead of the clock than a frame waits
            kept = (not step % self.every and self.made < step < self.steps
                    and step <= self.clock + self.window
                    and self._note(ref.kind, ref.node, step, message, ns))
            if kept or (ticked and self.frames):
                out += self._make_ready()
        return out

    def _note(self, kind: str, node: int | None, step: int, message: dict[str, Any], ns: int) -> bool:
        """Keep what step ``step``'s frame needs of one message (a frame step's, not too late,
        and not further ahead of the clock than a frame waits: a bogus step holds no memory);
        always kept (True). On the recorder's path: most messages are of no frame step, so the
        caller (`on_message`) makes that test before the call."""
        inputs = self.frames.get(step)
        if inputs is None:
            inputs = self.frames[step] = StepInputs(ns)
        if kind in ("plant_state", "leader_state") and isinstance(message.get("q"), float | int):
            inputs.q[LEADER if node is None else node] = float(message["q"])
        elif kind == "agent_control" and node is not None:
            inputs.fates[node] = link_fates(message.get("links"))
        return True

    def _make_ready(self) -> list[tuple[str, dict, int]]:
        """The frames whose inputs are all in, or that waited long enough, oldest first."""
        out: list[tuple[str, dict, int]] = []
        while self.frames:
            step = min(self.frames)
            inputs = self.frames[step]
            if not (inputs.complete(self.nodes, self.controllers) or self.clock - step > self.window):
                break
            out += self._make(step)
        return out

    def on_foreign(self, topic: str, ns: int) -> list[tuple[str, dict, int]]:
        """A message filed as foreign: rejected traffic, in the log (not every one of a flood)."""
        self.foreign += 1
        if self.foreign > FOREIGN_LOGGED and self.foreign % 1000:
            return []
        return [(LOG, log_message(ns, "warning", "recorder",
                                  f"foreign: a message on {short_topic(topic)} not sent by the key's "
                                  f"owner, recorded apart ({self.foreign} so far)"), ns)]

    def flush(self) -> list[tuple[str, dict, int]]:
        """At the end: the scene and frames of every step still waiting, in step order."""
        out: list[tuple[str, dict, int]] = []
        for step in sorted(self.frames):
            out += self._make(step)
        return out

    def _make(self, step: int) -> list[tuple[str, dict, int]]:
        """The scene and frames of ``step``, from its inputs (and where the last frame left
        an arm whose state of this step never came)."""
        inputs = self.frames.pop(step)
        self.made = step
        self.q.update(inputs.q)
        ns, fates = inputs.ns, inputs.fates
        shown = [i for i in self.arms if i in self.q]
        transforms = {"transforms": [arm_transform(self.arms[i], self.q[i], ns) for i in shown]}
        entities = [arm_entity(self.arms[i], "leader" if i == LEADER else str(i),
                               GHOST_COLOUR if i == LEADER else ARM_COLOUR, ns) for i in shown]
        arrows = [link_arrow(self.arms[j], self.arms[i], fates.get(i, {}).get(j), False)
                  for j, i in self.edges]
        arrows += [link_arrow(self.arms[LEADER], self.arms[i], fates.get(i, {}).get(LEADER), True)
                   for i in self.pinning]
        labels = [text(point(*_midpoint(self.arms[LEADER], self.arms[i])), f"pinned b={b:g}",
                       (1.0, 1.0, 1.0, 1.0)) for i, b in self.pinning.items()]
        entities.append(entity("graph", WORLD, ns, arrows=arrows, texts=labels))
        scene = {"deletions": [], "entities": entities}
        return [(TRANSFORMS, transforms, ns), (SCENE, scene, ns)]


def _midpoint(a: Arm, b: Arm) -> tuple[float, float, float]:
    return ((a.pivot[0] + b.pivot[0]) / 2, (a.pivot[1] + b.pivot[1]) / 2, a.pivot[2] + 0.2)
