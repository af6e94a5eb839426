"""shoal.eval.crlb: hand-computed Fisher matrices, scaling, gauges, Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoal import SensorNoise
from shoal.eval.crlb import BoundUnknowns, MotionNoise, crlb, crlb_sensors, dead_reckon_track, range_jacobian

RTOL = 1e-9  # same linear algebra, different route
SIGMA_R_M = 0.1
SQ3 = math.sqrt(3.0)


def test_two_robots_depth_offset_closed_form():
    """One range, known depths: the horizontal bound is sigma * r3d / r_horizontal."""
    h, dz = 12.0, 5.0
    b = crlb([[0.0, 0.0], [h, 0.0]], [10.0, 10.0 + dz], range_noise_m=SIGMA_R_M, gauge="origin")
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
    b = crlb(pos, depth, range_noise_m=SIGMA_R_M, gauge="origin")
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
    b = crlb(pos, range_noise_m=SIGMA_R_M)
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
    once = crlb(pos, range_noise_m=SIGMA_R_M, pairs=pairs, gauge=gauge)
    many = crlb(pos, range_noise_m=SIGMA_R_M, pairs=np.tile(pairs, (k, 1)), gauge=gauge)
    assert many.n_ranges == k * once.n_ranges
    np.testing.assert_allclose(many.per_robot_m, once.per_robot_m / math.sqrt(k), rtol=1e-7)
    assert many.rms_m == pytest.approx(once.rms_m / math.sqrt(k), rel=1e-7)


def test_bound_scales_with_sigma():
    pos = _grid()
    a = crlb(pos, range_noise_m=0.1)
    b = crlb(pos, range_noise_m=0.3)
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
    for motion in (None, MotionNoise(), MotionNoise(speed_noise_frac=None)):
        a = crlb(nodes, depths, range_noise_m=SIGMA_R_M, motion=motion, gauge=gauge, origin=2)
        b = crlb(moved, depths, range_noise_m=SIGMA_R_M, motion=motion, gauge=gauge, origin=2)
        np.testing.assert_allclose(b.per_robot_m, a.per_robot_m, rtol=1e-6)


@pytest.mark.parametrize("speed", [0.05, None])
def test_gauges_agree_when_odometry_fixes_rotation(speed):
    rng = np.random.default_rng(11)
    nodes = np.cumsum(rng.normal(0, 3, (4, 5, 2)), axis=0) + rng.uniform(-20, 20, (1, 5, 2))
    motion = MotionNoise(compass_noise_deg=1.0, speed_noise_frac=speed)
    a = crlb(nodes, range_noise_m=SIGMA_R_M, motion=motion, gauge="pinv")
    b = crlb(nodes, range_noise_m=SIGMA_R_M, motion=motion, gauge="origin")
    assert a.rotation_observable and b.rotation_observable
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6, atol=1e-12)


def test_odometry_only_adds_information():
    rng = np.random.default_rng(3)
    nodes = np.cumsum(rng.normal(0, 2, (3, 5, 2)), axis=0) + rng.uniform(-20, 20, (1, 5, 2))
    snap = crlb(nodes, range_noise_m=SIGMA_R_M, gauge="origin")
    coarse = crlb(nodes, range_noise_m=SIGMA_R_M, motion=MotionNoise(compass_noise_deg=5.0, speed_noise_frac=0.2))
    fine = crlb(nodes, range_noise_m=SIGMA_R_M, motion=MotionNoise(compass_noise_deg=0.5, speed_noise_frac=0.01))
    assert np.all(fine.per_robot_m <= coarse.per_robot_m + 1e-12)
    assert not snap.rotation_observable and coarse.rotation_observable


def test_unplaced_robot_is_infinite_and_others_unaffected():
    pos = _grid()  # 9 robots
    iu, ju = np.triu_indices(8, 1)  # robot 8 gets no range at all
    pairs = np.column_stack([iu, ju])
    for gauge in ("pinv", "origin"):
        with_free = crlb(pos, range_noise_m=SIGMA_R_M, pairs=np.vstack([pairs, [[7, 8]]]), gauge=gauge)
        assert math.isinf(with_free.per_robot_m[0, 8])  # one range: it can swing about robot 7
        without = crlb(pos[:8], range_noise_m=SIGMA_R_M, pairs=pairs, gauge=gauge)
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
    motion = MotionNoise(compass_noise_deg=3.0, speed_noise_frac=0.1)
    full = crlb(p, range_noise_m=SIGMA_R_M, motion=motion, pairs=np.zeros((0, 3), int))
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
    (dict(range_noise_m=0.0), "range_noise_m"),
    (dict(range_noise_m=0.1, origin=5), "origin"),
    (dict(range_noise_m=0.1, gauge="free"), "gauge"),
    (dict(range_noise_m=0.1, pairs=[(0, 0)]), "pairs"),
    (dict(range_noise_m=0.1, pairs=[(0, 7)]), "pairs"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        crlb(_grid(2), **kwargs)


def test_bad_motion_noise():
    with pytest.raises(ValueError, match="compass_noise_deg"):
        MotionNoise(compass_noise_deg=0)


def test_bound_for_log_equals_direct_bound_on_the_same_ranges():
    """crlb_for_log with window 1 is crlb() on each cycle's reported pairs at the cycle centre."""
    from shoal.eval.crlb import crlb_for_log
    from shoal.io.tables import Table
    from shoal.sim import default_scenario, simulate
    from shoal.solve.epochs import build_epochs

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=16.0), rng=2)
    truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
    lb = crlb_for_log(res.heartbeats, truth, range_noise_m=SIGMA_R_M, window=1)
    ep = build_epochs(res.heartbeats)
    k = 1
    centre = lb.cycle_times_s[k]
    P, D = np.empty((5, 2)), np.empty(5)
    for j, rid in enumerate(ep.ids):
        sel = truth["id"] == rid
        P[j] = [np.interp(centre, truth["t"][sel], truth[c][sel]) for c in ("north", "east")]
        D[j] = np.interp(centre, truth["t"][sel], truth["down"][sel])
    sel = ep.ranges.cycle == k
    direct = crlb(P, D, np.column_stack([ep.ranges.rx[sel], ep.ranges.tx[sel]]), range_noise_m=SIGMA_R_M)
    np.testing.assert_allclose(lb.per_robot_m[k], direct.per_robot_m[0], rtol=1e-9)
    assert lb.at([centre], [int(ep.ids[2])])[0] == pytest.approx(direct.per_robot_m[0, 2])
    # a longer window with odometry also fixes the rotation, so it bounds more: never below zero, finite
    lb3 = crlb_for_log(res.heartbeats, truth, range_noise_m=SIGMA_R_M, window=3)
    assert np.all(np.isfinite(lb3.per_robot_m[2]))


def test_fisher_of_ranges_is_jacobian_product():
    """The block-assembled Fisher matrix equals J^T diag(1/sigma^2) J from the Jacobian."""
    rng = np.random.default_rng(13)
    p = rng.uniform(-20, 20, (2, 5, 2))
    d = rng.uniform(0, 30, (2, 5))
    pairs = np.array([(0, 0, 1), (0, 2, 3), (1, 0, 3), (1, 1, 2), (1, 3, 1), (0, 0, 1), (1, 4, 0)])
    sig = rng.uniform(0.05, 0.3, len(pairs))
    J = range_jacobian(p, d, pairs)
    b = crlb(p, d, pairs, range_noise_m=sig)
    np.testing.assert_allclose(b.fisher, (J / sig[:, None] ** 2).T @ J, rtol=1e-12, atol=1e-12)


def test_longer_windows_never_bound_higher():
    """More cycles of the same data add information: window 0 (all) <= window 2 <= ... at each cycle."""
    from shoal.eval.crlb import crlb_for_log
    from shoal.io.tables import Table
    from shoal.sim import default_scenario, simulate

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=20.0), rng=4)
    truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
    b2 = crlb_for_log(res.heartbeats, truth, range_noise_m=SIGMA_R_M, window=2).per_robot_m
    b0 = crlb_for_log(res.heartbeats, truth, range_noise_m=SIGMA_R_M, window=0).per_robot_m
    full = np.isfinite(b2).all(axis=1)
    assert full.sum() >= 3
    assert np.all(b0[full] <= b2[full] * (1 + 1e-9))
    with pytest.raises(ValueError, match="window"):
        crlb_for_log(res.heartbeats, truth, range_noise_m=SIGMA_R_M, window=-1)


def test_log_bound_at_maps_cycle_end_to_its_cycle():
    from shoal.eval.crlb import LogBound

    lb = LogBound(ids=np.array([1, 2]), cycle_times_s=np.array([2.0, 6.0, 10.0]),
                  boundaries_s=np.array([0.0, 4.0, 8.0, 12.0]),
                  per_robot_m=np.array([[0, 0.1], [0, 0.2], [0, 0.3]]), origin=1, window=1, motion=None)
    got = lb.at([2.0, 4.0, 4.0000001, 5.0, 8.0, 11.0, 20.0], [2] * 7)
    np.testing.assert_allclose(got, [0.1, 0.1, 0.1, 0.2, 0.2, 0.3, 0.3])
    assert math.isinf(lb.at([2.0], [7])[0])  # not a robot of the log


# ---------------------------------------------------------------------------
# The bound under the simulator's sensor model (crlb_sensors)
# ---------------------------------------------------------------------------

RUNS = 200  # Monte-Carlo runs per case


def _small_case():
    """3 robots, 4 heartbeats each (4 s TDMA slots), turning differently; each ping heard by both others."""
    T = 4.0
    n, K = 3, 4
    t = np.array([[T * k + 1.3 * i for k in range(K)] for i in range(n)])
    psi = np.deg2rad(np.array([[10, 40, 75, 100], [200, 170, 150, 120], [300, 330, 0, 40]], float))
    psi = np.unwrap(psi, axis=1)
    spd = np.array([[0.9, 1.0, 1.1, 1.0], [0.8, 0.8, 0.9, 1.0], [1.2, 1.1, 1.0, 1.0]])
    a = np.array([[0.0, 0.0], [18.0, 4.0], [6.0, 16.0]])
    depth = np.array([10.0, 25.0, 40.0])
    pings = [(i, j, t[j, k]) for k in range(K) for j in range(n) for i in range(n) if i != j]
    rx = np.array([p[0] for p in pings])
    tx = np.array([p[1] for p in pings])
    ttx = np.array([p[2] for p in pings])
    return dict(n=n, K=K, t=t, psi=psi, spd=spd, a=a, depth=depth, rx=rx, tx=tx, ttx=ttx)


def _positions(c, a, psi, spd, robot, times):
    out = np.empty((len(times), 2))
    for i in np.unique(robot):
        m = robot == i
        out[m] = a[i] + dead_reckon_track(c["t"][i], psi[i], spd[i], times[m])[0]
    return out


def _ml_fit(c, h_meas, s_meas, r_meas, trx, speed, sh, f, sr, x0):
    """Maximum likelihood (weighted least squares) over a (robots 1..), headings, speeds."""
    from scipy.optimize import least_squares

    n, K = c["n"], c["K"]
    ns = K if speed == "log" or speed == "free" else 0

    def unpack(x):
        a = np.vstack([[0.0, 0.0], x[:2 * (n - 1)].reshape(n - 1, 2)])
        psi = x[2 * (n - 1):2 * (n - 1) + n * K].reshape(n, K)
        spd = x[2 * (n - 1) + n * K:].reshape(n, K) if ns else c["spd"]
        return a, psi, spd

    def res_jac(x):
        a, psi, spd = unpack(x)
        npar = len(x)
        P, dP = {}, {}
        for side, rob, tt in (("rx", c["rx"], trx), ("tx", c["tx"], c["ttx"])):
            P[side] = np.empty((len(rob), 2))
            dP[side] = np.zeros((len(rob), 2, npar))
            for i in range(n):
                m = np.flatnonzero(rob == i)
                X, dX = dead_reckon_track(c["t"][i], psi[i], spd[i], tt[m])
                P[side][m] = a[i] + X
                if i > 0:
                    dP[side][m, :, 2 * (i - 1):2 * i] = np.eye(2)
                ph = 2 * (n - 1) + i * K
                dP[side][m, :, ph:ph + K] = dX[:, :, :K]
                if ns:
                    ps = 2 * (n - 1) + n * K + i * K
                    dP[side][m, :, ps:ps + K] = dX[:, :, K:]
        dh = P["rx"] - P["tx"]
        dz = c["depth"][c["rx"]] - c["depth"][c["tx"]]
        r = np.sqrt((dh ** 2).sum(1) + dz ** 2)
        g = dh / r[:, None]
        Jr = np.einsum("mc,mcp->mp", g, dP["rx"] - dP["tx"]) / sr
        res = [(r - r_meas) / sr, (psi.ravel() - h_meas.ravel()) / sh]
        Jh = np.zeros((n * K, npar))
        Jh[:, 2 * (n - 1):2 * (n - 1) + n * K] = np.eye(n * K) / sh
        jac = [Jr, Jh]
        if speed == "log":
            res.append((spd.ravel() - s_meas.ravel()) / (f * s_meas.ravel()))
            Js = np.zeros((n * K, npar))
            Js[:, 2 * (n - 1) + n * K:] = np.eye(n * K) / (f * s_meas.ravel()[:, None])
            jac.append(Js)
        return np.concatenate(res), np.vstack(jac)

    sol = least_squares(lambda x: res_jac(x)[0], x0, jac=lambda x: res_jac(x)[1], method="lm", xtol=1e-12)
    return unpack(sol.x)


@pytest.mark.slow
@pytest.mark.parametrize("speed, heading_deg, sr", [("log", 2.0, 0.1), ("free", 0.2, 0.01)])
def test_sensor_bound_is_reached_by_maximum_likelihood(speed, heading_deg, sr):
    """Monte-Carlo of the ML estimate under exactly the bound's model: its error covariance is the bound.

    Data are drawn from the bound's model itself (positions = a + dead reckoning of the
    true samples, ranges at their own times, known depths); the ML fit is weighted
    least squares (for the speed log the weight uses the measured speed, within 0.1 %
    of exact ML at 3 % noise).  Without speeds, 3 robots over 4 cycles are barely
    determined at the real noise (bound of metres, far from the asymptotic regime),
    so that case runs with less noise.
    """
    c = _small_case()
    n, K = c["n"], c["K"]
    sh, f = math.radians(heading_deg), 0.03
    # the pings' arrival times: flight time from the true positions (one fixed-point step)
    ptx = _positions(c, c["a"], c["psi"], c["spd"], c["tx"], c["ttx"])
    trx = c["ttx"] + 0.02
    prx = _positions(c, c["a"], c["psi"], c["spd"], c["rx"], trx)
    dz = c["depth"][c["rx"]] - c["depth"][c["tx"]]
    sep = np.column_stack([prx - ptx, dz])
    r_true = np.sqrt((sep ** 2).sum(1))
    tq = np.array([c["t"].max() + 0.5])
    pq = np.array([_positions(c, c["a"], c["psi"], c["spd"], np.arange(n), np.full(n, tq[0]))])
    noise = SensorNoise(compass_noise_deg=heading_deg, speed_noise_frac=f, range_noise_m=sr, extrapolation_sigma_m=0.0)
    b = crlb_sensors(np.repeat(np.arange(n), K), c["t"].ravel(), np.rad2deg(c["psi"]).ravel(), c["spd"].ravel(),
                     c["rx"], c["tx"], trx, c["ttx"], sep, tq, pq, n_robots=n, origin=0, noise=noise,
                     unknowns=BoundUnknowns(speed=speed))
    rng = np.random.default_rng(21)
    x0 = np.concatenate([c["a"][1:].ravel(), c["psi"].ravel()] + ([c["spd"].ravel()] if speed != "known" else []))
    errs = []
    q_true = pq[0] - pq[0, 0]
    for _ in range(RUNS):
        h = c["psi"] + sh * rng.standard_normal((n, K))
        s = c["spd"] * (1 + f * rng.standard_normal((n, K)))
        r = r_true + sr * rng.standard_normal(len(r_true))
        a, psi, spd = _ml_fit(c, h, s, r, trx, speed, sh, f, sr, x0)
        pe = _positions(c, a, psi, spd, np.arange(n), np.full(n, tq[0]))
        e = (pe - pe[0]) - q_true
        errs.append(e)
    errs = np.array(errs)                           # (runs, robots, 2)
    mse = (errs[:, 1:] ** 2).sum(axis=2).mean(axis=0)  # per robot but the origin
    bound = b.per_robot_m[0, 1:] ** 2
    # RUNS runs: the MSE of one robot is known to ~10 % (1 sigma); the bias of ML is negligible here
    np.testing.assert_allclose(mse, bound, rtol=0.25)
    assert abs(errs[:, 1:].mean(axis=0)).max() < 0.2 * b.per_robot_m[0, 1:].min()
    # the full 4x4 covariance too, not only its trace
    emp = np.cov(errs[:, 1:].reshape(len(errs), -1).T)
    cb = b.covariance[0][2:, 2:]
    assert np.linalg.norm(emp - cb) < 0.2 * np.linalg.norm(cb)


def test_sensor_bound_jacobian_of_dead_reckoning():
    """dead_reckon_track's derivatives equal finite differences; its path equals a fine trapezoid."""
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(3.5, 4.5, 5))
    psi, s = rng.uniform(0, 1.5, 5), rng.uniform(0.3, 0.9, 5)
    tq = np.array([t[0] - 1.0, t[0], t[1] + 1.3, t[2], t[4], t[4] + 2.0])
    X, dX = dead_reckon_track(t, psi, s, tq)
    x0, h = np.r_[psi, s], 1e-6
    for j in range(10):
        e = np.zeros(10)
        e[j] = h
        num = (dead_reckon_track(t, *np.split(x0 + e, 2), tq)[0] - dead_reckon_track(t, *np.split(x0 - e, 2), tq)[0])
        np.testing.assert_allclose(dX[:, :, j], num / (2 * h), atol=1e-7)
    g = np.arange(t[0] - 2, t[-1] + 3, 1e-3)
    hh, ss = np.interp(g, t, psi), np.interp(g, t, s)
    v = ss[:, None] * np.column_stack([np.cos(hh), np.sin(hh)])
    cum = np.vstack([[0, 0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 1e-3, axis=0)])
    ref = np.column_stack([np.interp(tq, g, cum[:, c]) - np.interp(t[0], g, cum[:, c]) for c in (0, 1)])
    np.testing.assert_allclose(X, ref, atol=1e-6)


def test_sensor_bound_on_a_simulation_orders_the_genies():
    """More knowledge never bounds higher: speeds known <= speed log <= no log; bias known <= bias prior;
    data of one more cycle (look-ahead) or of older cycles (window) never bounds higher; the shape part
    is below the north-frame RMS."""
    from shoal.eval.crlb import crlb_for_sim, motion_residual_sigma_m
    from shoal.sim import default_scenario, simulate

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=20.0), rng=3)
    cyc = [1, 3]
    b = {sp: crlb_for_sim(res, unknowns=BoundUnknowns(speed=sp), cycles=cyc) for sp in ("known", "log", "free")}
    biased = crlb_for_sim(res, unknowns=BoundUnknowns(speed="log", compass_bias_std_deg=0.5), cycles=cyc)
    now = crlb_for_sim(res, unknowns=BoundUnknowns(speed="log"), cycles=cyc, lookahead_cycles=0)
    short = crlb_for_sim(res, unknowns=BoundUnknowns(speed="log"), cycles=cyc, window=1)
    sw = motion_residual_sigma_m(res)
    assert 0.0 < sw < 1.0
    proc = crlb_for_sim(res, unknowns=BoundUnknowns(speed="log", process_sigma_m=sw), cycles=cyc)
    assert np.all(proc.rms_m > b["log"].rms_m)
    tol = 1 + 1e-9
    assert np.all(b["log"].rms_m <= short.rms_m * tol) and short.rms_m[1] > b["log"].rms_m[1] * 1.01
    assert np.all(b["known"].rms_m <= b["log"].rms_m * tol) and np.all(b["log"].rms_m <= b["free"].rms_m * tol)
    assert np.all(b["log"].rms_m <= biased.rms_m * tol)
    assert np.all(b["log"].rms_m <= now.rms_m * tol)
    assert np.all(b["log"].rotation_std_deg <= biased.rotation_std_deg * tol)
    assert np.all(np.isfinite(b["log"].rms_m)) and np.all(b["log"].shape_rms_m < b["log"].rms_m)
    assert b["free"].rms_m[1] < b["free"].rms_m[0]  # all the data so far: later cycles know more
    # the default noise follows the scenario (speed log fitted: "log", 3 %)
    auto = crlb_for_sim(res, cycles=cyc)
    np.testing.assert_allclose(auto.rms_m, b["log"].rms_m, rtol=1e-12)


def test_whole_log_bound_shares_one_fisher_matrix_with_the_same_numbers():
    """Cycles whose look-ahead reaches the end of the log see the same data (a smoother's whole-log
    bound): bounded together (one Fisher matrix, all their queries) they get the numbers each gets alone."""
    from shoal.eval.crlb import crlb_for_sim
    from shoal.sim import default_scenario, simulate

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=20.0), rng=3)
    together = crlb_for_sim(res, cycles=[1, 3], lookahead_cycles=99, model_error=True)
    for j, k in enumerate((1, 3)):
        alone = crlb_for_sim(res, cycles=[k], lookahead_cycles=99, model_error=True)
        np.testing.assert_allclose(together.per_robot_m[j], alone.per_robot_m[0], rtol=1e-9)
        np.testing.assert_allclose(together.model_rms_m[j], alone.model_rms_m[0], rtol=1e-9)
        np.testing.assert_allclose(together.rotation_std_deg[j], alone.rotation_std_deg[0], rtol=1e-9)
    live = crlb_for_sim(res, cycles=[1], lookahead_cycles=1)
    assert together.rms_m[0] < live.rms_m[0]     # the later cycles' data help the earlier one


def test_sensor_bound_range_scale_unknown():
    """The range scale (sound speed) as an unknown: a tight prior gives the known-scale bound, a loose one
    never bounds lower; without a speed log and with every robot at one depth the scale is unobservable
    (only the prior holds it), with a speed log and depth differences the data fix it."""
    c = _small_case()
    n, K = c["n"], c["K"]
    trx = c["ttx"] + 0.02
    tq = np.array([c["t"].max() + 0.5])

    def bound(speed, depth, **kw):
        ptx = _positions(c, c["a"], c["psi"], c["spd"], c["tx"], c["ttx"])
        prx = _positions(c, c["a"], c["psi"], c["spd"], c["rx"], trx)
        sep = np.column_stack([prx - ptx, depth[c["rx"]] - depth[c["tx"]]])
        pq = np.array([_positions(c, c["a"], c["psi"], c["spd"], np.arange(n), np.full(n, tq[0]))])
        return crlb_sensors(np.repeat(np.arange(n), K), c["t"].ravel(), np.rad2deg(c["psi"]).ravel(),
                            c["spd"].ravel(), c["rx"], c["tx"], trx, c["ttx"], sep, tq, pq, n_robots=n, origin=0,
                            noise=SensorNoise(compass_noise_deg=0.5, extrapolation_sigma_m=0.0),
                            unknowns=BoundUnknowns(speed=speed, **kw)).per_robot_m[0, 1:]

    flat = np.full(n, 20.0)
    for speed, depth in (("log", c["depth"]), ("free", flat)):
        known = bound(speed, depth)
        np.testing.assert_allclose(bound(speed, depth, range_scale_sigma=1e-9), known, rtol=1e-6)
        loose = bound(speed, depth, range_scale_sigma=0.05)
        assert np.all(loose >= known * (1 - 1e-9))
    # unobservable: no speed log and one depth, a scale of the ranges is a scale of the speeds, so the
    # bound grows with the prior (about prior x separation); observable: it hardly depends on the prior
    free = bound("free", flat, range_scale_sigma=5.0) / bound("free", flat, range_scale_sigma=0.5)
    seen = bound("log", c["depth"], range_scale_sigma=5.0) / bound("log", c["depth"], range_scale_sigma=0.5)
    assert np.all(free > 5.0) and np.all(seen < 1.2)
    with pytest.raises(ValueError, match="range_scale_sigma"):
        BoundUnknowns(range_scale_sigma=0.0)


def test_sound_speed_error_is_absorbed_by_an_unknown_range_scale():
    """A uniform sound-speed error (1510 m/s true, 1500 assumed: every range 0.66 % short) costs the
    efficient estimator that takes the scale as exact decimetres; with the scale an unknown it is
    absorbed (linearised error near zero); with the true and assumed speeds equal it adds nothing."""
    from shoal.eval.crlb import crlb_for_sim
    from shoal.sim import default_scenario, simulate

    sc = default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=16.0)
    res = simulate(sc.with_updates(acoustics={"sound_speed_model": "constant", "sound_speed_mps": 1510.0}), rng=4)
    cyc = [2]
    known = crlb_for_sim(res, cycles=cyc, sound_speed_error=True)
    loose = crlb_for_sim(res, cycles=cyc, sound_speed_error=True, unknowns=BoundUnknowns(range_scale_sigma=0.05))
    assert known.model_rms_m[0] > 0.02
    assert loose.model_rms_m[0] < 0.1 * known.model_rms_m[0]
    np.testing.assert_allclose(loose.rms_m, crlb_for_sim(res, cycles=cyc, unknowns=BoundUnknowns(
        range_scale_sigma=0.05)).rms_m, rtol=1e-12)
    same = simulate(sc.with_updates(acoustics={"sound_speed_model": "constant", "sound_speed_mps": 1500.0}), rng=4)
    np.testing.assert_allclose(crlb_for_sim(same, cycles=cyc, sound_speed_error=True).model_rms_m, 0.0, atol=1e-9)
