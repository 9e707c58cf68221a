"""`cosim sweep`'s grid: ranges, lists, keys varied together, the run order, and bad input."""

from __future__ import annotations

import pytest

from orchestrator.errors import UsageError
from orchestrator.sweep.grid import parse_axes, parse_axis, points
from orchestrator.sweep.runner import coarse_to_fine, run_order


def test_a_range_includes_its_stop_and_reads_decimals_exactly() -> None:
    axis = parse_axis("links.default.p=0:0.9:0.1")
    assert [v for (v,) in axis.values] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    assert [v for (v,) in parse_axis("links.default.delay=0:50:10").values] == [0, 10, 20, 30, 40, 50]
    assert all(type(v) is int for (v,) in parse_axis("links.default.delay=0:50:10").values)
    assert [v for (v,) in parse_axis("control.c=400:100:-150").values] == [400, 250, 100]


def test_lists_are_read_as_toml_and_keys_can_vary_together() -> None:
    assert parse_axis("control.neurons=0,3,10").values == ((0,), (3,), (10,))
    assert parse_axis("links.default.model=bernoulli,gilbert_elliott").values == (
        ("bernoulli",), ("gilbert_elliott",))
    pair = parse_axis("links.default.p_bad_good+links.default.p_good_bad=1+0.25,0.2+0.05")
    assert pair.keys == ("links.default.p_bad_good", "links.default.p_good_bad")
    assert pair.values == ((1, 0.25), (0.2, 0.05))


def test_the_grid_is_every_combination_for_every_seed() -> None:
    grid = points(parse_axes(["a=1,2", "b=x,y,z"]), [1, 2])
    assert len(grid) == 12
    assert grid[0].values == (("a", 1), ("b", "x")) and grid[0].seed == 1
    assert grid[0].overrides() == ["a=1", 'b="x"']
    assert len({p.key for p in grid}) == 12


def test_points_run_seed_by_seed_and_coarse_to_fine() -> None:
    assert coarse_to_fine(10)[:3] == [0, 9, 4]
    for n in range(0, 40):
        assert sorted(coarse_to_fine(n)) == list(range(n))
    grid = points(parse_axes(["p=0:0.9:0.1"]), [1, 2])
    order = run_order(grid)
    assert sorted(order) == list(range(20))
    assert [grid[i].values[0][1] for i in order[:3]] == [0.0, 0.9, 0.4]
    assert {grid[i].seed for i in order[:10]} == {1}


@pytest.mark.parametrize("text, says", [
    ("links.default.p=0:0.9:0", "the step is zero"),
    ("links.default.p=0:0.9:-0.1", "wrong sign"),
    ("links.default.p=0.9:0:0.1", "wrong sign"),
    ("links.default.p=", "no values"),
    ("links.default.p=0.1,,0.3", "an empty value"),
    ("links.default.p=0:1", "START:STOP:STEP"),
    ("links.default.p=a:1:0.1", "not a number"),
    ("links.default.p", "expected KEY="),
    ("simulation.seed=1,2", "--seeds"),
    ("a+b=1+2,3", "has 1 values for 2 keys"),
])
def test_bad_vary_is_one_clear_error(text: str, says: str) -> None:
    with pytest.raises(UsageError, match=says):
        parse_axes([text])


def test_a_key_varied_twice_is_refused() -> None:
    with pytest.raises(UsageError, match="varied twice"):
        parse_axes(["a=1,2", "a=3"])
