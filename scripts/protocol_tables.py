"""Tables and figures of docs/RESULTS.md, "Protocols under the same network".

Reads the sweeps of scripts/protocol_study.sh (DIR/NAME/results.csv) and writes, into
docs/figures/, one figure per sweep (protocols_NAME.png: the disagreement of every protocol
against the network condition, log axis, the 0.05 rad line) and a copy of each table
(protocols_NAME_results.csv); prints the Markdown tables of the section (median over the
seeds, with the range when the seeds differ).  ``python scripts/protocol_tables.py runs/protocols``
"""

from __future__ import annotations

import csv
import shutil
import statistics
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

FIGURES = Path(__file__).resolve().parents[1] / "docs" / "figures"
BROKEN = 0.05  # rad: tracking counts as broken above it (docs/RESULTS.md, "Network effects")
CLIP = 10.0  # rad: a bar above it (an arm that ran away) is drawn to it, hatched, its value written
VARIANTS = [("das-lewis", "5000"), ("das-lewis", "0"), ("das-lewis-age", "5000"), ("das-lewis-age", "0"),
            ("ren-beard", "0")]
# sweep -> (the keys that name its condition, how to write a condition)
CONDITIONS = {
    "delay": (["links.default.delay"], lambda v: f"delay {v[0]}"),
    "bursts": (["links.default.p_bad_good"], lambda v: f"bursts of {burst_length(v[0])}, 20 %"),
    "loss": (["links.default.p"], lambda v: f"p = {v[0]}"),
    "jitter": (["links.default.delay"], lambda v: f"delay {v[0]} + jitter 0..10"),
}
TARGET = "bursts_target"  # the bursts target on 5 seeds, NN on
AGE_LIMIT = "age_limit"  # das-lewis-age alone, delay 30..45: one line per delay
COLUMNS = {"disagreement": "max\\|q−q0\\| [rad]", "max_abs_u": "max\\|u\\| [N·m]",
           "nn_error": "rms(f−f̂) [N·m]"}


def burst_length(p_bad_good: str) -> str:
    """The mean length of a bad spell, 1 / p_bad_good steps."""
    steps = round(1 / float(p_bad_good))
    return f"{steps} step{'s' if steps != 1 else ''}"


def label(protocol: str, gain: str) -> str:
    if protocol == "ren-beard":
        return "ren-beard"
    return f"{protocol} NN {'on' if gain != '0' else 'off'}"


def read(path: Path) -> dict[tuple[str, tuple[str, ...]], list[dict[str, str]]]:
    """(variant label, condition values) -> the rows of every seed."""
    return read_as(path, path.parent.name)


def read_as(path: Path, name: str) -> dict[tuple[str, tuple[str, ...]], list[dict[str, str]]]:
    """The rows of a table, its conditions read as those of sweep ``name``."""
    keys = CONDITIONS[name][0]
    rows: dict[tuple[str, tuple[str, ...]], list[dict[str, str]]] = defaultdict(list)
    with open(path, newline="") as stream:
        for row in csv.DictReader(stream):
            variant = label(row["control.protocol"], row.get("control.adaptation_gain", "5000"))
            rows[(variant, tuple(row[k] for k in keys))].append(row)
    return rows


def cell(rows: list[dict[str, str]], column: str) -> str:
    values = [float(r[column]) for r in rows if r[column] not in ("", None)]
    if any(r["outcome"] != "ok" for r in rows):
        return "diverged"
    if not values:
        return "–"
    median = statistics.median(values)
    text = f"{median:.3g}"
    if len(values) > 1 and max(values) - min(values) > 0.05 * abs(median):
        text += f" ({min(values):.3g}–{max(values):.3g})"
    return text


def table(name: str, rows: dict, column: str) -> str:
    conditions = sorted({c for _, c in rows}, key=lambda c: [float(x) for x in c])
    variants = [label(*v) for v in VARIANTS]
    seeds = sorted({r["seed"] for group in rows.values() for r in group})
    lines = [f"{COLUMNS[column]}, `runs/protocols/{name}`, seed{'s' if len(seeds) > 1 else ''} "
             f"{', '.join(seeds)}:", "",
             "| link | " + " | ".join(variants) + " |", "|---" * (len(variants) + 1) + "|"]
    for condition in conditions:
        cells = [cell(rows.get((v, condition), []), column) for v in variants]
        lines.append(f"| {CONDITIONS[name][1](condition)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(name: str, rows: dict, out: Path) -> None:
    conditions = sorted({c for _, c in rows}, key=lambda c: [float(x) for x in c])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    width = 0.8 / len(VARIANTS)
    clipped = False
    for n, variant in enumerate(label(*v) for v in VARIANTS):
        medians = []
        for condition in conditions:
            values = [float(r["disagreement"]) for r in rows.get((variant, condition), [])
                      if r["disagreement"]]
            medians.append(statistics.median(values) if values else float("nan"))
        xs = [i + (n - len(VARIANTS) / 2 + 0.5) * width for i in range(len(conditions))]
        bars = ax.bar(xs, [min(m, CLIP) for m in medians], width, label=variant)
        for x, m, bar in zip(xs, medians, bars, strict=True):
            if m > CLIP:  # grown without bound: drawn to the clip, its value written on it
                clipped = True
                bar.set_hatch("//")
                ax.annotate(f"unstable {m:.0e}", (x, CLIP), ha="center", va="bottom", fontsize=6,
                            rotation=90)
    ax.axhline(BROKEN, color="k", linestyle="--", linewidth=1, label="0.05 rad (broken above)")
    ax.set_xticks(range(len(conditions)), [CONDITIONS[name][1](c) for c in conditions], fontsize=8)
    ax.set_yscale("log")
    if clipped:
        ax.set_ylim(top=CLIP * 30)
    ax.set_ylabel("max_i |q_i − q_0| over t ∈ [15, 20) s [rad]")
    ax.set_title(f"Protocols under the same network: {name} (default, 20 s, median over seeds)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(folder: Path) -> None:
    FIGURES.mkdir(parents=True, exist_ok=True)
    for name in CONDITIONS:
        results = folder / name / "results.csv"
        if not results.is_file():
            print(f"<!-- {name}: no table yet -->\n")
            continue
        rows = read(results)
        shutil.copy(results, FIGURES / f"protocols_{name}_results.csv")
        figure(name, rows, FIGURES / f"protocols_{name}.png")
        for column in COLUMNS:
            print(table(name, rows, column), end="\n\n")
    target = folder / TARGET / "results.csv"
    if target.is_file():
        shutil.copy(target, FIGURES / f"protocols_{TARGET}_results.csv")
        print("| 20-step bursts, 20 % loss, NN on | median max\\|q−q0\\| [rad] | seeds 1..5 |\n|---|---|---|")
        by_protocol: dict[str, list[float]] = defaultdict(list)
        with open(target, newline="") as stream:
            for row in sorted(csv.DictReader(stream), key=lambda r: int(r["seed"])):
                by_protocol[row["control.protocol"]].append(float(row["disagreement"]))
        for protocol, values in by_protocol.items():
            print(f"| {protocol} | {statistics.median(values):.3g} | "
                  f"{', '.join(f'{v:.3g}' for v in values)} |")
        print()
    limit = folder / AGE_LIMIT / "results.csv"
    if limit.is_file():
        shutil.copy(limit, FIGURES / f"protocols_{AGE_LIMIT}_results.csv")
        print("| delay [steps] | das-lewis-age: max\\|q−q0\\| [rad] | max\\|u\\| [N·m] | seeds |\n"
              "|---|---|---|---|")
        by_delay: dict[str, list[dict[str, str]]] = defaultdict(list)
        with open(limit, newline="") as stream:
            for row in csv.DictReader(stream):
                by_delay[row["links.default.delay"]].append(row)
        for delay in sorted(by_delay, key=float):
            group = sorted(by_delay[delay], key=lambda r: int(r["seed"]))
            steps = sorted({int(r["diverged_step"]) for r in group if r["outcome"] != "ok"})
            failed = sum(r["outcome"] != "ok" for r in group)
            held = [r for r in group if r["outcome"] == "ok"]
            said = (f"; {failed} diverged, at step{'s' if len(steps) > 1 else ''} "
                    f"{', '.join(map(str, steps))}" if failed else "")
            print(f"| {delay} | {cell(held, 'disagreement') if held else 'diverged'} | "
                  f"{cell(held, 'max_abs_u') if held else '–'} | {len(group)}{said} |")

if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/protocols"))
