"""The truth bundle on the bus leaves the trace as it was with one truth message per plant."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.bus.truths import PER_PLANT_ENV
from orchestrator.trace.reader import TraceContents, iter_messages
from tests.helpers.cosim import cosim, summary


def test_bundled_and_per_plant_truths_give_the_same_trace(
        tmp_path: Path, fmus: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    args = ("run", "default", "--duration", "0.3", "--seed", "4", "--loss", "0.2")
    bundled = cosim(*args, "--out", str(tmp_path / "bundled"))
    monkeypatch.setenv(PER_PLANT_ENV, "1")
    per_plant = cosim(*args, "--out", str(tmp_path / "per-plant"))
    steps, followers = 300, 5
    recordings = [summary(tmp_path / name)["recording"] for name in ("bundled", "per-plant")]
    assert [r["complete"] for r in recordings] == [True, True]
    # on the bus, one bundle per step instead of one message per plant
    assert recordings[1]["published"] - recordings[0]["published"] == steps * (followers - 1)
    assert "messages published on the bus (complete)" in bundled.stdout + per_plant.stdout
    topics = {topic.split("/", 2)[2] for topic, _ in
              iter_messages(tmp_path / "bundled" / "trace.mcap", TraceContents())}
    assert {f"plant/{i}/truth" for i in range(1, followers + 1)} <= topics
    assert "plant/truths" not in topics
    diff = cosim("diff", str(tmp_path / "per-plant" / "trace.mcap"),
                 str(tmp_path / "bundled" / "trace.mcap"))
    frames = 2 * 15  # viz/scene and viz/tf at the default 50 Hz of simulated time, over 0.3 s
    assert f"compared {steps * 22 + frames} messages by topic and step\nidentical" in diff.stdout
