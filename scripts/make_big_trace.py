"""A trace of about a million messages for the inspect/export benchmark.

The default scenario writes 22 messages per step in `cosim reference`, so
1,000,000 messages take ceil(1e6 / 22) steps of 1 ms: 45.5 simulated seconds.

    .venv/bin/python scripts/make_big_trace.py --out /tmp/big [--messages 1000000]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

MESSAGES_PER_STEP = 22
STEP_S = 0.001


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/big"))
    parser.add_argument("--messages", type=int, default=1_000_000)
    args = parser.parse_args()
    duration = math.ceil(args.messages / MESSAGES_PER_STEP) * STEP_S
    command = [sys.executable, "-m", "orchestrator.cli", "reference", "--duration",
               f"{duration:.3f}", "--out", str(args.out), "--force"]
    print(" ".join(command), flush=True)
    return subprocess.run(command, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
