"""cosim diff: identical traces exit 0; a changed gain exits 1 at its first step."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from orchestrator.cli import main
from tests.helpers.cosim import make_trace


def test_identical(reference: Path, tmp_path: Path) -> None:
    again = make_trace(tmp_path / "again", "reference", "--duration", "1")
    assert main(["diff", str(reference), str(again)]) == 0


def test_changed_gain(reference: Path, tmp_path: Path,
                      capsys: pytest.CaptureFixture[str]) -> None:
    other = make_trace(tmp_path / "c101", "reference", "--duration", "1",
                       "--set", "control.c=101")
    capsys.readouterr()
    assert main(["diff", str(reference), str(other), "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    first = result["first_difference"]
    assert first["step"] == 0 and first["topic"].startswith("agent/")
    assert result["max_abs_difference"]["agent_control.u"] > 0


def test_bad_input(tmp_path: Path) -> None:
    assert main(["diff", str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap")]) == 2


def test_configuration_differences_come_first(reference: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 15, item 12: the scenario keys and seeds that differ, from the metadata."""
    other = make_trace(tmp_path / "s7", "reference", "--duration", "0.2", "--seed", "7",
                       "--set", "control.c=101")
    capsys.readouterr()
    assert main(["diff", str(reference), str(other), "--json"]) == 1
    configuration = json.loads(capsys.readouterr().out)["configuration"]
    assert configuration == [
        {"key": "control.c", "a": 100.0, "b": 101.0},
        {"key": "simulation.duration", "a": 1.0, "b": 0.2},
        {"key": "simulation.seed", "a": 1, "b": 7},
        {"key": "seeds.seed", "a": 1, "b": 7},
    ]
    assert main(["diff", str(reference), str(other)]) == 1
    lines = capsys.readouterr().out.splitlines()
    first = lines.index("configured differently (4 scenario keys and seeds, from the metadata):")
    assert lines[first + 1].split() == ["control.c", "A", "100.0", "B", "101.0"]  # a real key stays real
    assert first < next(i for i, line in enumerate(lines) if line.startswith("compared "))
    assert main(["diff", str(reference), str(reference)]) == 0
    assert "configured the same" in capsys.readouterr().out
