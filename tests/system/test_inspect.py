"""cosim inspect: metadata, topics, links, faults; metrics equal summary.json's."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.errors import EXIT_BROKEN_PIPE
from tests.helpers.cosim import truncate

REPO = Path(__file__).resolve().parents[2]


def inspect_json(trace: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict:
    assert main(["inspect", str(trace), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("which", ["reference", "distributed"])
def test_metrics_equal_summary(which: str, request: pytest.FixtureRequest,
                               capsys: pytest.CaptureFixture[str]) -> None:
    trace = request.getfixturevalue(which)
    report = inspect_json(trace, capsys)
    summary = json.loads((trace.parent / "summary.json").read_text())
    for key, value in report["metrics"].items():
        assert summary[key] == value, key
    assert report["links"] == summary["links"]
    assert report["metadata"]["scenario"]["name"] == "default"
    assert {"graph", "seeds", "versions", "participants"} <= set(report["metadata"])
    topics = {t["topic"]: t for t in report["topics"]}
    state = topics["cosim/default/plant/1/state"]
    assert state["schema"] == "cosim.PlantState" and state["messages"] == 1000
    assert state["rate_per_s"] == pytest.approx(1000.0)
    assert report["complete"] and not report["faults"]


def test_narrowing(distributed: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = inspect_json(distributed, capsys, "--topic", "agent/3/*", "--from", "0.5",
                          "--to", "0.7")
    assert {t["topic"] for t in report["topics"]} == {"cosim/default/agent/3/control",
                                                     "cosim/default/agent/3/state"}
    assert all(t["messages"] in (200, 201) for t in report["topics"])
    assert set(report["links"]) == {"0->3", "2->3"}
    assert report["links"]["0->3"]["sent"] in (200, 201)


def test_human_report(reference: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(reference)]) == 0
    text = capsys.readouterr().out
    assert "scenario default" in text and "sync metrics" in text and "cosim.AgentControl" in text


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path / "missing.mcap")]) == 2
    (tmp_path / "x.mcap").write_text("not mcap")
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["inspect", str(tmp_path / "x.mcap")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_truncated_inspect(distributed: Path, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    cut = truncate(distributed, tmp_path / "cut.mcap")
    report = inspect_json(cut, capsys)
    assert report["truncated"] and 0 < report["messages_read"] < 22000
    assert main(["inspect", str(cut)]) == 0
    assert "CUT SHORT" in capsys.readouterr().out


def test_shutil_copy_is_identical(reference: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "copy.mcap"
    shutil.copy(reference, copy)
    assert inspect_json(copy, capsys)["metrics"] == inspect_json(reference, capsys)["metrics"]


@pytest.mark.parametrize("argv", [["inspect", "TRACE"], ["inspect", "TRACE", "--json"],
                                  ["inspect", "--help"]])
def test_closed_pipe_ends_quietly(reference: Path, argv: list[str]) -> None:
    """`cosim inspect TRACE | head`: the reader goes away before cosim has written; no traceback."""
    command = [sys.executable, "-m", "orchestrator.cli", *[str(reference) if a == "TRACE" else a
                                                          for a in argv]]
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the only reader: every write of cosim's now fails with EPIPE
    err = proc.stderr.read().decode()
    # argparse swallows a failed write of --help itself and exits 0; cosim's own output is 141
    expected = (0, EXIT_BROKEN_PIPE) if "--help" in argv else (EXIT_BROKEN_PIPE,)
    assert proc.wait(timeout=120) in expected, err
    assert err == ""  # neither a traceback nor "Exception ignored ... BrokenPipeError"



@pytest.mark.parametrize("selection", [["--topic", "agent/9/*"], ["--from", "10"],
                                       ["--from", "0.5", "--to", "0.2"]])
def test_an_empty_selection_is_refused_alike_by_inspect_and_filter(
        reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], selection: list[str]) -> None:
    """Issue 24 item 11, one rule: a selection that matches nothing is refused in one line,
    exit 2 (exit 4 when the trace has damaged parts: test_damaged_traces.py). Before,
    `inspect --topic 'agent/9/*'` (no such follower) exited 0 with "topics (0)"."""
    for argv in (["inspect", str(reference), *selection],
                 ["filter", str(reference), *selection, "--out", str(tmp_path / "cut.mcap")]):
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        assert captured.out == "" and len(captured.err.strip().splitlines()) == 1, captured
    assert not (tmp_path / "cut.mcap").exists()


def test_one_vocabulary_for_counting_messages(distributed: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 24 item 6 (docs/TRACES.md, "Counting messages"): published, recorded, messages in
    the trace, read and rows are different things, each named alike by every command, and
    they add up as the table there says."""
    recording = json.loads((distributed.parent / "summary.json").read_text())["recording"]
    steps = json.loads((distributed.parent / "summary.json").read_text())["steps"]
    assert recording["published"] == recording["recorded"]
    report = inspect_json(distributed, capsys)
    by_kind: dict[str | None, int] = {}
    for topic in report["topics"]:
        by_kind[topic["kind"]] = by_kind.get(topic["kind"], 0) + topic["messages"]
    in_trace = report["messages_read"]
    assert in_trace == sum(by_kind.values()) + sum(f["messages"] for f in report["foreign"])
    truths, bundles = by_kind["plant_truth"], steps  # one bundle per step on the bus
    viewer = by_kind[None]  # the viz/* topics have no kind of the run's
    assert in_trace == recording["recorded"] + (truths - bundles) + by_kind["count"] + viewer
    assert main(["inspect", str(distributed)]) == 0
    text = capsys.readouterr().out
    assert f"{in_trace} messages in the trace)" in text.splitlines()[0]
    assert (f"recording: {recording['recorded']} of {recording['published']} messages published "
            f"on the bus (complete)") in text
    assert main(["export", str(distributed), "--out", str(tmp_path / "tables")]) == 0
    assert f"{in_trace} messages read, {in_trace - viewer} exported as rows" in capsys.readouterr().out


def test_a_trace_without_cosim_data_gets_no_perfect_score(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 24 item 20: an MCAP file of someone else's data read `max|q_i-q_0| 0.000e+00`
    over 0 steps, a perfect score for no data."""
    from mcap.writer import Writer

    path = tmp_path / "imu.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = writer.register_channel("/imu", "json", 0)
        for i in range(10):
            writer.add_message(channel, i, b'{"a": 1}', i)
        writer.finish()
    report = inspect_json(path, capsys)
    assert set(report["metrics"]["last_5s"].values()) == {None}
    assert set(report["metrics"]["whole_run"].values()) == {None}
    assert main(["inspect", str(path)]) == 0
    text = capsys.readouterr().out
    assert "0.000e+00" not in text and "max|W| 0" not in text
    assert "sync metrics: none (no step in the run" in text
