"""cosim filter: a cut of a trace by topic and simulated time, a valid indexed MCAP with the
metadata kept (issue 15, item 14). Read back here with mcap's own indexed reader; the
independent validators (pymcap-cli, @mcap/core) check it in test_trace_validity.py."""

from __future__ import annotations

import fnmatch
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from orchestrator.cli import main


def all_messages(trace: Path) -> list[tuple[str, int, dict]]:
    """(topic, log time, message) of every message, through the file's index."""
    with open(trace, "rb") as f:
        return [(channel.topic, message.log_time, json.loads(message.data))
                for _s, channel, message in make_reader(f).iter_messages(log_time_order=False)]


def metadata(trace: Path) -> dict[str, dict[str, str]]:
    with open(trace, "rb") as f:
        return {m.name: m.metadata for m in make_reader(f).iter_metadata()}


def test_cut_by_topic_and_time(distributed: Path, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mcap"
    assert main(["filter", str(distributed), "--topic", "agent/*/control", "--from", "0.25",
                 "--to", "0.5", "--out", str(cut)]) == 0
    expected = [(topic, log_time, m) for topic, log_time, m in all_messages(distributed)
                if fnmatch.fnmatchcase(topic, "cosim/default/agent/*/control")
                and 0.25 <= m["t"] <= 0.5]
    got = all_messages(cut)
    assert len(expected) > 1000 and got == expected
    with open(cut, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == len(expected)
    assert len(summary.chunk_indexes) >= 1 and {c.topic for c in summary.channels.values()} == {
        f"cosim/default/agent/{i}/control" for i in range(1, 6)}
    source, kept = metadata(distributed), metadata(cut)
    assert {k: v for k, v in kept.items() if k != "cut"} == source
    assert json.loads(kept["cut"]["json"]) == {
        "source": str(distributed), "topic": "agent/*/control", "from_s": 0.25, "to_s": 0.5,
        "messages": len(expected)}
    assert f"{len(expected)} of " in capsys.readouterr().out


def test_a_time_cut_keeps_the_viewer_s_messages_of_its_window(distributed: Path, tmp_path: Path) -> None:
    """Foxglove's messages (viz/scene, viz/tf, viz/log) carry no `t`: they are selected on their
    log time, which is simulated time; a cut once had no 3D scene and an empty Log panel."""
    cut = tmp_path / "cut.mcap"
    assert main(["filter", str(distributed), "--to", "0.6", "--out", str(cut)]) == 0
    expected = [(topic, log_time, m) for topic, log_time, m in all_messages(distributed)
                if "/viz/" in topic and log_time <= 600_000_000]
    got = [item for item in all_messages(cut) if "/viz/" in item[0]]
    assert {topic for topic, _, _ in got} == {f"cosim/default/viz/{n}" for n in ("scene", "tf", "log")}
    assert got == expected and any(m.get("message", "").startswith("start: run") for _, _, m in got)


def test_cut_keeps_everything_without_a_selection(reference: Path, tmp_path: Path) -> None:
    cut = tmp_path / "all.mcap"
    assert main(["filter", str(reference), "--out", str(cut)]) == 0
    assert all_messages(cut) == all_messages(reference)


@pytest.mark.parametrize("selection", [["--from", "0.5", "--to", "0.2"], ["--from", "50"],
                                       ["--topic", "no/such/*"]])
def test_empty_selection_is_refused(reference: Path, tmp_path: Path, selection: list[str],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mcap"
    assert main(["filter", str(reference), *selection, "--out", str(cut)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not cut.exists() and not list(tmp_path.iterdir())


def test_out_is_checked(reference: Path, tmp_path: Path) -> None:
    assert main(["filter", str(reference), "--out", str(reference)]) == 2
    (tmp_path / "taken.mcap").write_bytes(b"x")
    assert main(["filter", str(reference), "--out", str(tmp_path / "taken.mcap")]) == 2
    assert (tmp_path / "taken.mcap").read_bytes() == b"x"


def test_inspect_of_a_cut_reports_its_own_span(reference: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """A cut without the leader's and agents' states has no steps to count: its span and rates
    come from its messages' own times (they read 0 s and no rate before)."""
    cut = tmp_path / "plants.mcap"
    assert main(["filter", str(reference), "--topic", "plant/*", "--from", "0.1", "--to", "0.2",
                 "--out", str(cut)]) == 0
    capsys.readouterr()
    assert main(["inspect", str(cut), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["selection"]["span_s"] == pytest.approx(0.101)  # steps 100..200 of 1 ms
    rates = {t["topic"]: t["rate_per_s"] for t in report["topics"]}
    assert rates["cosim/default/plant/1/state"] == pytest.approx(101 / 0.101)


def test_inspect_of_a_cut_without_states_shows_no_metric_and_the_cut(
        distributed: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 24 item 2. Before: "0 steps: max|q_i-q_0| 0.000e+00 ... max|W| 0.232", in JSON
    max_abs_q_error 0.0 beside rms_q_error null, a window from = to = 0; and the source run's
    recording verdict printed as if it were the cut's."""
    cut = tmp_path / "agents.mcap"
    assert main(["filter", str(distributed), "--topic", "agent/*", "--out", str(cut)]) == 0
    capsys.readouterr()
    assert main(["inspect", str(cut), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    metrics = report["metrics"]
    assert metrics["steps"] == 0 and metrics["window_s"] is None
    assert metrics["window"]["from_s"] is None and metrics["window"]["to_s"] is None
    assert set(metrics["last_5s"].values()) == {None}  # absent, not 0
    assert metrics["whole_run"]["max_abs_W"] > 0  # the controls are there: their own figures stay
    assert main(["inspect", str(cut)]) == 0
    text = capsys.readouterr().out
    assert "max|q_i-q_0|" not in text and "0.000e+00" not in text
    assert "sync metrics: none (no step in the cut" in text
    assert f"cut of {distributed}: topic agent/*, t in [start, end] s" in text
    assert "recording of the source run, before the cut:" in text
    assert "\nrecording:" not in text
