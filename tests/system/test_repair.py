"""cosim repair: a trace cut short becomes a valid, indexed MCAP with what it held."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

from orchestrator.cli import main
from orchestrator.trace.reader import TraceContents, iter_records
from tests.helpers.cosim import truncate


def test_repair_truncated(reference: Path, tmp_path: Path) -> None:
    cut = truncate(reference, tmp_path / "cut.mcap")
    contents = TraceContents()
    recovered = sum(1 for _ in iter_records(cut, contents))
    assert contents.truncated and recovered > 0
    fixed = tmp_path / "fixed.mcap"
    assert main(["repair", str(cut), "--out", str(fixed)]) == 0
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == recovered
        assert {m.name for m in reader.iter_metadata()} >= {"run", "scenario", "graph"}
    again = TraceContents()
    assert sum(1 for _ in iter_records(fixed, again)) == recovered and not again.truncated


def test_repair_refuses_overwrite(reference: Path, tmp_path: Path) -> None:
    assert main(["repair", str(reference), "--out", str(reference)]) == 2
