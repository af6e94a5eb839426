"""Geometry: MDS, rigid alignment, multilateration -- reference, invariance, round trips."""

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from shoal.geometry import (
    classical_mds,
    configuration_distance,
    horizontal_range,
    multilaterate,
    reflect,
    rigid_align,
    rotation_matrix,
    trilaterate_linear,
)

atol_m = 1e-9  # a nanometre: exact-data tolerance


def _dist(p):
    return np.linalg.norm(p[:, None] - p[None], axis=-1)


def test_mds_reproduces_distances_and_is_deterministic():
    p = np.random.default_rng(0).uniform(-20, 20, size=(7, 2))
    x = classical_mds(_dist(p))
    assert np.allclose(_dist(x), _dist(p), atol=1e-8)
    assert np.allclose(x.mean(axis=0), 0, atol=1e-9)
    # relabel-free determinism: the same input gives the same output, any rotation of p too
    y = classical_mds(_dist(p @ rotation_matrix(1.1).T + 5))
    assert np.allclose(x, y, atol=1e-8)


def test_mds_rejects_bad_input():
    with pytest.raises(ValueError, match="square"):
        classical_mds(np.zeros((2, 3)))
    d = _dist(np.eye(3)[:, :2])
    d[0, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        classical_mds(d)
    with pytest.raises(ValueError, match="n_components"):
        classical_mds(_dist(np.eye(3)[:, :2]), n_components=0)


@pytest.mark.parametrize("theta", [0.0, 0.7, -2.5, np.pi])
def test_rigid_align_recovers_rotation_and_refuses_mirror(theta):
    p = np.random.default_rng(1).normal(size=(6, 2)) * 10
    q = p @ rotation_matrix(theta).T + [3.0, -4.0]
    tf = rigid_align(p, q)
    assert not tf.reflected and tf.rms_m < atol_m
    assert np.isclose(np.cos(tf.angle), np.cos(theta)) and np.isclose(np.sin(tf.angle), np.sin(theta))
    # a mirror image: without permission it is not matched (large residual), with it, it is
    m = reflect(q)
    assert rigid_align(p, m).rms_m > 1.0
    tm = rigid_align(p, m, allow_reflection=True)
    assert tm.reflected and tm.rms_m < 1e-8
    assert np.allclose(tm.apply(p), m, atol=1e-8)


def test_reflect_is_an_involution_and_preserves_distances():
    p = np.random.default_rng(2).normal(size=(5, 2))
    for a in (0.0, 0.3, 2.0):
        assert np.allclose(reflect(reflect(p, a), a), p)
        assert np.allclose(_dist(reflect(p, a)), _dist(p))


def test_horizontal_range_guard():
    assert horizontal_range(5.0, 3.0) == pytest.approx(4.0)
    assert horizontal_range(2.0, -3.0) == 0.0  # noise made r < |dz|: clipped, not NaN
    assert np.all(np.isfinite(horizontal_range(np.array([1.0, 2.0]), np.array([3.0, 0.0]))))


def test_configuration_distance_ignores_translation_not_rotation():
    p = np.random.default_rng(3).normal(size=(4, 2)) * 5
    assert configuration_distance(p, p + [10, 20]) == pytest.approx(0.0, abs=1e-12)
    assert configuration_distance(p, p @ rotation_matrix(0.5).T) > 0.5


def test_multilaterate_exact_and_covariance():
    rng = np.random.default_rng(4)
    a = rng.uniform(-30, 30, size=(6, 2))
    x = np.array([4.0, -7.0])
    dz = rng.uniform(-5, 5, size=6)
    r = np.sqrt(np.sum((a - x) ** 2, axis=1) + dz ** 2)
    res = multilaterate(a, r, sigma_m=0.1, depth_diff_m=dz)
    assert res.success and np.allclose(res.position, x, atol=1e-6) and res.cost < 1e-12
    # covariance equals (J^T J)^-1 of the normalised residuals, J by finite differences
    f = lambda y: (np.sqrt(np.sum((y - a) ** 2, axis=1) + dz ** 2) - r) / 0.1
    J = np.array([approx_fprime(res.position, lambda y, k=k: f(y)[k], 1e-7) for k in range(6)])
    assert np.allclose(res.covariance, np.linalg.inv(J.T @ J), rtol=1e-4)


def test_multilaterate_flags_too_few_anchors_and_survives_an_outlier():
    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    res = multilaterate(a, np.array([5.0, 5.0]))
    assert not res.success and "mirror" in res.message
    rng = np.random.default_rng(5)
    a = rng.uniform(-20, 20, size=(10, 2))
    x = np.array([1.0, 2.0])
    r = np.linalg.norm(a - x, axis=1) + 0.05 * rng.standard_normal(10)
    r[3] += 8.0  # a multipath arrival
    res = multilaterate(a, r, sigma_m=0.05, loss="huber", f_scale=2.0)
    assert np.linalg.norm(res.position - x) < 0.2


def test_trilaterate_linear_matches_exact():
    a = np.array([[0.0, 0.0], [20.0, 1.0], [3.0, 15.0], [-8.0, 9.0]])
    x = np.array([5.5, 6.5])
    assert np.allclose(trilaterate_linear(a, np.linalg.norm(a - x, axis=1)), x, atol=1e-9)


def _flip_risk_former(X, E, d_min_m=1.0, max_neighbours=10):
    """The former flip_risk loop (every braced robot re-evaluated in every pass): braced set and figures."""
    from itertools import combinations

    from shoal.geometry.rigidity import triangle_robustness

    def best_quad(i, nb):
        if nb.size < 3:
            return 0.0
        if nb.size > max_neighbours:
            d = np.linalg.norm(X[nb] - X[i], axis=1)
            nb = nb[np.argsort(d)[:max_neighbours]]
        tri = np.array(list(combinations(nb.tolist(), 3)), np.int64)
        pi = np.broadcast_to(X[i], (len(tri), 2))
        pj, pk, pl = X[tri[:, 0]], X[tri[:, 1]], X[tri[:, 2]]
        return float(np.minimum.reduce([triangle_robustness(pi, pj, pk), triangle_robustness(pi, pj, pl),
                                        triangle_robustness(pi, pk, pl), triangle_robustness(pj, pk, pl)]).max())

    n = len(X)
    placed = np.all(np.isfinite(X), axis=1)
    E = E[(E[:, 0] != E[:, 1]) & placed[E[:, 0]] & placed[E[:, 1]]]
    adj = np.zeros((n, n), bool)
    adj[E[:, 0], E[:, 1]] = adj[E[:, 1], E[:, 0]] = True
    nbrs = [np.flatnonzero(adj[i]) for i in range(n)]
    braced = placed & np.array([len(v) >= 3 for v in nbrs])
    rob = np.zeros(n)
    changed = True
    while changed:
        changed = False
        for i in np.flatnonzero(braced):
            rob[i] = best_quad(int(i), nbrs[i][braced[nbrs[i]]])
            if rob[i] < d_min_m:
                braced[i] = False
                changed = True
    for i in np.flatnonzero(placed):
        rob[i] = best_quad(int(i), nbrs[i][braced[nbrs[i]]])
    return ~braced, rob


def test_flip_risk_incremental_passes_equal_the_former_full_passes():
    """Re-evaluating only robots whose braced neighbourhood changed gives the former verdicts and figures exactly."""
    from shoal.geometry.rigidity import flip_risk
    rng = np.random.default_rng(3)
    n_removed = 0
    for trial in range(30):
        n = int(rng.integers(8, 90))
        X = rng.uniform(0, rng.uniform(30, 120), (n, 2))
        if trial % 3 == 0:   # some nearly collinear robots: flips to remove, passes that cascade
            X[: n // 3, 1] = 0.2 * rng.standard_normal(n // 3)
        if trial % 5 == 0:
            X[rng.integers(n, size=3)] = np.nan
        d = np.linalg.norm(X[:, None] - X[None], axis=-1)
        i, j = np.nonzero(np.triu(d < rng.uniform(15, 40), 1))
        E = np.stack([i, j], axis=1)
        d_min = float(rng.choice([0.5, 1.0, 3.0]))
        fr = flip_risk(X, E, d_min_m=d_min)
        risk, rob = _flip_risk_former(X, E, d_min)
        assert np.array_equal(fr.at_risk, risk), trial
        assert np.array_equal(fr.robustness_m, rob), trial   # bit for bit
        n_removed += int(np.sum(risk & np.all(np.isfinite(X), axis=1)))
    assert n_removed > 20   # the cases exercise the removal passes, not only the first one
