"""lambda_2 without BLAS (rendezvous.core.spectral) against closed forms and LAPACK."""

import numpy as np
import pytest

from rendezvous.core.spectral import lambda2_of_adjacency, lambda2_stack, laplacian_lambda2


def _adj(n, edges, directed=False):
    a = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        a[i, j] = True
        if not directed:
            a[j, i] = True
    return a


def _path(n):
    return _adj(n, [(i, i + 1) for i in range(n - 1)])


def _cycle(n):
    return _adj(n, [(i, (i + 1) % n) for i in range(n)])


@pytest.mark.parametrize("n", [2, 3, 7, 13, 40])
def test_closed_forms(n):
    # path P_n: 2 (1 - cos(pi / n)); cycle C_n: 2 (1 - cos(2 pi / n)); complete K_n: n;
    # star: 1 (the hub joined to n - 1 leaves)
    assert laplacian_lambda2(_path(n)) == pytest.approx(2 * (1 - np.cos(np.pi / n)), rel=1e-13)
    if n >= 3:
        assert laplacian_lambda2(_cycle(n)) == pytest.approx(2 * (1 - np.cos(2 * np.pi / n)),
                                                             rel=1e-13)
    full = ~np.eye(n, dtype=bool)
    assert laplacian_lambda2(full) == pytest.approx(n, rel=1e-14)
    star = _adj(n, [(0, k) for k in range(1, n)])
    assert laplacian_lambda2(star) == pytest.approx(1.0 if n > 2 else 2.0, rel=1e-13)


def test_complete_bipartite_is_the_smaller_side():
    # K_{3,5}: Laplacian eigenvalues 0, 3 (x4), 5 (x2), 8: lambda_2 = 3
    a = _adj(8, [(i, j) for i in range(3) for j in range(3, 8)])
    assert laplacian_lambda2(a) == pytest.approx(3.0, rel=1e-13)


def test_a_disconnected_graph_is_exactly_zero():
    two_paths = _adj(7, [(0, 1), (1, 2), (3, 4), (4, 5), (5, 6)])
    assert laplacian_lambda2(two_paths) == 0.0
    isolated = _path(6)
    isolated[5, 4] = isolated[4, 5] = False  # robot 5 alone
    assert laplacian_lambda2(isolated) == 0.0
    assert laplacian_lambda2(np.zeros((1, 1), dtype=bool)) == 0.0


def test_a_directed_edge_counts_once_and_self_loops_do_not_count():
    # the sensed graph is directed; its undirected version (either direction) is used
    one_way = _adj(5, [(1, 0), (1, 2), (3, 2), (4, 3)], directed=True)
    loops = one_way.copy()
    np.fill_diagonal(loops, True)
    want = 2 * (1 - np.cos(np.pi / 5))  # the path of 5
    assert laplacian_lambda2(one_way) == pytest.approx(want, rel=1e-13)
    assert laplacian_lambda2(loops) == laplacian_lambda2(one_way)


@pytest.mark.parametrize("n,p", [(6, 0.5), (31, 0.2), (120, 0.05), (400, 0.02)])
def test_random_graphs_agree_with_lapack(n, p):
    rng = np.random.default_rng(n)
    checked = 0
    for _ in range(6):
        a = rng.random((n, n)) < p
        a |= a.T
        np.fill_diagonal(a, False)
        lap = np.diag(a.sum(axis=1)) - a.astype(float)
        ev = np.linalg.eigvalsh(lap)
        want = ev[1] if ev[1] > 1e-9 else 0.0
        got = laplacian_lambda2(a)
        # both are backward stable: a few n * eps * |L| apart
        assert got == pytest.approx(want, abs=n * 1e-15 * ev[-1]), (n, got, want)
        checked += want > 0
    assert checked >= 3  # most samples are connected graphs


def test_the_stack_reuses_equal_samples_and_matches_one_by_one():
    rng = np.random.default_rng(3)
    graphs = [rng.random((9, 9)) < 0.4 for _ in range(4)]
    order = [0, 0, 1, 1, 1, 2, 0, 3, 3]
    stack = np.stack([graphs[k] for k in order])
    got = lambda2_stack(stack)
    want = [laplacian_lambda2(graphs[k]) for k in order]
    np.testing.assert_array_equal(got, want)
    assert lambda2_of_adjacency(graphs[1].astype(int)) == want[2]
