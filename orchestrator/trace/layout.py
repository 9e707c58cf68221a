"""`cosim layout`: a Foxglove layout made for one trace's run id, followers and graph.

Plot panels of the chapter's Figs 2-6, the 3D panel of the viewer's scene, the
Log panel and a State Transitions panel of every link's fate, every message
path built from the trace's own metadata (run id, graph, neurons) and, for the
link fates, from the order of `links` in each agent's first control message.
Paths name topics exactly as the trace does, with no leading slash
(`cosim/<run>/plant/1/state.q`): Foxglove reads `/cosim/...` as a topic named
with a slash, which the trace does not have.
docs/TRACES.md, "Foxglove", describes each panel.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from orchestrator.bus.topics import Topics
from orchestrator.trace.reader import TraceContents, iter_messages, read_metadata
from orchestrator.trace.viewer import FATE_COLOURS, JOINT_HEIGHT, LOG, SCENE, TRANSFORMS, WORLD

PLOT_STYLE = {"showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
              "legendDisplay": "floating", "isSynced": True, "xAxisVal": "timestamp"}


def series(topic: str, field: str, label: str | None = None) -> dict[str, Any]:
    """A plot series on the log time, which is simulated time (docs/TRACES.md, "One timeline")."""
    path = {"value": f"{topic}.{field}", "enabled": True, "timestampMethod": "receiveTime"}
    return {**path, "label": label} if label else path


def plot(title: str, paths: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    return {"title": title, "paths": paths, **PLOT_STYLE, **extra}


def first_messages(trace: Path, followers: list[int],
                   topics: Topics) -> tuple[dict[int, list[int]], float]:
    """From the start of the trace: per agent, the sources of `links` in its control messages,
    in their order (from its first one); and how far the farthest joint of the scene is from
    its middle [m] (from the first `viz/tf`; 0 when the trace has no scene)."""
    order: dict[int, list[int]] = {}
    wanted = {topics.agent_control(i): i for i in followers}
    frames, extent = topics.viewer(TRANSFORMS), None
    for topic, message in iter_messages(trace, TraceContents()):
        i = wanted.pop(topic, None)
        if i is not None:
            order[i] = [link.get("from") for link in message.get("links") or []]
        elif topic == frames and extent is None:
            extent = max((math.hypot(t["translation"]["x"], t["translation"]["y"])
                          for t in message.get("transforms") or []), default=0.0)
        if not wanted and extent is not None:
            break
    return order, extent or 0.0


def figure_panels(topics: Topics, followers: list[int], neurons: int) -> dict[str, dict[str, Any]]:
    """The chapter's Figs 2-6 as plot panels, by panel id."""
    plant, agent = topics.plant_state, topics.agent_control

    def every(field: str, topic_of: Any, with_leader: bool = False) -> list[dict[str, Any]]:
        first = [series(topics.leader_state, field, f"{field}_0")] if with_leader else []
        return first + [series(topic_of(i), field, f"{field}_{i}") for i in followers]

    first = followers[0]
    return {
        "Plot!fig2q": plot("Fig 2a: positions q_0, q_i", every("q", plant, True)),
        "Plot!fig2qd": plot("Fig 2b: velocities qd_0, qd_i", every("qd", plant, True)),
        "Plot!fig2u": plot("Fig 2c: inputs u_i", every("u", agent)),
        # not "Fig 3": cosim plot's Fig 3 is q_i - q_0, the disagreement with the leader
        "Plot!fig3": plot("Local disagreements e1_i, e2_i (cosim plot's Fig 3 is q_i - q_0)",
                          every("e1", agent) + every("e2", agent)),
        "Plot!fig4": plot("Fig 4: f_i vs f_hat_i",
                          [s for i in followers for s in (series(topics.plant_truth(i), "f", f"f_{i}"),
                                                           series(agent(i), "f_hat", f"f_hat_{i}"))]),
        "Plot!fig5": plot(f"Fig 5: NN weights W of agent {first}",
                          [series(agent(first), f"W[{n}]", f"W_{n + 1}") for n in range(neurons)]),
        "Plot!fig6": plot(f"Fig 6: phase plane qd vs q (agent {first})",
                          [series(plant(first), "qd", f"qd_{first}")], xAxisVal="custom",
                          xAxisPath={"value": f"{plant(first)}.q", "enabled": True}),
    }


def three_d_panel(topics: Topics, extent: float) -> dict[str, Any]:
    """The team seen from above at an angle, the camera as far as the circle of joints needs
    (``extent`` [m], the farthest joint from the middle) to fill the panel; the arms' frames
    unlabelled (their names are on the arms)."""
    distance = max(3.0, 3.2 * extent + JOINT_HEIGHT) if extent > 0 else 12.0
    return {
        "followTf": WORLD,
        "scene": {"enableStats": False,  # no frame names nor lines between frames: the arms say it
                  "transforms": {"showLabel": False, "axisScale": 0.5, "lineWidth": 0}},
        "cameraState": {"distance": round(distance, 2), "perspective": True, "phi": 50.0,
                        "thetaOffset": 45.0, "target": [0, 0, round(JOINT_HEIGHT * 0.6, 2)],
                        "targetOffset": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": 45.0, "near": 0.01, "far": 5000.0},
        "topics": {topics.viewer(SCENE): {"visible": True}, topics.viewer(TRANSFORMS): {"visible": True}},
        "transforms": {}, "layers": {"grid": {"layerId": "foxglove.Grid", "visible": True,
                                              "frameId": WORLD, "size": 10, "divisions": 10,
                                              # grey: the viewer's default blue is near the arms'
                                              "color": "#808080"}},
    }


def link_fates_panel(topics: Topics, order: dict[int, list[int]]) -> dict[str, Any]:
    """One row per link j->i (0: the leader's pinning), its fate at every step."""
    colours = {fate: "#" + "".join(f"{round(255 * c):02x}" for c in rgba[:3])
               for fate, rgba in FATE_COLOURS.items() if fate is not None}
    paths = []
    for i, sources in sorted(order.items()):
        for index, j in enumerate(sources):
            name = f"leader->{i} (pinning)" if j == 0 else f"{j}->{i}"
            paths.append({"value": f"{topics.agent_control(i)}.links[{index}].fate", "label": name,
                          "timestampMethod": "receiveTime",
                          "customStates": {"type": "discrete", "states": [
                              {"value": fate, "label": fate, "color": c} for fate, c in colours.items()]}})
    return {"title": "Link fates (delivered, delayed, dropped) per step", "paths": paths, "isSynced": True}


def split(direction: str, items: list[Any]) -> Any:
    """Items side by side in equal shares (Foxglove's layout tree is binary)."""
    if len(items) == 1:
        return items[0]
    return {"direction": direction, "first": items[0], "second": split(direction, items[1:]),
            "splitPercentage": 100.0 / len(items)}


def make_layout(trace: Path) -> dict[str, Any]:
    metadata = read_metadata(trace)
    run, graph = metadata.get("run"), metadata.get("graph")
    if not isinstance(run, dict) or not isinstance(graph, dict) or "run_id" not in run:
        raise ValueError(f"{trace}: no run or graph metadata: not a cosim trace")
    topics = Topics(str(run["run_id"]))
    count = graph.get("followers")
    control = (metadata.get("scenario") or {}).get("control") if isinstance(
        metadata.get("scenario"), dict) else None
    neurons = control.get("neurons", 10) if isinstance(control, dict) else 10
    # a damaged or foreign record: one line, not a KeyError (a bool is an int in Python)
    if not isinstance(count, int) or isinstance(count, bool) or not 1 <= count <= 100_000:
        raise ValueError(f"{trace}: its graph metadata has no follower count (followers = "
                         f"{str(count)[:40]!r}): not a layout-ready cosim trace")
    if not isinstance(neurons, int) or isinstance(neurons, bool) or not 0 <= neurons <= 100_000:
        neurons = 10
    followers = list(range(1, count + 1))
    panels = figure_panels(topics, followers, neurons)
    order, extent = first_messages(trace, followers, topics)
    panels["3D!scene"] = three_d_panel(topics, extent)
    panels["RosOut!log"] = {"topicToRender": topics.viewer(LOG), "searchTerms": [],
                            "minLogLevel": 1, "nameFilter": {}}
    panels["StateTransitions!links"] = link_fates_panel(topics, order)
    figures = split("column", [split("row", ["Plot!fig2q", "Plot!fig2qd", "Plot!fig2u"]),
                               split("row", ["Plot!fig3", "Plot!fig4"]),
                               split("row", ["Plot!fig5", "Plot!fig6"])])
    viewer = split("column", ["3D!scene", "StateTransitions!links", "RosOut!log"])
    return {"configById": panels, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1, "messageOrder": "receiveTime"},
            "layout": {"direction": "row", "first": figures, "second": viewer, "splitPercentage": 55}}


def layout_paths(layout: dict[str, Any]) -> list[str]:
    """Every message path and topic a layout names (what a test checks against a trace)."""
    found: list[str] = []
    for config in layout["configById"].values():
        found += [p["value"] for p in config.get("paths", [])]
        if "xAxisPath" in config:
            found.append(config["xAxisPath"]["value"])
        found += list(config.get("topics", {}))
        if "topicToRender" in config:
            found.append(config["topicToRender"])
    return found

