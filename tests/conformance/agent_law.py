"""What an agent computes, as docs/WIRE.md §5 writes it: the generator (§5.2), each link's fate
and held value (§5.3) and the das-lewis law (§5.4), from the orchestrator's scenario (§5.1).

Written from that section alone (the random numbers included: no numpy.random), for
conformance_agent.py; numpy only for LAPACK's dgesv, as §5.1 says.
"""

from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np

# ------------------------------------------------------ the generator (WIRE.md §5.2)

M32, M64, M128 = (1 << 32) - 1, (1 << 64) - 1, (1 << 128) - 1
PCG_MULTIPLIER = 0x2360ED051FC65DA44385DF649FCCF645


def entropy_words(seeds: list[int]) -> list[int]:
    words: list[int] = []
    for n in seeds:
        words.append(n & M32)
        n >>= 32
        while n:
            words.append(n & M32)
            n >>= 32
    return words


def seed_state(seeds: list[int]) -> list[int]:
    """The 4 64-bit words SeedSequence makes of ``seeds``."""
    entropy = entropy_words(seeds)
    h = 0x43B0D7E5

    def hashmix(v: int) -> int:
        nonlocal h
        v = (v ^ h) & M32
        h = (h * 0x931E8875) & M32
        v = (v * h) & M32
        return v ^ (v >> 16)

    def mix(x: int, y: int) -> int:
        r = (0xCA01F9DD * x - 0x4973F715 * y) & M32
        return r ^ (r >> 16)

    pool = [hashmix(entropy[d] if d < len(entropy) else 0) for d in range(4)]
    for s in range(4):
        for d in range(4):
            if d != s:
                pool[d] = mix(pool[d], hashmix(pool[s]))
    for s in range(4, len(entropy)):
        for d in range(4):
            pool[d] = mix(pool[d], hashmix(entropy[s]))
    g, words = 0x8B51F9DD, []
    for n in range(8):
        v = (pool[n % 4] ^ g) & M32
        g = (g * 0x58F38DED) & M32
        v = (v * g) & M32
        words.append(v ^ (v >> 16))
    return [words[2 * m] | (words[2 * m + 1] << 32) for m in range(4)]


class Generator:
    """PCG64 (XSL RR 128/64), seeded as WIRE.md §5.2 says."""

    def __init__(self, seeds: list[int]) -> None:
        u = seed_state(seeds)
        self.inc = ((((u[2] << 64) | u[3]) << 1) | 1) & M128
        self.state = 0
        self._advance()
        self.state = (self.state + ((u[0] << 64) | u[1])) & M128
        self._advance()
        self.half: int | None = None

    def _advance(self) -> None:
        self.state = (self.state * PCG_MULTIPLIER + self.inc) & M128

    def next64(self) -> int:
        self._advance()
        x = ((self.state >> 64) ^ self.state) & M64
        n = self.state >> 122
        return ((x >> n) | (x << ((64 - n) & 63))) & M64

    def next32(self) -> int:
        if self.half is not None:
            half, self.half = self.half, None
            return half
        v = self.next64()
        self.half = v >> 32
        return v & M32

    def random(self) -> float:
        return (self.next64() >> 11) * (1.0 / 9007199254740992.0)

    def uniform(self, lo: float, hi: float) -> float:
        return lo + (hi - lo) * self.random()

    def integer(self, n: int) -> int:
        """Uniform in 0..n, n ≥ 1."""
        bound = n + 1
        m = self.next32() * bound
        if m & M32 < bound:
            threshold = (M32 - n) % bound
            while m & M32 < threshold:
                m = self.next32() * bound
        return m >> 32


# -------------------------------------------------------------- links (WIRE.md §5.3)

class Link:
    """The receiver's side of one link: each step's fate, and which sent value is held."""

    def __init__(self, spec: dict[str, Any], seed: int, src: int, dst: int) -> None:
        self.spec = spec
        self.rng = Generator([seed, src, dst, 17])
        self.bad = False
        self.pending: list[tuple[int, int]] = []  # (arrival step, send step)
        self.newest: int | None = None  # the send step of the newest usable value

    def fate(self, k: int) -> tuple[str, bool]:
        """The fate of the value sent at k; whether a newer value is now usable."""
        spec, rng = self.spec, self.rng
        if spec["model"] == "gilbert_elliott":
            lost = rng.random() < (spec["loss_bad"] if self.bad else spec["loss_good"])
            if rng.random() < (spec["p_bad_good"] if self.bad else spec["p_good_bad"]):
                self.bad = not self.bad
        else:
            lost = spec["p"] > 0 and rng.random() < spec["p"]
        delay = spec["delay"]
        if spec["jitter"] > 0:
            delay += rng.integer(spec["jitter"])
        if lost:
            fate = "dropped"
        else:
            fate = "delivered" if delay == 0 else "delayed"
            bisect.insort(self.pending, (k + delay, k))
        newer = False
        while self.pending and self.pending[0][0] <= k:
            _arrival, sent = self.pending.pop(0)
            if self.newest is None or sent > self.newest:
                self.newest, newer = sent, True
        return fate, newer


# ------------------------------------------------------ the controller (WIRE.md §5.4)

class DasLewis:
    def __init__(self, scenario: dict[str, Any], i: int, in_edges: list[tuple[int, float]],
                 b: float) -> None:
        get = scenario.get
        if get("control.protocol", "das-lewis") != "das-lewis":
            raise SystemExit(f"conformance agent: control.protocol {get('control.protocol')!r} "
                             "is not written here (only das-lewis)")
        # the gains in force: the file's, or with "theorem" and "sampled" the run's (§5.1)
        gains = "control." if get("control.gains", "scenario") == "scenario" else "control.resolved."
        if gains + "c" not in scenario:
            raise SystemExit(f"conformance agent: control.gains {get('control.gains')!r} and no "
                             "control.resolved.c in the orchestrator's scenario")
        self.c, self.lam = scenario[gains + "c"], scenario[gains + "lambda"]
        self.kappa, self.pi = scenario["control.kappa"], scenario[gains + "adaptation_gain"]
        self.slope, self.h = scenario["control.slope"], scenario["simulation.step"]
        self.b, self.d = b, 0
        for _j, a in in_edges:
            self.d += a
        self.p = lyapunov_weight(scenario, i)
        rng = Generator([scenario["simulation.seed"], i, 2885])
        s, neurons = scenario["control.input_scale"], scenario["control.neurons"]
        v = [(rng.uniform(-s, s), rng.uniform(-s, s)) for _ in range(neurons)]
        self.units = [(vq, vqd, rng.uniform(-s, s)) for vq, vqd in v]
        self.weights = [0.0] * neurons

    def step(self, own: tuple[float, float], neighbours: list[tuple[float, tuple[float, float]]],
             leader: tuple[float, float] | None) -> dict[str, Any]:
        q, qd = own
        e1, e2 = 0.0, 0.0
        for a, x in neighbours:
            e1 += a * (x[0] - q)
        if leader is not None:
            e1 += self.b * (leader[0] - q)
        for a, x in neighbours:
            e2 += a * (x[1] - qd)
        if leader is not None:
            e2 += self.b * (leader[1] - qd)
        r = e2 + self.lam * e1
        phi = []
        for vq, vqd, beta in self.units:
            try:
                decay = math.exp(-self.slope * (vq * q + vqd * qd + beta))
            except OverflowError:
                decay = math.inf
            phi.append(1.0 / (1.0 + decay))
        f_hat = 0.0
        for w, p in zip(self.weights, phi, strict=True):
            f_hat += w * p
        u = self.c * r - f_hat + (self.lam / (self.d + self.b)) * e2
        used = self.weights
        g = r * self.p * (self.d + self.b)
        a = self.kappa * self.pi * self.h
        if a == 0.0:
            self.weights = [w - (self.pi * self.h) * (p * g) for w, p in zip(used, phi, strict=True)]
        else:
            decay, gain = math.exp(-a), -math.expm1(-a) / self.kappa
            self.weights = [decay * w - gain * (p * g) for w, p in zip(used, phi, strict=True)]
        return {"u": u, "e1": e1, "e2": e2, "r": r, "f_hat": f_hat, "W": used}


def graph_of(scenario: dict[str, Any]) -> tuple[int, list[tuple[int, int, float]], list[float]]:
    """(N, [(j, i, a_ij)], [b_1..b_N]) from the scenario's graph keys (WIRE.md §5.1)."""
    n, edges = scenario["graph.followers"], scenario["graph.edges"]
    if not isinstance(edges, list):
        raise SystemExit("conformance agent: graph.edges came as a digest (a large graph): "
                         "give this agent the scenario file")
    weights = scenario["graph.weights"]
    weights = weights if isinstance(weights, list) else [weights] * len(edges)
    b = [float(scenario.get(f"graph.pinned.{i}", 0.0)) for i in range(1, n + 1)]
    return n, [(j, i, float(w)) for (j, i), w in zip(edges, weights, strict=True)], b


def lyapunov_weight(scenario: dict[str, Any], i: int) -> float:
    form = scenario["control.lyapunov_weights"]
    if form == "local":
        return 1.0
    n, edges, b = graph_of(scenario)
    adjacency = np.zeros((n, n))
    for j, dst, w in edges:
        adjacency[dst - 1, j - 1] = w
    m = np.diag(adjacency.sum(axis=1)) - adjacency + np.diag(np.asarray(b))
    q = np.linalg.solve(m, np.ones(n))
    if form == "chapter":
        return float(1.0 / q[i - 1])
    w = np.linalg.solve(m.T, np.ones(n))
    return float(w[i - 1] / q[i - 1])


def link_spec(scenario: dict[str, Any], src: int, dst: int) -> dict[str, Any]:
    names = ("model", "p", "p_good_bad", "p_bad_good", "loss_good", "loss_bad", "delay", "jitter")
    own = f'links."{src}->{dst}".'
    return {name: scenario.get(own + name, scenario[f"links.default.{name}"]) for name in names}
