"""The smoother for finished logs (shoal.solve.smoother): exactness, accuracy, calibration, statuses."""

from dataclasses import replace

import numpy as np
import pytest

import shoal
from shoal.solve import EXACT_SPEED_NOISE, FitOptions, SensorNoise, build_epochs, exact_log, solve
from shoal.solve._fit import fit_window, node_relative_covariances, relative_covariance, rotation_std  # kernel-equivalence test: private on purpose
from shoal.solve._window import make_window  # kernel-equivalence test: private on purpose
from shoal.solve.smoother import smooth

atol_exact_m = 1e-6   # a micrometre: the smoother on exact data
#: near-exact sensors for the exact logs (as tests/test_solve_speed.py)
P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [3.0, -8.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0, 12.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.2, 0.3]])


def _exact_case(n_cycles=6):
    hbs, truth = exact_log(P0, V, Z, n_cycles=n_cycles)
    ep = build_epochs(hbs)
    return ep, solve(ep, method="speed", estimate="window", noise=EXACT_SPEED_NOISE), truth


def _perturbed(sol, sigma_m, rng):
    """``sol`` with every placed robot but the origin moved by N(0, sigma_m) per axis, per cycle."""
    g = np.random.default_rng(rng)
    oi = int(np.searchsorted(sol.ids, sol.origin))
    out = []
    for c in sol.cycles:
        d = sigma_m * g.standard_normal(c.positions.shape)
        d[oi] = 0.0
        out.append(replace(c, positions=c.positions + d))
    return replace(sol, cycles=tuple(out))


def test_exact_log_returns_the_truth_from_a_perturbed_start():
    ep, sol, truth = _exact_case()
    assert all(s == "unique" for s in sol.status)
    bad = _perturbed(sol, 0.3, rng=1)             # a warm start 0.3 m off per axis
    sm = smooth(ep, bad)
    assert sm.options["smoother"][0]["passed"]
    for c in sm.cycles:
        p = truth(c.t)
        assert np.max(np.abs(c.positions - (p - p[0]))) < atol_exact_m
        assert np.all(np.isfinite(c.sigma)) and np.all(c.sigma[1:] > 0)


def test_statuses_and_other_rows_unchanged_and_marked_smoothed():
    ep, sol, truth = _exact_case()
    # make cycle 2 not committed: two runs (0..1 and 3..5), cycle 2 must come back untouched
    cyc = list(sol.cycles)
    cyc[2] = replace(cyc[2], status="ambiguous", positions=cyc[2].positions + 5.0)
    sol2 = replace(sol, cycles=tuple(cyc))
    sm = smooth(ep, _perturbed(sol2, 0.2, rng=2))
    assert sm.status == sol2.status
    assert [r["cycles"] for r in sm.options["smoother"]] == [[0, 1], [3, 5]]
    assert sm.options["estimate"] == "smoothed"
    np.testing.assert_array_equal(sm.cycles[2].positions, _perturbed(sol2, 0.2, rng=2).cycles[2].positions)
    for a, b in zip(sm.cycles, sol2.cycles):
        np.testing.assert_array_equal(a.robot_status, b.robot_status)
        assert a.n_candidates == b.n_candidates
    for k in (0, 1, 3, 4, 5):
        p = truth(sm.cycles[k].t)
        assert np.max(np.abs(sm.cycles[k].positions - (p - p[0]))) < 1e-3


def test_failed_fit_keeps_the_live_rows_and_says_so():
    hbs, _ = exact_log(P0, V, Z, n_cycles=6, range_noise_m=0.01, rng=3)
    ep = build_epochs(hbs)
    sol = solve(ep, method="speed", estimate="window", noise=EXACT_SPEED_NOISE)
    assert "unique" in sol.status
    # ranges claimed 10x better than they are: the whole fit fails its chi-square test
    sm = smooth(ep, sol, noise=replace(EXACT_SPEED_NOISE, range_noise_m=0.001))
    rec = sm.options["smoother"][0]
    assert not rec["passed"] and "chi-square" in rec["message"] and "live rows kept" in rec["message"]
    for a, b in zip(sm.cycles, sol.cycles):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.covariance, b.covariance)
        if b.status == "unique":
            assert "live rows kept" in a.message


def test_bad_input():
    ep, sol, _ = _exact_case(3)
    with pytest.raises(ValueError, match="Method 1"):
        smooth(ep, replace(sol, method="heading"))
    other = build_epochs(exact_log(P0[:4], V[:4], Z[:4], n_cycles=3)[0])
    with pytest.raises(ValueError, match="other robots"):
        smooth(other, sol)


def _sim(seed, n_robots=8, cycles=16):
    sc = shoal.default_scenario().with_updates(swarm={"n_robots": n_robots}, duration_s=4.0 * cycles)
    res = shoal.simulate(sc, rng=seed)
    ep = build_epochs(res.heartbeats)
    return res, ep, solve(ep, method="speed", estimate="window")


def _errors(sol, res):
    """Committed rows: squared errors (m^2) and squared errors over variance, per axis (both (rows, 2))."""
    r = shoal.row_errors(sol, res)
    return r.error_m ** 2, r.error_m ** 2 / r.variance_m2


@pytest.fixture(scope="module")
def simulated():
    out = []
    for seed in (1, 2, 3):
        res, ep, sol = _sim(seed)
        out.append((res, sol, smooth(ep, sol)))
    return out


def test_smoothed_rmse_is_lower_than_the_live_one(simulated):
    live = np.concatenate([_errors(sol, res)[0] for res, sol, _ in simulated])
    smoothed = np.concatenate([_errors(sm, res)[0] for res, _, sm in simulated])
    rl, rs = np.sqrt(live.sum(axis=1).mean()), np.sqrt(smoothed.sum(axis=1).mean())
    assert rs < 0.9 * rl, (rs, rl)
    for res, sol, sm in simulated:
        assert sm.status == sol.status
        assert all(r["passed"] for r in sm.options["smoother"])


def test_smoothed_covariance_is_calibrated(simulated):
    z = np.concatenate([_errors(sm, res)[1] for res, _, sm in simulated])
    nse = z.mean(axis=0)                       # 1 for a perfectly calibrated covariance
    assert np.all((nse > 0.2) & (nse < 2.5)), nse
    assert np.mean(np.sqrt(z) > 3.5) < 0.02    # a Gaussian has 0.05 % beyond 3.5 sigma


def test_estimated_noise_does_not_depend_on_the_noise_it_starts_from():
    """Variance components: the odometry sigma they find is the data's, so starting from a sigma 3x too
    large ends (within 10 %) at the same sigma, i.e. a factor 3x smaller."""
    res, ep, sol = _sim(2)
    base = SensorNoise()
    wide = replace(base, speed_noise_frac=3 * base.speed_noise_frac, compass_noise_deg=3 * base.compass_noise_deg,
                   odo_frac=3 * base.odo_frac, odo_floor_m=3 * base.odo_floor_m)
    a = smooth(ep, sol, noise=base, estimate_noise=True)
    b = smooth(ep, sol, noise=wide, estimate_noise=True)
    ra, rb = a.options["smoother"][0], b.options["smoother"][0]
    assert ra["passed"] and rb["passed"]
    assert 0.3 < ra["odometry_sigma_factor"] < 1.5
    assert rb["odometry_sigma_factor"] * 3 == pytest.approx(ra["odometry_sigma_factor"], rel=0.1)
    assert a.status == sol.status
    ea, el = _errors(a, res)[0], _errors(sol, res)[0]
    assert np.sqrt(ea.sum(axis=1).mean()) < np.sqrt(el.sum(axis=1).mean())


def test_merged_swarm_solution_is_smoothed_too():
    sc = shoal.default_scenario().with_updates(swarm={"n_robots": 8}, duration_s=4.0 * 12)
    res = shoal.simulate(sc, rng=3)
    ep = build_epochs(res.heartbeats)
    sol = solve(ep, method="speed", estimate="window", clusters="on")
    assert "clusters" in sol.options and "unique" in sol.status
    sm = smooth(ep, sol)
    assert sm.status == sol.status and all(r["passed"] for r in sm.options["smoother"])
    el, es = _errors(sol, res)[0], _errors(sm, res)[0]
    assert np.sqrt(es.sum(axis=1).mean()) < np.sqrt(el.sum(axis=1).mean())


@pytest.mark.parametrize("n_robots, n_cycles", [(5, 6), (20, 30)])   # dense H, then sparse H
def test_node_covariances_equal_the_dense_inverse(n_robots, n_cycles):
    sc = shoal.default_scenario().with_updates(swarm={"n_robots": n_robots}, duration_s=4.0 * n_cycles)
    res = shoal.simulate(sc, rng=4)
    ep = build_epochs(res.heartbeats)
    robots = np.arange(ep.n_robots)
    win = make_window(ep, robots, 0, 0, ep.n_cycles - 1, noise=SensorNoise())
    P = np.stack([res.positions_at(np.full(ep.n_robots, t), res.ids)[:, :2] for t in win.nodes_t], axis=1)
    f = fit_window(win, win.pack(P), FitOptions())
    from shoal.solve._fit import _normal_matrix  # kernel-equivalence test: private on purpose
    H = _normal_matrix(win, f)
    assert (hasattr(H, "toarray")) == (win.n_x >= 1200)
    cov, rot = node_relative_covariances(win, f, H)
    Hd = H.toarray() if hasattr(H, "toarray") else H
    Ci = np.linalg.inv(Hd)
    cm = win.colmap()
    o = win.origin
    for m in range(win.n_nodes):
        C = np.zeros((win.n, 2, win.n, 2))
        for i in range(win.n):
            for j in range(win.n):
                for a in range(2):
                    for b in range(2):
                        ci, cj = cm[i, m, a], cm[j, m, b]
                        C[i, a, j, b] = Ci[ci, cj] if ci >= 0 and cj >= 0 else 0.0
        ref = np.array([C[i, :, i] + C[o, :, o] - C[i, :, o] - C[o, :, i] for i in range(win.n)])
        scale = np.max(np.abs(ref))
        np.testing.assert_allclose(cov[m], ref, atol=1e-9 * scale)
    # the last node: the same numbers as the live solver's last-node routes
    np.testing.assert_allclose(cov[-1], relative_covariance(win, f, H), rtol=1e-7, atol=1e-12)
    assert rot[-1] == pytest.approx(rotation_std(win, f, H), rel=1e-6)
