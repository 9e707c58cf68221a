"""The resolved scenario as the step −1 hellos carry it, and the line that names a difference."""

from __future__ import annotations

from pathlib import Path

from orchestrator.bus.handshake import scenario_differences
from orchestrator.scenario import REPO_ROOT, load
from orchestrator.scenario.fingerprint import SHOWN_MAX, scenario_leaves


def test_every_leaf_of_the_resolved_default_is_carried_by_its_dotted_key() -> None:
    leaves = load("default", [], None, None, None, None).leaves
    assert leaves["links.default.p"] == 0.0 and leaves["control.c"] == 100.0
    assert leaves["simulation.duration"] == 20.0
    assert leaves["plants.3.parameters.J"] == 1.2
    assert leaves["graph.edges"][:2] == [[1, 2], [2, 3]]  # short enough to travel as itself
    with_loss = load("default", ["links.0->3.delay=2"], None, None, 0.1, None).leaves
    assert with_loss['links."0->3".delay'] == 2 and with_loss["links.default.p"] == 0.1
    assert with_loss['links."0->3".p'] == 0.1  # --loss sets every Bernoulli link


def test_an_fmu_is_compared_by_its_bytes_not_its_path(tmp_path: Path) -> None:
    one, same, other = tmp_path / "a.fmu", tmp_path / "copy" / "b.fmu", tmp_path / "c.fmu"
    same.parent.mkdir()
    one.write_bytes(b"PK one")
    same.write_bytes(b"PK one")
    other.write_bytes(b"PK two")

    def fmu_leaf(path: Path) -> str:
        return scenario_leaves({"plants": {"default": {"fmu": str(path)}}}, REPO_ROOT)["plants.default.fmu"]

    assert fmu_leaf(one) == fmu_leaf(same) != fmu_leaf(other)


def test_a_long_value_travels_as_a_digest_that_still_tells_values_apart() -> None:
    long_a, long_b = [0.0] * SHOWN_MAX, [0.0] * (SHOWN_MAX - 1) + [1e-300]
    a = scenario_leaves({"plants": {"1": {"parameters": {"A": long_a}}}}, REPO_ROOT)
    b = scenario_leaves({"plants": {"1": {"parameters": {"A": long_b}}}}, REPO_ROOT)
    assert a != b and all(str(v).startswith("sha256:") for v in (*a.values(), *b.values()))


def test_the_difference_names_keys_and_both_values() -> None:
    mine = {"links.default.p": 0.1, "control.c": 100.0, "name": "default"}
    assert scenario_differences(mine, dict(mine)) == ""
    theirs = {**mine, "links.default.p": 0.0}
    assert scenario_differences(mine, theirs) == "links.default.p = 0.0 there, 0.1 here"
    del theirs["control.c"]
    assert scenario_differences(mine, theirs) == (
        "control.c = (absent) there, 100.0 here; links.default.p = 0.0 there, 0.1 here")
    # 1 and 1.0 are different TOML values, and so are different resolved scenarios
    assert scenario_differences({"k": 1.0}, {"k": 1}) == "k = 1 there, 1.0 here"
    many = {f"k{i:02}": i for i in range(20)}
    line = scenario_differences(many, {})
    assert line.startswith("k00 = (absent) there, 0 here;") and "(and 17 more keys: k03," in line
    assert line.endswith(", ...)")
