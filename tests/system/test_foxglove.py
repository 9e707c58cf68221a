"""Traces Foxglove understands natively: the viewer's channels checked by Foxglove's own schemas,
one simulated timeline in every mode, and layouts whose every path exists in a real trace."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from orchestrator.cli import main
from orchestrator.errors import EXIT_DIVERGED
from orchestrator.run.reference import run_reference
from orchestrator.scenario import load
from orchestrator.trace.layout import layout_paths, make_layout
from tests.helpers.cosim import REPO

jsonschema = pytest.importorskip("jsonschema")
SCHEMAS_DIR = REPO / "build" / "foxglove-schemas"


@pytest.fixture(scope="module")
def foxglove_schemas() -> dict[str, Any]:
    """Foxglove's published JSON Schemas, by name, from the registry's `@foxglove/schemas` package."""
    node = shutil.which("node")
    if not node or not (SCHEMAS_DIR / "node_modules" / "@foxglove" / "schemas").exists():
        # installed by `make test` (Makefile FOXGLOVE_SCHEMAS); a check never made must not pass
        pytest.fail("Foxglove's schemas are not installed: run `make test`, or `npm install --prefix "
                    "build/foxglove-schemas @foxglove/schemas@2`")
    script = "console.log(JSON.stringify(require('@foxglove/schemas/jsonschema')))"
    dump = subprocess.run([node, "-e", script], cwd=SCHEMAS_DIR, capture_output=True, text=True,
                          check=True)
    return {schema["title"]: schema for schema in json.loads(dump.stdout).values()}


def test_the_trace_carries_foxglove_s_published_schemas(reference: Path,
                                                     foxglove_schemas: dict[str, Any]) -> None:
    """issue 28: the well-known channels carried a stub ("recognised by name", no properties)
    that Foxglove's JSON-Schema decoder refused; now each carries the published schema."""
    bundled = json.loads((REPO / "orchestrator" / "trace" / "foxglove_schemas.json").read_text())
    package = json.loads((SCHEMAS_DIR / "node_modules" / "@foxglove" / "schemas" / "package.json"
                          ).read_text())
    assert bundled["package"] == f"@foxglove/schemas@{package['version']}"
    assert bundled["schemas"] == {name: foxglove_schemas[name] for name in bundled["schemas"]}
    with open(reference, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    carried = {s.name: json.loads(s.data) for s in summary.schemas.values() if s.name.startswith("foxglove.")}
    assert carried == {name: foxglove_schemas[name]
                       for name in ("foxglove.SceneUpdate", "foxglove.FrameTransforms", "foxglove.Log")}


def messages(trace: Path) -> dict[str, list[tuple[str, Any, Any]]]:
    """topic -> [(schema name, decoded message, the MCAP message)] of every message."""
    out: dict[str, list[tuple[str, Any, Any]]] = {}
    with open(trace, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            out.setdefault(channel.topic, []).append((schema.name if schema else "",
                                                      json.loads(message.data), message))
    return out


@pytest.mark.parametrize("kind", ["reference", "distributed"])
def test_viewer_channels_validate_against_foxglove_published_schemas(
        kind: str, request: pytest.FixtureRequest, foxglove_schemas: dict[str, Any]) -> None:
    trace = messages(request.getfixturevalue(kind))
    viewer = {topic: items for topic, items in trace.items() if "/viz/" in topic}
    expected = {"cosim/default/viz/scene": "foxglove.SceneUpdate",
                "cosim/default/viz/tf": "foxglove.FrameTransforms",
                "cosim/default/viz/log": "foxglove.Log"}  # in every mode: start and end at least
    assert {topic: items[0][0] for topic, items in viewer.items()} == expected
    # issue 24 item 12: a clean reference trace had no Log channel at all
    log = [message for _name, message, _ in viewer["cosim/default/viz/log"]]
    # the trace's start line is the last line of the first time: what a viewer shows at the start
    at_start = [m for m in log if m["timestamp"] == log[0]["timestamp"]]
    assert at_start[-1]["message"].startswith(f"start: run default ({kind}), 1000 steps of 0.001 s")
    assert log[-1]["message"] == "end: completed: 1000 of 1000 steps (t = 1 s)"
    assert log[-1]["level"] == 2  # info
    for items in viewer.values():
        for name, message, _ in items:
            jsonschema.validate(message, foxglove_schemas[name])
    # 1 s at the default 50 Hz of simulated time: steps 0, 20, ..., 980
    assert len(viewer["cosim/default/viz/scene"]) == len(viewer["cosim/default/viz/tf"]) == 50


def test_the_arms_move_and_the_links_show_their_fate(distributed: Path) -> None:
    trace = messages(distributed)
    angles = {round(tf["rotation"]["y"], 6) for _, m, _ in trace["cosim/default/viz/tf"]
              for tf in m["transforms"] if tf["child_frame_id"] == "arm_1"}
    assert len(angles) > 10
    scenes = [m for _, m, _ in trace["cosim/default/viz/scene"]]
    entity_ids = {e["id"] for e in scenes[0]["entities"]}
    assert entity_ids == {"leader", "arm_1", "arm_2", "arm_3", "arm_4", "arm_5", "graph"}
    graph = [next(e for e in s["entities"] if e["id"] == "graph") for s in scenes]
    # 7 edges of the graph and the leader's one pinning edge (to 3), drawn thicker and labelled
    assert {len(g["arrows"]) for g in graph} == {8}
    assert [a["shaft_diameter"] for a in graph[0]["arrows"]].count(0.08) == 1
    assert [t["text"] for t in graph[0]["texts"]] == ["pinned b=1"]
    red = {"r": 0.9, "g": 0.15, "b": 0.15, "a": 1.0}  # the trace was made with --loss 0.2
    green = {"r": 0.2, "g": 0.75, "b": 0.3, "a": 1.0}
    colours = [a["color"] for g in graph for a in g["arrows"][:7]]
    assert red in colours and green in colours


def test_every_event_is_in_the_log_panel(distributed: Path) -> None:
    logs = [m for _, m, _ in messages(distributed)["cosim/default/viz/log"]]
    # the orchestrator's start event, then the trace's own start line (the last line at t = 0:
    # what a viewer opening the trace shows), ..., the end event and the trace's last line
    assert logs[0]["message"].startswith("start: ") and logs[0]["name"] == "orchestrator"
    assert logs[1]["message"].startswith("start: run default") and logs[1]["name"] == "trace"
    assert logs[0]["timestamp"] == logs[1]["timestamp"] == {"sec": 0, "nsec": 0}
    assert logs[-2]["message"].startswith("end: run over") and logs[-2]["level"] == 2
    assert logs[-2]["timestamp"] == {"sec": 1, "nsec": 0}  # at the end of the simulated second
    assert logs[-1]["message"].startswith("end: completed") and logs[-1]["name"] == "trace"


def test_log_time_is_simulated_time_and_publish_time_the_arrival(distributed: Path) -> None:
    for topic, items in messages(distributed).items():
        for _, message, record in items:
            if isinstance(message.get("step"), int) and "/viz/" not in topic:
                assert record.log_time == message["step"] * 1_000_000, topic  # 1 ms steps, in ns
                assert record.publish_time > 1_700_000_000 * 10**9, topic  # wall clock of arrival


def test_viewer_rate_is_a_setting(tmp_path: Path, fmus: Path) -> None:
    for rate, scenes in ((10.0, 2), (0.0, 0)):
        scenario = load("default", [f"simulation.viewer_rate={rate}"], duration=0.2)
        out = tmp_path / f"rate{rate:g}"
        out.mkdir()
        run_reference(scenario, out, "default")
        topics = messages(out / "trace.mcap")
        assert len(topics.get("cosim/default/viz/scene", [])) == scenes
        assert len(topics["cosim/default/plant/1/state"]) == 200  # the lockstep's own unchanged


def test_a_negative_viewer_rate_is_refused_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", "default", "--set", "simulation.viewer_rate=-1"]) == 2
    err = capsys.readouterr().err
    assert "simulation.viewer_rate" in err and err.count("\n") == 1


def resolve(message: Any, path: str) -> Any:
    """A Foxglove message path's fields (`a.b[2].c`) in one decoded message; KeyError if absent."""
    value = message
    for part in path.replace("[", ".[").split("."):
        if part.startswith("["):
            value = value[int(part[1:-1])]
        elif part:
            value = value[part]
    return value


def test_every_path_of_a_generated_layout_exists_in_the_trace(distributed: Path, tmp_path: Path) -> None:
    assert main(["layout", str(distributed), "--out", str(tmp_path / "layout.json")]) == 0
    layout = json.loads((tmp_path / "layout.json").read_text())
    assert {"3D!scene", "RosOut!log", "StateTransitions!links", "Plot!fig2q", "Plot!fig6"} <= set(
        layout["configById"])
    trace = messages(distributed)
    paths = layout_paths(layout)
    assert len(paths) >= 60  # default: 48 plot series, 1 x axis, 2 in 3D, the log, 8 links
    for path in paths:
        topic, _, fields = path.partition(".")  # Foxglove's topic: up to the first dot, as written
        assert topic in trace, path
        schema_name, message, _ = trace[topic][0]
        if fields:
            resolve(message, fields)  # the field exists in the messages of that topic
            if schema_name.startswith("cosim."):  # and in the trace's schema of the topic
                assert fields.split(".")[0].split("[")[0] in _schema_properties(distributed, topic)
    # each link-fate row names its link right: links[k].from is the source in the label
    for row in layout["configById"]["StateTransitions!links"]["paths"]:
        topic, _, fields = row["value"].partition(".")
        source = resolve(trace[topic][0][1], fields.removesuffix(".fate") + ".from")
        assert row["label"].split("->")[0] == ("leader" if source == 0 else str(source))


def _schema_properties(trace: Path, topic: str) -> set[str]:
    with open(trace, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    channel = next(c for c in summary.channels.values() if c.topic == topic)
    return set(json.loads(summary.schemas[channel.schema_id].data)["properties"])


def test_shipped_layout_is_the_one_generated_for_default(reference: Path) -> None:
    shipped = json.loads((REPO / "docs" / "foxglove-layout.json").read_text())
    assert shipped == make_layout(reference)


def test_layout_of_a_missing_trace_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["layout", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "l.json")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_the_log_of_a_failed_reference_run_ends_with_its_error(tmp_path: Path) -> None:
    """The outcome, not only the start and end: unstable gains end the run at a NaN."""
    out = tmp_path / "nan"
    assert main(["reference", "default", "--duration", "1", "--set", "control.c=1e7",
                 "--set", "simulation.sampling_check=off", "--out", str(out)]) == EXIT_DIVERGED
    log = [message for _name, message, _ in messages(out / "trace.mcap")["cosim/default/viz/log"]]
    assert log[-1]["level"] == 4 and log[-1]["message"].startswith("end: failed at ")
    assert "reference: " in log[-1]["message"]
