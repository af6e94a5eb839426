"""The discretised global search (issue 4): reference counts, kernels, equivalence with the multi-start.

Both routes end in the same acceptance: every candidate is a cluster
(``group_fits``, 1 m) of converged fits that pass the same chi-square test
(``fit_window``, no Huber loss, no outlier rejection: exact data).  The global
search's grid states are polished with that fit (``refine``), the multi-start
is the solver's own (``starts`` + ``multistart``, default rotations and speed
guesses).  ``benchmarks/equivalence_global_search.py`` runs the 100-case
comparison (docs/method2.md reports it); here a quick subset of the same cases.
"""

import numpy as np
import pytest

import shoal
from shoal import HeadingOptions, compare_routes, global_search, sync_case
from shoal.solve import FitOptions
from shoal.solve._heading_search import multistart, soft_deformation, start_shapes, starts  # kernel-equivalence test: private on purpose
from shoal.solve.global_search import HAVE_NUMBA, random_sync_case, refine

P4 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z4 = np.array([10.0, 14.0, 8.0, 20.0])
EXACT_FIT = FitOptions(huber_k=None, reject_sigma=1e9)
OPTS = HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0, fit=EXACT_FIT)
atol_m = 0.5  # grid states are within a few 0.1 m cells of the exact answer


def _rel(v, hd):
    """Exact last-node configuration of a sync case starting at P4."""
    p = P4.copy()
    for m in range(len(hd)):
        p = p + 4.0 * v[m][:, None] * np.column_stack([np.cos(np.deg2rad(hd[m])), np.sin(np.deg2rad(hd[m]))])
    return p - p[0]


def _ms(w, p):
    cands, _, _ = multistart(w, starts(w, p - p[0], OPTS), OPTS)
    return cands


def _rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _q(c):
    return c.fit.P[:, -1] - c.fit.P[0, -1]


def test_generic_case_has_one_candidate_the_truth():
    # headings spread round the compass: the relative motion fixes rotation and reflection
    hd = np.array([[0.0, 90.0, 200.0, 300.0], [10.0, 80.0, 210.0, 290.0]])
    v = np.array([[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]])
    w = sync_case(P4, hd, v, Z4)
    g = global_search(w, rigid_shape=True)   # the flexed first node at 0.1 m takes minutes (docs/method2.md)
    assert not g.truncated
    assert _rms(g.candidates[0], _rel(v, hd)) < atol_m          # the best grid cluster is the truth
    gc, _ = refine(w, g, EXACT_FIT)
    assert len(gc) == 1 and _rms(_q(gc[0]), _rel(v, hd)) < 1e-3
    c = _ms(w, P4)
    assert len(c) == 1 and _rms(_q(c[0]), _rel(v, hd)) < 1e-3


def test_north_south_motion_has_the_mirror_candidate():
    # Every heading 0 or 180 deg: mirroring east -> -east leaves every heading unchanged, so the
    # mirror image fits exactly -- 2 candidates by hand; a rotation would need negative speeds.
    hd = np.array([[0.0, 180.0, 0.0, 180.0], [0.0, 180.0, 0.0, 0.0]])
    v = np.array([[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]])
    w = sync_case(P4, hd, v, Z4)
    truth = _rel(v, hd)
    mirror = truth * [1.0, -1.0]
    g = global_search(w, rigid_shape=True)
    assert not g.truncated
    gc, _ = refine(w, g, EXACT_FIT)
    # the exhaustive search (first node on the grid too) at 0.4 m, window sigma 0.4 m: the same two
    w4 = sync_case(P4, hd, v, Z4, assumed_range_noise_m=0.4)
    gf = global_search(w4, grid_m=0.4)
    assert not gf.truncated and gf.states_per_step[0] > 10 * g.states_per_step[0]
    gcf, _ = refine(w4, gf, EXACT_FIT)
    ms = _ms(w, P4)
    for cands in (gc, ms, gcf):
        assert len(cands) == 2
        for q in (truth, mirror):
            assert min(_rms(_q(c), q) for c in cands) < 1e-3


@pytest.mark.parametrize("headings, n_expected", [
    ([[0.0, 90.0, 200.0, 300.0], [10.0, 80.0, 210.0, 290.0]], 1),    # spread headings: the truth alone
    ([[0.0, 180.0, 0.0, 180.0], [0.0, 180.0, 0.0, 0.0]], 2),         # north-south: the mirror fits too
])
def test_the_global_search_checks_the_solvers_candidate_set_from_the_public_api(headings, n_expected):
    v = np.array([[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]])
    w = shoal.sync_case(P4, headings, v, Z4)
    c = shoal.compare_routes(w, P4, OPTS, grid_m=0.1, rigid_shape=True, truth=_rel(v, np.asarray(headings)))
    assert isinstance(c, shoal.RouteComparison) and not c.truncated
    assert len(c.grid_chi2) == len(c.ms_chi2) == n_expected     # both routes count the same candidates
    assert c.agree and c.truth_global and c.truth_ms


def _handedness(Q):
    """Sign of the turn origin -> robot 1 -> robot 2 of configurations (N, n, 2)."""
    a, b = Q[:, 1], Q[:, 2]
    return np.sign(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def test_uniform_translation_leaves_rotation_and_mirror_open():
    # Every robot on the same course at the same speed: the shape never changes, so every rotation
    # of it and of its mirror image fits exactly.  The global search must keep every rotation of
    # both handednesses; the multi-start must accept solutions of both handednesses at every one
    # of its start rotations (nothing excludes them), each the true shape.
    hd = np.full((2, 4), 30.0)
    v = np.full((2, 4), 0.5)
    w = sync_case(P4, hd, v, Z4, assumed_range_noise_m=0.4)
    g = global_search(w, grid_m=0.4, rigid_shape=True)
    assert not g.truncated
    hand = _handedness(g.configurations)
    ang = np.arctan2(g.configurations[:, 1, 1], g.configurations[:, 1, 0])   # robot 1's bearing
    for h in (-1, 1):
        hist, _ = np.histogram(ang[hand == h], bins=36, range=(-np.pi, np.pi))
        assert np.all(hist > 0)                                                 # every 10 deg, both
    ms = _ms(w, P4)
    Q = np.array([_q(c) for c in ms])
    assert set(_handedness(Q)) == {-1.0, 1.0}
    assert len(ms) >= OPTS.n_rotations            # the rotation is open: dozens of distinct solutions
    D0 = np.linalg.norm(P4[:, None] - P4[None], axis=2)
    for q in Q:                                   # each is the true shape, rotated or mirrored
        assert np.max(np.abs(np.linalg.norm(q[:, None] - q[None], axis=2) - D0)) < 0.05


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("kw", [{"rigid_shape": True}, {"rigid_shape": True, "slack_m": 0.05},
                                {"shape_grid_m": 1.6}])
def test_numba_and_numpy_kernels_enumerate_the_same_grid(kw):
    hd = np.array([[40.0, 70.0, 10.0], [50.0, 60.0, 20.0]])
    v = np.array([[0.5, 0.8, 0.3], [0.6, 0.7, 0.4]])
    w = sync_case(P4[:3], hd, v, Z4[:3], assumed_range_noise_m=0.4)
    a = global_search(w, grid_m=0.4, use_numba=True, **kw)
    b = global_search(w, grid_m=0.4, use_numba=False, **kw)
    assert a.n_evaluations == b.n_evaluations > 0
    assert a.states_per_step == b.states_per_step
    assert a.n_candidates == b.n_candidates
    c = global_search(w, grid_m=0.4, use_numba=True, threads=1, **kw)
    assert c.n_evaluations == a.n_evaluations and c.states_per_step == a.states_per_step


def test_global_search_refuses_the_sign_model():
    w = sync_case(P4, [[0.0] * 4], [[0.5] * 4], Z4, opts=HeadingOptions(model="sign"))
    with pytest.raises(ValueError, match="model 'along'"):
        global_search(w)


# The 100-case run (benchmarks/equivalence_global_search.py --cases 100 --robots 3 --range-epochs 2 --grid 0.3):
# 3 robots, 2 intervals, ranges at the nodes and mid-interval, window sigma = grid = 0.3 m, the exhaustive
# search (first node on the grid) pruned at PRUNE_FACTOR x the limit.  A case costs 5-60 s on the loaded
# machine, so the suite runs the cheapest cases of that run (docs/method2.md has the full result).
# case 9: before the per-robot speed patterns of small windows the multi-start missed its minimum
# at chi-square 17.13 (robots 0 and 1 stopped, robot 2 at 0.8-1.1 m/s), which the grid finds
QUICK_CASES = (1, 2, 9)


@pytest.mark.slow
def test_global_search_and_multistart_agree_on_random_cases():
    rng = np.random.default_rng(2026)
    out = []
    for case in range(max(QUICK_CASES) + 1):
        w, p, q = random_sync_case(rng, n=3, assumed_range_noise_m=0.3, range_epochs=2, return_truth=True)
        if case not in QUICK_CASES:
            continue
        c = compare_routes(w, p, OPTS, grid_m=0.3, truth=q)
        assert not c.truncated
        out.append(c)
    for c in out:
        assert len(c.grid_chi2) == len(c.ms_chi2) >= 1       # the criterion: equal candidate counts
        assert c.missed == () and c.extra == ()               # ... and the same candidates (1 m RMS)
        assert c.truth_global and c.truth_ms                  # exact data: both have the truth


def test_small_windows_get_per_robot_speed_patterns():
    from shoal.solve._heading_search import speed_patterns  # internal building block, no public route: private on purpose
    o = HeadingOptions()
    pats = speed_patterns(3, o)
    # one uniform guess, 2^3 per-robot patterns, the extra uniform guess
    assert len(pats) == 1 + 8 + len(o.small_window_uniform_mps)
    assert {tuple(s) for r, s in pats if r == o.small_window_rotations} == {
        (a, b, c) for a in (0.3, 0.9) for b in (0.3, 0.9) for c in (0.3, 0.9)}
    assert len(speed_patterns(5, o)) == len(o.start_speeds_mps)            # big windows: unchanged
    assert len(speed_patterns(3, HeadingOptions(small_window_robots=0))) == 1
    w, p = random_sync_case(np.random.default_rng(1), n=3, assumed_range_noise_m=0.3, range_epochs=2)
    n_rot = sum(2 * r for r, _ in pats)
    assert len(starts(w, p - p[0], o)) == n_rot * len(start_shapes(w, p - p[0], o))


def _case(k):
    rng = np.random.default_rng(2026)
    for _ in range(k + 1):
        w, p, q = random_sync_case(rng, n=3, assumed_range_noise_m=0.3, range_epochs=2, return_truth=True)
    return w, p, q


def _pair_ranges(X):
    i, j = np.triu_indices(len(X), 1)
    return np.linalg.norm(X[i] - X[j], axis=1)


def test_near_collinear_small_windows_also_start_from_deformed_shapes():
    # case 86 of the 100-case run: robots 0, 1, 2 nearly in line (17.7 + 12.7 m against 30.0 m), so
    # changing the three ranges by one sigma (0.3 m) can bend the triangle by a metre and more
    o = HeadingOptions()
    w, p, _ = _case(86)
    X0 = p - p[0]
    S = start_shapes(w, X0, o)
    assert len(S) == 3 and np.allclose(S[0], X0)
    for Y in S[1:]:
        # each deformed shape: its ranges changed by at most one sigma (root sum of squares; one to first
        # order), a robot moved >= 0.5 m
        dr = _pair_ranges(Y) - _pair_ranges(X0)
        assert 0.1 < np.sqrt(np.sum(dr ** 2)) <= 0.3 * (1 + 1e-6)
        assert np.max(np.linalg.norm(Y - X0 - (Y - X0).mean(axis=0), axis=1)) > 0.5
        assert Y[0] == pytest.approx([0.0, 0.0])
    assert len(starts(w, X0, o)) == 3 * len(starts(w, X0, HeadingOptions(small_window_flex_sigmas=0.0)))
    # a well-conditioned triangle (case 1: one sigma moves no robot by 0.5 m) and a 5-robot window: no more
    w1, p1, _ = _case(1)
    assert len(start_shapes(w1, p1 - p1[0], o)) == 1
    w5, p5 = random_sync_case(np.random.default_rng(3), n=5, assumed_range_noise_m=0.3)
    assert len(start_shapes(w5, p5 - p5[0], o)) == 1
    # the deformation is the rigidity matrix's softest one: it moves no robot for a rigid motion
    v = soft_deformation(X0, 0.3)
    assert abs(np.sum(v[:, 0])) + abs(np.sum(v[:, 1])) < 1e-9          # orthogonal to the translations


@pytest.mark.slow
def test_deformed_starts_reach_a_minimum_the_rigid_start_shape_misses():
    # case 86: a settled minimum at chi-square 0.86 (2.85 m from the truth) whose first node is bent
    # about 1.3 m from the start shape; no start from the rigid start shape reached it
    from shoal.solve._fit import fit_window  # internal building block, no public route: private on purpose
    w, p, _ = _case(86)
    rigid = multistart(w, starts(w, p - p[0], HeadingOptions(small_window_flex_sigmas=0.0, cross_sigma_mps=0.0,
                                                              speed_change_sigma_mps=0.0, fit=EXACT_FIT)), OPTS)[0]
    flexed = _ms(w, p)
    new = [c for c in flexed if all(_rms(_q(c), _q(r)) > 1.0 for r in rigid)]
    assert len(new) >= 1
    for c in new:                                    # each new one is a local minimum that passes the test
        f = fit_window(w, c.fit.x, EXACT_FIT, max_iter=400)
        assert c.fit.passed and _rms(_q(c), f.P[:, -1] - f.P[0, -1]) < 0.05
    for r in rigid:                                  # and nothing is lost
        assert any(_rms(_q(c), _q(r)) <= 1.0 for c in flexed)


def test_settling_continues_a_fit_down_a_flat_valley():
    # case 6 of the 100-case run: the exact solution lies in a valley whose flattest direction has
    # curvature 4e-6 (J^T J); a fit started 8 m down it stops metres away.  Four continuations (the
    # earlier cap) left such fits part-way down and counted them as extra candidates; now it settles.
    from shoal.solve._fit import fit_window
    from shoal.solve._heading_fit import settle_fit  # internal building block, no public route: private on purpose
    w, p, q = _case(6)
    X = p - p[0]
    U = np.zeros((w.n, w.M, 2))
    U[..., 0] = 0.6
    f0 = settle_fit(w, fit_window(w, w.pack(X, U), EXACT_FIT), EXACT_FIT)
    assert f0.converged and f0.chi2 < 1e-12 and _rms(f0.P[:, -1] - f0.P[0, -1], q) < 1e-3    # the truth
    H, _ = w.normal_equations(f0.x, w.residuals(f0.x), w.range_mask(f0.keep))
    ev, V = np.linalg.eigh(H)
    assert ev[0] < 1e-4
    slid = []
    for sg in (1.0, -1.0):
        f = fit_window(w, f0.x + sg * 8.0 * V[:, 0], EXACT_FIT)
        g = settle_fit(w, f, EXACT_FIT)
        assert g.converged and _rms(g.P[:, -1] - g.P[0, -1], q) < 0.01, sg
        slid.append(_rms(f.P[:, -1] - f.P[0, -1], q))
    assert max(slid) > 1.0                           # the plain fit did stop on the slope


def test_sync_case_range_epochs_add_ranges_not_unknowns():
    hd = np.array([[40.0, 70.0, 10.0], [50.0, 60.0, 20.0]])
    v = np.array([[0.5, 0.8, 0.3], [0.6, 0.7, 0.4]])
    w1 = sync_case(P4[:3], hd, v, Z4[:3])
    w2 = sync_case(P4[:3], hd, v, Z4[:3], range_epochs=2)
    assert w1.n_x == w2.n_x and w1.n_ranges == 9 and w2.n_ranges == 15
    assert w1.n_obs - w1.n_x < 0 < w2.n_obs - w2.n_x         # 3 robots: degrees of freedom only with them
    U = np.zeros((3, 2, 2))
    U[..., 0] = v.T
    x = w2.pack(P4[:3] - P4[0], U)
    assert np.max(np.abs(w2.residuals(x)[:w2.n_ranges])) < 1e-9   # the truth fits the mid-interval ranges


def test_merge_hash_separates_distinct_cells():
    # regression: the old multipliers (2k + 1) * C made the key a function of one weighted sum of the
    # cell indices, so far-apart configurations merged (362,496 rotated shapes -> 4,975 keys at 0.1 m)
    from shoal.solve._kernels import merge_hash  # internal building block, no public route: private on purpose
    rng = np.random.default_rng(1)
    P = np.round(rng.uniform(-20, 20, (20000, 4, 2)), 1)
    P[:, 0] = 0.0
    cells = np.unique(np.floor(P.reshape(len(P), -1) / 0.1).astype(np.int64), axis=0)   # as merge_hash
    assert len(np.unique(merge_hash(P, 0, 0.1))) == len(cells)


def test_first_node_shape_grid_holds_every_flexed_shape():
    # every first-node shape well within the range bounds has a lattice shape within one cell per axis
    # (after rotating it to the lattice's frame: robot 1 on +x, robot 2 at y >= 0; the nearest lattice
    # point, half a cell away, can fail the bounds), and every lattice shape is within the bounds
    from shoal.solve.global_search import _first_node_shapes  # internal building block, no public route: private on purpose
    w = sync_case(P4, [[0.0] * 4], [[0.5] * 4], Z4, assumed_range_noise_m=0.2)
    st = (w.ma == 0) & (w.mb == 0) & (np.linalg.norm(w.Ba[:, 0], axis=1) < 1e-9)
    a, b, r, dz, sg = w.a[st], w.b[st], w.r[st], w.dz[st], w.sig_r[st]
    lim, step = 18.0, 0.4
    S, c2, ev = _first_node_shapes(4, np.arange(4), a, b, r, dz, sg, step, np.sqrt(lim), lim, 0.0)
    assert ev > len(S) > 100
    rho = np.sqrt(np.sum((S[:, a] - S[:, b]) ** 2, axis=2) + dz ** 2)
    assert np.allclose(np.sum(((rho - r) / sg) ** 2, axis=1), c2) and np.all(c2 <= lim)
    rng = np.random.default_rng(3)
    n_tested = 0
    for _ in range(400):
        X = P4 + rng.normal(0, 0.35, P4.shape)
        X -= X[0]
        rx = np.sqrt(np.sum((X[a] - X[b]) ** 2, axis=1) + dz ** 2)
        if np.sum(((rx - r) / sg) ** 2) > 0.5 * lim:      # margin: a lattice point half a cell away must pass
            continue
        t = np.arctan2(X[1, 1], X[1, 0])
        Y = X @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        if Y[2, 1] < 0:
            Y[:, 1] *= -1
        d = np.max(np.abs(S - Y), axis=(1, 2))
        n_tested += 1
        assert d.min() <= step + 1e-9, d.min()
    assert n_tested > 20


def test_multistart_candidates_are_settled_minima():
    # regression (docs/method2.md, global search): in cases 3, 29 and 31 of the 100-case run the
    # multi-start reported fits stopped on the slope of a flat valley (chi-square 4.76, 9.11, 1.57) as
    # extra candidates.  Every candidate must now be a local minimum: refitted from its own solution
    # with 400 iterations it stays put, and no Gauss-Newton step promises a decrease.
    from shoal.solve._fit import fit_window  # internal building block, no public route: private on purpose
    from shoal.solve._heading_fit import newton_decrement
    rng = np.random.default_rng(2026)
    cases = {}
    for case in range(32):
        w, p = random_sync_case(rng, assumed_range_noise_m=0.2)
        if case in (3, 29, 31):
            cases[case] = (w, p)
    for case, (w, p) in cases.items():
        ms = _ms(w, p)
        assert len(ms) >= 1
        for c in ms:
            assert c.fit.converged and newton_decrement(w, c.fit, EXACT_FIT) <= 0.01, (case, c.fit.chi2)
            f = fit_window(w, c.fit.x, EXACT_FIT, max_iter=400)
            assert _rms(_q(c), f.P[:, -1] - f.P[0, -1]) < 0.05, (case, c.fit.chi2)
