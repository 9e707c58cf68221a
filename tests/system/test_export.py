"""cosim export: one table per kind, loadable with no arguments."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from orchestrator.cli import main


def test_csv_tables(reference: Path, tmp_path: Path) -> None:
    assert main(["export", str(reference), "--format", "csv", "--out", str(tmp_path)]) == 0
    names = {p.stem for p in tmp_path.glob("*.csv")}
    assert {"plant_state", "plant_truth", "leader_state", "agent_state", "agent_control",
            "clock"} <= names
    with open(tmp_path / "agent_control.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    header = list(rows[0])
    assert header[:2] == ["t", "node"] and "W_10" in header and "link_3_fate" in header
    assert len(rows) == 5000 and all(len(r) == len(header) for r in rows)
    node4 = next(r for r in rows if r["node"] == "4")
    assert node4["link_1_fate"] == "" and node4["link_3_fate"] == "delivered"
    float(node4["u"]), float(node4["W_1"])
    pd = pytest.importorskip("pandas")
    frame = pd.read_csv(tmp_path / "plant_state.csv")
    assert list(frame.columns[:2]) == ["t", "node"] and len(frame) == 5000


def test_parquet(reference: Path, tmp_path: Path) -> None:
    pytest.importorskip("pyarrow")
    pd = pytest.importorskip("pandas")
    assert main(["export", str(reference), "--format", "parquet", "--out", str(tmp_path)]) == 0
    frame = pd.read_parquet(tmp_path / "agent_control.parquet")
    assert frame.columns[0] == "t" and frame["W_1"].dtype.kind == "f" and len(frame) == 5000


def test_export_says_what_it_left_out(distributed: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 24 item 3. Before: "132611 messages into 8 tables" while the tables held 132009
    rows: the viz/* messages were dropped without a word."""
    import re

    from orchestrator.bus.topics import is_viewer_topic
    from orchestrator.trace.reader import TraceContents, iter_records

    viewer = sum(1 for topic, _m in iter_records(distributed, TraceContents()) if is_viewer_topic(topic))
    assert viewer > 0
    assert main(["export", str(distributed), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = 0
    for path in tmp_path.glob("*.csv"):
        with open(path, newline="") as f:
            n = sum(1 for _ in csv.reader(f)) - 1
        assert f"{path} ({n} rows)" in out, out
        rows += n
    read, exported = map(int, re.search(r"^(\d+) messages read, (\d+) exported as rows", out, re.M).groups())
    assert exported == rows and read == rows + viewer, out
    assert f"left out: {viewer} messages on the viewer's viz/* topics" in out, out
