"""Method 2 (heading and depth, no speed; issue 4): Jacobians, reference cases, current, speeds, pruning."""

from dataclasses import replace

import numpy as np
import pytest

from shoal import SensorNoise
from shoal.solve import EXACT_HEADING_OPTIONS, HeadingOptions, exact_log, solve
from shoal.solve._heading_build import heading_series, make_heading_window  # kernel-equivalence test: private on purpose
from shoal.solve._heading_search import _prev_match, _search  # kernel-equivalence test: private on purpose
from shoal.solve.epochs import build_epochs

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [8.0, -10.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0, 15.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.0, -0.5]])


def _no_speed(hbs):
    return [replace(h, speed=None) for h in hbs]


def _config(c):
    """A candidate's last-node configuration relative to the origin, in robot-index order."""
    q = np.full((c.win.n, 2), np.nan)
    q[c.win.robots] = c.fit.P[:, -1] - c.fit.P[c.win.origin, -1]
    return q


def _rms(a, b):
    ok = np.all(np.isfinite(a), axis=1)
    return float(np.sqrt(np.mean(np.sum((a[ok] - b[ok]) ** 2, axis=1))))


@pytest.mark.parametrize("model", ["along", "sign"])
def test_jacobian_matches_finite_differences(model):
    hbs, _ = exact_log(P0[:4], V[:4], Z[:4], n_cycles=3, range_noise_m=0.05, rng=1)
    ep = build_epochs(_no_speed(hbs))
    opts = HeadingOptions(model=model, speed_change_sigma_mps=0.1 if model == "along" else 0.0)
    win = make_heading_window(ep, np.arange(4), 0, 0, 2, opts)
    rng = np.random.default_rng(3)
    x = win.pack(P0[:4] + rng.normal(0, 0.5, (4, 2)), np.abs(rng.normal(0.4, 0.2, (4, win.M, 2))))
    J = win.jacobian_dense(x)
    h = 1e-6
    Jn = np.column_stack([(win.residuals(x + h * e) - win.residuals(x - h * e)) / (2 * h) for e in np.eye(win.n_x)])
    assert np.allclose(J, Jn, atol=1e-5)
    H, g = win.normal_equations(x, win.residuals(x), np.ones(win.n_res))
    assert np.allclose(H, J.T @ J, atol=1e-8) and np.allclose(g, J.T @ win.residuals(x), atol=1e-8)


def test_generic_motion_commits_to_the_truth_and_recovers_speeds():
    hbs, truth = exact_log(P0, V, Z, n_cycles=5, range_noise_m=0.02, rng=2)
    sol = solve(_no_speed(hbs), method="heading", **EXACT_HEADING_OPTIONS)
    assert "unique" in sol.status
    for c in sol.cycles:
        if c.status == "unique":
            assert _rms(c.positions, truth(c.t) - truth(c.t)[0]) < 0.3
            assert c.n_candidates == 1
            assert np.allclose(c.speed_mps, np.linalg.norm(V, axis=1), atol=0.05)


def test_a_current_makes_course_differ_from_heading_and_changes_nothing():
    # ground velocity = through-water velocity + current; the compass reports the through-water heading
    cur = np.array([0.1, 0.0])
    hbs, truth = exact_log(P0, V + cur, Z, n_cycles=5, range_noise_m=0.02, rng=2)
    hd = {i + 1: float(np.mod(np.degrees(np.arctan2(V[i, 1], V[i, 0])), 360.0)) for i in range(5)}
    hbs = [replace(h, speed=None, heading=hd[h.id]) for h in hbs]
    sol = solve(hbs, method="heading", **EXACT_HEADING_OPTIONS)
    assert "unique" in sol.status
    for c in sol.cycles:
        if c.status == "unique":
            assert _rms(c.positions, truth(c.t) - truth(c.t)[0]) < 0.3
            assert np.allclose(c.speed_mps, np.linalg.norm(V, axis=1), atol=0.05)  # through water


def test_pruning_is_monotone_a_rejected_candidate_never_returns():
    hbs, _ = exact_log(P0[:4], V[:4], Z[:4], n_cycles=4, range_noise_m=0.05, rng=4)
    ep = build_epochs(_no_speed(hbs))
    opts = HeadingOptions(window=2, n_rotations=24)
    has = np.array([heading_series(ep, i)[0].size > 0 for i in range(ep.n_robots)])
    first, _, _, _, _ = _search(ep, 0, 0, 1, opts, None, has)
    prev = [(c.win.robots, c.fit.P[:, -1] - c.fit.P[c.win.origin, -1], float(ep.boundaries[2]), 1.5) for c in first]
    free, _, _, _, _ = _search(ep, 0, 1, 2, opts, None, has)
    pruned, _, _, _, dropped = _search(ep, 0, 1, 2, opts, prev, has)
    assert not dropped
    assert all(any(_prev_match(c.win, c, p) for p in prev) for c in pruned)
    # every candidate of the free search that matches no previous candidate is gone
    gone = [c for c in free if not any(_prev_match(c.win, c, p) for p in prev)]
    for c in gone:
        q = c.fit.P[:, -1] - c.fit.P[0, -1]
        assert all(_rms(q, d.fit.P[:, -1] - d.fit.P[0, -1]) > 0.5 for d in pruned)
    assert len(pruned) <= len(free)


def test_options_are_checked_with_the_bad_value():
    with pytest.raises(ValueError, match="'model' parameter of solve must be 'along' or 'sign'. Got 'x'"):
        HeadingOptions(model="x")
    with pytest.raises(ValueError, match="'window' parameter"):
        HeadingOptions(window=0)
    for bad in ({"consistency_tol_m": -1.0},
                {"cross_sigma_mps": -0.01}, {"min_commit_dof": -1}, {"max_rotation_std_deg": -1.0},
                {"carry_max_sigma_m": -1.0}, {"carry_speed_sigma_mps": -0.1}):
        (name, value), = bad.items()
        with pytest.raises(ValueError, match=f"'{name}' parameter of solve must be .* Got {value!r} instead"):
            HeadingOptions(**bad)
    with pytest.raises(TypeError, match="'max_rotation_std_deg' parameter of solve must be a number. Got '2'"):
        HeadingOptions(max_rotation_std_deg="2")
    with pytest.raises(TypeError, match="'noise' parameter of solve must be a SensorNoise. Got 0.14"):
        HeadingOptions(noise=0.14)
    for bad in ({"range_noise_m": 0.0}, {"compass_noise_deg": float("nan")}):   # the sensors' noise checks itself
        with pytest.raises(ValueError, match=f"SensorNoise.{next(iter(bad))} must be"):
            HeadingOptions(noise=SensorNoise(**bad))
    with pytest.raises(TypeError, match="'min_commit_dof' parameter of solve must be an int. Got True"):
        HeadingOptions(min_commit_dof=True)
    with pytest.raises(ValueError, match="'start_speeds_mps' parameter .* non-empty tuple of speeds"):
        HeadingOptions(start_speeds_mps=())
    with pytest.raises(ValueError, match="'small_window_speeds_mps' parameter .* v_max_mps"):
        HeadingOptions(small_window_speeds_mps=(0.3, 5.0))
    # the limits themselves are accepted: no cross-track unknowns, no uniform small-window guesses
    HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0, small_window_uniform_mps=())
    HeadingOptions(small_window_robots=0, small_window_speeds_mps=(), noise=SensorNoise(range_noise_m=np.float32(0.2)),
                   min_commit_dof=np.int64(4))


def test_auto_picks_the_heading_method_without_speed():
    hbs, _ = exact_log(P0, V, Z, n_cycles=2, range_noise_m=0.02, rng=2)
    assert solve(hbs, method="auto").options["picked"] == "speed"
    assert solve(_no_speed(hbs), method="auto").options["picked"] == "heading"


def test_fixed_lag_prior_keeps_the_information_of_the_cycle_leaving_the_window():
    # window 1..3 plus the prior left by dropping cycle 0 of window 0..2 holds (to linearisation)
    # the information of window 0..3: same solution, same rotation std; without it, a larger std
    from shoal.solve import FitOptions
    from shoal.solve._fit import fit_window  # kernel-equivalence test: private on purpose
    from shoal.solve._heading_fit import last_node_config, rotation_std
    from shoal.solve._heading_window import carry  # kernel-equivalence test: private on purpose
    hbs, truth = exact_log(P0, V, Z, n_cycles=5, range_noise_m=0.05, rng=7)
    ep = build_epochs(_no_speed(hbs))
    opts = HeadingOptions(noise=SensorNoise(range_noise_m=0.05, range_scale_frac=0.0))
    robots = np.arange(5)

    def fit(k0, k1, x0=None, prior_from=None):
        win = make_heading_window(ep, robots, 0, k0, k1, opts)
        if prior_from is not None:
            win = carry(*prior_from, win)
        if x0 is None:
            P = truth(ep.boundaries[k0])[:, :2]
            x0 = win.pack(P - P[0], np.tile([[0.5, 0.0]], (5, win.M, 1)))
        f = fit_window(win, x0, FitOptions())
        assert f.passed
        return win, f

    w02, f02 = fit(0, 2)
    w03, f03 = fit(0, 3)
    w13, f13 = fit(1, 3)
    wp, fp = fit(1, 3, prior_from=(w02, f02))
    assert wp.n_pr > 0 and w13.n_pr == 0
    assert _rms(last_node_config(wp, fp), last_node_config(w03, f03)) < 0.05
    r03, r13, rp = rotation_std(w03, f03), rotation_std(w13, f13), rotation_std(wp, fp)
    assert abs(rp - r03) < 0.1 * r03
    assert rp < 0.95 * r13
    # the prior's rows are in the Jacobian (finite differences) and in the degrees of freedom
    J = wp.jacobian_dense(fp.x)
    h = 1e-6
    Jn = np.column_stack([(wp.residuals(fp.x + h * e) - wp.residuals(fp.x - h * e)) / (2 * h)
                          for e in np.eye(wp.n_x)])
    assert np.allclose(J, Jn, atol=1e-5)
    assert fp.dof == f13.dof + wp.n_pr


def test_reference_parallel_headings_leave_exactly_four_images():
    # Hand-checked count: every robot heads due north, at different speeds s_i.  Ranges see only
    # relative positions, so these fit exact data exactly: the truth; its mirror across a
    # north-south line (displacements stay along north); the truth turned 180 deg, with speeds
    # c - s_i for a common c >= max s_i (relative displacements reverse, all speeds >= 0); and
    # that one's mirror (across an east-west line).  Any other rotation turns the relative
    # displacements off the heading.  So exactly 4 candidates, and never a commit.
    Vn = np.array([[0.3, 0.0], [0.6, 0.0], [0.45, 0.0], [0.7, 0.0], [0.5, 0.0]])
    hbs, truth = exact_log(P0, Vn, Z, n_cycles=3, rng=1)
    ep = build_epochs(_no_speed(hbs))
    has = np.ones(ep.n_robots, bool)
    cands, _, _, _, _ = _search(ep, 0, 0, 2, HeadingOptions(**EXACT_HEADING_OPTIONS), None, has)
    tr = truth(ep.boundaries[3]) - truth(ep.boundaries[3])[0]
    images = [tr, tr * [1.0, -1.0], -tr, tr * [-1.0, 1.0]]
    q = [_config(c) for c in cands]
    match = [[_rms(x, im) < 0.1 for im in images] for x in q]
    assert len(cands) == 4
    assert all(sum(m) == 1 for m in match)                        # each candidate is one image ...
    assert sorted(int(np.argmax(m)) for m in match) == [0, 1, 2, 3]  # ... and each image is found once
    sol = solve(_no_speed(hbs), method="heading", **EXACT_HEADING_OPTIONS)
    assert "unique" not in sol.status
    assert sol.cycles[-1].n_candidates == 4


def test_reference_generic_motion_leaves_one_candidate_after_two_cycles():
    # Hand-checked count: distinct headings and speeds, exact data: no mirror or rotation keeps
    # every displacement along its heading, so one candidate remains once the robots have moved.
    hbs, truth = exact_log(P0, V, Z, n_cycles=3, rng=1)
    ep = build_epochs(_no_speed(hbs))
    has = np.ones(ep.n_robots, bool)
    cands, _, _, _, _ = _search(ep, 0, 0, 2, HeadingOptions(**EXACT_HEADING_OPTIONS), None, has)
    assert len(cands) == 1
    tr = truth(ep.boundaries[3]) - truth(ep.boundaries[3])[0]
    assert _rms(_config(cands[0]), tr) < 0.1


def test_close_robots_approximation_reports_a_close_robot_at_its_neighbour():
    # robot 6 keeps 1.4 m from robot 2 (same velocity): with close_robots_m=2 one of the two
    # (the one outside the constellation) is not solved for but reported at the other's
    # position (error = their distance, covariance widened by it); without the option both
    # are placed on their own, accurately
    P = np.vstack([P0, P0[1] + [1.0, 1.0]])
    Vc = np.vstack([V, V[1]])
    Zc = np.append(Z, 12.0)
    hbs, truth = exact_log(P, Vc, Zc, n_cycles=4, range_noise_m=0.02, rng=3)
    fast = solve(_no_speed(hbs), method="heading", close_robots_m=2.0, **EXACT_HEADING_OPTIONS)
    full = solve(_no_speed(hbs), method="heading", **EXACT_HEADING_OPTIONS)
    for sol in (fast, full):
        assert "unique" in sol.status
    for c in fast.cycles:
        if c.status == "unique":
            tr = truth(c.t) - truth(c.t)[0]
            assert np.array_equal(c.positions[5], c.positions[1])
            tied = 5 if c.sigma[5, 0] > c.sigma[1, 0] else 1
            assert np.all(c.sigma[tied] > 0.9) and np.all(c.sigma[6 - tied] < 0.5)
            assert abs(np.linalg.norm(c.positions[tied] - tr[tied]) - np.sqrt(2.0)) < 0.3
            rest = [i for i in range(6) if i != tied]
            assert _rms(c.positions[rest], tr[rest]) < 0.3
    for c in full.cycles:
        if c.status == "unique":
            tr = truth(c.t) - truth(c.t)[0]
            assert _rms(c.positions, tr) < 0.3


def test_flocking_score_headings_alone_cannot_rank_a_rotated_ghost_velocities_can():
    from shoal.geometry import rotation_matrix
    from shoal.solve._heading_fit import flocking_score  # internal building block, no public route: private on purpose
    hbs, truth = exact_log(P0, V, Z, n_cycles=2, rng=1)
    ep = build_epochs(_no_speed(hbs))
    win = make_heading_window(ep, np.arange(5), 0, 0, 1, HeadingOptions())
    q = truth(ep.boundaries[2]) - truth(ep.boundaries[2])[0]
    ghost = q @ rotation_matrix(np.pi).T                     # every pairwise distance kept
    assert flocking_score(win, q) == pytest.approx(flocking_score(win, ghost))
    alike = win.pack(P0, np.tile([[0.5, 0.0]], (5, win.M, 1)))
    spread = win.pack(P0, np.stack([np.tile([[s, 0.0]], (win.M, 1)) for s in (0.1, 0.9, 0.2, 1.0, 0.3)]))
    assert flocking_score(win, q, alike) < flocking_score(win, q, spread)


def test_a_commit_needs_one_candidate_before_the_pruning_by_the_preceding_cycles(monkeypatch):
    # A cycle whose pruning left one candidate of two (as when an earlier cycle missed the truth
    # and the truth was pruned against that earlier set) is not committed; with the rule off it is.
    import shoal.solve._heading as hm  # internal building block, no public route: private on purpose
    hbs, _ = exact_log(P0, V, Z, n_cycles=4, range_noise_m=0.02, rng=2)
    real = hm._search

    def pruned_one_of_two(*a, **k):
        cands, n_found, msg, nfev, dropped = real(*a, **k)
        return cands, n_found + 1 if len(cands) == 1 else n_found, msg, nfev, dropped

    monkeypatch.setattr(hm, "_search", pruned_one_of_two)
    sol = solve(_no_speed(hbs), method="heading", **EXACT_HEADING_OPTIONS)
    assert "unique" not in sol.status
    assert any("before the pruning" in c.message for c in sol.cycles)
    sol = solve(_no_speed(hbs), method="heading", commit_requires_unpruned=False, **EXACT_HEADING_OPTIONS)
    assert "unique" in sol.status


def test_the_rotation_commit_rule_can_be_a_position_error():
    # max_rotation_shift_m: rotation std x RMS radius (m) instead of an angle.  Cycle 0 of this log
    # has a 3.7 deg rotation std (0.7 m at its 11 m radius): not committed by the 2.5 deg rule,
    # committed by a 1 m rule, and the error is then within 3 such stds.
    hbs, truth = exact_log(P0, V, Z, n_cycles=4, range_noise_m=0.02, rng=2)
    never = solve(_no_speed(hbs), method="heading", max_rotation_std_deg=0.0, max_rotation_shift_m=0.0, **EXACT_HEADING_OPTIONS)
    assert "unique" not in never.status
    by_angle = solve(_no_speed(hbs), method="heading", max_rotation_shift_m=0.0, **EXACT_HEADING_OPTIONS)
    sol = solve(_no_speed(hbs), method="heading", max_rotation_std_deg=0.0, max_rotation_shift_m=1.0,
                min_commit_dof=0, **EXACT_HEADING_OPTIONS)
    assert sol.first_unique_cycle < by_angle.first_unique_cycle
    first = sol.cycles[sol.first_unique_cycle]
    radius = np.sqrt(np.nanmean(np.sum(first.positions ** 2, axis=1)))
    shift = np.deg2rad(first.rotation_std_deg) * radius
    assert shift <= 1.0
    assert _rms(first.positions, truth(first.t) - truth(first.t)[0]) < 3 * shift


def test_a_commit_needs_enough_degrees_of_freedom():
    # cycle 1 of this log commits at dof 27 (>= 20); asking for more blocks it, and says why
    hbs, _ = exact_log(P0, V, Z, n_cycles=4, range_noise_m=0.02, rng=2)
    assert solve(_no_speed(hbs), method="heading", **EXACT_HEADING_OPTIONS).cycles[1].status == "unique"
    sol = solve(_no_speed(hbs), method="heading", min_commit_dof=100, **EXACT_HEADING_OPTIONS)
    assert "unique" not in sol.status
    assert any("dof" in c.message and "< 100" in c.message for c in sol.cycles)


def _unranged(hbs, robot, t0, t1):
    """``hbs`` without the ranges robot ``robot`` takes part in between ``t0`` and ``t1`` (s); heartbeats kept."""
    return [replace(h, ranges=tuple(rg for rg in h.ranges
                                    if not (robot in (h.id, rg.id) and t0 <= (h.t if rg.t is None else rg.t) < t1)))
            for h in hbs]


def test_a_robot_not_ranged_for_several_cycles_is_placed_from_its_track_and_rejoins():
    hbs, truth = exact_log(P0, V, Z, n_cycles=10, range_noise_m=0.02, rng=2)
    gap = (12.0, 28.0)                      # robot 5 not ranged for four cycles; its heartbeats keep coming
    hbs_gap = _unranged(_no_speed(hbs), 5, *gap)
    sol = solve(hbs_gap, method="heading", estimate="window", live=False, n_rotations=12, small_window_robots=0,
                **EXACT_HEADING_OPTIONS)            # the default carry_max_sigma_m (inf): always placed, as Method 1 places it
    first = next(c.t for c in sol.cycles if c.status == "unique")
    assert first < gap[0]
    rows = []
    for c in sol.cycles:
        if c.status != "unique":
            continue
        q = truth(c.t) - truth(c.t)[0]
        e = float(np.linalg.norm(c.positions[4] - q[4]))
        rows.append((c.t, c.robot_status[4], c.robot_reason[4], e, float(np.max(c.sigma[4]))))
    dr = [r for r in rows if r[2].startswith("dead-reckoned since")]
    assert len(dr) >= 3                                    # placed from its track, not left unresolved
    assert all(s == "unique" for _, s, _, _, _ in dr)
    assert all(gap[0] < t <= gap[1] + 4.0 for t, *_ in dr)
    sig = [s for *_, s in dr]
    assert np.all(np.diff(sig) > 0)                        # it grows with the time since the last placement
    assert all(e < 3.0 * s for *_, e, s in dr)             # and holds the truth
    assert any("not ranged lately" in c.message for c in sol.cycles)
    after = [r for r in rows if r[0] > gap[1] + 4.0]
    assert after and all(why == "" and e < 0.3 for _, _, why, e, _ in after)   # ranged again: placed by the fit
    # a limit on the carried sigma: placed while below it, then unresolved, saying why
    lim = 0.5 * (sig[0] + sig[-1])
    capped = solve(hbs_gap, method="heading", estimate="window", live=False, n_rotations=12, small_window_robots=0,
                   carry_max_sigma_m=lim, **EXACT_HEADING_OPTIONS)
    out = {c.t: c for c in capped.cycles}
    for t, _, _, _, s in dr:
        c = out[t]
        if s <= lim:
            assert c.robot_status[4] == "unique" and c.robot_reason[4].startswith("dead-reckoned since")
        else:
            assert c.robot_status[4] == "unresolved" and np.all(np.isnan(c.positions[4]))
            assert "the most a carried robot may have" in c.robot_reason[4]
    assert any(s > lim for *_, s in dr) and any(s <= lim for *_, s in dr)


def test_a_method_2_fit_counts_its_hinge_rows_out_of_the_degrees_of_freedom():
    # the speed bounds are inequality rows (zero when satisfied): they add to the chi-square when violated
    # but are no measurement, so the one verdict's degrees of freedom leave them out
    from shoal.solve import FitOptions
    from shoal.solve._fit import fit_window  # kernel-equivalence test: private on purpose
    hbs, truth = exact_log(P0, V, Z, n_cycles=4, range_noise_m=0.05, rng=3)
    ep = build_epochs(_no_speed(hbs))
    win = make_heading_window(ep, np.arange(5), 0, 0, 2, HeadingOptions(noise=SensorNoise(range_noise_m=0.05)))
    assert win.n_inequality > 0
    P = truth(ep.boundaries[0])[:, :2]
    f = fit_window(win, win.pack(P - P[0], np.tile([[0.5, 0.0]], (5, win.M, 1))), FitOptions())
    observations = int(f.keep.sum()) + win.n_obs - win.n_ranges       # kept ranges, priors
    assert f.dof == observations - win.n_x
    assert f.dof < int(win.range_mask(f.keep).sum()) - win.n_x         # every kept row would count the hinges
