"""Seeded receiver-side link models (docs/ARCHITECTURE.md, "Links are modelled, not left to chance").

The transport is reliable; each receiver decides, from a per-edge seeded
generator, which messages it lets through and when. The model lives with the
agents (not the orchestrator) because the receiver is the one that applies it;
the in-process reference imports the same classes, so a distributed run and
the reference make the same decisions from the same seed.

Fate of the message sent at step s: dropped, or usable from step s + delay(s)
on. At step k a receiver uses the newest message (by send step) whose arrival
step is ≤ k, and holds it until a newer one arrives.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

LEADER = 0


@dataclass(frozen=True)
class LinkSpec:
    """One link's model. ``model`` is "bernoulli" or "gilbert_elliott"."""

    model: str = "bernoulli"
    p: float = 0.0  # Bernoulli loss probability
    p_good_bad: float = 0.0  # Gilbert–Elliott: P(good → bad) per step
    p_bad_good: float = 1.0  # P(bad → good) per step
    loss_good: float = 0.0  # loss probability in the good state
    loss_bad: float = 1.0  # loss probability in the bad state
    delay: int = 0  # steps
    jitter: int = 0  # extra delay, uniform in 0..jitter steps


def link_seed(seed: int, src: int, dst: int) -> list[int]:
    """Seed of the generator of link src -> dst (0 is the leader)."""
    return [seed, src, dst, 0x11]


class LinkModel:
    """Draws the fate of each message of one link, in send order."""

    def __init__(self, spec: LinkSpec, seed: int, src: int, dst: int) -> None:
        self.spec = spec
        self._rng = np.random.default_rng(link_seed(seed, src, dst))
        self._bad = False  # Gilbert–Elliott channel state, starts good
        self.next_step = 0

    def fate(self, step: int) -> int | None:
        """Arrival step of the message sent at ``step``, or None if it is dropped."""
        if step != self.next_step:
            raise ValueError(f"link fate asked for step {step}, expected {self.next_step}")
        self.next_step += 1
        spec = self.spec
        if spec.model == "gilbert_elliott":
            lost = self._rng.random() < (spec.loss_bad if self._bad else spec.loss_good)
            flip = spec.p_bad_good if self._bad else spec.p_good_bad
            if self._rng.random() < flip:
                self._bad = not self._bad
        else:
            lost = spec.p > 0.0 and self._rng.random() < spec.p
        delay = spec.delay
        if spec.jitter > 0:
            delay += int(self._rng.integers(0, spec.jitter + 1))
        return None if lost else step + delay


@dataclass
class LinkStats:
    """Per-edge totals for summary.json and `cosim inspect`."""

    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    longest_drop_burst: int = 0
    age_sum: int = 0
    age_count: int = 0
    _burst: int = 0

    def record(self, fate: str, age: int | None) -> None:
        """Count one step's decision: its message's fate and the age of the value used."""
        self.sent += 1
        if fate == "dropped":
            self.dropped += 1
            self._burst += 1
            self.longest_drop_burst = max(self.longest_drop_burst, self._burst)
        else:
            self.delivered += 1
            self._burst = 0
        if age is not None:
            self.age_sum += age
            self.age_count += 1

    def as_dict(self) -> dict[str, float | int | None]:
        mean_age = self.age_sum / self.age_count if self.age_count else None
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": self.dropped,
            "drop_rate": self.dropped / self.sent if self.sent else 0.0,
            "longest_drop_burst": self.longest_drop_burst,
            "mean_age_steps": mean_age,
        }


class HeldInput:
    """Receiver side of one link: which sent value to use at each step, and its age."""

    def __init__(self, model: LinkModel) -> None:
        self.model = model
        self.stats = LinkStats()
        self._pending: list[tuple[int, int]] = []  # (arrival step, send step), sorted
        self.used_step: int | None = None  # send step of the value held

    def advance(self, step: int) -> tuple[str, int | None, bool]:
        """Decide step ``step``: (fate of its message, age of the value used, new value?).

        fate is "delivered" (usable now), "delayed" (usable later) or "dropped".
        The third item says whether the held value changed to ``used_step``,
        i.e. whether the caller must fetch message ``used_step``.
        """
        arrival = self.model.fate(step)
        if arrival is None:
            fate = "dropped"
        else:
            fate = "delivered" if arrival == step else "delayed"
            bisect.insort(self._pending, (arrival, step))
        changed = False
        while self._pending and self._pending[0][0] <= step:
            _arrival, sent = self._pending.pop(0)
            if self.used_step is None or sent > self.used_step:
                self.used_step = sent
                changed = True
        age = None if self.used_step is None else step - self.used_step
        self.stats.record(fate, age)
        return fate, age, changed
