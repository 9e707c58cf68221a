"""Python and C calls per step in each process's main thread: the bare run beside the minimal pattern.

A count, not a timing: the same code gives the same figures on a loaded machine, so a change to
the per-sample path can be judged before any bench (docs/BENCHMARKS.md, "Calls per step"). Each
child process counts the calls of its main thread with `sys.setprofile` (a `sitecustomize`
written to a temporary folder on its PYTHONPATH) and writes them at exit; a run of 2 × STEPS
steps minus a run of STEPS steps leaves the stepping alone (start-up and shutdown cancel). The
recorder runs in this process, on a thread of its own: its calls are counted with
`threading.setprofile`.

    .venv/bin/python scripts/calls_per_step.py [--steps 2000] [--full] [--top 12]

All on the bench's ring of N = 5 (`orchestrator.bench.runs.ring_with_chords`). ``--full``: the
full run (FMUs, controllers, the MCAP trace) instead of the bare one; the minimal pattern is then
left out (it has no full form).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.bench.minimal import minimal_lockstep  # noqa: E402
from orchestrator.bench.runs import lockstep, ring_with_chords  # noqa: E402
from orchestrator.scenario import REPO_ROOT  # noqa: E402

COUNTER = '''
import atexit, collections, json, os, sys
_counts = collections.Counter()
def _count(frame, event, arg):
    if event == "call":
        _counts[(frame.f_code.co_filename, frame.f_code.co_name)] += 1
    elif event == "c_call":
        _counts[("C", getattr(arg, "__qualname__", str(arg)))] += 1
sys.setprofile(_count)
def _write():
    sys.setprofile(None)
    with open(os.path.join(os.environ["COSIM_CALLS_OUT"], f"{os.getpid()}.json"), "w") as out:
        json.dump({"argv": sys.argv, "counts": [[f, n, c] for (f, n), c in _counts.items()]}, out)
atexit.register(_write)
'''

Counts = dict[str, collections.Counter[tuple[str, str]]]


def _role(argv: list[str]) -> str:
    """A child's name from its command line (`cosim agent ... --id 3`, or the minimal's role)."""
    role = argv[1] if len(argv) > 1 else "?"
    return f"agent-{argv[argv.index('--id') + 1]}" if role == "agent" else role


def counted_run(kind: str, steps: int, work: Path) -> Counts:
    """Every process's calls over one run of ``steps`` steps of ``kind`` (bare, full, minimal)."""
    out = Path(tempfile.mkdtemp(dir=work))
    site = work / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(COUNTER)
    recorder: collections.Counter[tuple[str, str]] = collections.Counter()

    def count(frame: Any, event: str, arg: Any) -> None:
        if event == "call":
            recorder[(frame.f_code.co_filename, frame.f_code.co_name)] += 1
        elif event == "c_call":
            recorder[("C", getattr(arg, "__qualname__", str(arg)))] += 1

    saved = {key: os.environ.get(key) for key in ("PYTHONPATH", "COSIM_CALLS_OUT")}
    os.environ.update(PYTHONPATH=os.pathsep.join([str(site), str(REPO_ROOT)]), COSIM_CALLS_OUT=str(out))
    threading.setprofile(count)  # threads started from here on: the recorder's
    try:
        ring = work / "ring5.toml"
        ring.write_text(ring_with_chords(5))
        if kind == "minimal":
            minimal_lockstep(ring, steps, work)
        else:
            lockstep(ring, steps, work, bare=kind == "bare")
    finally:
        threading.setprofile(None)  # type: ignore[arg-type]
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    counts: Counts = {"recorder (launcher)": recorder}
    for file in out.glob("*.json"):
        written = json.loads(file.read_text())
        counts[_role(written["argv"])] = collections.Counter(
            {(f, n): c for f, n, c in written["counts"]})
    return counts


def per_step(kind: str, steps: int, work: Path) -> dict[str, collections.Counter[tuple[str, str]]]:
    """Calls per process over ``steps`` steps of stepping alone (a run of 2 × steps less one of steps)."""
    short, long = counted_run(kind, steps, work), counted_run(kind, 2 * steps, work)
    return {name: long[name] - short.get(name, collections.Counter()) for name in long}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--full", action="store_true")
    parser.add_argument("--top", type=int, default=12, help="the most called functions of each process")
    args = parser.parse_args()
    kinds = ["full"] if args.full else ["bare", "minimal"]
    with tempfile.TemporaryDirectory(prefix="cosim-calls-") as tmp:
        for kind in kinds:
            print(f"## {kind} (N = 5; calls per step in each process's main thread, the recorder's thread)")
            for name, counts in sorted(per_step(kind, args.steps, Path(tmp)).items()):
                total = sum(counts.values()) / args.steps
                python = sum(c for (f, _), c in counts.items() if f != "C") / args.steps
                print(f"{name:20s} {total:7.0f} calls per step, {python:5.0f} of them Python functions")
                top = "; ".join(f"{c / args.steps:.1f} {Path(f).name}:{n}" if f != "C" else
                                f"{c / args.steps:.1f} {n}" for (f, n), c in counts.most_common(args.top))
                print(f"    {top}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
