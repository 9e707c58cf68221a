"""A distributed run draws in the viewer what `cosim reference` draws (issue 28, item 4).

The new user's two cases: a delayed link (the leader was drawn at its state of
20 steps earlier in 16 of 1000 frames) and a lossy mesh (the step-0 frame had no
leader, and links were grey where the reference has them green or red). `cosim
diff` compares the viewer's scene and frames too, so "identical" covers them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from orchestrator.trace.rewrite import rewrite
from tests.helpers.cosim import cosim

STEPS_PER_FRAME = 20  # the default viewer_rate, 50 Hz of simulated time, at h = 1 ms
MESSAGES_PER_STEP = 22  # clock, 5 plant states, 5 truths, leader, 5 agent states, 5 controls


@pytest.mark.parametrize("case", [
    ["--duration", "4", "--set", "links.default.delay=25"],
    ["--duration", "2", "--loss", "0.2", "--mesh"],
])
def test_the_viewer_channels_of_a_run_are_the_references(case: list[str], tmp_path: Path,
                                                         fmus: Path) -> None:
    cosim("run", "default", *case, "--out", str(tmp_path / "run"))
    reference = [arg for arg in case if arg != "--mesh"]
    cosim("reference", "default", *reference, "--out", str(tmp_path / "ref"))
    done = cosim("diff", str(tmp_path / "run" / "trace.mcap"), str(tmp_path / "ref" / "trace.mcap"),
                 "--json", check=False)
    result = json.loads(done.stdout)
    assert done.returncode == 0, (result["first_difference"], result["non_numeric_mismatches"])
    steps = 1000 * int(case[1])
    # every message of the lockstep, and the scene and frames of every 20th step
    assert result["messages_compared"] == MESSAGES_PER_STEP * steps + 2 * steps // STEPS_PER_FRAME


def test_diff_names_a_viewer_frame_that_differs(reference: Path, tmp_path: Path) -> None:
    """A trace missing the frames of step 40 (0.04 s) is not identical to one that has them."""
    cut = tmp_path / "cut.mcap"
    rewrite(reference, cut, lambda topic, record: not (topic.endswith("/viz/tf")
                                                        and record.log_time == 40_000_000))
    done = cosim("diff", str(reference), str(cut), "--json", check=False)
    assert done.returncode == 1
    assert json.loads(done.stdout)["first_missing"] == {"step": 40, "topic": "viz/tf", "only_in": "A"}
