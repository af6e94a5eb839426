"""The origin's own navigation in its log: records between its heartbeats, read by every estimate.

The robot that computes the live estimate knows its own compass, speed log and
depth at all times.  With ``output.own_navigation_hz`` the simulator writes
them into its log as heartbeats without ranges (never on the wire); the live
estimate then dead-reckons the origin from its latest record instead of its
last heartbeat, which is up to a cycle old.
"""

from __future__ import annotations

import numpy as np
import pytest

import shoal
from shoal.eval import row_errors
from shoal.sim import default_scenario, simulate
from shoal.sim.motion import wrap_deg
from shoal.solve import build_epochs


def _sc(hz=1.0, n=8, duration_s=40.0, **upd):
    return default_scenario().with_updates(swarm={"n_robots": n}, duration_s=duration_s,
                                           output={"own_navigation_hz": hz, **upd.pop("output", {})}, **upd)


def _records(res):
    """The own navigation records of a run, as heartbeats (those the log has beyond the emissions)."""
    own = res.own_navigation
    return [hb for hb in res.heartbeats if hb.t in set(own.get("t_stamp", np.zeros(0)).tolist())]


def test_records_of_the_smallest_id_at_the_rate_without_ranges_and_the_rest_of_the_run_unchanged():
    off, on = simulate(_sc(0.0), rng=3), simulate(_sc(2.0), rng=3)
    assert off.own_navigation == {}
    rec = _records(on)
    hb_times = [hb.t for hb in off.heartbeats if hb.id == int(on.ids[0])]
    assert 2.0 * 40.0 - len(hb_times) - 1 <= len(rec) <= 2.0 * 40.0 + 1   # every 0.5 s, none on a heartbeat
    assert {hb.id for hb in rec} == {int(on.ids[0])} and not any(hb.ranges for hb in rec)
    assert len(on.heartbeats) == len(off.heartbeats) + len(rec)
    assert [hb for hb in on.heartbeats if hb not in rec] == list(off.heartbeats)   # the same heartbeats
    assert all(a.t <= b.t for a, b in zip(on.heartbeats, on.heartbeats[1:]))   # one log, in time order


def test_a_log_receiver_keeps_records_of_itself():
    res = simulate(_sc(1.0, output={"log_receiver": 3}), rng=2)
    rec = _records(res)
    assert len(rec) > 30 and {hb.id for hb in rec} == {3}


def test_records_follow_the_robots_sensor_model():
    sc = _sc(5.0, n=4, duration_s=120.0, sensors={"compass_noise_deg": 2.0, "compass_bias_std_deg": 0.0})
    res = simulate(sc, rng=7)
    own = res.own_navigation
    h_true, v_true = res.trajectory.heading_speed_at(own["t_true"], own["robot"])
    err = wrap_deg(own["heading"] - h_true)
    assert abs(np.mean(err)) < 0.3 and np.std(err) == pytest.approx(2.0, rel=0.15)
    frac = own["speed"] / v_true - 1.0
    assert np.std(frac) == pytest.approx(sc.sensors.speed_noise_frac, rel=0.2)


def test_records_are_kept_on_board_not_sent_through_the_codec():
    res = simulate(_sc(1.0, schedule={"wire_codec": True}), rng=4)
    rec = _records(res)
    own = res.own_navigation
    assert len(rec) == len(own["t_true"]) > 30
    assert [hb.heading for hb in rec] == own["heading"].tolist()   # unquantised: the codec never saw them


def test_with_movement_vectors_each_covers_the_time_since_the_robots_previous_record():
    res = simulate(_sc(1.0, sensors={"move": "all"}), rng=5)
    rid = int(res.ids[0])
    last = None
    n = 0
    for hb in res.heartbeats:
        if hb.id != rid:
            continue
        if last is not None:
            assert hb.move is not None and hb.move.dt == pytest.approx(hb.t - last, abs=1e-9)
            n += 1
        last = hb.t
    assert n > 40


def test_a_log_with_records_and_vectors_validates_clean(tmp_path):
    res = simulate(_sc(1.0, sensors={"move": "all"}), rng=5)
    path = tmp_path / "log.jsonl"
    shoal.write_log(path, res.heartbeats)
    checked = shoal.validate_log(path)
    assert len(checked.heartbeats) == len(res.heartbeats) and not checked.problems


def test_the_records_do_not_move_the_cycle_grid():
    """Read from the heartbeats alone, bar the origin's first (its records crowd it): the same grid."""
    for seed in (3, 4, 5):
        off, on = simulate(_sc(0.0), rng=seed), simulate(_sc(1.0), rng=seed)
        a, b = build_epochs(off.heartbeats), build_epochs(on.heartbeats)
        assert b.period_s == pytest.approx(a.period_s, abs=1e-4)
        assert b.start_s == pytest.approx(a.start_s, abs=1e-2)
    from shoal.solve.epochs import schedule_mask
    keep = schedule_mask(on.heartbeats)
    assert int((~keep).sum()) >= len(on.own_navigation["t_true"])        # every record is left out ...
    assert all(not hb.ranges and hb.id == int(on.ids[0]) for hb, k in zip(on.heartbeats, keep) if not k)   # ... and only the origin's bare ones


def test_the_tracker_equals_the_causal_solve_with_records():
    hbs = list(simulate(_sc(1.0, duration_s=48.0), rng=4).heartbeats)
    ep = build_epochs(hbs)
    sol = shoal.solve(ep, method="speed", causal=True, clusters="off")
    tr = shoal.Tracker("speed", origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s)
    out = []
    for hb in hbs:
        out += tr.push(hb)
    out += tr.finish()
    assert len(out) == len(sol.cycles) > 8 and {c.status for c in out} >= {"unique"}
    for a, b in zip(sol.cycles, out):
        assert (a.status, a.message) == (b.status, b.message)
        np.testing.assert_allclose(a.positions, b.positions, atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.sigma, b.sigma, atol=1e-9, rtol=0)


def test_the_live_estimate_knows_the_origin_from_its_latest_record():
    """The same runs with and without the records (seeds 1-4): the live rows err less, and their sigmas say so."""
    se, var = np.zeros((4, 2)), np.zeros((4, 2))
    for s, seed in enumerate((1, 2, 3, 4)):
        for j, hz in enumerate((0.0, 1.0)):
            res = simulate(_sc(hz, n=20, duration_s=60.0), rng=seed)
            sol = shoal.solve(res.heartbeats, method="speed", estimate="live", period_s=None)
            r = row_errors(sol, res)
            assert r.error_m.shape[0] > 150
            se[s, j], var[s, j] = np.mean(r.error_m ** 2), np.mean(r.variance_m2)
    pooled = se.mean(axis=0)
    assert pooled[1] < 0.8 * pooled[0]       # the origin's motion since its last heartbeat was live error
    assert np.all(var[:, 1] < var[:, 0])     # ... and live sigma: with the records it is gone from both
    nees = se / var
    assert np.all((nees > 0.2) & (nees < 2.5))


def test_the_bounds_read_the_heartbeats_sent_and_are_the_same_with_records():
    from shoal.eval.crlb import crlb_for_sim

    off, on = simulate(_sc(0.0, duration_s=24.0), rng=3), simulate(_sc(1.0, duration_s=24.0), rng=3)
    assert on.sent_heartbeats == off.heartbeats and len(on.heartbeats) > len(off.heartbeats)
    a, b = crlb_for_sim(off), crlb_for_sim(on)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-12, atol=0)


def test_a_written_run_counts_the_records_apart_from_the_heartbeats(tmp_path):
    from shoal.io.run import write_run

    res = simulate(_sc(1.0, duration_s=24.0), rng=3)
    summary = write_run(res, tmp_path)
    assert summary["heartbeats"] == len(res.sent_heartbeats)
    assert summary["own_navigation_records"] == len(res.own_navigation["t_true"]) > 15
    assert len(shoal.read_log(tmp_path / "heartbeats.jsonl").heartbeats) == len(res.heartbeats)
