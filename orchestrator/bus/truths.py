"""The plants' truth values: one bundle per step on the bus, one message per plant in the trace.

f_i, the part of plant i's dynamics that agent i's network learns, is recorded
to judge the estimate and is never an input of a controller. The orchestrator
sends all of a step's f_i as one message on ``cosim/R/plant/truths`` instead of
one per plant: N − 1 fewer messages per step for every subscriber of the run's
keys (the recorder and the live view), measured as a lever of `cosim bench`
(docs/BENCHMARKS.md, "Levers"). No agent subscribes to it, as no agent
subscribed to the per-plant keys.

Whoever records or shows the run expands the bundle into the contract's
``plant/<i>/truth`` messages, byte for byte the ones the reference writes
(both are made by `truth_message`), so the trace does not change.
"""

from __future__ import annotations

import math
import os
from typing import Any

from orchestrator.bus.codec import encode
from orchestrator.bus.topics import Topics

# `cosim bench --levers` only: the orchestrator sends one truth message per plant, as it did
# before the bundle, to measure what the bundle saves. Recorder and live view take both.
PER_PLANT_ENV = "COSIM_BENCH_TRUTH_PER_PLANT"


def per_plant() -> bool:
    return os.environ.get(PER_PLANT_ENV) == "1"


def truth_message(k: int, t: float, f: float | None) -> dict[str, Any]:
    """Plant i's truth at step k, as the trace holds it (``plant/<i>/truth``)."""
    return {"step": k, "t": t, "f": f}


def truth_bundle(k: int, t: float, forces: dict[int, float]) -> bytes:
    """All plants' f_i of step k, as one message: ``{"step", "t", "f": {"<i>": f_i}}``."""
    return encode({"step": k, "t": t, "f": {str(i): f for i, f in forces.items()}})


Record = tuple[str, bytes, dict[str, Any]]  # key, payload, decoded message


def expand_truths(topics: Topics, bundle: dict[str, Any] | None) -> list[Record] | None:
    """(key, payload, message) of each plant's truth in a decoded bundle; None if it is not one."""
    if bundle is None:
        return None
    k, t, forces = bundle.get("step"), bundle.get("t"), bundle.get("f")
    if (not isinstance(k, int) or isinstance(k, bool) or k < 0 or not isinstance(t, float)
            or not isinstance(forces, dict)):
        return None
    records = []
    for node, f in forces.items():
        # a non-finite f went out as null, as a per-plant message has it
        if not node.isdecimal() or not (f is None or isinstance(f, float) and math.isfinite(f)):
            return None
        message = truth_message(k, t, f)
        records.append((topics.plant_truth(int(node)), encode(message), message))
    return records
