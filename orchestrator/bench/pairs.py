"""Interleaved runs and their medians: on a shared machine only pairs run in turn compare."""

from __future__ import annotations

from typing import Any


def interleaved(runs: dict[str, Any], rounds: int) -> dict[str, list[dict[str, Any]]]:
    """Each named run, in turn, ``rounds`` times (A B A B ...): drifts of a shared machine's
    speed hit every variant alike, and ratios are taken pair by pair."""
    results: dict[str, list[dict[str, Any]]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            results[name].append(run())
    return results


def median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])



def median_cpu(runs: list[dict[str, float | None]]) -> dict[str, float | None]:
    """The CPU per step of the run whose total is the median (the lower of the middle two), so
    that its processes' figures add up to its total."""
    measured = sorted((run for run in runs if run.get("total") is not None), key=lambda r: r["total"])
    if not measured:
        return runs[0] if runs else {}
    return measured[(len(measured) - 1) // 2]
