"""Navigation functions: analytic gradient and Hessian against central finite
differences at >= 500 random valid states; stability far out and with many
neighbours."""

import warnings

import numpy as np
import pytest

from rendezvous.core.navigation import (
    NavParams,
    barrier_gains,
    collision_weight,
    connectivity_weight,
    dipolar,
    dipolar_value,
    follower,
    follower_value,
    log_sigmoid,
    sigmoid,
)

P = NavParams()  # the paper's simulation constants
H = 1e-5


def _fd_grad(f, p):
    g = np.zeros(2)
    for k in range(2):
        e = np.zeros(2)
        e[k] = H
        g[k] = (f(p + e) - f(p - e)) / (2 * H)
    return g


def _fd_hess(grad_f, p):
    cols = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = H
        cols.append((grad_f(p + e) - grad_f(p - e)) / (2 * H))
    return np.stack(cols, axis=1)


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def _dipolar_states(rng, n, rw):
    r = rw * np.sqrt(rng.uniform(0.0004, 0.96, n))
    a = rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


@pytest.mark.parametrize("rw,theta", [(50.0, 0.0), (5.0, 0.7), (20.0, -2.0)])
def test_dipolar_derivatives_match_finite_differences(rng, rw, theta):
    params = NavParams(workspace_radius_m=rw)
    goal = np.array([0.3, -0.2]) if rw < 10 else np.array([1.0, 2.0])
    pts = _dipolar_states(rng, 200, rw)
    worst_g = worst_h = 0.0
    for p in pts:
        _, g, hess = dipolar(p, goal, theta, params)
        gn = _fd_grad(lambda q: dipolar(q, goal, theta, params)[0], p)
        hn = _fd_hess(lambda q: dipolar(q, goal, theta, params)[1], p)
        worst_g = max(worst_g, _rel(g, gn))
        worst_h = max(worst_h, _rel(hess, hn))
        assert np.allclose(hess, hess.T, rtol=0, atol=1e-12 * np.abs(hess).max())
    assert worst_g < 1e-6, worst_g
    assert worst_h < 1e-6, worst_h


@pytest.mark.parametrize("with_collision", [False, True])
def test_follower_derivatives_match_finite_differences(rng, with_collision):
    worst_g = worst_h = 0.0
    count = 0
    for _ in range(300):
        m = int(rng.integers(1, 7))
        p = rng.uniform(-3, 3, (1, 2))
        r = rng.uniform(0.05, 1.95, m)
        a = rng.uniform(-np.pi, np.pi, m)
        nbr = p[:, None, :] + (r[:, None] * np.stack([np.cos(a), np.sin(a)], 1))[None]
        nm = np.ones((1, m), bool)
        nm[0, 1:] = rng.random(m - 1) < 0.7
        cm = (rng.random((1, m)) < 0.6) if with_collision else np.zeros((1, m), bool)

        def f(q, nbr=nbr, nm=nm, cm=cm):
            return follower(q[None], nbr, nm, cm, P)

        _, g, hess = f(p[0])
        gn = _fd_grad(lambda q, f=f: f(q)[0][0], p[0])
        hn = _fd_hess(lambda q, f=f: f(q)[1][0], p[0])
        worst_g = max(worst_g, _rel(g[0], gn))
        worst_h = max(worst_h, _rel(hess[0], hn))
        count += 1
    assert count >= 250
    assert worst_g < 1e-6, worst_g
    assert worst_h < 1e-6, worst_h


def test_printed_beta_gradient_has_a_spurious_factor_two():
    """eq. beta_gd prints 2 * sum(db/dd * b_bar / d * (p_i - p_j)); the true
    gradient has no factor 2 (DESIGN.md)."""
    p = np.array([[0.0, 0.0]])
    nbr = np.array([[[1.7, 0.2], [-0.5, 1.6]]])
    nm = np.ones((1, 2), bool)
    cm = np.zeros((1, 2), bool)

    def beta(q):
        d = np.linalg.norm(q - nbr[0], axis=1)
        return np.prod(connectivity_weight(d, P))

    numeric = _fd_grad(beta, p[0])
    k2 = 2 / P.delta2_m * np.log((1 - P.epsilon) / P.epsilon)
    printed = np.zeros(2)
    for j in range(2):
        d = np.linalg.norm(p[0] - nbr[0, j])
        z = k2 * (P.sensing_radius_m - P.delta2_m / 2 - d)
        dbdd = -k2 * np.exp(-z) / (1 + np.exp(-z)) ** 2
        bbar = beta(p[0]) / connectivity_weight(d, P)
        printed += 2 * dbdd * bbar / d * (p[0] - nbr[0, j])
    assert np.allclose(printed, 2 * numeric, rtol=1e-6)
    follower(p, nbr, nm, cm, P)  # and our own gradient is the true one (tested above)


def test_sigmoid_levels_at_the_constraints():
    assert connectivity_weight(P.sensing_radius_m, P) == pytest.approx(P.epsilon)
    assert connectivity_weight(P.sensing_radius_m - P.delta2_m, P) == pytest.approx(1 - P.epsilon)
    assert collision_weight(0.0, P) == pytest.approx(P.epsilon)
    assert collision_weight(P.delta1_m, P) == pytest.approx(1 - P.epsilon)


def test_log_sigmoid_is_stable():
    z = np.array([-1e4, -1000.0, -40.0, 0.0, 40.0, 1000.0, 1e4])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ls = log_sigmoid(z)
        s = sigmoid(z)
    assert np.all(np.isfinite(ls))
    assert ls[0] == pytest.approx(-1e4)
    assert ls[-1] == 0.0
    assert np.allclose(np.exp(ls), s)


def test_far_away_and_many_neighbours_are_finite_without_warnings(rng):
    params = NavParams(workspace_radius_m=1000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # underflow to 0 is exact enough and silent by default; the rest must not happen
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            pts = np.array([[999.0, 0.0], [0.0, -700.0], [0.0, 0.0], [1e-9, 0.0], [5e2, 5e2]])
            phi, g, h = dipolar(pts, (0.0, 0.0), 0.4, params)
            # 1000 neighbours, some at 1000 m, some at R, some close
            m = 1000
            nbr = rng.uniform(-1000, 1000, (1, m, 2))
            nbr[0, :300] = rng.uniform(-1.4, 1.4, (300, 2))
            nbr[0, 300:310] = [[2.0, 0.0]] * 10
            nm = np.ones((1, m), bool)
            cm = np.ones((1, m), bool)
            phi2, g2, h2 = follower(np.zeros((1, 2)), nbr, nm, cm, P)
            phi3, g3, h3 = follower(np.zeros((1, 2)), nbr[:, :310], nm[:, :310], cm[:, :310], P)
    for arr in (phi, g, h, phi2, g2, h2, phi3, g3, h3):
        assert np.all(np.isfinite(arr))
    assert np.all((phi >= 0) & (phi <= 1))
    assert 0 <= phi2[0] <= 1 and 0 <= phi3[0] <= 1


def test_minimum_at_goal_and_on_the_only_neighbour():
    phi, g, _ = dipolar(np.array([1.0, 2.0]), (1.0, 2.0), 0.0, P)
    assert phi == 0.0 and np.all(g == 0.0)
    p = np.array([[0.5, 0.5]])
    phi, g, _ = follower(p, p[:, None, :], np.ones((1, 1), bool), np.zeros((1, 1), bool), P)
    assert phi[0] == 0.0 and np.all(g == 0.0)


def test_follower_without_neighbours_is_zero():
    phi, g, h = follower(np.zeros((1, 2)), np.zeros((1, 2, 2)), np.zeros((1, 2), bool),
                         np.zeros((1, 2), bool), P)
    assert phi[0] == 0 and not g.any() and not h.any()


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="nbr must have shape"):
        follower(np.zeros((2, 2)), np.zeros((3, 1, 2)), np.ones((3, 1), bool),
                 np.ones((3, 1), bool), P)


def test_shape_errors_of_every_argument():
    ok = (np.zeros((2, 2)), np.zeros((2, 1, 2)), np.ones((2, 1), bool), np.ones((2, 1), bool))
    follower(*ok, P)
    for k, bad, what in ((0, np.zeros((2, 3)), "p must have shape"),
                         (0, np.zeros(2), "p must have shape"),
                         (1, np.zeros((2, 1, 3)), "nbr must have shape"),
                         (1, np.zeros((2, 2)), "nbr must have shape"),
                         (2, np.ones((2, 2), bool), "nbr_mask and col_mask must have shape"),
                         (3, np.ones((1, 1), bool), "nbr_mask and col_mask must have shape")):
        args = list(ok)
        args[k] = bad
        with pytest.raises(ValueError, match=what):
            follower(*args, P)


def test_value_helpers_and_unbatched_calls():
    grid = np.stack(np.meshgrid(np.linspace(-3, 3, 4), np.linspace(-2, 2, 3)), axis=-1)
    vals = dipolar_value(grid, (0.5, -0.5), 0.3, P)
    assert vals.shape == (3, 4)
    for idx in np.ndindex(3, 4):
        phi, g, h = dipolar(grid[idx], (0.5, -0.5), 0.3, P)
        assert np.shape(phi) == () and g.shape == (2,) and h.shape == (2, 2)
        assert vals[idx] == pytest.approx(phi, rel=1e-14)  # (batched: 1 ulp)
    nbr = np.array([[[1.0, 0.5], [0.2, -0.3]]])
    nm, cm = np.array([[True, True]]), np.array([[False, True]])
    assert follower_value(np.zeros((1, 2)), nbr, nm, cm, P)[0] == follower(
        np.zeros((1, 2)), nbr, nm, cm, P)[0][0]
    b = dipolar(grid.reshape(-1, 2), (0.5, -0.5), 0.3, P)
    assert b[0].shape == (12,) and b[1].shape == (12, 2) and b[2].shape == (12, 2, 2)


def test_barrier_gains_and_weights_by_hand():
    """k = (2 / delta) log((1 - eps) / eps); b_ij = eps at R, 1/2 at R - delta2/2;
    B_ij = 1/2 at delta1/2."""
    p = NavParams(delta1_m=0.3, delta2_m=0.5, epsilon=0.05, sensing_radius_m=3.0)
    k1, k2 = barrier_gains(p)
    assert k1 == pytest.approx(2 / 0.3 * np.log(19)) and k2 == pytest.approx(2 / 0.5 * np.log(19))
    assert connectivity_weight(3.0 - 0.25, p) == pytest.approx(0.5)
    assert connectivity_weight(3.0, p) == pytest.approx(0.05)
    assert collision_weight(0.15, p) == pytest.approx(0.5)
    assert collision_weight(0.0, p) == pytest.approx(0.05)
    z = np.array([-800.0, -3.0, 0.0, 2.5, 800.0])
    np.testing.assert_allclose(sigmoid(z), [0.0, 1 / (1 + np.exp(3.0)), 0.5,
                                            1 / (1 + np.exp(-2.5)), 1.0], rtol=1e-15)
    np.testing.assert_allclose(log_sigmoid(z), [-800.0, -np.log1p(np.exp(3.0)), -np.log(2.0),
                                                -np.log1p(np.exp(-2.5)), 0.0], rtol=1e-15)


def test_functions_compute_in_double_precision_whatever_the_input():
    """Single-precision or integer positions give the float64 values of the same numbers."""
    p32 = np.array([[-3.3, 1.7], [2.1, -0.4]], dtype=np.float32)
    for got, want in zip(dipolar(p32, np.float32([0.5, 0.2]), 0.3, P),
                         dipolar(p32.astype(float), [float(np.float32(0.5)),
                                                     float(np.float32(0.2))], 0.3, P),
                         strict=True):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)
    ints = dipolar(np.array([[-3, 1], [2, 0]]), np.array([1, 0]), 0.0, P)
    floats = dipolar(np.array([[-3.0, 1.0], [2.0, 0.0]]), [1.0, 0.0], 0.0, P)
    for got, want in zip(ints, floats, strict=True):
        np.testing.assert_array_equal(got, want)
    grid = np.float32([[[0.3, -1.1], [2.2, 0.7]]])
    np.testing.assert_array_equal(dipolar_value(grid, (0, 0), 0.0, P),
                                  dipolar_value(grid.astype(float), (0, 0), 0.0, P))
    nbr32 = np.array([[[0.9, 0.3], [-0.4, 1.1]]], dtype=np.float32)
    own32 = np.float32([[0.1, -0.2]])
    masks = (np.ones((1, 2), bool), np.array([[False, True]]))
    for got, want in zip(follower(own32, nbr32, *masks, P),
                         follower(own32.astype(float), nbr32.astype(float), *masks, P),
                         strict=True):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)


def test_no_neighbour_in_the_set_gives_zero_even_when_the_barriers_underflow():
    """An empty N_i gives phi = 0 and zero derivatives, also when many robots in the
    collision set sit on top of the robot (beta underflows to 0: 0 / 0 otherwise)."""
    m = 200
    nbr = np.full((1, m, 2), 0.01)
    cm = np.ones((1, m), bool)
    with np.errstate(all="ignore"):
        phi, g, h = follower(np.zeros((1, 2)), nbr, np.zeros((1, m), bool), cm, P)
    assert phi[0] == 0.0 and not g.any() and not h.any()
    phi, g, h = follower(np.zeros((1, 2)), nbr[:, :3] + 0.5, np.zeros((1, 3), bool), cm[:, :3],
                         P)
    assert phi[0] == 0.0 and not g.any() and not h.any()
