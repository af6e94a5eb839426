"""Method 1 on logs without the simulator's tidy TDMA cycle: each accepted irregularity on a small log.

Each log is simulated here from a small scenario written in the test, then (where the irregularity
is the log's, not the simulator's) edited as Heartbeat objects; the solver reads the Heartbeat
objects directly.  Rows committed ``unique`` must be right: within ``tol_m`` of the truth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from shoal.eval.metrics import row_errors
from shoal.sim import default_scenario, simulate
from shoal.solve import SensorNoise, solve
from shoal.solve.epochs import build_epochs, infer_cycle_period

tol_m = 1.5     # a committed row farther than this from the truth is wrong (mirrors are metres off)


def _scenario(**upd):
    # six robots, each wandering on its own within the flock: relative motion, so the rotation is found
    base = {"swarm": {"n_robots": 6}, "duration_s": 80.0,
            "motion": {"wander_dps": 4.0, "w_alignment": 0.2, "w_migration": 0.2}}
    for k, v in upd.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    return default_scenario().with_updates(**base)


def _errors(res, sol):
    """Per committed row whose robot is ``unique`` too: (cycle index, robot index, error m, sigma m, reason)."""
    err = row_errors(sol, res)
    out = []
    for k, i, e, cv in zip(err.cycle, err.robot, np.linalg.norm(err.error_m, axis=1), err.covariance_m2):
        c = sol.cycles[int(k)]
        if c.robot_status[i] == "unique":
            out.append((int(k), int(i), float(e), float(np.sqrt(np.max(np.diagonal(cv)))),
                        c.robot_reason[i] if c.robot_reason else ""))
    return out


def _assert_commits_right(res, sol, min_rows=10):
    rows = _errors(res, sol)
    assert len(rows) >= min_rows, [c.message for c in sol.cycles[-3:]]
    worst = max(e for _, _, e, _, _ in rows)
    assert worst < tol_m, worst
    return rows


def test_robots_at_different_heartbeat_rates():
    sc = _scenario(schedule={"mode": "rates", "robot_periods_s": [1.0, 2.0, 3.0, 4.0, 6.0, 2.5]})
    res = simulate(sc, rng=11)
    sol = solve(res.heartbeats, method="speed", estimate="window", live=False, period_s=4.0)
    _assert_commits_right(res, sol)
    np.testing.assert_allclose(np.diff([c.t for c in sol.cycles]), 4.0, atol=1e-9)   # regular output times


def test_no_cycle_round_robin_at_a_random_rate_gets_estimates_at_regular_times():
    sc = _scenario(schedule={"mode": "random", "cycle_period_s": 4.0, "interval_jitter": 0.6})
    res = simulate(sc, rng=12)
    hbs = res.heartbeats
    p = infer_cycle_period(hbs)
    assert 3.0 < p < 5.0                   # the median heartbeat interval of a robot, about 5 gaps of 0.8 s
    sol = solve(hbs, method="speed", estimate="window", live=False)
    assert sol.period_s == pytest.approx(p)
    _assert_commits_right(res, sol)


def _drop(hbs, keep):
    """``hbs`` with only the ranges ``keep(rx_id, tx_id, t)`` accepts."""
    return [replace(h, ranges=tuple(rg for rg in h.ranges if keep(h.id, rg.id, h.t if rg.t is None else rg.t)))
            for h in hbs]


def test_a_pair_ranged_only_now_and_then():
    res = simulate(_scenario(), rng=13)
    # robots 2 and 3 range each other only in one heartbeat cycle out of five
    hbs = _drop(res.heartbeats, lambda a, b, t: {a, b} != {2, 3} or int(t // 4.0) % 5 == 0)
    sol = solve(hbs, method="speed", estimate="window", live=False)
    _assert_commits_right(res, sol)


def test_a_robot_unranged_for_tens_of_seconds_is_dead_reckoned_with_a_growing_sigma():
    res = simulate(_scenario(duration_s=100.0), rng=14)
    gap = (50.0, 80.0)                      # robot 4 not ranged for 30 s; its heartbeats keep coming
    hbs = _drop(res.heartbeats, lambda a, b, t: not (4 in (a, b) and gap[0] <= t < gap[1]))
    for est in ("window", "live"):
        sol = solve(hbs, method="speed", estimate=est, live=False)
        rows = _assert_commits_right(res, sol)   # its rejoining too: an outlier among its first ranges stays out
        dr = [(sol.cycles[k].t, e, s) for k, i, e, s, why in rows if i == 3 and why.startswith("dead-reckoned since")]
        assert len(dr) >= 4, est            # placed from its track, not left unresolved
        assert all(gap[0] - 8.0 < t <= gap[1] + 8.0 for t, _, _ in dr)
        sig = [s for _, _, s in dr]
        assert np.all(np.diff(sig) > 0)     # the uncertainty grows with the time since it was last placed
        # ... as the odometry of its and the origin's tracks does (its heartbeats keep coming): well under
        # a metre after 30 s, not the metres of a motion extrapolated 30 s past a last heartbeat
        assert max(sig) < 1.0, est
        # honest: the error stays within a few sigma
        assert all(e < 3.0 * s + 0.3 for _, e, s in dr)


def test_a_lost_robot_is_not_dead_reckoned_on():
    res = simulate(_scenario(faults={"lost": [{"robot": 4, "start_s": 40.0}]}), rng=15)
    sol = solve(res.heartbeats, method="speed", estimate="window", live=False)
    late = [c for c in sol.cycles if c.t > 52.0]
    assert late and all(c.robot_status[3] == "unresolved" for c in late)


def test_robots_without_depth_are_taken_at_the_surface():
    sc = _scenario(swarm={"start_depth_m": 8.0, "start_depth_spread_m": 3.0, "depth_min_m": 2.0, "depth_max_m": 15.0},
                   sensors={"no_depth": [5]})
    res = simulate(sc, rng=16)
    assert all(h.depth is None for h in res.heartbeats if h.id == 5)
    ep = build_epochs(res.heartbeats)
    assert np.all(ep.depth(np.array([4]), np.array([10.0, 50.0])) == 0.0)   # depth absent: 0 m
    from shoal.io.screen import screen_heartbeats
    flags = [f for f in screen_heartbeats(res.heartbeats).flags if f.kind == "no_depth"]
    assert [f.robot for f in flags] == [5]          # the screening notes it
    sol = solve(res.heartbeats, method="speed", estimate="window", live=False)
    rows = _assert_commits_right(res, sol)
    assert any(i == 4 for _, i, _, _, _ in rows)


def test_several_ranges_per_neighbour_in_one_heartbeat_each_at_its_own_time():
    sc = _scenario(swarm={"cluster_radius_m": 6.0, "min_separation_m": 1.0},
                   schedule={"mode": "rates", "cycle_period_s": 1.0},
                   ranging={"mode": "pairs", "pair_rate_hz": 5.0, "report": "all"},
                   acoustics={"range_noise_m": 0.05, "max_range_m": 30.0},
                   motion={"wander_dps": 6.0, "w_alignment": 0.1, "w_migration": 0.1, "separation_m": 1.5,
                           "swarm_radius_m": 6.0}, duration_s=60.0)
    res = simulate(sc, rng=17)
    hbs = res.heartbeats
    assert any(len({rg.id for rg in h.ranges}) < len(h.ranges) for h in hbs)
    sol = solve(hbs, method="speed", estimate="window", live=False, period_s=4.0,
                noise=SensorNoise(range_noise_m=0.05))
    _assert_commits_right(res, sol, min_rows=4)


def test_radio_preset_commits_the_rotation_within_30_s_and_right():
    from shoal.sim import preset_scenario
    sc = preset_scenario("radio").with_updates(duration_s=45.0)
    res = simulate(sc, rng=1)
    sol = solve(res.heartbeats, method="speed", estimate="window", live=False, period_s=4.0,
                noise=SensorNoise(range_noise_m=sc.acoustics.range_noise_m))
    first = next(c.t for c in sol.cycles if c.status == "unique")
    assert first <= 30.0
    # (rows of robots the flip-risk test cannot brace stay ambiguous: fewer rows than cycles x robots)
    rows = _assert_commits_right(res, sol, min_rows=3)
    assert max(e for _, _, e, _, _ in rows) < 0.6     # 5 cm ranges: decimetres, not metres


def _radio_robot_5_silent_from_95_s():
    from shoal.sim import preset_scenario
    res = simulate(preset_scenario("radio"), rng=2)
    return res, [h for h in res.heartbeats if h.t <= 103.0 and not (h.id == 5 and h.t > 95.5)]


def test_a_robot_whose_heartbeats_stop_while_it_is_still_ranged_is_not_committed_mirrored():
    """Robot 5's heartbeats stop at 95 s (lost frames) while robots 1 and 2 keep ranging it: its track past
    95 s is extrapolated, metres off by 102 s.  Held by only those two ranges, it fits as well at its
    mirror image across their line, where the wrong track puts it; the whole window's chi-square (446.7,
    dof 362) passed and robot 5 was committed 6.8 m off at 0.18 m sigma.  Its own odometry residuals
    (chi-square 325 over 8 rows) fail the per-robot test: the cycle is not committed."""
    from shoal.solve import SensorNoise
    res, hbs = _radio_robot_5_silent_from_95_s()
    # each 4 s interval weighted as one sample (as a TDMA cycle): the window's chi-square passes, the
    # robot's own does not.  With the default weighting of its four samples the window fails as well.
    for noise, why in ((SensorNoise(odo_samples_max=1), "fail their own residuals"),
                       (SensorNoise(), "no candidate passes")):
        sol = solve(hbs, method="speed", estimate="window", live=False, period_s=4.0, noise=noise)
        rows = _errors(res, sol)
        assert len(rows) >= 8                       # the cycles before still commit their braced robots
        worst = max(e for _, _, e, _, _ in rows)
        assert worst < 1.0, worst
        last = sol.cycles[-1]
        assert last.t > 100.0 and last.status != "unique"
        assert why in last.message, last.message


def test_a_triangle_robot_whose_motion_is_not_observed_is_at_flip_risk():
    """The same log with the per-robot residual test off: the window of robots 1, 2 and 5 is a ranged
    triangle, whose mirror the motion rules out only where it is known; robot 5's is not (no heartbeat
    for 6 s), so the flip-risk test does not exempt it and its mirrored row is not committed."""
    from shoal.solve import FitOptions
    res, hbs = _radio_robot_5_silent_from_95_s()
    from shoal.solve import SensorNoise
    sol = solve(hbs, method="speed", estimate="window", live=False, period_s=4.0,
                fit=FitOptions(robot_chi2_factor=np.inf), noise=SensorNoise(odo_samples_max=1))
    last = sol.cycles[-1]
    i5 = int(np.flatnonzero(sol.ids == 5)[0])
    assert last.t > 100.0 and last.robot_status[i5] == "ambiguous", last.robot_status
    assert "not observed" in last.robot_reason[i5]


def test_the_tracker_dead_reckons_as_the_live_solve_does():
    import shoal
    res = simulate(_scenario(duration_s=100.0), rng=14)
    gap = (50.0, 80.0)
    hbs = sorted(_drop(res.heartbeats, lambda a, b, t: not (4 in (a, b) and gap[0] <= t < gap[1])),
                 key=lambda h: h.t)
    ep = build_epochs(hbs)
    sol = solve(ep, method="speed", estimate="live", live=False, clusters="off")
    tr = shoal.Tracker("speed", origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s)
    out = [e for hb in hbs for e in tr.push(hb)] + list(tr.finish())
    assert len(out) == len(sol.cycles)
    n_dr = 0
    for a, b in zip(sol.cycles, out):
        assert a.status == b.status and list(a.robot_status) == list(b.robot_status), a.cycle
        assert tuple(a.robot_reason) == tuple(b.robot_reason), a.cycle
        n_dr += sum(r.startswith("dead-reckoned") for r in a.robot_reason)
        ok = np.isfinite(a.positions)
        np.testing.assert_array_equal(ok, np.isfinite(b.positions))
        np.testing.assert_allclose(a.positions[ok], b.positions[ok], atol=1e-6, rtol=0)
    assert n_dr >= 4


def test_several_ranges_per_neighbour_go_through_the_log_file_unchanged(tmp_path):
    from shoal.io.log import read_log, write_log
    from shoal.sim import preset_scenario
    sc = preset_scenario("radio").with_updates(duration_s=30.0)
    res = simulate(sc, rng=2)
    write_log(tmp_path / "radio.jsonl", res.heartbeats)
    got = read_log(tmp_path / "radio.jsonl")
    assert got.ok and len(got.heartbeats) == len(res.heartbeats)
    n_multi = sum(len(h.ranges) - len({rg.id for rg in h.ranges}) for h in got.heartbeats)
    assert n_multi > 100
    kw = dict(method="speed", estimate="window", live=False, period_s=4.0, noise=SensorNoise(range_noise_m=0.05))
    a, b = solve(res.heartbeats, **kw), solve(got.heartbeats, **kw)
    assert [c.status for c in a.cycles] == [c.status for c in b.cycles]
    assert "unique" in {c.status for c in b.cycles}
    for ca, cb in zip(a.cycles, b.cycles):   # the text log keeps a micrometre and a microsecond
        np.testing.assert_allclose(ca.positions, cb.positions, atol=1e-3, equal_nan=True)


def test_cli_solve_takes_the_output_period(tmp_path):
    from shoal.cli import main
    from shoal.io.log import write_log
    from shoal.io.tables import read_estimate
    res = simulate(_scenario(schedule={"mode": "rates", "cycle_period_s": 1.0}, duration_s=30.0), rng=18)
    write_log(tmp_path / "hb.jsonl", res.heartbeats)
    assert main(["solve", str(tmp_path / "hb.jsonl"), "--out", str(tmp_path / "est.csv"), "--period", "4",
                 "--estimate", "window"]) == 0
    t = np.unique(read_estimate(tmp_path / "est.csv")["t"])
    np.testing.assert_allclose(np.diff(t), 4.0, atol=1e-6)
