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
