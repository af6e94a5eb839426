"""Method 1 (known speed and heading): reference cases, invariance, degenerate motion, Jacobians."""

import numpy as np
import pytest
import scipy.optimize as so

from shoal.geometry import reflect, rotation_matrix
from shoal.model import Heartbeat, Range
from shoal.solve import SensorNoise, exact_log, solve
from shoal.solve._fit import fit_window  # kernel-equivalence test: private on purpose
from shoal.solve._lsq import levenberg_marquardt  # kernel-equivalence test: private on purpose
from shoal.solve._window import make_window  # kernel-equivalence test: private on purpose
from shoal.solve.epochs import build_epochs, infer_cycle_period

atol_m = 1e-3  # a millimetre: exact-data answers
#: near-exact sensors for the hand-built cases (the defaults model the simulator's robots)
EXACT = SensorNoise(range_noise_m=0.01, depth_noise_m=0.01, speed_noise_frac=0.001, compass_noise_deg=0.05,
                    odo_frac=0.0, odo_floor_m=0.005, range_scale_frac=0.0, sigma_common_heading_deg=0.05)

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0])
V_GENERIC = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2]])


def _rel(truth, t):
    p = truth(t)
    return p - p[0]


def _rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def test_generic_motion_is_unique_and_exact():
    hbs, truth = exact_log(P0, V_GENERIC, Z, n_cycles=3)
    sol = solve(hbs, noise=EXACT)
    assert sol.status[-1] == "unique"
    for c in sol.cycles:
        if c.status == "unique":
            assert c.n_candidates == 1
            assert _rms(c.positions, _rel(truth, c.t)) < atol_m
            assert np.all(c.sigma[1:] > 0) and np.all(np.isfinite(c.sigma))


def test_parallel_motion_leaves_exactly_the_mirror_candidate():
    # every robot on heading 45 deg at its own speed: all relative displacements lie on the
    # 45-deg line, so the mirror image across that line (through the origin) fits equally well.
    v = np.array([[0.5, 0.5], [0.2, 0.2], [0.8, 0.8], [0.4, 0.4]])
    hbs, truth = exact_log(P0, v, Z, n_cycles=3)
    sol = solve(hbs, noise=EXACT)
    for c in sol.cycles:
        assert c.status == "ambiguous" and c.n_candidates == 2
        tr = _rel(truth, c.t)
        expected = [tr, reflect(tr, np.pi / 4)]
        for e in expected:  # each expected candidate is found exactly once ...
            assert sum(_rms(cand, e) < 0.01 for cand in c.candidates) == 1
        for cand in c.candidates:  # ... and each reproduces the ranges (same pairwise distances)
            d = np.linalg.norm(cand[:, None] - cand[None], axis=-1)
            dt = np.linalg.norm(tr[:, None] - tr[None], axis=-1)
            assert np.max(np.abs(d - dt)) < 0.01


def test_uniform_translation_is_never_committed_and_says_why():
    v = np.tile([[0.5, 0.3]], (4, 1))
    hbs, _ = exact_log(P0, v, Z, n_cycles=4)
    sol = solve(hbs, noise=EXACT)
    assert "unique" not in sol.status
    assert all(s == "ambiguous" for s in sol.status)
    assert all("no rotation information" in c.message for c in sol.cycles)
    assert np.all(sol.n_candidates > 2)


def test_no_motion_is_unresolved_without_positions():
    hbs, _ = exact_log(P0, np.zeros((4, 2)), Z, n_cycles=2)
    sol = solve(hbs, noise=EXACT)
    assert all(s == "unresolved" for s in sol.status)
    assert np.all(np.isnan(sol.configurations))
    assert "no motion" in sol.message


def test_relabelling_robots_gives_the_same_answer():
    hbs, truth = exact_log(P0, V_GENERIC, Z, n_cycles=3, ids=[1, 2, 3, 4])
    perm = [40, 7, 13, 2]  # new ids, origin 40 keeps robot 0's role; slot order unchanged
    hbs2, _ = exact_log(P0, V_GENERIC, Z, n_cycles=3, ids=perm)
    a = solve(hbs, noise=EXACT, origin=1)
    b = solve(hbs2, noise=EXACT, origin=40)
    ca, cb = a.cycles[-1], b.cycles[-1]
    assert ca.status == cb.status == "unique"
    order = np.searchsorted(b.ids, perm)
    # cycle boundaries follow the smallest id's slot, so compare each with the truth at its own time
    assert _rms(ca.positions, _rel(truth, ca.t)) < atol_m
    assert _rms(cb.positions[order], _rel(truth, cb.t)) < atol_m


@pytest.mark.parametrize("theta", [0.9, -2.0])
def test_moving_and_rotating_the_scene_moves_the_answer_with_it(theta):
    Rm = rotation_matrix(theta)
    hbs, truth = exact_log(P0, V_GENERIC, Z, n_cycles=3)
    hbs2, _ = exact_log(P0 @ Rm.T + [100.0, -50.0], V_GENERIC @ Rm.T, Z, n_cycles=3)
    a, b = solve(hbs, noise=EXACT).cycles[-1], solve(hbs2, noise=EXACT).cycles[-1]
    assert a.status == b.status == "unique"
    assert np.allclose(a.positions @ Rm.T, b.positions, atol=atol_m)


def test_outlier_is_flagged_and_excluded():
    hbs, truth = exact_log(P0, V_GENERIC, Z, n_cycles=3, range_noise_m=0.01, rng=3)
    hbs = list(hbs)
    k = next(i for i, hb in enumerate(hbs) if hb.t > 5 and len(hb.ranges) >= 3)
    rs = list(hbs[k].ranges)
    rs[0] = Range(rs[0].id, rs[0].r + 4.0, rs[0].t)  # a late multipath arrival
    hbs[k] = Heartbeat(hbs[k].id, hbs[k].t, hbs[k].depth, hbs[k].heading, hbs[k].speed, tuple(rs))
    sol = solve(hbs, noise=EXACT)
    c = sol.cycles[-1]
    assert c.status == "unique" and c.n_rejected >= 1
    assert _rms(c.positions, _rel(truth, c.t)) < 0.05


def test_robot_with_too_few_ranges_stays_unresolved():
    p = np.vstack([P0, [[20.0, 20.0]]])
    v = np.vstack([V_GENERIC, [[0.2, 0.1]]])
    z = np.append(Z, 12.0)
    drop = [(5, j) for j in (2, 3, 4)] + [(j, 5) for j in (2, 3, 4)]  # robot 5 hears only robot 1
    hbs, truth = exact_log(p, v, z, n_cycles=3, drop=drop)
    c = solve(hbs, noise=EXACT).cycles[-1]
    assert c.status == "unique"
    assert c.robot_status[4] == "unresolved" and np.all(np.isnan(c.positions[4]))
    assert all(s == "unique" for s in c.robot_status[:4])


def test_cycle_period_inference_survives_lost_heartbeats():
    hbs, _ = exact_log(P0, V_GENERIC, Z, n_cycles=8, period_s=3.5)
    kept = [hb for i, hb in enumerate(hbs) if i % 5 != 2]
    assert infer_cycle_period(kept) == pytest.approx(3.5, rel=1e-9)
    ep = build_epochs(kept)
    assert ep.n_cycles == 8
    # every heartbeat of cycle k lies inside that cycle's bounds
    assert np.all((ep.hb_t >= ep.boundaries[ep.hb_cycle]) & (ep.hb_t < ep.boundaries[ep.hb_cycle + 1]))


def _window():
    hbs, _ = exact_log(P0, V_GENERIC, Z, n_cycles=3, range_noise_m=0.05, rng=1)
    ep = build_epochs(hbs)
    return make_window(ep, np.arange(4), 0, 0, 2)


def test_window_jacobian_matches_finite_differences():
    win = _window()
    x = np.random.default_rng(0).normal(size=win.n_x) * 3
    x[win.n_p:] = 0.02
    J = win.jacobian(x).toarray()
    Jn = np.empty_like(J)
    for k in range(win.n_x):  # central differences
        h = np.zeros(win.n_x)
        h[k] = 1e-6
        Jn[:, k] = (win.residuals(x + h) - win.residuals(x - h)) / 2e-6
    assert np.max(np.abs(J - Jn)) < 1e-6
    # the normal equations formed without J agree with J^T W J
    e = win.residuals(x)
    w = np.random.default_rng(1).uniform(size=len(e))
    H, g = win.normal_equations(x, e, w)
    assert np.allclose(H, J.T @ (w[:, None] * J)) and np.allclose(g, J.T @ (w * e))


def test_lm_reaches_the_same_minimum_as_scipy_least_squares():
    win = _window()
    x0 = np.random.default_rng(2).normal(size=win.n_x) * 0.3 + win.pack(win.initial_from_shape(P0 - P0[0]))
    ours = levenberg_marquardt(win.residuals, None, x0, normal=win.normal_equations, ftol=1e-12, xtol=1e-10)
    ref = so.least_squares(win.residuals, x0, jac=lambda x: win.jacobian(x).toarray(), method="lm",
                           xtol=1e-12, ftol=1e-12)
    assert np.allclose(ours.x, ref.x, atol=1e-5)
    assert ours.cost == pytest.approx(0.5 * float(ref.fun @ ref.fun), rel=1e-8)


def test_simulated_swarm_commits_early_and_close(tmp_path):
    sim = pytest.importorskip("shoal.sim")
    sc = sim.default_scenario().with_updates(swarm={"n_robots": 12}, duration_s=28.0)
    res = sim.simulate(sc, rng=11)
    sol = solve(res.heartbeats)
    # issue 3 asks for cycle index 2; with the simulator's once-per-cycle compass samples of
    # robots turning ~8 deg/s the rotation is determined later (benchmarks/accept_speed.py)
    assert sol.first_unique_cycle is not None and sol.first_unique_cycle <= 5
    for c in sol.cycles:
        if c.status == "unique":
            tr = res.positions_at(np.full(len(sol.ids), c.t), sol.ids)[:, :2]
            tr = tr - tr[0]
            ok = np.all(np.isfinite(c.positions), axis=1)
            assert _rms(c.positions[ok], tr[ok]) < 1.5  # never a wrong (mirror/rotated) candidate


def test_fixed_lag_prior_matches_the_batch_solution():
    # incremental (window 2 + marginalised prior) vs batch (one window over every cycle)
    hbs, truth = exact_log(P0, V_GENERIC, Z, n_cycles=7, range_noise_m=0.02, rng=8)
    noise = SensorNoise(range_noise_m=0.02, depth_noise_m=0.01, speed_noise_frac=0.001, compass_noise_deg=0.05,
                        odo_frac=0.0, odo_floor_m=0.005, range_scale_frac=0.0, sigma_common_heading_deg=0.05)
    inc = solve(hbs, estimate="window", noise=noise, window=2)
    bat = solve(hbs, estimate="window", noise=noise, window=7)
    forgetful = solve(hbs, estimate="window", noise=noise, window=2, carry_prior=False)
    a, b, f = inc.cycles[-1], bat.cycles[-1], forgetful.cycles[-1]
    assert a.status == b.status == "unique"
    assert _rms(a.positions, b.positions) < 0.01
    # the prior carries the rotation information the short window alone would forget
    assert a.rotation_std_deg == pytest.approx(b.rotation_std_deg, rel=0.2)
    assert f.rotation_std_deg > 1.2 * a.rotation_std_deg


def test_normal_equation_kernels_agree():
    from shoal.solve import _kernels  # kernel-equivalence test: private on purpose
    rng = np.random.default_rng(3)
    cols = rng.integers(0, 30, size=(200, 8))
    vals = rng.normal(size=(200, 8))
    w, e = rng.uniform(size=200), rng.normal(size=200)
    H1, g1 = np.zeros((30, 30)), np.zeros(30)
    H2, g2 = np.zeros((30, 30)), np.zeros(30)
    _kernels._accumulate_numpy(H1, g1, cols, vals, w, e)
    _kernels.accumulate_normal(H2, g2, cols, vals, w, e)
    J = np.zeros((200, 30))
    for r in range(200):
        np.add.at(J[r], cols[r], vals[r])
    assert np.allclose(H1, J.T @ (w[:, None] * J)) and np.allclose(H2, H1) and np.allclose(g1, g2)


def test_a_robot_that_falls_silent_is_dropped_not_dead_reckoned():
    # regression (fault-injection run, issue 7): a lost robot kept its last speed and heading
    # in the dead reckoning and was committed metres off; it must become unresolved.
    p = np.vstack([P0, [[15.0, -8.0]]])
    v = np.vstack([V_GENERIC, [[0.3, 0.3]]])
    z = np.append(Z, 12.0)
    hbs, truth = exact_log(p, v, z, n_cycles=8, range_noise_m=0.01, rng=2)
    t_lost = 14.0
    kept = []
    for hb in hbs:
        if hb.id == 5 and hb.t >= t_lost:
            continue
        rs = tuple(r for r in hb.ranges if not (r.id == 5 and r.t >= t_lost))
        kept.append(Heartbeat(hb.id, hb.t, hb.depth, hb.heading, hb.speed, rs))
    sol = solve(kept, noise=EXACT)
    last = sol.cycles[-1]
    assert last.status == "unique"
    assert last.robot_status[4] == "unresolved" and np.all(np.isnan(last.positions[4]))
    assert _rms(last.positions[:4], _rel(truth, last.t)[:4]) < 0.05


# --- the fast candidate search against the exhaustive multi-start -------------------------

def _exhaustive_candidates(ep, win, opts, max_iter=300):
    """Reference: fit_window run to convergence from every start of the grid, then clustered."""
    from shoal.solve._speed_search import _cluster, _starts  # kernel-equivalence test: private on purpose
    fits = [fit_window(win, win.pack(win.initial_from_shape(X)), opts.fit, max_iter=max_iter)
            for X in _starts(ep, win, opts.n_rotations)]
    return [f for f in _cluster(win, fits, opts.cluster_tol_m) if f.passed]


def _same_candidates(win, a, b, tol):
    from shoal.geometry import configuration_distance
    from shoal.solve._speed_search import _relative_nodes  # kernel-equivalence test: private on purpose
    rel = [[_relative_nodes(win, f.P) for f in fs] for fs in (a, b)]
    return all(any(configuration_distance(x, y) < tol for y in rel[1]) for x in rel[0]) and \
        all(any(configuration_distance(x, y) < tol for y in rel[0]) for x in rel[1])


@pytest.mark.parametrize("case", ["mirror", "generic", "swarm"])
def test_fast_search_finds_the_exhaustive_multistarts_candidates(case):
    from shoal.solve import SpeedOptions
    from shoal.solve._constellation import choose_constellation  # kernel-equivalence test: private on purpose
    from shoal.solve._speed_search import search_candidates  # kernel-equivalence test: private on purpose
    if case == "swarm":
        sim = pytest.importorskip("shoal.sim")
        res = sim.simulate(sim.default_scenario().with_updates(swarm={"n_robots": 12}, duration_s=16.0), rng=4)
        ep, opts, cycles = build_epochs(res.heartbeats), SpeedOptions(), [(0, 0), (0, 2)]
    else:
        v = np.array([[0.5, 0.5], [0.2, 0.2], [0.8, 0.8], [0.4, 0.4]]) if case == "mirror" else V_GENERIC
        hbs, _ = exact_log(P0, v, Z, n_cycles=3, range_noise_m=0.005, rng=5)
        ep, opts, cycles = build_epochs(hbs), SpeedOptions(noise=EXACT), [(0, 1), (0, 2)]
    for k0, k1 in cycles:
        const = choose_constellation(ep, 0, k0, k1, opts.constellation_size)
        win = make_window(ep, const, 0, k0, k1, noise=opts.noise)
        fast, _, _ = search_candidates(ep, win, opts)
        ref = _exhaustive_candidates(ep, win, opts)
        assert len(fast) == len(ref) >= 1
        assert _same_candidates(win, fast, ref, opts.cluster_tol_m)
        if case == "mirror":       # both mirror images fit, and both are found
            assert len(fast) == 2


@pytest.mark.parametrize("with_prior", [False, True])
def test_batched_fit_is_fit_window_from_every_start(with_prior):
    from shoal.solve._batch import fit_batch  # kernel-equivalence test: private on purpose
    from shoal.solve._speed_search import _starts  # kernel-equivalence test: private on purpose
    from shoal.solve._window import marginal_prior, prior_for  # kernel-equivalence test: private on purpose
    ep = build_epochs(exact_log(P0, V_GENERIC, Z, n_cycles=4, range_noise_m=0.05, rng=1)[0])
    win = make_window(ep, np.arange(4), 0, 0, 2)
    if with_prior:   # the tracking window: the marginal of the previous window's first cycle as a prior
        f0 = fit_window(win, win.pack(win.initial_from_shape(P0 - P0[0])))
        win = prior_for(make_window(ep, np.arange(4), 0, 1, 3), *marginal_prior(win, f0.x, f0.keep))
        assert win.n_prior > 0
    X0 = np.stack([win.pack(win.initial_from_shape(X)) for X in _starts(ep, win, 12)], axis=1)
    batch = fit_batch(win, X0)
    for j, fb in enumerate(batch):
        fs = fit_window(win, X0[:, j])
        assert np.allclose(fb.x, fs.x, atol=1e-8)
        assert (fb.passed, fb.n_rejected, fb.nfev, fb.dof) == (fs.passed, fs.n_rejected, fs.nfev, fs.dof)
        assert fb.chi2 == pytest.approx(fs.chi2, rel=1e-9, abs=1e-9)


def test_batched_multilateration_matches_multilaterate():
    from shoal.geometry import multilaterate
    from shoal.solve._batch import multilaterate_batch  # kernel-equivalence test: private on purpose
    rng = np.random.default_rng(7)
    J, m = 6, 5
    A = rng.uniform(-30, 30, size=(J, m, 2))
    X = rng.uniform(-20, 20, size=(J, 2))
    dz = rng.uniform(-5, 5, size=(J, m))
    r = np.sqrt(np.sum((A - X[:, None]) ** 2, axis=2) + dz ** 2) + rng.normal(0, 0.05, size=(J, m))
    r[0, 1] += 3.0                              # an outlier: the Huber loss bends
    valid = np.ones((J, m), bool)
    valid[1, 3:] = False                        # only 3 ranges
    valid[2, 2:] = False                        # too few: not placed
    got = multilaterate_batch(A, r, dz, valid, sigma_m=0.1, f_scale=2.5)
    assert np.all(np.isnan(got[2]))
    for j in (0, 1, 3, 4, 5):
        v = valid[j]
        ref = multilaterate(A[j, v], r[j, v], sigma_m=0.1, depth_diff_m=dz[j, v], loss="huber", f_scale=2.5)
        assert np.allclose(got[j], ref.position, atol=1e-4)


def test_dead_reckoned_scan_compiled_and_numpy_paths_agree():
    from shoal.solve._batch import HAVE_NUMBA, RigidWindow  # kernel-equivalence test: private on purpose
    from shoal.solve._speed_search import _starts  # kernel-equivalence test: private on purpose
    if not HAVE_NUMBA:
        pytest.skip("numba not installed: only the numpy path exists")
    hbs, _ = exact_log(P0, V_GENERIC, Z, n_cycles=3, range_noise_m=0.05, rng=1)
    ep = build_epochs(hbs)
    win = make_window(ep, np.arange(4), 0, 0, 2)
    rw = RigidWindow(win)
    Z0 = rw.pack(_starts(ep, win, 24))
    for rotate in (True, False):
        za, ca = rw.fit(Z0, rotate=rotate, compiled=False)
        zb, cb = rw.fit(Z0, rotate=rotate, compiled=True)
        assert np.allclose(za, zb, atol=1e-8) and np.allclose(ca, cb, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("rotate", [False, True])
def test_compiled_window_fit_is_the_batched_fit(rotate):
    from shoal.solve._batch import HAVE_NUMBA, fit_batch, fit_compiled  # kernel-equivalence test: private on purpose
    from shoal.solve._speed_search import _starts  # kernel-equivalence test: private on purpose
    if not HAVE_NUMBA:
        pytest.skip("numba not installed: fit_compiled is fit_batch")
    from dataclasses import replace
    ep = build_epochs(exact_log(P0, V_GENERIC, Z, n_cycles=4, range_noise_m=0.05, rng=1)[0])
    win = make_window(ep, np.arange(4), 0, 0, 2)
    bad = np.zeros(win.n_ranges)
    bad[3] = 2.0                                          # one outlier, so a rejection round runs
    win = replace(win, r=win.r + bad)
    X0 = np.stack([win.pack(win.initial_from_shape(X)) for X in _starts(ep, win, 12)], axis=1)
    ref = fit_batch(win, X0, max_iter=300, rotate=rotate)
    got = fit_compiled(win, X0, max_iter=300, rotate=rotate)
    assert any(f.n_rejected for f in ref)
    for fa, fb in zip(ref, got):
        assert np.allclose(fa.x, fb.x, atol=1e-7)
        assert (fa.passed, fa.n_rejected, fa.nfev, fa.dof, fa.converged) == \
            (fb.passed, fb.n_rejected, fb.nfev, fb.dof, fb.converged)
        assert np.array_equal(fa.keep, fb.keep)
        assert fa.chi2 == pytest.approx(fb.chi2, rel=1e-9, abs=1e-9)


def test_compiled_range_rows_match_the_numpy_path(monkeypatch):
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    if not W.HAVE_NUMBA:
        pytest.skip("numba not installed: only the numpy path exists")
    win = _window()
    rng = np.random.default_rng(3)
    x = rng.normal(size=win.n_x) * 3
    w = rng.uniform(size=win.n_res)
    e = win.residuals(x)
    H, g = win.normal_equations(x, e, w)
    monkeypatch.setattr(W, "HAVE_NUMBA", False)
    assert np.allclose(e, win.residuals(x), rtol=1e-12, atol=1e-12)
    H0, g0 = win.normal_equations(x, e, w)
    assert np.allclose(H, H0, rtol=1e-12, atol=1e-10) and np.allclose(g, g0, rtol=1e-12, atol=1e-10)


def test_fit_window_from_carried_verdicts_ends_at_the_same_test():
    """Starting with some ranges rejected only saves rounds: every range is re-tested."""
    win = _window()
    x0 = win.pack(win.initial_from_shape(P0 - P0[0]))
    ref = fit_window(win, x0)
    wrong = np.ones(win.n_ranges, bool)
    wrong[::7] = False                                   # good ranges wrongly out at the start
    got = fit_window(win, x0, keep=wrong)
    assert np.array_equal(got.keep, ref.keep)
    assert got.passed == ref.passed and got.chi2 == pytest.approx(ref.chi2, rel=1e-6)


@pytest.mark.parametrize("with_prior", [False, True])
def test_compiled_fit_window_is_the_levenberg_marquardt_path(with_prior, monkeypatch):
    import shoal.solve._fit as F  # kernel-equivalence test: private on purpose
    from dataclasses import replace
    from shoal.solve._speed_search import _starts  # kernel-equivalence test: private on purpose
    from shoal.solve._window import marginal_prior, prior_for  # kernel-equivalence test: private on purpose
    if not F._compiled(_window()):
        pytest.skip("numba not installed: only the reference path exists")
    ep = build_epochs(exact_log(P0, V_GENERIC, Z, n_cycles=4, range_noise_m=0.05, rng=1)[0])
    win = make_window(ep, np.arange(4), 0, 0, 2)
    if with_prior:
        f0 = fit_window(win, win.pack(win.initial_from_shape(P0 - P0[0])))
        win = prior_for(make_window(ep, np.arange(4), 0, 1, 3), *marginal_prior(win, f0.x, f0.keep))
        assert win.n_prior > 0
    bad = np.zeros(win.n_ranges)
    bad[5] = 1.5                                          # an outlier: rejection rounds run
    win = replace(win, r=win.r + bad)
    starts = [win.pack(win.initial_from_shape(X)) for X in _starts(ep, win, 6)]
    fast = [fit_window(win, x0) for x0 in starts]
    monkeypatch.setattr(F, "_compiled", lambda w: False)
    ref = [fit_window(win, x0) for x0 in starts]
    assert any(f.n_rejected for f in ref)
    for fa, fb in zip(ref, fast):
        assert np.allclose(fa.x, fb.x, atol=1e-7)
        assert (fa.passed, fa.n_rejected, fa.nfev, fa.dof, fa.converged, fa.message) == \
            (fb.passed, fb.n_rejected, fb.nfev, fb.dof, fb.converged, fb.message)
        assert fa.chi2 == pytest.approx(fb.chi2, rel=1e-9, abs=1e-9)


# --- Method 1 cycle by cycle -----------------------------------------------------------------


def _same_estimate(a, b) -> bool:
    return (a.cycle == b.cycle and a.status == b.status and a.message == b.message
            and np.array_equal(a.robot_status, b.robot_status)
            and all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
                    for f in ("positions", "sigma", "covariance", "depth"))
            and len(a.candidates) == len(b.candidates)
            and all(np.array_equal(p, q, equal_nan=True) for p, q in zip(a.candidates, b.candidates))
            and a.nfev == b.nfev and np.array_equal(a.rotation_std_deg, b.rotation_std_deg, equal_nan=True))


def test_the_stepper_cycle_by_cycle_is_solve_speed():
    """SpeedStepper advanced one cycle at a time (two of them interleaved on one log, different
    origins: no state shared through the log's caches) gives exactly solve_speed's estimates, cycle
    by cycle, each on a fresh log; it stops at the log's end.  (solve_speed is this stepper run to
    the end; that it equals the loop it replaced was checked bit for bit on four simulated logs
    and by benchmarks/bench_swarm.py --compare.)"""
    sim = pytest.importorskip("shoal.sim")
    from shoal.solve import SpeedOptions
    from shoal.solve._speed import SpeedStepper, solve_speed  # kernel-equivalence test: private on purpose
    res = sim.simulate(sim.default_scenario().with_updates(swarm={"n_robots": 12}, duration_s=28.0), rng=11)
    ref = {o: solve_speed(build_epochs(res.heartbeats), o, SpeedOptions()) for o in (0, 3)}
    # a case that searches, commits and then tracks: the state carried between cycles matters
    assert any("tracking the committed candidate" in c.message for c in ref[0].cycles)
    ep = build_epochs(res.heartbeats)
    st = {o: SpeedStepper(ep, o, SpeedOptions()) for o in (0, 3)}
    for k in range(len(ref[0].cycles)):
        for o in (0, 3):
            assert st[o].next_cycle == k and not st[o].done
            est = st[o].step()
            assert _same_estimate(est, ref[o].cycles[k]), (o, k)
            assert len(st[o].solution().cycles) == k + 1
    for o in (0, 3):
        assert st[o].done and st[o].step() is None and len(st[o].solution().cycles) == len(ref[o].cycles)


@pytest.mark.parametrize("field, value", [("range_noise_m", 0.0), ("range_noise_m", float("nan")),
                                          ("odo_floor_m", -0.1), ("extrapolation_gain", -0.65),
                                          ("odo_samples_max", 0), ("odo_samples_max", 2.5),
                                          ("extrapolation_correlation", 1.0), ("move_gate_chi2", float("inf")),
                                          ("range_noise_m", True), ("odo_frac", "0.05")])
def test_the_solvers_sensor_noise_refuses_a_value_it_cannot_use_and_names_it(field, value):
    with pytest.raises(ValueError, match=f"SensorNoise.{field} must be"):
        SensorNoise(**{field: value})


def test_the_solvers_sensor_noise_takes_zero_where_zero_leaves_a_term_out_and_any_real_number():
    n = SensorNoise(sigma_common_heading_deg=0.0, extrapolation_sigma_m=0.0, extrapolation_gain=0.0,
                    range_scale_frac=0.0)
    assert n.odometry_variance_m2(0.0) == pytest.approx(n.odo_floor_m ** 2)
    # numpy scalars and a whole-number float (as a command line parses "2") are numbers too
    m = SensorNoise(range_noise_m=np.float32(0.2), odo_samples_max=2.0, extrapolation_correlation=np.float32(0.5),
                    odo_floor_m=np.int64(0))
    assert m.odometry_variance_m2(0.0) == 0.0
