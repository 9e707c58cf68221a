"""The ablation table of docs/RESULTS.md: run each configuration, print a markdown table.

    .venv/bin/python scripts/ablation.py --out /tmp/abl            # run what is missing, print
    .venv/bin/python scripts/ablation.py --out /tmp/abl --only default,paper

Each run is `cosim reference` into <out>/<name>; the numbers are read back from
its summary.json (computed from the trace by orchestrator.trace.metrics).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
COSIM = REPO / ".venv" / "bin" / "cosim"

# name -> (scenario, --set overrides, what it shows)
CONFIGS: dict[str, tuple[str, list[str], str]] = {
    "default": ("default", [], "default, NN on (corrected P)"),
    "default_nn_off": ("default", ["control.adaptation_gain=0"], "default, NN off (Π = 0)"),
    "default_theorem": ("default", ["control.gains=theorem"], "default, theorem gains (31)-(32)"),
    "default_theorem_nn_off": ("default", ["control.gains=theorem", "control.adaptation_gain=0"],
                               "default, theorem gains, NN off"),
    "default_theorem_chapter_p": ("default", ["control.gains=theorem",
                                              "control.lyapunov_weights=chapter"],
                                  "default, theorem gains from the chapter's P"),
    "default_chapter_p": ("default", ["control.lyapunov_weights=chapter"],
                          "default, chapter's P = diag(1/q_i)"),
    "default_local_p": ("default", ["control.lyapunov_weights=local"], "default, local p_i = 1"),
    "paper": ("paper", [], "paper (0.2 ms, c = 1000, 3 neurons, κ = 1.5, Π = 10)"),
    "paper_nn_off": ("paper", ["control.adaptation_gain=0"], "paper, NN off (Π = 0)"),
}


def run(name: str, out: Path, force: bool) -> dict:
    scenario, overrides, _ = CONFIGS[name]
    folder = out / name
    summary = folder / "summary.json"
    if force or not summary.exists():
        # "warn": some configurations compared here (theorem gains with Π = 5000) are ones the
        # sampling check calls unstable (docs/PROTOCOL.md §7); the ablation runs them anyway
        command = [str(COSIM), "reference", scenario, "--out", str(folder), "--force",
                   "--set", "simulation.sampling_check=warn"]
        for override in overrides:
            command += ["--set", override]
        print("$", " ".join(command[1:]), file=sys.stderr, flush=True)
        subprocess.run(command, check=False, cwd=REPO, stdout=sys.stderr)
    return json.loads(summary.read_text())


def _fmt(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


def table(summaries: dict[str, dict]) -> str:
    lines = [
        "| configuration | λ, c in force | max\\|q−q0\\| [rad] | max\\|qd−qd0\\| [rad/s] "
        "| rms(f−f̂) [N·m] | max\\|Ŵ\\| | max\\|u\\| [N·m] | wall [s] | note |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summaries.items():
        m = s["last_5s"]
        gains = s["gains"]["in_force"]
        note = f"diverged: {s['error']}" if s.get("error") else ""
        lines.append(
            f"| {CONFIGS[name][2]} | {gains['lambda']:.4g}, {gains['c']:.4g} "
            f"| {_fmt(m['max_abs_q_error'])} | {_fmt(m['max_abs_qd_error'])} "
            f"| {_fmt(m['rms_f_error'])} | {_fmt(m['max_abs_W'])} | {_fmt(m['max_abs_u'])} "
            f"| {s['wall_time_s']:.0f} | {note} |"
        )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("/tmp/ablation"))
    parser.add_argument("--only", default=",".join(CONFIGS))
    parser.add_argument("--force", action="store_true", help="rerun even if summary.json exists")
    args = parser.parse_args()
    names = [n for n in args.only.split(",") if n]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        print(f"ablation: unknown configuration(s) {', '.join(unknown)}", file=sys.stderr)
        return 2
    summaries = {name: run(name, args.out, args.force) for name in names}
    print(table(summaries))
    return 0


if __name__ == "__main__":
    sys.exit(main())
