"""Graph maths of docs/PROTOCOL.md §1 (agents/graph.py) against hand computations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.graph import (
    Graph,
    GraphError,
    adjacency_matrix,
    check_spanning_tree,
    degree_matrix,
    laplacian,
    lemma3_q,
    lemma3_w,
    lyapunov_p,
    lyapunov_q,
    strongly_connected,
    theorem_gains,
    unreachable_from_leader,
)

# A 3-node chain 1 -> 2 -> 3, the leader pinned to 1.
CHAIN = Graph(followers=3, edges=((1, 2, 1.0), (2, 3, 1.0)), pinning=(1.0, 0.0, 0.0))

# The `default`/`paper` graph (scenarios/*.toml): ring 1→2→3→4→5→1, chords 3→1, 4→2, pinned to 3.
PAPER_EDGES = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1), (3, 1), (4, 2)]
PAPER = Graph(
    followers=5, edges=tuple((j, i, 1.0) for j, i in PAPER_EDGES), pinning=(0, 0, 1.0, 0, 0)
)

# docs/PROTOCOL.md §1's counterexample to the printed Lemma 3 (edges j -> i), pinned to 3.
COUNTER_EDGES = [(2, 1), (3, 2), (4, 2), (5, 2), (1, 3), (1, 4), (1, 5)]
COUNTER = Graph(
    followers=5, edges=tuple((j, i, 1.0) for j, i in COUNTER_EDGES), pinning=(0, 0, 1.0, 0, 0)
)


def _arrays(graph: Graph) -> tuple[np.ndarray, np.ndarray]:
    return graph.A, np.asarray(graph.pinning, dtype=float)


def test_chain_matrices_by_hand() -> None:
    a, b = _arrays(CHAIN)
    np.testing.assert_array_equal(a, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])  # a_21 = a_32 = 1
    np.testing.assert_array_equal(degree_matrix(a), np.diag([0, 1, 1]))
    np.testing.assert_array_equal(laplacian(a), [[0, 0, 0], [-1, 1, 0], [0, -1, 1]])
    np.testing.assert_array_equal(CHAIN.B, np.diag([1, 0, 0]))
    # (L+B) q = 1 is lower bidiagonal: q1 = 1, q2 = 1 + q1, q3 = 1 + q2.
    np.testing.assert_allclose(lemma3_q(a, b), [1, 2, 3])
    # (L+B)ᵀ w = 1 is upper bidiagonal: w3 = 1, w2 = 1 + w3, w1 = 1 + w2.
    np.testing.assert_allclose(lemma3_w(a, b), [3, 2, 1])
    np.testing.assert_allclose(lyapunov_p(a, b, "corrected"), np.diag([3, 1, 1 / 3]))
    np.testing.assert_allclose(lyapunov_p(a, b, "chapter"), np.diag([1, 1 / 2, 1 / 3]))
    # Q = P(L+B) + (L+B)ᵀP with P(L+B) = [[3,0,0],[-1,1,0],[0,-1/3,1/3]].
    np.testing.assert_allclose(
        lyapunov_q(a, b, "corrected"), [[6, -1, 0], [-1, 2, -1 / 3], [0, -1 / 3, 2 / 3]]
    )
    np.testing.assert_allclose(
        lyapunov_q(a, b, "chapter"), [[2, -1 / 2, 0], [-1 / 2, 1, -1 / 3], [0, -1 / 3, 2 / 3]]
    )


def test_graph_accessors() -> None:
    assert PAPER.in_neighbours(1) == [(5, 1.0), (3, 1.0)]
    assert PAPER.out_neighbours(4) == [5, 2]
    assert [PAPER.in_degree(i) for i in range(1, 6)] == [2, 2, 1, 1, 1]
    assert PAPER.pinning_gain(3) == 1.0 and PAPER.pinning_gain(1) == 0.0
    weighted = adjacency_matrix(2, ((1, 2, 0.5), (2, 1, 2.0)))
    np.testing.assert_array_equal(weighted, [[0, 2.0], [0.5, 0]])


def test_paper_graph_by_hand() -> None:
    a, b = _arrays(PAPER)
    expected_a = np.zeros((5, 5))
    for j, i in PAPER_EDGES:
        expected_a[i - 1, j - 1] = 1.0
    np.testing.assert_array_equal(a, expected_a)
    np.testing.assert_array_equal(np.diag(degree_matrix(a)), [2, 2, 1, 1, 1])
    # (L+B)q = 1 row by row: 2q1−q5−q3 = 1, 2q2−q1−q4 = 1, 2q3−q2 = 1, q4−q3 = 1, q5−q4 = 1.
    q = np.array([17 / 4, 9 / 2, 11 / 4, 15 / 4, 19 / 4])
    np.testing.assert_allclose(lemma3_q(a, b), q)
    # (L+B)ᵀw = 1 column by column: 2w1−w2, 2w2−w3, 2w3−w4−w1, w4−w5−w2, w5−w1 all = 1.
    w = np.array([2, 3, 5, 7, 3])
    np.testing.assert_allclose(lemma3_w(a, b), w)
    np.testing.assert_allclose(np.diag(lyapunov_p(a, b)), w / q)
    assert np.linalg.eigvalsh(lyapunov_q(a, b, "corrected")).min() > 0
    assert strongly_connected(PAPER)
    assert unreachable_from_leader(PAPER) == []


def test_printed_lemma3_fails_on_the_counterexample() -> None:
    a, b = _arrays(COUNTER)
    np.testing.assert_allclose(lemma3_q(a, b), [13, 12, 7, 14, 14])
    chapter_min = np.linalg.eigvalsh(lyapunov_q(a, b, "chapter")).min()
    assert chapter_min == pytest.approx(-0.016, abs=5e-4)
    assert chapter_min < 0  # P = diag(1/q_i) does not make Q positive definite
    assert np.linalg.eigvalsh(lyapunov_q(a, b, "corrected")).min() > 1e-3
    assert strongly_connected(COUNTER)


def test_unknown_p_form() -> None:
    a, b = _arrays(CHAIN)
    with pytest.raises(ValueError, match="unknown P form"):
        lyapunov_p(a, b, "printed")


def test_unreachable_nodes_are_named() -> None:
    graph = Graph(followers=4, edges=((1, 2, 1.0), (4, 3, 1.0)), pinning=(1.0, 0, 0, 0))
    assert unreachable_from_leader(graph) == [3, 4]
    with pytest.raises(GraphError, match=r"follower\(s\) 3, 4 cannot be reached"):
        check_spanning_tree(graph)
    unpinned = Graph(followers=2, edges=((1, 2, 1.0), (2, 1, 1.0)), pinning=(0.0, 0.0))
    with pytest.raises(GraphError, match="no follower is pinned"):
        check_spanning_tree(unpinned)
    check_spanning_tree(CHAIN)  # a spanning tree suffices


def test_a_negligible_pinning_gain_is_refused_not_a_singular_matrix() -> None:
    """Found by the scenario property test: b_3 = 4e-254 reaches every follower, yet L + B is
    singular in floating point and Lemma 3's solve raised LinAlgError."""
    ring = ((1, 2, 1.0), (2, 3, 1.0), (3, 1, 1.0))
    tiny = Graph(followers=3, edges=ring, pinning=(0.0, 0.0, 4.0687214492356634e-254))
    with pytest.raises(GraphError, match=r"L \+ B is singular to working precision .* b_3=4.06872e-254"):
        check_spanning_tree(tiny)
    check_spanning_tree(Graph(followers=3, edges=ring, pinning=(0.0, 0.0, 1e-6)))  # small, not nil


def test_strongly_connected() -> None:
    assert not strongly_connected(CHAIN)
    ring = Graph(followers=3, edges=((1, 2, 1.0), (2, 3, 1.0), (3, 1, 1.0)), pinning=(1, 0, 0))
    assert strongly_connected(ring)
    assert strongly_connected(Graph(followers=1, edges=(), pinning=(1.0,)))


def test_theorem_gains_chain_by_hand() -> None:
    tg = theorem_gains(CHAIN, "corrected")
    # σ_min(D+B) = σ_min(I) = 1, σ_max(P) = 3, σ_max(A) = 1 (a shift): λ = 1/3   (31)
    assert tg.lam == pytest.approx(1 / 3)
    q_matrix = np.array([[6, -1, 0], [-1, 2, -1 / 3], [0, -1 / 3, 2 / 3]])
    eig_min = float(np.linalg.eigvalsh(q_matrix).min())
    assert tg.sigma_min_q == pytest.approx(eig_min)
    assert tg.c == pytest.approx(2 / eig_min * (3 + 1 / 3))  # (32): (2/σ_min(Q))(1/λ + λ)
    assert tg.kappa_max == pytest.approx(1 / 3 - 1)  # κ ≤ λ − 1: empty interval here
    assert tg.kappa_min_over_phi_max == pytest.approx(0.5 * 3 * 1)
    # L+B = I − (shift): σ_min from the singular values of the hand matrix
    lb = np.array([[1, 0, 0], [-1, 1, 0], [0, -1, 1]])
    assert tg.sigma_min_lb == pytest.approx(np.linalg.svd(lb, compute_uv=False).min())
    chapter = theorem_gains(CHAIN, "chapter")
    assert chapter.lam == pytest.approx(1.0)  # σ_max(diag(1, 1/2, 1/3)) = 1


def test_theorem_gains_without_edges() -> None:
    tg = theorem_gains(Graph(followers=2, edges=(), pinning=(1.0, 2.0)))
    assert tg.lam == float("inf")


@st.composite
def spanning_tree_graphs(draw: st.DrawFn) -> Graph:
    """Random digraphs containing a spanning tree rooted at the leader."""
    n = draw(st.integers(min_value=1, max_value=8))
    order = draw(st.permutations(list(range(1, n + 1))))
    weight = st.floats(min_value=0.05, max_value=20.0, allow_nan=False)
    edges: dict[tuple[int, int], float] = {}
    for position in range(1, n):  # every node after the root hangs off an earlier one
        parent = order[draw(st.integers(min_value=0, max_value=position - 1))]
        edges[(parent, order[position])] = draw(weight)
    extra = draw(st.lists(st.tuples(st.integers(1, n), st.integers(1, n)), max_size=3 * n))
    for j, i in extra:
        if j != i:
            edges[(j, i)] = draw(weight)
    pinning = [0.0] * n
    pinning[order[0] - 1] = draw(weight)
    for i in draw(st.lists(st.integers(1, n), max_size=n)):
        pinning[i - 1] = draw(weight)
    return Graph(
        followers=n, edges=tuple((j, i, w) for (j, i), w in edges.items()), pinning=tuple(pinning)
    )


@settings(max_examples=300, deadline=None)
@given(spanning_tree_graphs())
def test_corrected_q_is_positive_definite(graph: Graph) -> None:
    assert unreachable_from_leader(graph) == []
    a, b = _arrays(graph)
    q, w = lemma3_q(a, b), lemma3_w(a, b)
    assert (q > 0).all() and (w > 0).all()
    q_matrix = lyapunov_q(a, b, "corrected")
    np.testing.assert_allclose(q_matrix, q_matrix.T, atol=1e-12 * np.abs(q_matrix).max())
    eigenvalues = np.linalg.eigvalsh(q_matrix)
    assert eigenvalues.min() > 1e-9 * eigenvalues.max()
