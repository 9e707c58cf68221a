"""`cosim reference` end to end: synchronisation, the trace contract, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from orchestrator.bus.topics import is_viewer_topic, topic_kind
from orchestrator.cli import main
from orchestrator.trace.contract import SCHEMAS
from orchestrator.trace.metrics import trace_metrics

FOLLOWERS = 5
# per step: clock, leader state, and per follower plant state, plant truth, agent state, control
TOPICS_PER_STEP = 2 + 4 * FOLLOWERS


def _reference(out: Path, duration: float, *extra: str) -> Path:
    code = main(["reference", "default", "--duration", str(duration), "--out", str(out),
                 "--force", *extra])
    assert code == 0
    return out / "trace.mcap"


@pytest.fixture(scope="module")
def trace_5s(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    return _reference(tmp_path_factory.mktemp("ref5"), 5.0)


def test_synchronises(trace_5s: Path) -> None:
    # Measured (2026-12-13): over t ∈ [4, 5] s, max|q_i − q_0| = 5.07e-4 rad and
    # max|q̇_i − q̇_0| = 2.2e-4 rad/s; the initial disagreement is up to 0.8 rad.
    metrics, contents = trace_metrics(trace_5s, t_from=4.0)
    assert not contents.truncated
    late = metrics["last_5s"]
    assert late["max_abs_q_error"] < 2e-3
    assert late["max_abs_qd_error"] < 1e-3
    whole, _ = trace_metrics(trace_5s)
    assert whole["last_5s"]["max_abs_q_error"] > 0.5  # the 5 s window holds the transient
    summary = json.loads((trace_5s.parent / "summary.json").read_text())
    assert summary["steps"] == 5000 and summary["error"] is None


def test_trace_round_trips_through_the_mcap_reader(trace_5s: Path) -> None:
    counts: dict[str, int] = {}
    validators = {kind: jsonschema.Draft202012Validator(schema)
                  for kind, (_name, schema) in SCHEMAS.items()}
    with open(trace_5s, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message in reader.iter_messages():
            if is_viewer_topic(channel.topic):
                continue  # Foxglove's schemas: tests/system/test_foxglove.py
            kind = topic_kind(channel.topic)
            assert kind is not None, channel.topic
            assert channel.message_encoding == "json"
            assert schema is not None and schema.encoding == "jsonschema"
            assert json.loads(schema.data) == SCHEMAS[kind][1]
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if kind == "event":
                continue
            data = json.loads(message.data)
            required = SCHEMAS[kind][1]["required"]
            assert all(key in data for key in required), (channel.topic, data)
            assert message.log_time == data["step"] * 1_000_000  # 1 ms steps, in ns
            if data["step"] % 250 == 0:  # full JSON-schema check on a sample
                validators[kind].validate(data)
        metadata = {record.name for record in reader.iter_metadata()}
    # beside them 250 scenes and 250 sets of frames (5 s at 50 Hz), and the log's start and end
    assert sum(counts.values()) == summary.statistics.message_count - 502 == 5000 * TOPICS_PER_STEP
    assert len(counts) == TOPICS_PER_STEP
    assert set(counts.values()) == {5000}
    assert {"run", "scenario", "graph", "gains", "seeds", "versions"} <= metadata


def _payloads(trace: Path) -> list[tuple[str, bytes]]:
    with open(trace, "rb") as stream:
        return [(channel.topic, message.data)
                for _schema, channel, message in make_reader(stream).iter_messages()]


def test_same_seed_same_bytes(tmp_path: Path, fmus: Path) -> None:
    first = _payloads(_reference(tmp_path / "a", 1.0, "--seed", "3"))
    second = _payloads(_reference(tmp_path / "b", 1.0, "--seed", "3"))
    # and 50 scenes and frames and the log's start and end lines, the viewer's too
    assert len(first) == 1000 * TOPICS_PER_STEP + 102
    assert first == second
    other = _payloads(_reference(tmp_path / "c", 1.0, "--seed", "4"))
    assert other != first  # the seed does reach the NN input layers


def test_plot_draws_the_five_figures(trace_5s: Path, tmp_path: Path) -> None:
    from orchestrator.trace.figures import plot_trace

    paths = plot_trace(trace_5s, tmp_path / "figs")
    assert [p.name for p in paths] == [
        "fig2_states.png", "fig3_errors.png", "fig4_f_vs_fhat.png", "fig5_weights.png",
        "fig6_phase.png",
    ]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_rejects_what_is_not_a_trace(tmp_path: Path) -> None:
    from orchestrator.errors import UsageError
    from orchestrator.trace.figures import plot_trace
    from orchestrator.trace.writer import TraceWriter

    text = tmp_path / "notes.mcap"
    text.write_text("hello\n")
    with pytest.raises(UsageError, match="not an MCAP trace"):
        plot_trace(text, tmp_path / "out")
    empty = tmp_path / "empty.mcap"
    TraceWriter(empty).finish()
    with pytest.raises(UsageError, match="holds no messages"):
        plot_trace(empty, tmp_path / "out")
    assert main(["plot", str(empty), "--out", str(tmp_path / "out")]) == 2
