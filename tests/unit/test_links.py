"""The seeded link models: drop rates, burst lengths, delays, holding the last value."""

from __future__ import annotations

import math

import pytest

from agents.links import HeldInput, LinkModel, LinkSpec


def binomial_bound(n: int, p: float, sigmas: float = 5.0) -> float:
    return sigmas * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("p", [0.05, 0.2, 0.5, 0.8])
def test_bernoulli_drop_rate_within_binomial_bounds(p: float) -> None:
    n = 20_000
    model = LinkModel(LinkSpec(model="bernoulli", p=p), seed=11, src=2, dst=3)
    dropped = sum(model.fate(k) is None for k in range(n))
    assert abs(dropped - n * p) < binomial_bound(n, p)


def test_gilbert_elliott_bursts_match_the_model() -> None:
    """Lossless good state, lossy bad state: bursts are geometric with mean 1/p_bad_good."""
    p_gb, p_bg = 0.02, 0.25
    model = LinkModel(LinkSpec(model="gilbert_elliott", p_good_bad=p_gb, p_bad_good=p_bg,
                               loss_good=0.0, loss_bad=1.0), seed=3, src=1, dst=2)
    n = 200_000
    bursts, current, dropped = [], 0, 0
    for k in range(n):
        if model.fate(k) is None:
            current += 1
            dropped += 1
        elif current:
            bursts.append(current)
            current = 0
    mean_burst = sum(bursts) / len(bursts)
    # the standard error of the mean of ~ n p_gb/(p_gb+p_bg) / mean bursts of a geometric law
    sd = math.sqrt(1 - p_bg) / p_bg
    assert abs(mean_burst - 1 / p_bg) < 5 * sd / math.sqrt(len(bursts))
    stationary_loss = p_gb / (p_gb + p_bg)
    assert abs(dropped / n - stationary_loss) < 0.1 * stationary_loss


def test_same_seed_same_fates_other_edge_other_fates() -> None:
    spec = LinkSpec(p=0.3)
    fates = [[m.fate(k) for k in range(500)] for m in (LinkModel(spec, 1, 2, 3), LinkModel(spec, 1, 2, 3),
                                                       LinkModel(spec, 1, 3, 2))]
    assert fates[0] == fates[1]
    assert fates[0] != fates[2]


def test_delay_and_jitter_decide_the_value_held() -> None:
    held = HeldInput(LinkModel(LinkSpec(delay=2), seed=1, src=1, dst=2))
    decisions = [held.advance(k) for k in range(5)]
    # nothing usable for two steps, then the value sent two steps ago, every step
    assert [d[1] for d in decisions] == [None, None, 2, 2, 2]
    assert [d[0] for d in decisions] == ["delayed"] * 5
    jittery = HeldInput(LinkModel(LinkSpec(delay=1, jitter=3), seed=4, src=1, dst=2))
    ages = [jittery.advance(k)[1] for k in range(2000)]
    known = [a for a in ages if a is not None]
    assert min(known) >= 1 and max(known) <= 4
    # a newer value is never replaced by an older one that arrives later
    used = [k - a for k, a in enumerate(ages) if a is not None]
    assert used == sorted(used)


def test_lost_messages_hold_the_last_value_and_age_grows() -> None:
    held = HeldInput(LinkModel(LinkSpec(p=0.5), seed=9, src=0, dst=3))
    last_age = None
    for k in range(1000):
        fate, age, changed = held.advance(k)
        if fate == "delivered":
            assert age == 0 and changed
        elif last_age is not None:
            assert age == last_age + 1 and not changed
        last_age = age
    stats = held.stats.as_dict()
    assert stats["sent"] == 1000
    assert stats["delivered"] + stats["dropped"] == 1000
    assert stats["longest_drop_burst"] >= 5
    # mean age of the information for Bernoulli loss p is p/(1-p) steps (docs/PROTOCOL.md §6, in steps)
    assert abs(stats["mean_age_steps"] - 1.0) < 0.25
