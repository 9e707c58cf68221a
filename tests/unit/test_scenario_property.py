"""Random scenario documents: each one either runs or is refused, as one line, before anything starts.

Hypothesis mutates scenarios/default.toml: it replaces values with others of the same type
(NaN and infinities, zero, negatives, huge integers) or of other types (strings with
Unicode digits, lists, tables), deletes
keys, adds keys (follower names among them, '³' and '٣' too), and sometimes saves the file
as UTF-16 or Latin-1. Every document goes through the command line in this process:

- `cosim validate` exits 0, or 2 with exactly one line on stderr;
- a refused document is refused by `cosim run` with the same line, and no child process
  was started: the launcher makes `--out`/logs/ before it starts its first child, and
  there is none;
- an accepted document builds and steps, for a few steps, everything each process builds
  from it (every follower's controller and in-links, the leader, the messages and the
  trace writer), through the reference's own step: only the FMUs are stand-ins, since
  `cosim validate` has already checked them (a real run per example would take seconds).
  Stepping may end in `Diverged` (a leader.beta of 1e157 squares to infinity): that is how
  a run reports a diverging loop (exit code 5, naming what crossed which bound), not a crash.

The `plants.*.parameters` and `plants.*.structural_parameters` tables are left as they are:
their values are checked with the FMU's variables (issue 13), not here.
"""

from __future__ import annotations

import contextlib
import io
import json
import signal
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from orchestrator.cli import main
from orchestrator.scenario import SCENARIO_DIR

BASE = tomllib.loads((SCENARIO_DIR / "default.toml").read_text())
for _entry in BASE["plants"].values():  # the copy lives elsewhere: its FMU path made absolute
    if "fmu" in _entry:
        _entry["fmu"] = str((SCENARIO_DIR / _entry["fmu"]).resolve())
FMU_VALUE_TABLES = ("parameters", "structural_parameters")  # issue 13's


def paths(doc: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every key path of DOC that may be mutated (not inside the FMU value tables)."""
    found = []
    for key, value in doc.items():
        path = (*prefix, key)
        if len(prefix) == 2 and prefix[0] == "plants" and key in FMU_VALUE_TABLES:
            continue  # issue 13: FMU parameter values are checked against the FMU, not here
        found.append(path)
        if isinstance(value, dict):
            found += paths(value, path)
    return found


KEYS = st.one_of(st.sampled_from(["1", "3", "5", "6", "0", "³", "٣", "default", "3->1", "0->3",
                                  "x", "step", "pinned", "extends"]), st.text(max_size=6))
SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),  # TOML's integers are 64-bit
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.sampled_from([0, 1, -1, 0.0, 1e-300, 1e300, "³", "u", "q", ""]),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(KEYS, inner, max_size=3)),
                      max_leaves=8)


def same_kind(value: Any) -> st.SearchStrategy[Any]:
    """Another value of VALUE's own type: a document that passes the type checks and tests the values."""
    if isinstance(value, bool):
        return st.booleans()
    if isinstance(value, str):
        return st.one_of(st.text(max_size=8), st.sampled_from(["sine", "sines", "square", "theorem",
                                                               "hold", "gilbert_elliott"]))
    if isinstance(value, int):
        return st.one_of(st.integers(min_value=-3, max_value=12), st.integers(min_value=-(2**63),
                                                                              max_value=2**63 - 1))
    if isinstance(value, float):
        return st.one_of(st.floats(min_value=-3.0, max_value=12.0), st.floats())
    if isinstance(value, list):
        if value and isinstance(value[0], list):  # graph.edges: pairs of follower numbers
            pair = st.lists(st.integers(min_value=-1, max_value=7), min_size=2, max_size=2)
            return st.lists(pair, max_size=9)
        return st.lists(same_kind(value[0]) if value else SCALARS, max_size=4)
    return VALUES


def _table(doc: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any]:
    for key in path[:-1]:
        doc = doc[key]
    return doc


@st.composite
def documents(draw: st.DrawFn) -> tuple[dict[str, Any], str]:
    doc = json.loads(json.dumps(BASE))  # a deep copy
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        path = draw(st.sampled_from(paths(doc)))
        table = _table(doc, path)
        action = draw(st.sampled_from(["nudge", "nudge", "nudge", "replace", "replace", "delete", "add"]))
        if action == "nudge" and not isinstance(table[path[-1]], dict):
            table[path[-1]] = draw(same_kind(table[path[-1]]))
        elif action in ("nudge", "replace"):
            table[path[-1]] = draw(VALUES)
        elif action == "delete":
            del table[path[-1]]
        elif isinstance(table.get(path[-1]), dict) and path[-1] not in FMU_VALUE_TABLES:
            table[path[-1]][draw(KEYS)] = draw(VALUES)
        else:
            table[draw(KEYS)] = draw(VALUES)
    return doc, draw(st.sampled_from(["utf-8", "utf-8", "utf-8", "utf-16", "latin-1"]))


def cosim(argv: list[str]) -> tuple[int, list[str]]:
    """`cosim ARGV` in this process: exit code and stderr lines (an escaping exception fails the test)."""
    err, handler = io.StringIO(), signal.getsignal(signal.SIGTERM)  # `run` installs its own
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
    finally:
        signal.signal(signal.SIGTERM, handler)
    return code, err.getvalue().splitlines()


def step_every_part(path: Path) -> None:
    """What each process builds from an accepted document, stepped through the reference's loop."""
    from agents.divergence import Diverged
    from orchestrator.bench.bare import bare_plants
    from orchestrator.bus.topics import Topics
    from orchestrator.run.reference import History, Network, link_horizon, step
    from orchestrator.scenario import load
    from orchestrator.trace.metadata import write_run_metadata
    from orchestrator.trace.writer import TraceWriter

    scenario = load(str(path))
    nodes = {i: scenario.follower_node(i) for i in scenario.followers}
    writer = TraceWriter(path.with_suffix(".mcap"), stream=io.BytesIO())
    write_run_metadata(writer, scenario, "property", mode="reference")
    plants = bare_plants(scenario)
    network = Network(scenario, Topics("property"), writer, nodes, scenario.leader_generator(), plants,
                      History(link_horizon(nodes)), {i: p.outputs() for i, p in plants.items()},
                      round(scenario.h * 1e9))
    try:
        for k in range(min(3, scenario.steps)):
            step(network, k)
    except Diverged:  # e.g. leader.beta = 1e157: β² overflows; a run reports it, exit code 5
        event("accepted, then diverged")
    writer.finish()


# 60 documents a run (~0.5 s each): the suite's share; the database (.hypothesis) keeps what failed
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(documents())
def test_a_random_document_runs_or_is_refused_in_one_line_before_anything_starts(
        case: tuple[dict[str, Any], str]) -> None:
    doc, encoding = case
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "random.toml"
        path.write_bytes(tomli_w.dumps(doc).encode(encoding, errors="replace"))
        code, lines = cosim(["validate", str(path)])
        assert code in (0, 2), lines
        if code == 0:
            event("accepted")
            step_every_part(path)
            return
        assert len(lines) == 1, lines
        event("refused: " + lines[0].split(": ")[2].split(".")[0][:24])  # the section of the key
        assert lines[0].startswith("cosim validate: ")
        out = Path(folder) / "out"
        run_code, run_lines = cosim(["run", str(path), "--out", str(out)])
        assert (run_code, run_lines) == (2, ["cosim run: " + lines[0].removeprefix("cosim validate: ")])
        assert not (out / "logs").exists()  # no child was started: each logs into out/logs/
