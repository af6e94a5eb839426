"""The on-board tracker: heartbeat by heartbeat, equal to the causal solve, resumable, bounded."""

from dataclasses import replace

import numpy as np
import pytest

import shoal
from shoal.solve import build_epochs

atol_m = 1e-9  # 1 nanometre: the same arithmetic up to summation order


def _mission(n=8, duration_s=64.0, seed=4, **upd):
    res = shoal.simulate(shoal.default_scenario().with_updates(swarm={"n_robots": n}, duration_s=duration_s,
                                                               **upd), rng=seed)
    return list(res.heartbeats)


def _track(hbs, ep, **kw):
    tr = shoal.Tracker("speed", origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s, **kw)
    out = []
    for hb in hbs:
        out += tr.push(hb)
    out += tr.finish()
    return tr, out


def _same(a, b, ids_a, ids_b):
    """Estimates ``a`` (rows ``ids_a``) and ``b`` (rows ``ids_b``) agree on the robots both have."""
    assert a.cycle == b.cycle and a.status == b.status and a.n_candidates == b.n_candidates, (a.cycle, a.status,
                                                                                             b.status)
    assert a.message == b.message
    ia, ib = np.searchsorted(ids_a, ids_b), np.arange(len(ids_b))
    assert a.robot_status[ia].tolist() == b.robot_status[ib].tolist()
    for f in ("positions", "sigma"):
        x, y = getattr(a, f)[ia], getattr(b, f)[ib]
        np.testing.assert_array_equal(np.isfinite(x), np.isfinite(y))
        np.testing.assert_allclose(x[np.isfinite(x)], y[np.isfinite(y)], atol=atol_m, rtol=0)


@pytest.fixture(scope="module")
def mission():
    hbs = _mission()
    ep = build_epochs(hbs)
    sol = shoal.solve(ep, method="speed", causal=True, clusters="off")
    return hbs, ep, sol


def test_the_tracker_equals_the_causal_solve_cycle_by_cycle(mission):
    hbs, ep, sol = mission
    tr, out = _track(hbs, ep)
    assert sol.estimate == "live"
    assert len(out) == len(sol.cycles) > 10
    assert {c.status for c in out} >= {"unique"}     # it commits, so the comparison covers tracking
    for a, b in zip(sol.cycles, out):
        _same(a, b, sol.ids, tr.ids)
    assert tr.estimate() is out[-1]
    assert tr.stats.heartbeats == len(hbs) and tr.stats.late == 0 and tr.stats.cycles == len(out)


def test_each_live_cycle_is_the_last_cycle_of_the_log_cut_after_it(mission):
    hbs, ep, sol = mission
    for k in (2, 7, 11):
        cut = [h for h in hbs if h.t < ep.boundaries[k + 1]]
        part = shoal.solve(build_epochs(cut, period_s=ep.period_s, start_s=ep.start_s), method="speed",
                           causal=True, clusters="off")
        assert len(part.cycles) == k + 1
        _same(sol.cycles[k], part.cycles[-1], sol.ids, part.ids)


def test_the_window_estimate_reads_past_the_cycle_end_and_the_live_one_does_not(mission):
    hbs, ep, sol = mission
    win = shoal.solve(ep, method="speed", estimate="window", clusters="off")
    assert win.estimate == "window"
    diff = [np.nanmax(np.abs(a.positions - b.positions)) for a, b in zip(win.cycles, sol.cycles)
            if a.status == b.status == "unique"]
    assert diff and max(diff) > 1e-3    # the two estimates are different things


def test_checkpoint_and_restore_resume_exactly(mission):
    hbs, ep, sol = mission
    _, whole = _track(hbs, ep)
    tr = shoal.Tracker("speed", origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s)
    out = []
    stop = len(hbs) // 2 + 3
    for hb in hbs[:stop]:
        out += tr.push(hb)
    blob = tr.checkpoint()
    del tr
    tr2 = shoal.Tracker.restore(blob)
    for hb in hbs[stop:]:
        out += tr2.push(hb)
    out += tr2.finish()
    assert len(out) == len(whole)
    for a, b in zip(whole, out):
        assert a.status == b.status and a.message == b.message
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.covariance, b.covariance)


def test_memory_is_bounded_by_the_window_not_the_mission():
    hbs = _mission(n=6, duration_s=160.0, seed=2)
    tr = shoal.Tracker("speed", origin=1)
    held = []
    for hb in hbs:
        tr.push(hb)
        held.append(tr.stats.buffered)
    n = len(held)
    early, late = max(held[n // 4: n // 2]), max(held[3 * n // 4:])
    assert late <= early + 6          # a heartbeat or so per robot of jitter, no growth
    assert late < 0.25 * len(hbs)     # the window's heartbeats, not the log's
    assert tr.period_s == pytest.approx(4.0, abs=0.05) and tr.stats.cycles >= 35


def test_a_robot_heard_late_is_taken_into_the_roster():
    hbs = _mission(n=7, seed=5)
    ep = build_epochs(hbs)
    late_id = int(ep.ids[1])           # sorts before the others: every index behind it moves
    t_join = ep.boundaries[4]
    cut = [replace(h, ranges=tuple(r for r in h.ranges if r.id != late_id or h.t >= t_join))
           for h in hbs if h.id != late_id or h.t >= t_join]
    ep2 = build_epochs(cut, period_s=ep.period_s, start_s=ep.start_s)
    sol = shoal.solve(ep2, method="speed", causal=True, clusters="off")
    tr = shoal.Tracker("speed", origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s)
    out = []
    for hb in cut:
        ids = tr.ids                                      # rows: the roster when the estimate was made
        out += [(est, ids) for est in tr.push(hb)]        # (the cycles a heartbeat closes come before it)
    out += [(est, tr.ids) for est in tr.finish()]
    assert late_id not in out[0][1].tolist() and late_id in tr.ids.tolist()
    assert len(out) == len(sol.cycles)
    for a, (b, ids) in zip(sol.cycles, out):
        _same(a, b, sol.ids, ids)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="'method' parameter of Tracker.*'speed', 'heading'"):
        shoal.Tracker("nope")
    with pytest.raises(ValueError, match="'period_s' parameter of Tracker"):
        shoal.Tracker("speed", period_s=-4.0)
    with pytest.raises(TypeError, match="unexpected option.*'windw'"):
        shoal.Tracker("speed", windw=4)
    with pytest.raises(TypeError, match="shoal.Heartbeat"):
        shoal.Tracker("speed").push({"id": 1, "t": 0.0})
    with pytest.raises(ValueError, match="not a shoal tracker checkpoint"):
        shoal.Tracker.restore(b"garbage")
    tr = shoal.Tracker("speed", ids=[1, 2, 3])
    with pytest.raises(ValueError, match="robot\\(s\\) 9, not in the tracker's ids"):
        tr.push(shoal.Heartbeat(id=9, t=0.0))


def test_cli_live_writes_the_causal_estimate_and_says_so(tmp_path, capsys, mission):
    hbs, ep, sol = mission
    log = tmp_path / "hb.jsonl"
    shoal.write_log(log, hbs)
    from shoal.cli import main

    assert main(["solve", str(log), "--out", str(tmp_path / "live.csv"), "--live", "--method", "speed",
                 "--no-screen"]) == 0
    text = capsys.readouterr().out
    assert "live estimate (each cycle from the heartbeats emitted before its end)" in text
    est = shoal.read_estimate(tmp_path / "live.csv")
    table = sol.to_estimate_table()
    ok = np.isfinite(table["north"])
    assert ok.sum() > 0
    np.testing.assert_allclose(np.asarray(est["north"], float)[ok], table["north"][ok], atol=1e-3)



def test_cycles_in_which_nobody_is_heard_are_solved_as_the_causal_solve_solves_them():
    # a live service meets this whenever the link goes quiet for a few cycles; the tracker raised
    # IndexError on the first empty cycle, then on every heartbeat after it
    hbs = _mission()
    ep = build_epochs(hbs)
    b = ep.boundaries
    cut = [h for h in hbs if not b[6] <= h.t < b[9]]        # three cycles of silence
    sol = shoal.solve(build_epochs(cut, period_s=ep.period_s, start_s=ep.start_s), method="speed",
                      causal=True, clusters="off")
    tr, out = _track(cut, ep)
    assert len(out) == len(sol.cycles) >= 12
    for a, b_ in zip(sol.cycles, out):
        _same(a, b_, sol.ids, tr.ids)


# ---------------------------------------------------------------------------------------- Method 2

#: a cheaper Method 2 multi-start (the equalities hold for any options; the default one takes seconds a cycle)
QUICK = dict(n_rotations=12, small_window_robots=0, carry_max_sigma_m=float("inf"))   # every carried row kept


@pytest.fixture(scope="module")
def heading_mission():
    # robots wandering within the flock (relative motion: it commits), robot 4 not ranged from 28 s on
    hbs = _mission(n=5, duration_s=44.0, seed=3, sensors={"speed_log": False},
                   motion={"wander_dps": 4.0, "w_alignment": 0.2, "w_migration": 0.2})
    hbs = [replace(h, ranges=tuple(rg for rg in h.ranges if not (4 in (h.id, rg.id) and h.t >= 28.0))) for h in hbs]
    ep = build_epochs(hbs)
    sol = shoal.solve(ep, method="heading", estimate="live", **QUICK)
    return hbs, ep, sol


def test_method_2_tracker_equals_the_causal_solve_cycle_by_cycle(heading_mission):
    hbs, ep, sol = heading_mission
    tr = shoal.Tracker("heading", origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s, **QUICK)
    out = []
    for hb in hbs:
        out += tr.push(hb)
    out += tr.finish()
    assert tr.method == "heading" and sol.estimate == "live"
    assert len(out) == len(sol.cycles) > 5
    assert any(c.status == "unique" for c in out)         # the comparison covers committed cycles ...
    i4 = int(np.searchsorted(tr.ids, 4))
    assert any(c.robot_reason[i4].startswith("dead-reckoned since") for c in out if c.robot_reason)   # ... and carried robots
    for a, b in zip(sol.cycles, out):
        _same(a, b, sol.ids, tr.ids)
        assert tuple(a.robot_reason) == tuple(b.robot_reason), a.cycle


def test_method_2_live_covariance_carries_the_motion_since_each_last_heartbeat(heading_mission):
    """Method 2's live estimate goes through the one inflation too, with its extrapolation model."""
    from shoal.solve import HeadingOptions, SensorNoise
    hbs, ep, _ = heading_mission
    bare = shoal.solve(ep, method="heading", estimate="live", **{**QUICK, "carry_max_sigma_m": 0.0},
                       noise=SensorNoise(extrapolation_sigma_m=0.0))
    mine = shoal.solve(ep, method="heading", estimate="live", **{**QUICK, "carry_max_sigma_m": 0.0})
    assert _inflated_rows(mine, bare, ep, HeadingOptions().noise, HeadingOptions().window) > 5


def _inflated_rows(sol, bare, ep, noise, window) -> int:
    """Check that ``sol``'s live covariance is ``bare``'s (the same solve without the extrapolation model)
    plus the one inflation, cycle by cycle, with its positions unchanged; return the rows it grew."""
    from shoal.solve.extrapolation import extrapolation_inflation
    grown = 0
    for a, b in zip(sol.cycles, bare.cycles):
        np.testing.assert_array_equal(a.positions, b.positions)      # the inflation changes no estimate
        placed = np.flatnonzero(np.isfinite(b.covariance[:, 0, 0]))
        if a.status != "unique" or placed.size < 3:
            continue
        oi = int(np.searchsorted(ep.ids, sol.origin))
        robots = np.union1d(placed, [oi])
        want = extrapolation_inflation(ep.until(a.t), robots, int(np.searchsorted(robots, oi)), a.t, noise,
                                      since_s=a.t - window * ep.period_s)
        add = a.covariance[placed] - b.covariance[placed]
        np.testing.assert_allclose(add, want[np.searchsorted(robots, placed)], atol=1e-12)
        grown += int(np.sum(add[:, 0, 0] > 1e-4))
    return grown


def test_method_2_checkpoint_and_restore_resume_exactly(heading_mission):
    hbs, ep, _ = heading_mission
    kw = dict(origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s, **QUICK)
    whole = []
    tr = shoal.Tracker("heading", **kw)
    for hb in hbs:
        whole += tr.push(hb)
    whole += tr.finish()
    tr = shoal.Tracker("heading", **kw)
    out, stop = [], 2 * len(hbs) // 3
    for hb in hbs[:stop]:
        out += tr.push(hb)
    tr2 = shoal.Tracker.restore(tr.checkpoint())
    assert tr2.method == "heading"
    for hb in hbs[stop:]:
        out += tr2.push(hb)
    out += tr2.finish()
    assert len(out) == len(whole)
    for a, b in zip(whole, out):
        assert a.status == b.status and a.message == b.message
        np.testing.assert_array_equal(a.positions, b.positions)


def test_method_2_options_are_its_own():
    with pytest.raises(TypeError, match="unexpected option.*'online_scale'.*method 'heading'"):
        shoal.Tracker("heading", online_scale=True)
    assert shoal.Tracker("heading", n_rotations=8).options.n_rotations == 8


# ---------------------------------------------------------------------------------------- merged swarm

SPARSE = dict(swarm={"n_robots": 14, "cluster_radius_m": 35.0, "min_separation_m": 5.0},
              motion={"swarm_radius_m": 35.0, "wander_dps": 4.0}, acoustics={"max_range_m": 30.0})


@pytest.fixture(scope="module")
def swarm_mission():
    hbs = list(shoal.simulate(shoal.default_scenario().with_updates(duration_s=72.0, **SPARSE), rng=11).heartbeats)
    ep = build_epochs(hbs)
    sol = shoal.solve(ep, method="speed", estimate="live", clusters="on")
    return hbs, ep, sol


def test_merged_swarm_tracker_equals_the_causal_solve_and_restores_exactly(swarm_mission):
    hbs, ep, sol = swarm_mission
    kw = dict(origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s)
    assert any("merged" in c.message for c in sol.cycles)         # the merged path, not one constellation
    assert sum(c.status == "unique" for c in sol.cycles) >= 3
    tr = shoal.Tracker("swarm", **kw)
    out, held, stop = [], [], 2 * len(hbs) // 3
    for hb in hbs[:stop]:
        out += tr.push(hb)
        held.append(tr.stats.buffered)
    tr = shoal.Tracker.restore(tr.checkpoint())
    for hb in hbs[stop:]:
        out += tr.push(hb)
        held.append(tr.stats.buffered)
    out += tr.finish()
    assert len(out) == len(sol.cycles)
    for a, b in zip(sol.cycles, out):
        _same(a, b, sol.ids, tr.ids)
    assert max(held[len(held) // 2:]) < 0.6 * len(hbs)           # the buffer is trimmed as it goes


def test_the_merged_swarms_options_reach_the_tracker_as_they_reach_solve(swarm_mission):
    hbs, ep, _ = swarm_mission
    kw = dict(origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s, ids=ep.ids)
    small = shoal.SwarmOptions(max_cluster=6, min_overlap=2)
    tr = shoal.Tracker("swarm", swarm=small, **kw)
    assert tr.swarm == small
    cut = hbs[: len(hbs) // 2]
    out = [e for hb in cut for e in tr.push(hb)]
    assert out
    for sw, same in ((small, True), ({}, False)):        # the tracker's options, then the defaults
        sol = shoal.solve(build_epochs(cut, period_s=ep.period_s, start_s=ep.start_s, ids=ep.ids), method="speed",
                          estimate="live", clusters="on", swarm=sw, origin=kw["origin"])
        a, b = out[-1], sol.cycles[len(out) - 1]
        assert a.t == pytest.approx(b.t)
        assert np.allclose(a.positions, b.positions, atol=1e-9, equal_nan=True) == same


def test_the_merged_swarms_live_covariance_carries_the_motion_since_each_last_heartbeat(swarm_mission):
    """Every method's live estimate goes through one inflation (Stepper): the merged swarm's too."""
    from shoal.solve import SensorNoise
    hbs, ep, sol = swarm_mission
    bare = shoal.solve(ep, method="speed", estimate="live", clusters="on", noise=SensorNoise(extrapolation_sigma_m=0.0))
    assert _inflated_rows(sol, bare, ep, SensorNoise(), shoal.SpeedOptions().window) > 10   # last heartbeats seconds old


def test_the_tracker_equals_the_causal_solve_with_movement_vectors():
    """Each heartbeat's vector is known from its emission on: the tracker's tails and the causal solve agree."""
    hbs = _mission(sensors={"move": "all"})
    assert sum(hb.move is not None for hb in hbs) > 0.8 * len(hbs)
    ep = build_epochs(hbs)
    sol = shoal.solve(ep, method="speed", causal=True, clusters="off")
    tr, out = _track(hbs, ep)
    assert len(out) == len(sol.cycles) > 10
    assert {c.status for c in out} >= {"unique"}
    for a, b in zip(sol.cycles, out):
        _same(a, b, sol.ids, tr.ids)
