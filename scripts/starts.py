"""200 consecutive starts of a short run in the peer mesh (`make starts`): orchestrator/bench/starts.py.

    .venv/bin/python scripts/starts.py [--starts 200] [--duration 0.03] [--no-mesh] [--out runs/starts]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.bench.starts import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
