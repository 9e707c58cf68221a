"""docs/WIRE.md §5 and the project's code give the same numbers: tests/conformance/agent_law.py,
written from that section alone, draws what numpy's generator draws and decides each link's
fates and held values as agents/links.py does, and builds the basis agents/protocol.py builds.
A change to either side that the page does not follow fails here, before any run."""

from __future__ import annotations

import importlib.util
import random
import sys

import numpy as np
import pytest

from agents.links import HeldInput, LinkModel, LinkSpec
from agents.protocol import make_basis
from tests.helpers.cosim import REPO


def _agent_law():  # noqa: ANN202 - a module loaded from its file, as the agent loads it
    path = REPO / "tests" / "conformance" / "agent_law.py"
    spec = importlib.util.spec_from_file_location("agent_law", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["agent_law"] = module
    spec.loader.exec_module(module)
    return module


LAW = _agent_law()
SEEDS = [0, 1, 7, 2**31 - 1, 2**32 - 1, 2**32 + 5, 2**40 + 3, 2**64 - 1]


@pytest.mark.parametrize("seed", SEEDS)
def test_the_generator_draws_what_numpy_draws(seed: int) -> None:
    draws = random.Random(seed)
    for src in range(3):
        ours, numpys = LAW.Generator([seed, src, 4, 17]), np.random.default_rng([seed, src, 4, 17])
        for _ in range(200):  # random() and integer(n) interleaved: the kept half of next32 matters
            if draws.random() < 0.5:
                assert ours.random() == numpys.random()
            else:
                n = draws.choice([1, 2, 3, 7, 1000, 2**31, 2**32 - 2])
                assert ours.integer(n) == int(numpys.integers(0, n + 1))


@pytest.mark.parametrize("seed", SEEDS[:4])
def test_the_basis_is_the_projects(seed: int) -> None:
    for node in (1, 3):
        rng = LAW.Generator([seed, node, 2885])
        v = [(rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7)) for _ in range(10)]
        units = tuple((vq, vqd, rng.uniform(-0.7, 0.7)) for vq, vqd in v)
        assert units == make_basis(10, 1.0, seed, node, 0.7).units


def test_each_links_fates_and_held_values_are_the_projects() -> None:
    draws = random.Random(29)
    for _ in range(60):
        spec = {"model": draws.choice(["bernoulli", "gilbert_elliott"]),
                "p": draws.choice([0.0, 0.2, 0.9]), "p_good_bad": draws.random(),
                "p_bad_good": draws.random(), "loss_good": 0.3 * draws.random(),
                "loss_bad": draws.random(), "delay": draws.choice([0, 1, 3]),
                "jitter": draws.choice([0, 1, 4])}
        seed, src, dst = draws.randrange(100), draws.randrange(6), draws.randrange(1, 6)
        project, ours = HeldInput(LinkModel(LinkSpec(**spec), seed, src, dst)), LAW.Link(spec, seed, src, dst)
        for k in range(200):
            fate, _age, changed = project.advance(k)
            assert ours.fate(k) == (fate, changed), (spec, k)
            assert ours.newest == project.used_step


@pytest.mark.parametrize(("weights", "gains"), [("corrected", "scenario"), ("chapter", "scenario"),
                                               ("local", "scenario"), ("corrected", "theorem"),
                                               ("corrected", "sampled")])
def test_the_controller_computes_the_projects_bits(weights: str, gains: str) -> None:
    """§5.4 on the orchestrator's scenario (its hello's keys) against agents/controller.py; with
    gains "theorem" and "sampled" from the hello's control.resolved.* alone (not the file's)."""
    from agents.controller import DasLewis
    from agents.interface import Held, Observation
    from orchestrator.scenario.load import load

    period = ["simulation.step=0.005"] if gains == "sampled" else []  # where the file's c is unstable
    scenario = load("default", [f"control.lyapunov_weights={weights}", "control.kappa=0.5",
                                f"control.gains={gains}", *period])
    if gains != "scenario":  # the file's keys are not what the run uses: the hello must say it
        assert (scenario.leaves["control.resolved.c"], scenario.leaves["control.resolved.lambda"]) \
            != (scenario.leaves["control.c"], scenario.leaves["control.lambda"])
    leaves = scenario.leaves
    draws = random.Random(3)
    for i in (1, 3):  # 3 is pinned
        _n, edges, b = LAW.graph_of(leaves)
        in_edges = [(j, a) for j, dst, a in edges if dst == i]
        ours, project = LAW.DasLewis(leaves, i, in_edges, b[i - 1]), DasLewis(scenario.controller_setup(i))
        for k in range(50):
            own = (draws.uniform(-1, 1), draws.uniform(-5, 5))
            held = [(j, a, (draws.uniform(-1, 1), draws.uniform(-5, 5))) for j, a in in_edges
                    if draws.random() < 0.8]  # a neighbour not held yet is left out
            leader = (draws.uniform(-1, 1), draws.uniform(-5, 5)) if b[i - 1] > 0 else None
            observation = Observation(k, k * scenario.h, scenario.h, own,
                                      tuple(Held(j, a, x, 0) for j, a, x in held),
                                      None if leader is None else Held(0, b[i - 1], leader, 0))
            assert ours.step(own, [(a, x) for _j, a, x in held], leader) == project.step(observation)
