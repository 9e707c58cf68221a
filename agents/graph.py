"""Graph maths of docs/PROTOCOL.md §1: adjacency, degrees, Laplacian, pinning, Lemma 3.

Nodes are numbered as in the chapter: followers 1..N, the leader 0. Matrices
are indexed 0..N-1 for followers 1..N. An edge (j, i) means node i receives
from node j, so it sets a_ij > 0.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


class GraphError(ValueError):
    """A graph that the protocol cannot run on; the message names the nodes."""


@dataclass(frozen=True)
class Graph:
    """The communication graph of the followers plus the leader's pinning."""

    followers: int
    edges: tuple[tuple[int, int, float], ...]  # (j, i, a_ij): i receives from j
    pinning: tuple[float, ...]  # b_1..b_N

    @property
    def A(self) -> np.ndarray:  # noqa: N802 - the textbook's name
        return adjacency_matrix(self.followers, self.edges)

    @property
    def B(self) -> np.ndarray:  # noqa: N802
        return np.diag(np.asarray(self.pinning, dtype=float))

    def in_neighbours(self, i: int) -> list[tuple[int, float]]:
        """(j, a_ij) for every edge j -> i, in edge-list order."""
        return [(j, w) for (j, dst, w) in self.edges if dst == i]

    def out_neighbours(self, j: int) -> list[int]:
        return [i for (src, i, _w) in self.edges if src == j]

    def in_degree(self, i: int) -> float:
        """d_i = Σ_j a_ij."""
        return float(sum(w for _j, w in self.in_neighbours(i)))

    def pinning_gain(self, i: int) -> float:
        return float(self.pinning[i - 1])


def adjacency_matrix(followers: int, edges: tuple[tuple[int, int, float], ...]) -> np.ndarray:
    """A = [a_ij], a_ij > 0 iff there is an edge j -> i (docs/PROTOCOL.md §1)."""
    adjacency = np.zeros((followers, followers))
    for j, i, weight in edges:
        adjacency[i - 1, j - 1] = weight
    return adjacency


def degree_matrix(adjacency: np.ndarray) -> np.ndarray:
    """D = diag(d_i), d_i = Σ_j a_ij (in-degree)."""
    return np.diag(adjacency.sum(axis=1))


def laplacian(adjacency: np.ndarray) -> np.ndarray:
    """L = D − A."""
    return degree_matrix(adjacency) - adjacency


def lemma3_q(adjacency: np.ndarray, pinning: np.ndarray) -> np.ndarray:
    """q = (L+B)⁻¹ 1 (Lemma 3)."""
    lb = laplacian(adjacency) + np.diag(pinning)
    return np.linalg.solve(lb, np.ones(len(pinning)))


def lemma3_w(adjacency: np.ndarray, pinning: np.ndarray) -> np.ndarray:
    """w = (L+B)⁻ᵀ 1, the left vector that the printed Lemma 3 omits (Qu 2009)."""
    lb = laplacian(adjacency) + np.diag(pinning)
    return np.linalg.solve(lb.T, np.ones(len(pinning)))


def lyapunov_p(adjacency: np.ndarray, pinning: np.ndarray, form: str = "corrected") -> np.ndarray:
    """P of Lemma 3.

    ``form="corrected"``: P = diag(w_i / q_i), the standard M-matrix result
    (docs/PROTOCOL.md §1). ``form="chapter"``: P = diag(1 / q_i) as the chapter prints
    it, which is not positive definite for every strongly connected graph.
    """
    q = lemma3_q(adjacency, pinning)
    if form == "chapter":
        return np.diag(1.0 / q)
    if form == "corrected":
        return np.diag(lemma3_w(adjacency, pinning) / q)
    raise ValueError(f"unknown P form {form!r}: use 'corrected' or 'chapter'")


def lyapunov_q(adjacency: np.ndarray, pinning: np.ndarray, form: str = "corrected") -> np.ndarray:
    """Q = P(L+B) + (L+B)ᵀP (Lemma 3)."""
    p = lyapunov_p(adjacency, pinning, form)
    lb = laplacian(adjacency) + np.diag(pinning)
    return p @ lb + lb.T @ p


def unreachable_from_leader(graph: Graph) -> list[int]:
    """Followers with no directed path from the leader (breadth-first search)."""
    pinned = [i for i in range(1, graph.followers + 1) if graph.pinning_gain(i) > 0]
    reached = set(pinned)
    queue = deque(pinned)
    while queue:
        j = queue.popleft()
        for i in graph.out_neighbours(j):
            if i not in reached:
                reached.add(i)
                queue.append(i)
    return [i for i in range(1, graph.followers + 1) if i not in reached]


def strongly_connected(graph: Graph) -> bool:
    """True if every follower reaches every other over follower edges."""
    adjacency = graph.A > 0
    n = graph.followers
    for start in range(n):
        seen = {start}
        queue = deque([start])
        while queue:
            j = queue.popleft()
            for i in np.flatnonzero(adjacency[:, j]):
                if i not in seen:
                    seen.add(int(i))
                    queue.append(int(i))
        if len(seen) < n:
            return False
    return True


MAX_CONDITION = 1e12  # of L + B: beyond this, (L+B)⁻¹ has fewer than ~4 correct digits


def check_spanning_tree(graph: Graph) -> None:
    """Raise GraphError naming the followers the leader cannot reach."""
    if not any(b > 0 for b in graph.pinning):
        raise GraphError("no follower is pinned to the leader (every b_i is 0)")
    missing = unreachable_from_leader(graph)
    if missing:
        names = ", ".join(str(i) for i in missing)
        raise GraphError(f"follower(s) {names} cannot be reached from the leader")
    # reachable in exact arithmetic, yet L + B singular in floating point: a pinning gain so
    # small (1e-254) that it pins nothing; Lemma 3's q and P would be infinite or NaN
    lb = laplacian(graph.A) + np.diag(graph.pinning)
    condition = float(np.linalg.cond(lb))
    if not condition < MAX_CONDITION:
        gains = ", ".join(f"b_{i}={b:g}" for i, b in enumerate(graph.pinning, 1) if b > 0)
        raise GraphError(f"L + B is singular to working precision (condition number "
                         f"{condition:.3g}, limit {MAX_CONDITION:g}) with pinning gains {gains}: "
                         f"pin with a gain that is not negligible next to the edge weights")


@dataclass(frozen=True)
class TheoremGains:
    """The sufficient gains of Theorem 1, eqs. (31)-(32)."""

    lam: float
    c: float
    kappa_min_over_phi_max: float  # κ ≥ ½ φ_M σ_max(P) σ_max(A), per unit φ_M
    kappa_max: float  # κ ≤ λ − 1
    sigma_min_q: float
    sigma_min_lb: float


def theorem_gains(graph: Graph, p_form: str = "corrected") -> TheoremGains:
    """λ and c of (31)-(32) and the κ interval they admit."""
    a = graph.A
    b = np.asarray(graph.pinning, dtype=float)
    p = lyapunov_p(a, b, p_form)
    q_matrix = lyapunov_q(a, b, p_form)
    sigma = np.linalg.svd
    sigma_max_p = float(sigma(p, compute_uv=False).max())
    sigma_max_a = float(sigma(a, compute_uv=False).max()) if a.any() else 0.0
    sigma_min_db = float(sigma(degree_matrix(a) + np.diag(b), compute_uv=False).min())
    lam = sigma_min_db / (sigma_max_p * sigma_max_a) if sigma_max_a > 0 else float("inf")  # (31)
    eig_min_q = float(np.linalg.eigvalsh(q_matrix).min())
    c = (2.0 / eig_min_q) * (1.0 / lam + lam) if eig_min_q > 0 else float("nan")  # (32)
    lb = laplacian(a) + np.diag(b)
    return TheoremGains(
        lam=lam,
        c=c,
        kappa_min_over_phi_max=0.5 * sigma_max_p * sigma_max_a,
        kappa_max=lam - 1.0,
        sigma_min_q=eig_min_q,
        sigma_min_lb=float(sigma(lb, compute_uv=False).min()),
    )
