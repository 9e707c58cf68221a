"""das-lewis-age against das-lewis in real reference runs (docs/PROTOCOL.md §C2, issue targets)."""

from __future__ import annotations

from pathlib import Path

from tests.helpers.cosim import cosim, plant_states, summary


def test_on_lossless_default_it_equals_das_lewis_within_1e_9_rad(tmp_path: Path, fmus: Path) -> None:
    for protocol in ("das-lewis", "das-lewis-age"):
        cosim("reference", "default", "--duration", "10", "--set", f"control.protocol={protocol}",
              "--out", str(tmp_path / protocol))
    a, b = (plant_states(tmp_path / p / "trace.mcap") for p in ("das-lewis", "das-lewis-age"))
    assert a.keys() == b.keys() and len(a) == 5 * 10_000
    worst = max(max(abs(a[key][0] - b[key][0]), abs(a[key][1] - b[key][1])) for key in a)
    assert worst <= 1e-9  # measured: 0.0, the same bits


def test_it_holds_25_steps_of_constant_delay_where_das_lewis_does_not(tmp_path: Path, fmus: Path) -> None:
    results = {}
    for protocol in ("das-lewis", "das-lewis-age"):
        cosim("reference", "default", "--set", "links.default.delay=25", "--set",
              f"control.protocol={protocol}", "--out", str(tmp_path / protocol))
        results[protocol] = summary(tmp_path / protocol)["last_5s"]["max_abs_q_error"]
    assert results["das-lewis-age"] < 0.05  # the target, over the last 5 s of 20
    assert results["das-lewis"] > 0.05  # today's protocol misses it at this delay
