"""Algebraic connectivity (lambda_2 of a graph Laplacian) with the same bits on every CPU.

LAPACK's ``eigvalsh`` (through OpenBLAS) picks its kernels by CPU, so the last bits
of lambda_2 differed between machines, and so did every recorded ``lambda2`` array
and the ``lambda2_min`` / ``lambda2_final`` metrics. These kernels use no BLAS and
no libm: only IEEE ``+ - * /`` and ``sqrt`` (each correctly rounded), in a fixed
order, compiled without fastmath, so a graph gives the same lambda_2 on any x86-64
CPU (``tests/test_portability.py`` emulates other CPUs to check it).

The method: a connected-components pass (a disconnected graph has lambda_2 = 0
exactly, and is reported so); Householder reduction of the Laplacian to a
symmetric tridiagonal matrix T with the same eigenvalues (Golub and Van Loan,
*Matrix Computations*, 4th ed., Alg. 8.3.1); bisection on T's Sturm sequence
(the count of its eigenvalues below x, as LAPACK's ``dstebz``) to the last bit,
for the second-smallest eigenvalue. Both steps are backward stable: lambda_2
agrees with ``numpy.linalg.eigvalsh`` to about ``n * eps * max degree``.
Cost: (4/3) N^3 flops for the reduction, ~60 Sturm counts of N steps each.
"""

from __future__ import annotations

import numpy as np

from .kernels import njit

__all__ = ["laplacian_lambda2", "lambda2_of_adjacency", "lambda2_stack"]

_MAX_BISECTIONS = 200  # a double halves to adjacent floats in < 2100 steps; 200 is ample
"""Bisection steps at most; the interval stops shrinking (adjacent floats) long before."""


@njit
def _connected(adj):
    """True when the undirected graph of the (N, N) bool matrix ``adj`` is connected."""
    n = adj.shape[0]
    seen = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    seen[0] = True
    stack[0] = 0
    top = 1
    count = 1
    while top > 0:
        top -= 1
        i = stack[top]
        for j in range(n):
            if not seen[j] and (adj[i, j] or adj[j, i]):
                seen[j] = True
                stack[top] = j
                top += 1
                count += 1
    return count == n


@njit
def _tridiagonalize(a, d, e):
    """Reduce the symmetric (N, N) float matrix ``a`` to tridiagonal form (its lower
    triangle is read and overwritten; the strict upper triangle is not used).

    On return ``d`` (N,) holds T's diagonal and ``e`` (N - 1,) its off-diagonal.
    """
    n = a.shape[0]
    v = np.empty(n)
    p = np.empty(n)
    for k in range(n - 2):
        m = k + 1
        norm2 = 0.0
        for i in range(m, n):
            norm2 += a[i, k] * a[i, k]
        d[k] = a[k, k]
        if norm2 == 0.0:
            e[k] = 0.0
            continue
        norm = np.sqrt(norm2)
        alpha = -norm if a[m, k] >= 0.0 else norm
        # v = x - alpha e_1 (no cancellation: alpha has the sign opposite to x_1)
        vnorm2 = 0.0
        for i in range(m, n):
            v[i] = a[i, k]
        v[m] -= alpha
        for i in range(m, n):
            vnorm2 += v[i] * v[i]
        e[k] = alpha
        beta = 2.0 / vnorm2
        # p = beta A22 v; w = p - (beta/2)(v.p) v; A22 -= v w' + w v' (lower triangle
        # only: A22 is symmetric, and its row i left of the diagonal is read as column i)
        for i in range(m, n):
            p[i] = 0.0
        for i in range(m, n):
            s = 0.0
            vi = v[i]
            for j in range(m, i):
                aij = a[i, j]
                s += aij * v[j]
                p[j] += aij * vi
            p[i] += s + a[i, i] * vi
        vp = 0.0
        for i in range(m, n):
            p[i] *= beta
            vp += v[i] * p[i]
        kk = 0.5 * beta * vp
        for i in range(m, n):
            p[i] -= kk * v[i]
        for i in range(m, n):
            for j in range(m, i + 1):
                a[i, j] -= v[i] * p[j] + p[i] * v[j]
    if n >= 2:
        d[n - 2] = a[n - 2, n - 2]
        e[n - 2] = a[n - 1, n - 2]
    d[n - 1] = a[n - 1, n - 1]


@njit
def _count_below(d, e2, x, pivmin):
    """How many eigenvalues of the tridiagonal matrix (diagonal ``d``, squared
    off-diagonal ``e2``) are smaller than ``x`` (Sturm sequence, Sylvester's law)."""
    count = 0
    q = d[0] - x
    if abs(q) < pivmin:
        q = -pivmin
    if q < 0.0:
        count += 1
    for i in range(1, d.shape[0]):
        q = (d[i] - x) - e2[i - 1] / q
        if abs(q) < pivmin:
            q = -pivmin
        if q < 0.0:
            count += 1
    return count


@njit
def laplacian_lambda2(adj):
    """lambda_2 of the Laplacian of the undirected graph of ``adj``.

    Args:
      adj: (N, N) bool adjacency; an edge where either ``adj[i, j]`` or ``adj[j, i]``
        is set; the diagonal (self-loops) is ignored.

    Returns:
      lambda_2 >= 0 (float); exactly 0.0 for a disconnected graph or N < 2.
    """
    n = adj.shape[0]
    if n < 2 or not _connected(adj):
        return 0.0
    lap = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j and (adj[i, j] or adj[j, i]):
                lap[i, j] = -1.0
                lap[i, i] += 1.0
    d = np.empty(n)
    e = np.empty(n - 1)
    _tridiagonalize(lap, d, e)
    e2 = np.empty(n - 1)
    lo = d[0]
    hi = d[0]
    emax2 = 0.0
    for i in range(n):  # Gershgorin bounds of T
        r = 0.0
        if i > 0:
            r += abs(e[i - 1])
        if i < n - 1:
            r += abs(e[i])
            e2[i] = e[i] * e[i]
            if e2[i] > emax2:
                emax2 = e2[i]
        if d[i] - r < lo:
            lo = d[i] - r
        if d[i] + r > hi:
            hi = d[i] + r
    pivmin = 2.2250738585072014e-308 * max(1.0, emax2)
    lo = lo - 1e-12 * (hi - lo) - pivmin
    hi = hi + 1e-12 * (hi - lo) + pivmin
    for _ in range(_MAX_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if _count_below(d, e2, mid, pivmin) >= 2:  # lambda_2 < mid
            hi = mid
        else:
            lo = mid
    lam = 0.5 * (lo + hi)
    return lam if lam > 0.0 else 0.0


@njit
def lambda2_stack(adj):
    """lambda_2 of each graph of a (T, N, N) bool adjacency stack, (T,) float.

    A sample equal to the one before reuses its value (the same graph gives the
    same bits): neighbour sets change rarely, so most samples cost an N^2 compare.
    """
    t = adj.shape[0]
    n = adj.shape[1]
    out = np.zeros(t)
    for s in range(t):
        same = s > 0
        if same:
            for i in range(n):
                for j in range(n):
                    if adj[s, i, j] != adj[s - 1, i, j]:
                        same = False
                        break
                if not same:
                    break
        out[s] = out[s - 1] if same else laplacian_lambda2(adj[s])
    return out


def lambda2_of_adjacency(adj) -> float:
    """:func:`laplacian_lambda2` of an (N, N) array-like (cast to bool)."""
    return float(laplacian_lambda2(np.ascontiguousarray(adj, dtype=np.bool_)))
