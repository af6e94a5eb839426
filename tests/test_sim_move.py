"""The movement vector a robot sends in its heartbeat: its own compass and speed log integrated on board.

Each robot integrates its compass (bias + correlated noise) and speed log
(scale + correlated noise) at ``sensors.sample_rate_hz`` between its
heartbeats; the vector is speed through water along the compass, so it
misses the current.  Off by default: every other figure stays as it was.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.errors import ConfigError
from shoal.sim import default_scenario, simulate
from shoal.sim.motion import wrap_deg
from shoal.solve import build_epochs

atol_exact_m = 5e-3   # 5 mm: a 1 kHz trapezoid of a track whose heading steps every 0.5 s


def _small(**sensors):
    return default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=60.0, sensors=sensors)


def _with_move(res):
    em = res.emissions
    return np.flatnonzero(np.isfinite(em["move_dt"]))


def test_off_by_default_and_the_samples_do_not_change_when_on():
    off = simulate(_small(), rng=4)
    on = simulate(_small(move="all"), rng=4)
    assert all(hb.move is None for hb in off.heartbeats)
    for key in ("heading", "speed", "depth", "t_stamp"):
        np.testing.assert_array_equal(off.emissions[key], on.emissions[key])
    np.testing.assert_array_equal(off.receptions["r"], on.receptions["r"])
    firsts = {}
    for hb in on.heartbeats:
        if hb.id not in firsts:
            firsts[hb.id] = hb
            assert hb.move is None                 # nothing before a robot's first heartbeat
        else:
            assert hb.move is not None and hb.move.has_vector


def test_dt_is_the_time_since_the_robots_previous_heartbeat():
    res = simulate(_small(move="all"), rng=5)
    last = {}
    for hb in res.heartbeats:
        if hb.id in last:
            assert hb.move.dt == pytest.approx(hb.t - last[hb.id], abs=1e-12)
        last[hb.id] = hb.t


def test_noise_free_sensors_give_the_displacement_through_water():
    sc = _small(move="all", compass_noise_deg=0.0, compass_bias_std_deg=0.0, speed_noise_frac=0.0,
                sample_rate_hz=1000.0).with_updates(motion={"current_north_mps": 0.2, "current_east_mps": -0.1})
    res = simulate(sc, rng=6)
    em = res.emissions
    rows = _with_move(res)
    assert rows.size > 50
    for e in rows:
        tw = res.through_water(e)
        np.testing.assert_allclose([em["move_north"][e], em["move_east"][e]], tw, atol=atol_exact_m)
    # ... which is not the ground track: the current is not seen by a speed log through water
    e = rows[-1]
    dt = em["move_dt"][e]
    k = em["robot"][e]
    prev = np.flatnonzero((em["robot"] == k) & (em["t_true"] < em["t_true"][e]))[-1]
    p = res.trajectory.positions_at(np.array([em["t_true"][prev], em["t_true"][e]]), np.array([k, k]))
    ground = p[1, :2] - p[0, :2]
    np.testing.assert_allclose(ground - [em["move_north"][e], em["move_east"][e]], [0.2 * dt, -0.1 * dt],
                               atol=atol_exact_m)


def test_the_vector_is_far_closer_to_the_truth_than_dead_reckoning_from_the_samples():
    res = simulate(_small(move="all").with_updates(motion={"wander_dps": 4.0}), rng=7)   # sparse60's wander
    em = res.emissions
    ep = build_epochs([hb for hb in res.heartbeats])   # samples only: Epochs.dead_reckon on the 4 s samples
    vec_err, dr_err = [], []
    for e in _with_move(res):
        tw = res.through_water(e)
        vec_err.append([em["move_north"][e], em["move_east"][e]] - tw)
        i = ep.index_of(int(res.ids[em["robot"][e]]))
        t1 = em["t_stamp"][e]
        d = ep.dead_reckon(np.array([i, i]), np.array([t1 - em["move_dt"][e], t1]), step_s=0.01)
        dr_err.append(d[1] - d[0] - tw)
    vec = float(np.sqrt(np.mean(np.square(vec_err))))
    dr = float(np.sqrt(np.mean(np.square(dr_err))))
    assert vec < 0.08, vec                        # per axis, m: the bias and the averaged noise
    assert dr > 2.0 * vec, (dr, vec)


def test_the_vector_shares_the_compass_bias():
    sc = _small(move="all", compass_noise_deg=0.0, speed_noise_frac=0.0, compass_bias_std_deg=3.0)
    res = simulate(sc, rng=8)
    em = res.emissions
    for e in _with_move(res)[:20]:
        tw = res.through_water(e)
        ang = np.rad2deg(np.arctan2(em["move_east"][e], em["move_north"][e]) - np.arctan2(tw[1], tw[0]))
        head_true, _ = res.trajectory.heading_speed_at(em["t_true"][e], em["robot"][e])
        bias = wrap_deg(em["heading"][e] - head_true)       # noise-free: the sample's error is the bias
        assert wrap_deg(ang) == pytest.approx(bias, abs=0.2)


def test_without_a_speed_log_the_vector_is_the_mean_heading():
    res = simulate(_small(move="all", speed_log=False, compass_noise_deg=1.0), rng=9)
    em = res.emissions
    got = []
    for e in _with_move(res):
        assert np.isnan(em["move_north"][e])
        tw = res.through_water(e)
        got.append(wrap_deg(em["move_heading"][e] - np.rad2deg(np.arctan2(tw[1], tw[0]))))
    hb = next(h for h in res.heartbeats if h.move is not None)
    assert hb.move.heading is not None and not hb.move.has_vector
    got = np.asarray(got)
    # the direction of the track through water against the compass mean: bias 0.5 deg, noise averaged
    assert np.sqrt(np.mean(got ** 2)) < 2.0
    assert np.all((em["move_heading"][_with_move(res)] >= 0) & (em["move_heading"][_with_move(res)] < 360))


def test_listed_robots_only():
    res = simulate(_small(move="listed", move_robots=[2, 5]), rng=10)
    senders = {hb.id for hb in res.heartbeats if hb.move is not None}
    assert senders == {2, 5}


@pytest.mark.parametrize("sensors, needle", [
    ({"move": "listed"}, "move_robots"),
    ({"move": "all", "move_robots": [1]}, "move = 'listed'"),
    ({"move": "listed", "move_robots": [99]}, "sensors.move_robots names robot 99"),
    ({"move": "sometimes"}, "sensors.move"),
])
def test_bad_move_options_are_one_clear_error(sensors, needle):
    with pytest.raises(ConfigError, match="move"):
        default_scenario().with_updates(sensors=sensors)
    try:
        default_scenario().with_updates(sensors=sensors)
    except ConfigError as exc:
        assert needle in str(exc)
