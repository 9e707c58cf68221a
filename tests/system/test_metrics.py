"""trace_metrics keeps only the last seconds of per-step series, and that changes nothing.

The sync metrics are over the last 5 s of what a trace holds, which a single
pass cannot know until the end; `trace_metrics` drops per-step data older than
5.5 s behind the newest control as it goes (bounded memory for long traces).
These tests check the result is bit-identical to keeping everything.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import orchestrator.trace.metrics as metrics
from tests.helpers.cosim import make_trace


@pytest.fixture(scope="module")
def lossy_reference(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    # 9 s: the series are pruned three times before the end
    return make_trace(tmp_path_factory.mktemp("ref9"), "reference", "--duration", "9",
                      "--set", "links.default.p=0.1")


@pytest.mark.parametrize("window", [(None, None), (0.5, 7.3), (2.0, None)])
def test_pruned_metrics_equal_unpruned(lossy_reference: Path, monkeypatch: pytest.MonkeyPatch,
                                       window: tuple[float | None, float | None]) -> None:
    pruned, _ = metrics.trace_metrics(lossy_reference, *window)
    with monkeypatch.context() as patch:
        patch.setattr(metrics, "FORGET_MARGIN_S", 1e9)  # keep everything
        whole, _ = metrics.trace_metrics(lossy_reference, *window)
    assert pruned == whole
    assert pruned["steps"] > 0 and pruned["last_5s"]["rms_q_error"] is not None


def test_pruning_happens(lossy_reference: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Not a vacuous equality: the series really are cut to the window plus margin."""
    kept: list[int] = []
    forget = metrics._Series.forget_before

    def spy(self: metrics._Series, step: int) -> None:
        forget(self, step)
        kept.append(max(len(by_step) for by_step in self.plant.values()))

    monkeypatch.setattr(metrics._Series, "forget_before", spy)
    metrics.trace_metrics(lossy_reference)
    assert len(kept) >= 3
    assert max(kept) <= (metrics.WINDOW_S + metrics.FORGET_MARGIN_S + 1.5) / 1e-3
