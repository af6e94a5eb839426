"""Issue 5: swarms wider than the acoustic range -- clusters, handedness-safe merge, flip risk."""

import numpy as np
import pytest

import shoal

from shoal.geometry import reflect, rotation_matrix
from shoal.geometry.rigidity import flip_risk, triangle_robustness
from shoal.solve.constellations import (SwarmOptions, check_merge, cluster_range_graph, merge_clusters,
                                        needs_clusters, restrict_epochs)

atol_m = 1e-9  # a nanometre


def _disk(n, radius, rng, min_sep=4.0):
    pts = []
    while len(pts) < n:
        p = rng.uniform(-radius, radius, 2)
        if np.hypot(*p) <= radius and all(np.hypot(*(p - q)) >= min_sep for q in pts):
            pts.append(p)
    return np.array(pts)


# ---------------------------------------------------------------------------------------- clustering

def test_clusters_cover_every_robot_and_overlap_enough_to_merge():
    rng = np.random.default_rng(3)
    X = _disk(60, 75.0, rng)
    d = np.hypot(*(X[:, None] - X[None]).T)
    C = (d < 40.0).astype(int)
    np.fill_diagonal(C, 0)
    cl = cluster_range_graph(C, 0, min_overlap=6, max_cluster=40)
    assert cl[0].origin == 0 and cl[0].robots[0] == 0
    assert len(cl) > 1                               # the origin does not hear everyone
    covered = np.zeros(60, bool)
    for c in cl:
        assert c.robots[0] == c.origin
        assert np.all(C[c.origin, c.robots[1:]] > 0)  # a cluster is its origin's neighbourhood
        covered[c.robots] = True
    assert covered.all()
    for k in range(1, len(cl)):                       # each new one shares robots with those before it
        before = np.unique(np.concatenate([c.robots for c in cl[:k]]))
        assert np.isin(cl[k].robots, before).sum() >= 3


def test_cluster_size_cap_and_disallowed_robots():
    C = np.ones((30, 30), int)
    np.fill_diagonal(C, 0)
    allowed = np.ones(30, bool)
    allowed[[5, 6]] = False
    cl = cluster_range_graph(C, 0, max_cluster=10, min_overlap=3, allowed=allowed)
    assert all(len(c.robots) <= 10 for c in cl)
    members = np.unique(np.concatenate([c.robots for c in cl]))
    assert 5 not in members and 6 not in members
    assert set(members) == set(range(30)) - {5, 6}


# ---------------------------------------------------------------------------------------- merge

def _pieces(rng, n=40):
    X = _disk(n, 50.0, rng)
    left = X[:, 1] < 10.0                 # two halves of the disk sharing a 20 m band
    right = X[:, 1] > -10.0
    X = X - X[np.flatnonzero(left)[0]]    # the merged frame: relative to a robot of the left half
    A = np.where(left[:, None], X, np.nan)
    # piece B: its own origin (robot of the right part), positions relative to it, small noise
    ob = int(np.flatnonzero(right & ~left)[0])
    B = np.where(right[:, None], X - X[ob] + 0.05 * rng.standard_normal(X.shape), np.nan)
    return X, A, B, left, right


def test_merge_recovers_a_translated_piece():
    rng = np.random.default_rng(1)
    X, A, B, left, right = _pieces(rng)
    merged, source, checks = merge_clusters([A, B], 0)
    assert checks[1].accepted and not checks[1].mirrored
    assert abs(checks[1].rotation_deg) < 1.0
    ok = left | right
    assert np.all(np.isfinite(merged[ok]))
    assert np.sqrt(np.mean(np.sum((merged[ok] - X[ok]) ** 2, axis=1))) < 0.1
    assert set(source[right & ~left]) == {1}


def test_merge_refuses_a_mirror_image_piece():
    """A cluster deliberately given a reflected solution is never merged."""
    rng = np.random.default_rng(2)
    X, A, B, left, right = _pieces(rng)
    for mirrored in (reflect(B), B * np.array([-1.0, 1.0]), reflect(B @ rotation_matrix(0.7).T)):
        chk = check_merge(mirrored, A)
        assert not chk.accepted
        assert chk.mirrored and "mirror" in chk.reason
        assert chk.mirror_rms_m < chk.rms_m
        merged, source, checks = merge_clusters([A, mirrored], 0)
        assert not checks[1].accepted
        only_b = right & ~left
        assert np.all(np.isnan(merged[only_b]))      # its robots stay unplaced rather than mirrored
        assert np.allclose(merged[left], A[left], atol=atol_m)


def test_merge_refuses_a_large_rotation_and_inconsistent_shared_robots():
    rng = np.random.default_rng(4)
    X, A, B, left, right = _pieces(rng)
    rot = check_merge(B @ rotation_matrix(np.deg2rad(20.0)).T, A)
    assert not rot.accepted and "rotation" in rot.reason and abs(rot.rotation_deg + 20.0) < 1.0
    assert check_merge(B @ rotation_matrix(np.deg2rad(2.0)).T, A).accepted  # small: the compass noise
    bad = B.copy()
    shared = np.flatnonzero(left & right)
    bad[shared[:3]] += np.array([3.0, -2.0])          # three shared robots placed elsewhere
    chk = check_merge(bad, A)
    assert not chk.accepted and "disagree" in chk.reason
    assert chk.max_m > SwarmOptions().merge_max_m


def test_merge_refuses_too_few_or_collinear_shared_robots():
    A = np.full((6, 2), np.nan)
    B = np.full((6, 2), np.nan)
    A[:4] = [[0, 0], [10, 0], [20, 0.1], [30, 0]]     # shared robots on a line: a mirror cannot be seen
    B[:4] = A[:4] + [5.0, 5.0]
    chk = check_merge(B, A)
    assert not chk.accepted and "collinear" in chk.reason
    assert not check_merge(B[[0, 1, 4, 5]], A[[0, 1, 4, 5]]).accepted  # 2 shared


# ---------------------------------------------------------------------------------------- flip risk

def test_triangle_robustness_reference_values():
    # equilateral, side 10: b sin^2(60 deg) = 7.5 m; a sliver is ~0
    p = np.array([0.0, 0.0]), np.array([10.0, 0.0]), np.array([5.0, 5.0 * np.sqrt(3)])
    assert triangle_robustness(*p) == pytest.approx(7.5)
    assert triangle_robustness(np.array([0.0, 0]), np.array([10.0, 0]), np.array([20.0, 0.01])) < 1e-4


def test_flip_risk_flags_two_neighbours_and_collinear_ones_not_a_braced_quadrilateral():
    X = np.array([[0.0, 0.0], [12.0, 0.0], [0.0, 12.0], [12.0, 12.0],   # 0-3: braced square + diagonals
                  [6.0, 30.0],                                       # 4: ranged to 2 only
                  [30.0, 6.0],                                       # 5: ranged to 1, 3 and 6
                  [30.0, -20.0]])                                    # 6
    E = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3], [4, 2], [4, 3]]
    # robot 7 ranged to three nearly collinear robots (on the north axis)
    X = np.vstack([X, [[-5.0, 40.0], [5.0, 40.0], [15.0, 40.2], [5.0, 50.0]]])
    E += [[7, 8], [8, 9], [7, 9], [10, 7], [10, 8], [10, 9]]
    fr = flip_risk(X, np.array(E))
    assert not fr.at_risk[:4].any()
    assert all(r == "" for r in fr.reason[:4])
    assert fr.robustness_m[0] > 1.0
    assert fr.at_risk[4] and "only 2" in fr.reason[4]
    assert fr.at_risk[10] and fr.at_risk[7]
    assert "collinear" in fr.reason[10] or "braced" in fr.reason[10]


def test_a_ranged_triangle_cannot_flip_but_a_path_of_three_can():
    # three robots ranged pairwise: reflecting one across the other two's line is the whole
    # triangle's mirror image (congruent), which the solvers rule out from motion -- no flip
    X = np.array([[0.0, 0.0], [12.0, 0.0], [4.0, 9.0], [np.nan, np.nan]])
    fr = flip_risk(X, np.array([[0, 1], [1, 2], [2, 0], [0, 3]]))
    assert not fr.at_risk[:3].any()
    assert fr.at_risk[3] and fr.reason[3] == "not placed"
    # a path 0-1-2 (0 and 2 not ranged) is not rigid: 2 can swing, and is flagged
    fr = flip_risk(X[:3], np.array([[0, 1], [1, 2]]))
    assert fr.at_risk.all()


def test_a_ranged_triangle_robot_whose_motion_is_not_observed_can_flip():
    # the motion rules out the triangle's mirror only where it is known: a robot whose heartbeats
    # stopped (its track extrapolated) can sit on either side of the other two's line
    X = np.array([[0.0, 0.0], [12.0, 0.0], [4.0, 9.0]])
    E = np.array([[0, 1], [1, 2], [2, 0]])
    fr = flip_risk(X, E, motion_known=np.array([True, True, False]))
    assert fr.at_risk.tolist() == [False, False, True]
    assert "not observed" in fr.reason[2] and fr.reason[0] == ""
    assert not flip_risk(X, E, motion_known=np.ones(3, bool)).at_risk.any()


def test_motion_observed_ends_after_a_robots_last_heartbeat():
    from shoal.solve import build_epochs, exact_log
    from shoal.solve.flip_risk import motion_observed
    pos = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    hbs, _ = exact_log(pos, np.full((4, 2), 0.5), np.full(4, 5.0), n_cycles=12)   # 4 s cycles, ids 1-4
    cut = [h for h in hbs if not (h.id == 4 and h.t > 20.0)]   # robot 4 silent from 20 s (28 s before the end)
    ep = build_epochs(cut)
    t_end = float(ep.boundaries[-1])
    seen = motion_observed(ep, t_end)
    assert seen.tolist() == [True, True, True, False]
    assert motion_observed(ep, 22.0).all()              # within a period of its last heartbeat
    assert motion_observed(build_epochs(hbs), t_end).all()


def test_flip_risk_propagates_a_neighbour_at_risk_braces_nobody():
    # robot 4 is ranged to 0, 1 and 5; 5 itself is ranged to 2 robots only: 4 has just 2 braced neighbours
    X = np.array([[0.0, 0.0], [12.0, 0.0], [0.0, 12.0], [12.0, 12.0], [25.0, 5.0], [30.0, -10.0]])
    E = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3], [4, 1], [4, 3], [4, 5], [5, 1]])
    fr = flip_risk(X, E)
    assert fr.at_risk[5] and fr.at_risk[4]
    assert "braced" in fr.reason[4]
    assert not fr.at_risk[:4].any()


def test_flip_risk_is_invariant_to_a_rigid_motion_and_relabelling():
    rng = np.random.default_rng(5)
    X = _disk(25, 30.0, rng)
    d = np.hypot(*(X[:, None] - X[None]).T)
    i, j = np.nonzero(np.triu(d < 18.0, 1))
    E = np.stack([i, j], axis=1)
    a = flip_risk(X, E)
    perm = rng.permutation(25)
    inv = np.argsort(perm)
    Y = X[perm] @ rotation_matrix(1.1).T + [40.0, -7.0]
    b = flip_risk(Y, inv[E])
    assert np.array_equal(a.at_risk, b.at_risk[inv])
    assert np.allclose(a.robustness_m, b.robustness_m[inv])


# ---------------------------------------------------------------------------------------- on a simulated swarm

@pytest.fixture(scope="module")
def sparse_log():
    from shoal.sim import default_scenario, simulate
    sc = default_scenario().with_updates(
        swarm={"n_robots": 30, "cluster_radius_m": 45.0, "min_separation_m": 5.0}, duration_s=28.0,
        motion={"swarm_radius_m": 45.0, "wander_dps": 4.0}, acoustics={"max_range_m": 40.0})
    return simulate(sc, rng=11)


def _errors(res, sol, c):
    oi = int(np.searchsorted(sol.ids, sol.origin))
    tr = res.positions_at(np.full(len(sol.ids), c.t), sol.ids)[:, :2]
    tr = tr - tr[oi]
    ok = c.robot_status == "unique"
    return np.linalg.norm(c.positions[ok] - tr[ok], axis=1)


def test_sparse_swarm_is_solved_by_merged_constellations(sparse_log):
    from shoal.solve import build_epochs, solve
    ep = build_epochs(sparse_log.heartbeats)
    assert needs_clusters(ep, 0)
    sol = solve(sparse_log.heartbeats, method="speed")
    assert len(sol.options["clusters"]) > 1
    last = sol.cycles[-1]
    assert last.status == "unique"
    assert np.mean(last.robot_status == "unique") > 0.8
    assert last.robot_flip_risk is not None and len(last.robot_reason) == 30
    for c in sol.cycles:
        if c.status == "unique":
            e = _errors(sparse_log, sol, c)
            assert np.sqrt(np.mean(e ** 2)) < 3.0          # never a mirror image or a ghost
        for k in np.flatnonzero(c.robot_status != "unique"):
            assert c.robot_reason[k]                         # every robot not unique says why


def test_a_reflected_cluster_is_refused_and_the_result_stays_right(sparse_log):
    """Issue 5: one cluster is deliberately given a reflected solution; the merge must not take it."""
    from shoal.solve import build_epochs
    from shoal.solve.swarm import SwarmStepper
    ep = build_epochs(sparse_log.heartbeats)

    ahead = []   # (cycle solved, furthest cycle any cluster's Method 1 has reached): never beyond

    def mirror_cluster_1(ci, k, X):
        runs = [r for v in stepper._runs.values() for r in v.items()]
        ahead.append((k, max(k0 + st.next_cycle - 1 for k0, (st, _) in runs)))
        if ci != 1:
            return X
        c = X[np.flatnonzero(np.all(np.isfinite(X), axis=1))[0]]
        return (X - c) * np.array([1.0, -1.0]) + c   # mirror across the north axis

    from threadpoolctl import threadpool_limits
    stepper = SwarmStepper(ep, 0, cluster_hook=mirror_cluster_1)
    with threadpool_limits(limits=1, user_api="blas"):
        while stepper.step() is not None:
            pass
    sol = stepper.solution()
    refused = [c for c in sol.cycles if "not merged: mirror image" in c.message]
    assert refused, [c.message for c in sol.cycles]
    assert ahead and all(reached == k for k, reached in ahead), ahead   # clusters solved cycle by cycle
    for c in sol.cycles:
        if c.status == "unique":
            e = _errors(sparse_log, sol, c)
            assert np.sqrt(np.mean(e ** 2)) < 3.0


def test_restrict_epochs_keeps_only_the_cluster(sparse_log):
    from shoal.solve import build_epochs
    ep = build_epochs(sparse_log.heartbeats)
    keep = np.array([7, 2, 20, 11])
    sub = restrict_epochs(ep, keep)
    assert sub.ids.tolist() == sorted(ep.ids[keep].tolist())
    assert np.all(np.isin(sub.ids[sub.ranges.rx], ep.ids[keep])) and np.all(np.isin(sub.ids[sub.ranges.tx],
                                                                                     ep.ids[keep]))
    full = np.isin(ep.ranges.rx, keep) & np.isin(ep.ranges.tx, keep)
    assert len(sub.ranges) == int(full.sum())
    assert np.allclose(sub.dead_reckon(np.arange(4), np.full(4, 10.0)),
                       ep.dead_reckon(np.sort(keep), np.full(4, 10.0)))


# ---------------------------------------------------------------------------------------- sparse normal equations

def test_sparse_normal_equations_equal_the_dense_ones(sparse_log, monkeypatch):
    """Equivalence of two routes: the sparse path gives the dense path's H, g, minimum and covariance."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    from shoal.solve import build_epochs
    from shoal.solve._fit import _normal_matrix, fit_window, relative_covariance, rotation_std  # kernel-equivalence test: private on purpose

    ep = build_epochs(sparse_log.heartbeats)
    robots = np.arange(ep.n_robots)
    out = {}
    for mode, thr in (("dense", 10 ** 12), ("sparse", 1)):
        monkeypatch.setattr(W, "SPARSE_MIN_UNKNOWNS", thr)
        win = W.make_window(ep, robots, 0, 1, 3)
        prior = W.marginal_prior(win, win.pack(win.initial_from_shape(
            sparse_log.positions_at(np.full(30, win.nodes_t[0]), ep.ids)[:, :2])), np.ones(win.n_ranges, bool))
        win = W.prior_for(W.make_window(ep, robots, 0, 2, 4), *prior)   # with the dense prior block too
        tr = np.stack([sparse_log.positions_at(np.full(30, t), ep.ids)[:, :2] for t in win.nodes_t], axis=1)
        x0 = win.pack(tr + 0.3 * np.random.default_rng(0).standard_normal(tr.shape))
        e = win.residuals(x0)
        w = np.random.default_rng(1).uniform(0.2, 1.0, e.size)
        H, g = win.normal_equations(x0, e, w)
        assert win.is_sparse == (mode == "sparse")
        f = fit_window(win, x0)
        Hf = _normal_matrix(win, f)
        out[mode] = (H.toarray() if mode == "sparse" else H, g, f, rotation_std(win, f, Hf),
                     relative_covariance(win, f, Hf))
    (Hd, gd, fd, rd, cd), (Hs, gs, fs, rs, cs) = out["dense"], out["sparse"]
    assert np.allclose(Hs, Hd, rtol=1e-12, atol=1e-9)
    assert np.allclose(gs, gd, rtol=1e-12, atol=1e-9)
    assert np.allclose(fs.x, fd.x, atol=1e-8) and fs.passed == fd.passed and fs.n_rejected == fd.n_rejected
    assert rs == pytest.approx(rd, rel=1e-8)
    assert np.allclose(cs, cd, rtol=1e-7, atol=1e-12)


def test_sparse_examples_keep_a_spread_wider_than_the_acoustic_range():
    """examples/sparse60.toml: the flocking keeps ~150 m of spread, so no single origin hears everyone."""
    from pathlib import Path

    from shoal.sim import load_scenario, simulate
    from shoal.solve import build_epochs

    root = Path(__file__).resolve().parents[1] / "examples"
    big = load_scenario(root / "sparse200.toml")
    assert big.swarm.n_robots == 200 and big.acoustics.max_range_m == 50.0 and big.swarm.cluster_radius_m == 125.0
    sc = load_scenario(root / "sparse60.toml").with_updates(duration_s=40.0)
    assert sc.swarm.n_robots == 60 and sc.acoustics.max_range_m == 50.0
    res = simulate(sc, rng=1)
    for t in (0.0, 40.0):
        p = res.positions_at(np.full(60, t), np.array(sc.ids))[:, :2]
        assert np.hypot(*(p[:, None] - p[None]).T).max() > 110.0
    assert needs_clusters(build_epochs(res.heartbeats), 0)


def test_the_dead_reckoning_past_the_last_heartbeat_keeps_turning():
    """A live solver's last node lies up to a period past a robot's last heartbeat: there the track
    turns on at the rate between the last two heartbeats (for one period at most, then the heading
    holds), instead of holding the last heading (0.39 m off here after 3 s)."""
    from shoal.model import Heartbeat
    from shoal.solve import build_epochs

    w, v, T = np.deg2rad(5.0), 1.0, 4.0      # turn rate (rad/s), speed (m/s), period (s)
    hbs = [Heartbeat(i, k * T + 0.5 * i, 10.0, float(np.rad2deg(w * (k * T + 0.5 * i)) % 360.0), v)
           for k in range(5) for i in (1, 2)]
    ep = build_epochs(hbs)
    i, t_last = 0, 4 * T + 0.5                # robot 1, its last heartbeat

    def arc(t0, t1):                          # the true displacement (north, east) on the circle
        return v / w * np.array([np.sin(w * t1) - np.sin(w * t0), np.cos(w * t0) - np.cos(w * t1)])

    between = ep.dead_reckon(np.full(2, i), np.array([T + 0.5, 3 * T + 0.5]))
    assert np.allclose(between[1] - between[0], arc(T + 0.5, 3 * T + 0.5), atol=0.02)   # between samples
    past = ep.dead_reckon(np.full(2, i), np.array([t_last, t_last + 3.0]))
    assert np.allclose(past[1] - past[0], arc(t_last, t_last + 3.0), atol=0.01)
    held = v * 3.0 * np.array([np.cos(w * t_last), np.sin(w * t_last)])
    assert np.linalg.norm(held - arc(t_last, t_last + 3.0)) > 0.3   # what holding the heading gave
    late = ep.dead_reckon(np.full(2, i), np.array([t_last + T, t_last + T + 2.0]))   # then it holds
    psi = w * (t_last + T)
    assert np.allclose(late[1] - late[0], 2.0 * v * np.array([np.cos(psi), np.sin(psi)]), atol=0.01)


def test_a_window_of_cycles_renumbers_them_and_keeps_the_motion(sparse_log):
    from shoal.solve import build_epochs
    from shoal.solve.constellations import _window_epochs  # internal building block, no public route: private on purpose
    ep = build_epochs(sparse_log.heartbeats)
    w = _window_epochs(ep, 2, 4)
    assert w.n_cycles == 3 and np.allclose(w.boundaries, ep.boundaries[2:6])
    sel = (ep.ranges.cycle >= 2) & (ep.ranges.cycle <= 4)
    assert len(w.ranges) == int(sel.sum()) and np.array_equal(w.ranges.cycle, ep.ranges.cycle[sel] - 2)
    t = np.linspace(ep.boundaries[2], ep.boundaries[5], 7)
    d_full = ep.dead_reckon(np.full(7, 3), t) - ep.dead_reckon(3, t[0])
    d_win = w.dead_reckon(np.full(7, 3), t) - w.dead_reckon(3, t[0])
    assert np.allclose(d_full, d_win, atol=0.05)   # the same track (integration grid differs)


def test_cg_with_a_stale_factor_solves_to_the_fresh_factor_or_gives_up():
    """The LM steps reuse an earlier sparse factor as a CG preconditioner: same answer, or None."""
    import scipy.sparse as sp
    from shoal.solve._lsq import _pcg, sparse_factor  # kernel-equivalence test: private on purpose
    rng = np.random.default_rng(3)
    n = 300
    B = sp.random(n, n, density=0.02, random_state=4) + sp.eye(n)
    A = sp.csc_matrix(B @ B.T + sp.eye(n))
    b = rng.standard_normal(n)
    A2 = sp.csc_matrix(A + sp.diags(rng.uniform(0.0, 0.3, n)))     # the next step's damped matrix
    x = _pcg(A2, b, sparse_factor(A))
    assert x is not None
    assert np.allclose(x, sparse_factor(A2).solve(b), rtol=1e-8, atol=1e-10)
    far = sp.csc_matrix(A + 1e4 * sp.eye(n))                       # a preconditioner far off: no answer
    assert _pcg(A2, b, sparse_factor(far), max_iter=3) is None


def test_covariance_carried_between_recomputations_says_so(sparse_log):
    sol = shoal.solve(sparse_log.heartbeats, method="speed", estimate="window", live=False,
                      swarm={"covariance_every": 3})      # the merged swarm's options, from the public API
    assert sol.options["swarm"]["covariance_every"] == 3
    carried = [c for c in sol.cycles if "covariance from cycle" in c.message]
    assert carried
    for c in sol.cycles:
        if c.status == "unique":
            ok = c.robot_status != "unresolved"
            assert np.all(np.isfinite(c.sigma[ok])) and np.all(c.sigma[ok] >= 0)


# ---------------------------------------------------------------------------------------- the clusters' runs


def test_a_clusters_run_advances_one_cycle_per_call_and_reads_no_later_data(sparse_log):
    """Issue 5 (scale): the clusters' Method 1 is advanced cycle by cycle as the swarm is solved,
    each call one cycle further, with the estimates of one run over the whole log; and cycle c
    reads nothing after each robot's next heartbeat: on the log cut after cycle c + 1 (no range
    of a later cycle, no later heartbeat) cycle c's estimate is exactly the same."""
    from shoal.solve import build_epochs
    from shoal.solve import SpeedOptions
    from shoal.solve._speed import solve_speed  # kernel-equivalence test: private on purpose
    from shoal.solve.constellations import _window_epochs, pair_counts  # kernel-equivalence test: private on purpose
    from shoal.solve.swarm import SwarmStepper
    ep = build_epochs(sparse_log.heartbeats)
    opts = SpeedOptions()
    swarm_stepper = SwarmStepper(ep, 0, opts)
    cl = cluster_range_graph(pair_counts(ep, 0, 5), 0, min_count=2, allowed=ep.has_speed())[1]
    sub = restrict_epochs(ep, cl.robots)
    o = int(np.searchsorted(sub.ids, ep.ids[cl.origin]))
    whole = solve_speed(sub, o, opts)
    assert sum(c.status == "unique" for c in whole.cycles) >= 3
    key = (int(ep.ids[cl.origin]), ep.ids[cl.robots].tobytes())
    K = len(whole.cycles)
    first = next(k for k, c in enumerate(whole.cycles) if c.status == "unique")
    assert first < K - 3
    for c in range(K):
        got = swarm_stepper._cluster_solution(cl, 0, c)
        stepper = swarm_stepper._runs[key][0][0]
        assert stepper.next_cycle == c + 1                      # advanced to cycle c, not beyond
        assert swarm_stepper._cluster_solution(cl, 0, c).keys() == got.keys() and stepper.next_cycle == c + 1
        assert sorted(got) == [k for k in range(c + 1) if whole.cycles[k].status == "unique"]
        glob = np.searchsorted(ep.ids, sub.ids)
        for k, X in got.items():
            ok = whole.cycles[k].robot_status == "unique"
            assert np.array_equal(X[glob[ok]], whole.cycles[k].positions[ok])
            assert np.all(np.isnan(np.delete(X, glob[ok], axis=0)))
        # the same cycle on the log cut after cycle c + 1 (a committed cycle and one tracked later)
        if c in (first, K - 3):
            cut = restrict_epochs(_window_epochs(ep, 0, c + 1), cl.robots)
            assert cut.ranges.cycle.max() <= c + 1 and cut.hb_t.max() < ep.boundaries[c + 2] + ep.period_s
            assert len(cut.ranges) < len(sub.ranges)
            est = solve_speed(cut, o, opts).cycles[c]
            ref = whole.cycles[c]
            assert est.status == ref.status and est.message == ref.message
            assert np.array_equal(est.positions, ref.positions, equal_nan=True)
            assert np.array_equal(est.sigma, ref.sigma, equal_nan=True)


def test_the_clusters_runs_are_the_steppers_not_the_logs(sparse_log):
    """The clusters' Method 1 runs are solver state: held by the stepper, never cached on the log."""
    from threadpoolctl import threadpool_limits
    from shoal.solve import build_epochs
    from shoal.solve.swarm import SwarmStepper, solve_swarm
    ep = build_epochs(sparse_log.heartbeats)
    seen = []

    def count_runs(ci, k, X):
        seen.append(len(st._runs))
        return X

    st = SwarmStepper(ep, 0, cluster_hook=count_runs)
    with threadpool_limits(limits=1, user_api="blas"):
        while st.step() is not None:
            pass
        a = st.solution()
        assert seen and max(seen) >= 2                   # runs of several clusters while solving ...
        assert not any(isinstance(v, dict) and v and isinstance(next(iter(v.values())), tuple)
                       for v in ep._cache.values())      # ... and none on the log
        b = solve_swarm(ep, 0)                           # a second solve on the same log is the same
    for x, y in zip(a.cycles, b.cycles):
        assert x.status == y.status and x.message == y.message
        assert np.array_equal(x.positions, y.positions, equal_nan=True)


# ---------------------------------------------------------------------------------------- the joint rotation


def _rotation_error_deg(res, sol, c):
    from shoal.geometry import rigid_align
    ok = c.robot_status == "unique"
    tr = res.positions_at(np.full(len(sol.ids), c.t), sol.ids)[:, :2]
    tr = tr - tr[int(np.searchsorted(sol.ids, sol.origin))]
    return float(np.rad2deg(rigid_align(c.positions[ok], tr[ok]).angle))


def test_the_joint_refinement_finds_its_own_rotation_not_the_merges():
    """The merged swarm starts at the origin's cluster's rotation; the joint window must correct it.

    The origin's cluster is turned by +-3 deg before the merge (every other cluster follows it, within
    the 5 deg a merge allows).  The whole swarm's ranges and dead reckoning fix the rotation better than
    one cluster: the first commit must come at the same cycle, at the same rotation from both starts,
    close to the truth.  With the clusters' 2 deg common-heading prior in the joint window
    (``joint_common_heading_deg=None``) its cost is so flat in the rotation that it stayed near the
    start (-0.72 against +0.12 deg on this log); and the "moved" check, when it measured positions, not
    the shape, refused the turn back (3 deg over ~150 m is more than 2 m RMS).  (On a log cut after 3
    cycles the first commit still depends on the start, -0.99 against -0.31 deg: the fit stops on the
    relative cost decrease before the rotation has converged; here, and on 200 robots by the 3rd cycle,
    within 0.02 deg.)
    """
    from pathlib import Path

    from threadpoolctl import threadpool_limits

    from shoal.sim import load_scenario, simulate
    from shoal.solve import build_epochs
    from shoal.solve.swarm import solve_swarm

    sc = load_scenario(Path(__file__).resolve().parents[1] / "examples" / "sparse60.toml")
    res = simulate(sc.with_updates(duration_s=24.0), rng=1)
    first, rot = {}, {}
    for deg in (0.0, 3.0, -3.0):
        R = rotation_matrix(np.deg2rad(deg))
        with threadpool_limits(limits=1, user_api="blas"):
            sol = solve_swarm(build_epochs(res.heartbeats), 0,
                              cluster_hook=lambda ci, k, X: X @ R.T if ci == 0 else X)
        first[deg] = sol.first_unique_cycle
        c = sol.cycles[first[deg]]
        assert "joint refinement" in c.message and "turned the merge" in c.message, c.message
        rot[deg] = _rotation_error_deg(res, sol, c)
    assert first[3.0] == first[-3.0] == first[0.0]
    assert abs(rot[3.0] - rot[-3.0]) < 0.1 and abs(rot[3.0] - rot[0.0]) < 0.1, rot
    assert abs(rot[0.0]) < 0.5, rot


def test_the_joint_window_estimates_the_sound_speed_on_board(sparse_log):
    """Issue 5, sound speed: ``online_scale`` in the merged swarm's joint window -- reported per cycle,
    causal, near the simulated water's scale, and never a mirror or a ghost."""
    from shoal.solve import solve
    off = solve(sparse_log.heartbeats, method="speed", online_scale=False)
    on = solve(sparse_log.heartbeats, method="speed", online_scale=True)
    assert len(on.options["clusters"]) > 1 and on.options["online_scale"]
    assert all(c.range_scale == () for c in off.cycles)
    rs = [c.range_scale for c in on.cycles]
    assert all(len(r) == 3 for r in rs)
    seen = {1.0} | {r[0] for r in rs}
    assert all(r[2] in seen for r in rs)                     # applied: an earlier estimate, or 1
    true_k = float(np.mean(sparse_log.receptions["c_true"])) / sparse_log.scenario.acoustics.assumed_sound_speed_mps
    k, std, applied = rs[-1]
    assert np.isfinite(k) and 0 < std < 3e-3 and abs(k - true_k) < max(4 * std, 1e-3), (k, std, true_k)
    n_on = sum(c.status == "unique" for c in on.cycles)
    assert n_on >= sum(c.status == "unique" for c in off.cycles) - 1
    for c in on.cycles:
        if c.status == "unique":
            assert np.sqrt(np.mean(_errors(sparse_log, on, c) ** 2)) < 3.0


def test_swarm_options_are_refused_where_no_merged_swarm_runs(sparse_log):
    with pytest.raises(ValueError, match="'swarm' parameter of Tracker sets the merged swarm"):
        shoal.Tracker(method="speed", swarm={"max_cluster": 8})
    with pytest.raises(ValueError, match="'swarm' parameter of solve sets the merged swarm.*clusters 'off'"):
        shoal.solve(sparse_log.heartbeats[:50], method="speed", clusters="off", swarm={"max_cluster": 8})
    with pytest.raises(TypeError, match="unknown swarm option.*'max_clusters'"):
        shoal.solve(sparse_log.heartbeats[:50], method="speed", swarm={"max_clusters": 8})
    with pytest.raises(TypeError, match="'swarm' parameter must be a SwarmOptions or a mapping"):
        shoal.Tracker(method="swarm", swarm=8)


def test_swarm_options_are_checked_with_the_bad_value():
    SwarmOptions(joint_common_heading_deg=None)          # None: the clusters' own prior
    for bad, need in (({"joint_common_heading_deg": -1.0}, ">= 0"), ({"max_cluster": 2}, "int >= 3"),
                      ({"min_pair_frac": 1.5}, r"in \(0, 1\]"), ({"merge_tol_m": float("nan")}, "> 0"),
                      ({"graph_cycles": True}, "int >= 1"), ({"flip_d_min_m": "0.5"}, ">= 0")):
        (name, value), = bad.items()
        with pytest.raises(ValueError, match=f"'{name}' parameter of solve must be .*{need}.* Got {value!r} instead"):
            SwarmOptions(**bad)
