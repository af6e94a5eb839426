"""shoal.eval.crlb: hand-computed Fisher matrices, scaling, gauges, Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoal.eval.crlb import MotionNoise, crlb, range_jacobian

RTOL = 1e-9  # same linear algebra, different route
SIGMA_R_M = 0.1
SQ3 = math.sqrt(3.0)


def test_two_robots_depth_offset_closed_form():
    """One range, known depths: the horizontal bound is sigma * r3d / r_horizontal."""
    h, dz = 12.0, 5.0
    b = crlb([[0.0, 0.0], [h, 0.0]], [10.0, 10.0 + dz], sigma_r_m=SIGMA_R_M, gauge="origin")
    r3 = math.hypot(h, dz)
    assert b.per_robot_m[0, 1] == pytest.approx(SIGMA_R_M * r3 / h, rel=RTOL)
    assert b.per_robot_m[0, 0] == 0.0


def test_equilateral_triangle_by_hand():
    """Origin A fixed, bearing A->B (north) fixed, so unknowns (B_n, C_n, C_e).

    Side L, C deeper by dz so that the ranges to C are 3-D.  Gradients written
    out from the unit vectors:
      AB: d r/d B_n = 1
      AC: d r/d C = (L/2, L*sqrt(3)/2) / r3
      BC: d r/d B_n = (L - L/2)/r3 = (L/2)/r3, d r/d C = (-L/2, L*sqrt(3)/2) / r3
    """
    L, dz = 10.0, 4.0
    r3 = math.sqrt(L * L + dz * dz)
    pos = [[0.0, 0.0], [L, 0.0], [L / 2, L * SQ3 / 2]]
    depth = [20.0, 20.0, 20.0 + dz]
    J = np.array([
        [1.0, 0.0, 0.0],                        # AB
        [0.0, (L / 2) / r3, (L * SQ3 / 2) / r3],  # AC
        [(L / 2) / r3, -(L / 2) / r3, (L * SQ3 / 2) / r3],  # BC
    ])
    F = J.T @ J / SIGMA_R_M ** 2
    C = np.linalg.inv(F)
    want_b = math.sqrt(C[0, 0])            # B_e is fixed by the gauge
    want_c = math.sqrt(C[1, 1] + C[2, 2])
    b = crlb(pos, depth, sigma_r_m=SIGMA_R_M, gauge="origin")
    assert b.per_robot_m[0, 1] == pytest.approx(want_b, rel=RTOL)
    assert b.per_robot_m[0, 2] == pytest.approx(want_c, rel=RTOL)
    np.testing.assert_allclose(b.covariance[0, 2], C[1:, 1:], rtol=RTOL, atol=1e-15)
    assert b.rms_m == pytest.approx(math.sqrt((want_b ** 2 + want_c ** 2) / 2), rel=RTOL)
    assert not b.rotation_observable


def test_equilateral_pinv_by_hand():
    """Pseudo-inverse gauge: full 6x6 Fisher matrix written from unit vectors."""
    L = 10.0
    pos = [[0.0, 0.0], [L, 0.0], [L / 2, L * SQ3 / 2]]
    uab, uac, ubc = np.array([1.0, 0]), np.array([0.5, SQ3 / 2]), np.array([-0.5, SQ3 / 2])
    # rows: ranges; columns: A_n A_e B_n B_e C_n C_e; d r_ij / d p_j = u_ij, d / d p_i = -u_ij
    J = np.zeros((3, 6))
    J[0, 0:2], J[0, 2:4] = -uab, uab
    J[1, 0:2], J[1, 4:6] = -uac, uac
    J[2, 2:4], J[2, 4:6] = -ubc, ubc
    Fp = np.linalg.pinv(J.T @ J / SIGMA_R_M ** 2)
    rel = np.zeros((6, 6))  # q_i = p_i - p_A
    for i in range(3):
        rel[2 * i:2 * i + 2, 2 * i:2 * i + 2] += np.eye(2)
        rel[2 * i:2 * i + 2, 0:2] -= np.eye(2)
    Cq = rel @ Fp @ rel.T
    b = crlb(pos, sigma_r_m=SIGMA_R_M)
    for i in (1, 2):
        assert b.per_robot_m[0, i] == pytest.approx(math.sqrt(np.trace(Cq[2 * i:2 * i + 2, 2 * i:2 * i + 2])), rel=RTOL)
    # symmetry: B and C are alike relative to A once the rotation is aligned
    assert b.per_robot_m[0, 1] == pytest.approx(b.per_robot_m[0, 2], rel=1e-9)


def _grid(n_side=3, spacing=15.0):
    xs = np.arange(n_side) * spacing
    return np.array([[x, y] for x in xs for y in xs])


@pytest.mark.parametrize("gauge", ["pinv", "origin"])
@pytest.mark.parametrize("k", [2, 4, 9])
def test_bound_shrinks_as_one_over_sqrt_of_number_of_ranges(gauge, k):
    pos = _grid()
    iu, ju = np.triu_indices(len(pos), 1)
    pairs = np.column_stack([iu, ju])
    once = crlb(pos, sigma_r_m=SIGMA_R_M, pairs=pairs, gauge=gauge)
    many = crlb(pos, sigma_r_m=SIGMA_R_M, pairs=np.tile(pairs, (k, 1)), gauge=gauge)
    assert many.n_ranges == k * once.n_ranges
    np.testing.assert_allclose(many.per_robot_m, once.per_robot_m / math.sqrt(k), rtol=1e-7)
    assert many.rms_m == pytest.approx(once.rms_m / math.sqrt(k), rel=1e-7)


def test_bound_scales_with_sigma():
    pos = _grid()
    a = crlb(pos, sigma_r_m=0.1)
    b = crlb(pos, sigma_r_m=0.3)
    np.testing.assert_allclose(b.per_robot_m, 3 * a.per_robot_m, rtol=1e-7)


def _rotate(pos, angle_rad, shift):
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    R = np.array([[c, -s], [s, c]])
    return np.asarray(pos) @ R.T + shift


@pytest.mark.parametrize("gauge", ["pinv", "origin"])
def test_invariant_under_rigid_motion(gauge):
    rng = np.random.default_rng(7)
    nodes = rng.uniform(-25, 25, (3, 6, 2))
    depths = rng.uniform(5, 40, (3, 6))
    moved = np.array([_rotate(x, 0.7, [300.0, -80.0]) for x in nodes])
    for motion in (None, MotionNoise(), MotionNoise(speed_sigma_frac=None)):
        a = crlb(nodes, depths, sigma_r_m=SIGMA_R_M, motion=motion, gauge=gauge, origin=2)
        b = crlb(moved, depths, sigma_r_m=SIGMA_R_M, motion=motion, gauge=gauge, origin=2)
        np.testing.assert_allclose(b.per_robot_m, a.per_robot_m, rtol=1e-6)


@pytest.mark.parametrize("speed", [0.05, None])
def test_gauges_agree_when_odometry_fixes_rotation(speed):
    rng = np.random.default_rng(11)
    nodes = np.cumsum(rng.normal(0, 3, (4, 5, 2)), axis=0) + rng.uniform(-20, 20, (1, 5, 2))
    motion = MotionNoise(heading_sigma_deg=1.0, speed_sigma_frac=speed)
    a = crlb(nodes, sigma_r_m=SIGMA_R_M, motion=motion, gauge="pinv")
    b = crlb(nodes, sigma_r_m=SIGMA_R_M, motion=motion, gauge="origin")
    assert a.rotation_observable and b.rotation_observable
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6, atol=1e-12)


def test_odometry_only_adds_information():
    rng = np.random.default_rng(3)
    nodes = np.cumsum(rng.normal(0, 2, (3, 5, 2)), axis=0) + rng.uniform(-20, 20, (1, 5, 2))
    snap = crlb(nodes, sigma_r_m=SIGMA_R_M, gauge="origin")
    coarse = crlb(nodes, sigma_r_m=SIGMA_R_M, motion=MotionNoise(heading_sigma_deg=5.0, speed_sigma_frac=0.2))
    fine = crlb(nodes, sigma_r_m=SIGMA_R_M, motion=MotionNoise(heading_sigma_deg=0.5, speed_sigma_frac=0.01))
    assert np.all(fine.per_robot_m <= coarse.per_robot_m + 1e-12)
    assert not snap.rotation_observable and coarse.rotation_observable


def test_unplaced_robot_is_infinite_and_others_unaffected():
    pos = _grid()  # 9 robots
    iu, ju = np.triu_indices(8, 1)  # robot 8 gets no range at all
    pairs = np.column_stack([iu, ju])
    for gauge in ("pinv", "origin"):
        with_free = crlb(pos, sigma_r_m=SIGMA_R_M, pairs=np.vstack([pairs, [[7, 8]]]), gauge=gauge)
        assert math.isinf(with_free.per_robot_m[0, 8])  # one range: it can swing about robot 7
        without = crlb(pos[:8], sigma_r_m=SIGMA_R_M, pairs=pairs, gauge=gauge)
        np.testing.assert_allclose(with_free.per_robot_m[0, :8], without.per_robot_m[0], rtol=1e-6)


def test_range_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    p = rng.uniform(-20, 20, (2, 4, 2))
    d = rng.uniform(0, 30, (2, 4))
    pairs = np.array([(0, 0, 1), (0, 2, 3), (1, 0, 3), (1, 1, 2), (1, 3, 1)])

    def ranges(x):
        q = x.reshape(p.shape)
        return np.array([math.sqrt(((q[k, i] - q[k, j]) ** 2).sum() + (d[k, i] - d[k, j]) ** 2)
                         for k, i, j in pairs])

    x0, h = p.reshape(-1), 1e-6
    num = np.column_stack([(ranges(x0 + h * e) - ranges(x0 - h * e)) / (2 * h) for e in np.eye(len(x0))])
    np.testing.assert_allclose(range_jacobian(p, d, pairs), num, atol=1e-8)


def test_odometry_information_matches_finite_differences():
    """Fisher of the speed odometry equals J^T C^-1 J with J by finite differences of the displacement."""
    rng = np.random.default_rng(9)
    p = rng.uniform(-10, 10, (2, 3, 2))
    motion = MotionNoise(heading_sigma_deg=3.0, speed_sigma_frac=0.1)
    full = crlb(p, sigma_r_m=SIGMA_R_M, motion=motion, pairs=np.zeros((0, 3), int))
    F = np.zeros((12, 12))
    for i in range(3):
        dl = p[1, i] - p[0, i]
        L = np.hypot(*dl)
        u, w = dl / L, np.array([-dl[1], dl[0]]) / L
        C = (0.1 * L) ** 2 * np.outer(u, u) + (L * math.radians(3.0)) ** 2 * np.outer(w, w)
        H = np.zeros((2, 12))
        H[:, 2 * i:2 * i + 2] = -np.eye(2)
        H[:, 2 * (3 + i):2 * (3 + i) + 2] = np.eye(2)
        F += H.T @ np.linalg.inv(C) @ H
    np.testing.assert_allclose(full.fisher, F, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    (dict(sigma_r_m=0.0), "sigma_r_m"),
    (dict(sigma_r_m=0.1, origin=5), "origin"),
    (dict(sigma_r_m=0.1, gauge="free"), "gauge"),
    (dict(sigma_r_m=0.1, pairs=[(0, 0)]), "pairs"),
    (dict(sigma_r_m=0.1, pairs=[(0, 7)]), "pairs"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        crlb(_grid(2), **kwargs)


def test_bad_motion_noise():
    with pytest.raises(ValueError, match="heading_sigma_deg"):
        MotionNoise(heading_sigma_deg=0)


def test_bound_for_log_equals_direct_bound_on_the_same_ranges():
    """crlb_for_log with window 1 is crlb() on each cycle's reported pairs at the cycle centre."""
    from shoal.eval.crlb import crlb_for_log
    from shoal.io.tables import Table
    from shoal.sim import default_scenario, simulate
    from shoal.solve.epochs import build_epochs

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=16.0), rng=2)
    truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
    lb = crlb_for_log(res.heartbeats, truth, sigma_r_m=SIGMA_R_M, window=1)
    ep = build_epochs(res.heartbeats)
    k = 1
    centre = lb.cycle_times_s[k]
    P, D = np.empty((5, 2)), np.empty(5)
    for j, rid in enumerate(ep.ids):
        sel = truth["id"] == rid
        P[j] = [np.interp(centre, truth["t"][sel], truth[c][sel]) for c in ("north", "east")]
        D[j] = np.interp(centre, truth["t"][sel], truth["down"][sel])
    sel = ep.ranges.cycle == k
    direct = crlb(P, D, np.column_stack([ep.ranges.rx[sel], ep.ranges.tx[sel]]), sigma_r_m=SIGMA_R_M)
    np.testing.assert_allclose(lb.per_robot_m[k], direct.per_robot_m[0], rtol=1e-9)
    assert lb.at([centre], [int(ep.ids[2])])[0] == pytest.approx(direct.per_robot_m[0, 2])
    # a longer window with odometry also fixes the rotation, so it bounds more: never below zero, finite
    lb3 = crlb_for_log(res.heartbeats, truth, sigma_r_m=SIGMA_R_M, window=3)
    assert np.all(np.isfinite(lb3.per_robot_m[2]))


def test_fisher_of_ranges_is_jacobian_product():
    """The block-assembled Fisher matrix equals J^T diag(1/sigma^2) J from the Jacobian."""
    rng = np.random.default_rng(13)
    p = rng.uniform(-20, 20, (2, 5, 2))
    d = rng.uniform(0, 30, (2, 5))
    pairs = np.array([(0, 0, 1), (0, 2, 3), (1, 0, 3), (1, 1, 2), (1, 3, 1), (0, 0, 1), (1, 4, 0)])
    sig = rng.uniform(0.05, 0.3, len(pairs))
    J = range_jacobian(p, d, pairs)
    b = crlb(p, d, pairs, sigma_r_m=sig)
    np.testing.assert_allclose(b.fisher, (J / sig[:, None] ** 2).T @ J, rtol=1e-12, atol=1e-12)


def test_longer_windows_never_bound_higher():
    """More cycles of the same data add information: window 0 (all) <= window 2 <= ... at each cycle."""
    from shoal.eval.crlb import crlb_for_log
    from shoal.io.tables import Table
    from shoal.sim import default_scenario, simulate

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=20.0), rng=4)
    truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
    b2 = crlb_for_log(res.heartbeats, truth, sigma_r_m=SIGMA_R_M, window=2).per_robot_m
    b0 = crlb_for_log(res.heartbeats, truth, sigma_r_m=SIGMA_R_M, window=0).per_robot_m
    full = np.isfinite(b2).all(axis=1)
    assert full.sum() >= 3
    assert np.all(b0[full] <= b2[full] * (1 + 1e-9))
    with pytest.raises(ValueError, match="window"):
        crlb_for_log(res.heartbeats, truth, sigma_r_m=SIGMA_R_M, window=-1)


def test_log_bound_at_maps_cycle_end_to_its_cycle():
    from shoal.eval.crlb import LogBound

    lb = LogBound(ids=np.array([1, 2]), cycle_times_s=np.array([2.0, 6.0, 10.0]),
                  boundaries_s=np.array([0.0, 4.0, 8.0, 12.0]),
                  per_robot_m=np.array([[0, 0.1], [0, 0.2], [0, 0.3]]), origin=1, window=1, motion=None)
    got = lb.at([2.0, 4.0, 4.0000001, 5.0, 8.0, 11.0, 20.0], [2] * 7)
    np.testing.assert_allclose(got, [0.1, 0.1, 0.1, 0.2, 0.2, 0.3, 0.3])
    assert math.isinf(lb.at([2.0], [7])[0])  # not a robot of the log
