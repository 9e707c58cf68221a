"""The garbage collector settled at step 0: the start-up heap frozen, later collections measured."""

from __future__ import annotations

import gc
import subprocess
import sys

SCRIPT = """
import gc, json, os
from orchestrator.bus import collector
junk = [[i] for i in range(200_000)]  # a start-up heap: what the imports leave, and more
collector.settle()
frozen = gc.get_freeze_count()
gc.collect()  # a full collection after step 0 walks only what came since
report = collector.watch().report()
print(json.dumps({"frozen": frozen, "report": report}))
"""


def _settled(environ: dict[str, str]) -> dict:
    import json

    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True,
                          env=environ)
    return json.loads(proc.stdout)


def test_settle_freezes_the_start_up_heap_and_counts_later_collections() -> None:
    import os

    result = _settled({**os.environ})
    assert result["frozen"] > 200_000  # the lists above and everything imported
    report = result["report"]
    assert report["policy"] == "frozen"
    assert report["collections"][2] == 1  # the one after settle; settle's own is not counted
    assert report["frozen_objects"] == result["frozen"]


def test_cosim_gc_default_leaves_the_collector_as_it_is() -> None:
    import os

    result = _settled({**os.environ, "COSIM_GC": "default"})
    assert result["frozen"] == 0 and result["report"]["policy"] == "default"
    assert result["report"]["collections"][2] == 1


def test_the_watch_measures_a_collection_in_this_process() -> None:
    from orchestrator.bus.collector import watch

    current = watch()
    before = current.collections[1]
    gc.collect(1)
    assert current.collections[1] == before + 1
    assert current.max_s > 0.0
