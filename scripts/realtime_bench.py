"""Issue 30's measurements alone (`make bench-realtime`, ~25 min on a quiet 2-core machine): the
real-time probes of `default` at 2, 3 and 5 ms with and without SCHED_FIFO, the bare run beside
the minimal pattern with each part's cost, and the hops' levers; Markdown on stdout, the JSON
with --json. The full `cosim bench --levers --write-docs` has all of it too.

    .venv/bin/python scripts/realtime_bench.py [--seconds 60] [--steps 2000] [--rounds 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.bench import levers  # noqa: E402
from orchestrator.bench.realtime import fixed_probes  # noqa: E402
from orchestrator.bench.report import lever_lines, probe_lines, skeleton_lines  # noqa: E402
from orchestrator.bench.runs import ring_with_chords  # noqa: E402
from orchestrator.bench.skeleton import part_costs, skeleton_pairs  # noqa: E402
from orchestrator.scenario import REPO_ROOT  # noqa: E402

HOPS = ("orchestrator's process", "lowlatency", "router's Zenoh runtimes", "frozen at step 0",
        "peer mesh under --realtime")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="each real-time probe [s]")
    parser.add_argument("--steps", type=int, default=2000, help="steps of each free-running run")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of each pair")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="cosim-rt-bench-") as tmp:
        work = Path(tmp)
        ring5 = work / "ring5.toml"
        ring5.write_text(ring_with_chords(5))
        report = {"skeleton": skeleton_pairs(ring5, args.steps, work, args.rounds),
                  "part_costs": part_costs(),
                  "realtime_probes": fixed_probes(REPO_ROOT / "scenarios" / "default.toml",
                                                  args.seconds, work)}
        hops = [lever for lever in levers.LEVERS if any(word in lever[0] for word in HOPS)]
        saved = levers.LEVERS[:]
        levers.LEVERS[:] = hops
        try:
            report["levers"] = levers.measure_levers(ring5, args.steps, work, args.rounds,
                                                     periods=[0.002, 0.003], realtime_s=args.seconds / 3)
        finally:
            levers.LEVERS[:] = saved
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print("\n".join([*skeleton_lines(report), *probe_lines(report["realtime_probes"]),
                         *lever_lines(report["levers"])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
