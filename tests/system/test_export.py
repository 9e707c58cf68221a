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
