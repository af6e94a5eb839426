"""The movement vector in the heartbeat as a measurement of each robot's displacement (Method 1).

The vector (``Heartbeat.move``) enters once, where the methods share their
data: :func:`shoal.solve.epochs.screen_moves` checks each against the robot's
own samples and :meth:`Epochs.dead_reckon` follows the vectors it accepted;
the window's odometry sigma shrinks where they cover an interval.  A vector
that departs from the samples (an on-board dead reckoning that failed) is not
used, and the robot is named with the reason.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import shoal
from shoal.eval.metrics import evaluate
from shoal.model import Move
from shoal.solve import SensorNoise, build_epochs
from shoal.solve.epochs import screen_moves

atol_m = 1e-9   # the same arithmetic up to summation order
WRONG_M = 3.0   # a committed row this far off is another candidate (a mirror, a ghost): benchmarks/bound_live.py


def _sim(n=12, duration_s=60.0, seed=3, **sensors):
    sc = shoal.default_scenario().with_updates(swarm={"n_robots": n}, duration_s=duration_s,
                                               sensors={"move": "all", **sensors})
    return shoal.simulate(sc, rng=seed)


@pytest.fixture(scope="module")
def res():
    return _sim()


def _truth(res):
    return res.truth()


def test_dead_reckoning_follows_the_accepted_vectors_exactly(res):
    ep = screen_moves(build_epochs(res.heartbeats), SensorNoise())
    used = ep.move_check[:, 0] == 1.0
    assert used.mean() > 0.9                      # healthy vectors pass the gate
    for h in np.flatnonzero(used)[:40]:
        i = ep.hb_robot[h]
        t1 = ep.hb_t[h]
        d = ep.dead_reckon(np.array([i, i]), np.array([t1 - ep.move[h, 2], t1]))
        np.testing.assert_allclose(d[1] - d[0], ep.move[h, :2], atol=1e-9)
    # unscreened, the samples alone: the vectors are not read
    raw = build_epochs(res.heartbeats)
    assert raw.move_check is None and raw.has_moves()
    h = int(np.flatnonzero(used)[0])
    i, t1 = raw.hb_robot[h], raw.hb_t[h]
    d = raw.dead_reckon(np.array([i, i]), np.array([t1 - raw.move[h, 2], t1]))
    assert np.linalg.norm(d[1] - d[0] - raw.move[h, :2]) > 1e-4


def test_the_verdicts_are_causal(res):
    ep = screen_moves(build_epochs(res.heartbeats), SensorNoise())
    cut_t = float(ep.boundaries[6])
    cut = [hb for hb in res.heartbeats if hb.t < cut_t]
    part = screen_moves(build_epochs(cut, period_s=ep.period_s, start_s=ep.start_s), SensorNoise())
    n = len(part.hb_t)
    np.testing.assert_array_equal(part.move_check, ep.move_check[:n])
    np.testing.assert_array_equal(part.move_check, ep.until(cut_t).move_check)


def test_the_vector_adds_information_and_commits_nothing_wrong():
    """Method 1, smoothed and live, on the same log with and without the vectors.

    The vectors make each covered interval's odometry sharper, so the rotation
    (what the motion determines) is better known at every cycle committed both
    ways; the error stays of the same size (on one small swarm its change is
    within the rotation's own std; ``benchmarks/accept_move.py`` has the
    figures over many seeds) and nothing wrong is committed.
    """
    on = _sim(seed=5)
    off = [replace(hb, move=None) for hb in on.heartbeats]
    truth = on.truth()
    sols, got = {}, {}
    for name, hbs in (("on", on.heartbeats), ("off", off)):
        sols[name] = sol = shoal.solve(hbs, method="speed")
        got[name] = (evaluate(sol.to_estimate_table(), truth, wrong_threshold_m=WRONG_M),
                     evaluate(sol.live.to_estimate_table(), truth, wrong_threshold_m=WRONG_M))
    for k in (0, 1):
        assert got["on"][k].wrong_commit_rate == 0.0
        assert got["on"][k].n_committed >= got["off"][k].n_committed
    both = [(a, b) for a, b in zip(sols["on"].cycles, sols["off"].cycles) if a.status == b.status == "unique"]
    assert len(both) >= 5
    assert all(a.rotation_std_deg < b.rotation_std_deg for a, b in both)
    assert got["on"][0].rmse_m < 1.25 * got["off"][0].rmse_m + 0.02, (got["on"][0].rmse_m, got["off"][0].rmse_m)


def _corrupt(hbs, robot, how):
    out = []
    first = None
    for hb in hbs:
        if hb.id == robot and hb.move is not None and hb.move.has_vector:
            m = hb.move
            if how == "scale":
                m = replace(m, north=10.0 * m.north, east=10.0 * m.east)
            else:                                    # stuck compass: every vector along the first one's heading
                if first is None:
                    first = math.atan2(m.east, m.north)
                L = math.hypot(m.north, m.east)
                m = replace(m, north=L * math.cos(first), east=L * math.sin(first))
            hb = replace(hb, move=m)
        out.append(hb)
    return out


@pytest.mark.parametrize("how, words", [("scale", "length 10x"), ("stuck", "direction")])
def test_a_failed_dead_reckoning_is_named_and_never_committed(how, words):
    res = _sim(seed=6, n=12, duration_s=72.0)
    if how == "stuck":   # a robot that turns: its heading wanders far from where the compass stuck
        res = shoal.simulate(res.scenario.with_updates(motion={"wander_dps": 4.0}), rng=6)
    bad = 5
    hbs = _corrupt(res.heartbeats, bad, how)
    sol = shoal.solve(hbs, method="speed")
    truth = res.truth()
    for s in (sol, sol.live):
        ev = evaluate(s.to_estimate_table(), truth, wrong_threshold_m=WRONG_M)
        assert ev.wrong_commit_rate == 0.0, (s.estimate, ev.wrong_commit_rate)
        assert ev.n_committed > 0
        last = s.cycles[-1]
        i = int(np.searchsorted(s.ids, bad))
        assert words in last.robot_move[i], last.robot_move[i]
        assert f"robot {bad}: movement vector rejected" in last.message
        assert all(not r for j, r in enumerate(last.robot_move) if j != i)
    # the rest still gain from their own vectors: as accurate as the clean log without the bad robot's
    clean = shoal.solve(res.heartbeats, method="speed")
    ev_bad, ev_clean = evaluate(sol.to_estimate_table(), truth), evaluate(clean.to_estimate_table(), truth)
    assert ev_bad.rmse_m < 1.5 * ev_clean.rmse_m + 0.02, (ev_bad.rmse_m, ev_clean.rmse_m)


def test_robots_with_and_without_the_vector_mix():
    res = shoal.simulate(shoal.default_scenario().with_updates(
        swarm={"n_robots": 10}, duration_s=60.0, sensors={"move": "listed", "move_robots": [2, 4, 6, 8]}), rng=7)
    ep = screen_moves(build_epochs(res.heartbeats), SensorNoise())
    cov = ep.move_coverage(np.arange(ep.n_robots)[:, None], ep.boundaries[None, 2:-2], ep.boundaries[None, 3:-1])
    senders = np.isin(ep.ids, [2, 4, 6, 8])
    assert np.all(cov[~senders] == 0.0)
    assert np.mean(cov[senders]) > 0.9            # all but the gate's rare false alarms
    sol = shoal.solve(res.heartbeats, method="speed")
    ev = evaluate(sol.to_estimate_table(), res.truth(), wrong_threshold_m=WRONG_M)
    assert ev.wrong_commit_rate == 0.0 and ev.n_committed > 0
    assert not any(any(c.robot_move) for c in sol.cycles)


def test_a_vector_longer_than_the_gap_is_not_used(res):
    hbs = list(res.heartbeats)
    k = next(j for j, hb in enumerate(hbs) if hb.move is not None and hb.id == 3)
    hbs[k] = replace(hbs[k], move=Move(dt=3 * hbs[k].move.dt, north=hbs[k].move.north, east=hbs[k].move.east))
    ep = screen_moves(build_epochs(hbs), SensorNoise())
    h = int(np.flatnonzero((ep.hb_robot == ep.index_of(3)) & np.isfinite(ep.move[:, 2]))[0])
    assert ep.move_check[h, 0] == 0.0


# -- Method 2: the mean heading of a robot without a speed log ---------------------------------------


@pytest.fixture(scope="module")
def heading_log():
    return _sim(n=8, duration_s=40.0, seed=11, speed_log=False, compass_noise_deg=2.0)


def test_the_heading_curve_takes_the_vectors_mean_heading(heading_log):
    from shoal.solve._heading_build import heading_series

    raw = build_epochs(heading_log.heartbeats)
    ep = screen_moves(raw, SensorNoise())
    i = 2
    t0, h0 = heading_series(raw, i)
    t1, h1 = heading_series(ep, i)
    assert t1.size > t0.size                       # points inside the intervals the vectors cover
    np.testing.assert_array_equal(np.interp(t0, t1, h1), h0)   # ... through the samples themselves
    rows = np.flatnonzero((ep.hb_robot == i) & (ep.move_check[:, 0] == 1.0))
    assert rows.size > 3
    for h in rows[:5]:
        t_end, dt = ep.hb_t[h], ep.move[h, 2]
        tt = np.linspace(t_end - dt, t_end, 4001)
        mean = np.mean(np.interp(tt, t1, h1))
        d = np.angle(np.exp(1j * (mean - np.deg2rad(ep.move[h, 3]))))
        assert abs(d) < np.deg2rad(0.05), np.rad2deg(d)   # the piecewise-linear bump's mean: 8 points


def test_a_stuck_compass_in_the_mean_heading_is_not_used_and_said_so(heading_log):
    hbs = []
    first = None
    for hb in heading_log.heartbeats:
        if hb.id == 4 and hb.move is not None:
            first = hb.move.heading if first is None else first
            hb = replace(hb, move=replace(hb.move, heading=(first + 40.0) % 360.0))
        hbs.append(hb)
    bad = screen_moves(build_epochs(hbs), SensorNoise())
    rej = bad.move_rejections()
    assert set(rej) == {bad.index_of(4)} and "direction" in rej[bad.index_of(4)]


@pytest.mark.slow
def test_method_2_with_the_mean_heading_commits_nothing_wrong():
    res = _sim(n=20, duration_s=24.0, seed=2, speed_log=False)
    sol = shoal.solve(res.heartbeats, method="heading")
    ev = evaluate(sol.to_estimate_table(), res.truth(), wrong_threshold_m=WRONG_M)
    assert ev.n_committed > 0 and ev.wrong_commit_rate == 0.0
