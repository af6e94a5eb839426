"""The simulator's sensors against their noise parameters: compass, depth, speed log, GPS.

Tolerances are ``Z`` standard errors of the statistic (sample std of N
Gaussian samples: SE ~= sigma / sqrt(2 N)).
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.sim import default_scenario, simulate
from shoal.sim.motion import wrap_deg

Z = 5.0


def _truth_at_emissions(res):
    em = res.emissions
    head, speed = res.trajectory.heading_speed_at(em["t_true"], em["robot"])
    pos = res.trajectory.positions_at(em["t_true"], em["robot"])
    return head, speed, pos


def _many_robots(n_robots=50, duration_s=60.0, **sections):
    """Many heartbeats, quickly: 50 robots on a grid beating every second for 60 s (3000 emissions)."""
    return default_scenario().with_updates(swarm={"n_robots": n_robots, "formation": "grid", "spacing_m": 5.0},
                                           schedule={"cycle_period_s": 1.0}, duration_s=duration_s, **sections)


def test_compass_noise_std():
    sigma = 2.0
    res = simulate(_many_robots(sensors={"compass_noise_deg": sigma, "compass_bias_std_deg": 0.0}), rng=31)
    head, _, _ = _truth_at_emissions(res)
    err = wrap_deg(res.emissions["heading"] - head)
    n = err.size
    assert n > 2500
    assert abs(err.mean()) < Z * sigma / np.sqrt(n)
    assert err.std(ddof=1) == pytest.approx(sigma, rel=Z / np.sqrt(2 * n))
    assert np.all((res.emissions["heading"] >= 0) & (res.emissions["heading"] < 360))


def test_compass_bias_is_constant_per_robot_with_configured_spread():
    bias_std = 3.0
    res = simulate(_many_robots(200, 4.0, sensors={"compass_noise_deg": 0.0,
                                                         "compass_bias_std_deg": bias_std}), rng=32)
    head, _, _ = _truth_at_emissions(res)
    em = res.emissions
    err = wrap_deg(em["heading"] - head)
    n = len(res.ids)
    bias = np.array([err[em["robot"] == k].mean() for k in range(n)])
    spread = np.array([np.ptp(err[em["robot"] == k]) for k in range(n)])
    assert spread.max() < 1e-9  # without noise the compass error is the robot's bias, always
    assert bias.std(ddof=1) == pytest.approx(bias_std, rel=Z / np.sqrt(2 * n))


def test_compass_noise_around_per_robot_bias():
    # both at once, as in the default: residual after removing each robot's mean
    res = simulate(_many_robots(sensors={"compass_noise_deg": 2.0, "compass_bias_std_deg": 0.5}), rng=33)
    head, _, _ = _truth_at_emissions(res)
    em = res.emissions
    err = wrap_deg(em["heading"] - head)
    n = len(res.ids)
    cnt = np.bincount(em["robot"], minlength=n)
    mean = np.bincount(em["robot"], err, minlength=n) / cnt
    resid = err - mean[em["robot"]]
    dof = err.size - n
    assert np.sqrt(np.sum(resid**2) / dof) == pytest.approx(2.0, rel=Z / np.sqrt(2 * dof))


def test_depth_noise_and_bias():
    res = simulate(_many_robots(sensors={"depth_noise_m": 0.3, "depth_bias_std_m": 0.0}), rng=34)
    _, _, pos = _truth_at_emissions(res)
    err = res.emissions["depth"] - pos[:, 2]
    n = err.size
    assert abs(err.mean()) < Z * 0.3 / np.sqrt(n)
    assert err.std(ddof=1) == pytest.approx(0.3, rel=Z / np.sqrt(2 * n))
    res = simulate(_many_robots(200, 4.0, sensors={"depth_noise_m": 0.0, "depth_bias_std_m": 0.2}), rng=35)
    _, _, pos = _truth_at_emissions(res)
    em = res.emissions
    err = em["depth"] - pos[:, 2]
    k = len(res.ids)
    bias = np.array([err[em["robot"] == r].mean() for r in range(k)])
    assert max(np.ptp(err[em["robot"] == r]) for r in range(k)) < 1e-9
    assert bias.std(ddof=1) == pytest.approx(0.2, rel=Z / np.sqrt(2 * k))


def test_speed_log_noise_fraction():
    frac = 0.05
    res = simulate(_many_robots(sensors={"speed_noise_frac": frac}), rng=36)
    _, speed, _ = _truth_at_emissions(res)
    moving = speed > 0.1
    rel = res.emissions["speed"][moving] / speed[moving] - 1.0
    n = rel.size
    assert n > 1500
    assert abs(rel.mean()) < Z * frac / np.sqrt(n)
    assert rel.std(ddof=1) == pytest.approx(frac, rel=Z / np.sqrt(2 * n))
    assert all(h.speed is not None for h in res.heartbeats[:50])


def test_no_speed_without_a_speed_log():
    sc = default_scenario().with_updates(sensors={"speed_log": False}, duration_s=20.0)
    res = simulate(sc, rng=37)
    assert np.all(np.isnan(res.emissions["speed"]))
    assert all(h.speed is None for h in res.heartbeats)


def test_speed_log_measures_speed_through_water_not_over_ground():
    sc = default_scenario().with_updates(sensors={"speed_noise_frac": 0.0},
                                         motion={"current_north_mps": 0.3}, duration_s=60.0)
    res = simulate(sc, rng=38)
    _, speed, _ = _truth_at_emissions(res)
    np.testing.assert_allclose(res.emissions["speed"], speed, atol=1e-12)


def test_gps_fixes_only_at_the_surface_with_configured_noise():
    import pymap3d

    n = 40
    gps_sigma = 2.0
    window = {"start_s": 0.0, "end_s": 250.0}
    sc = default_scenario().with_updates(
        swarm={"n_robots": n, "formation": "grid", "spacing_m": 6.0, "depth_min_m": 4.0,
               "start_depth_m": 6.0, "start_depth_spread_m": 0.0},
        sensors={"gps_noise_m": gps_sigma},
        faults={"surface": [{"robot": rid, **window} for rid in range(1, n - 4)]},
        acoustics={"max_range_m": 30.0}, duration_s=300.0)
    res = simulate(sc, rng=39)
    em = res.emissions
    _, _, pos = _truth_at_emissions(res)
    fix = ~np.isnan(em["lat"])
    np.testing.assert_array_equal(fix, ~np.isnan(em["lon"]))
    # a fix exactly when the robot is shallower than surface_depth_m
    np.testing.assert_array_equal(fix, pos[:, 2] < sc.sensors.surface_depth_m)
    surfacing = em["robot"] < n - 5
    assert not np.any(fix & ~surfacing)
    assert fix.sum() > 1500
    assert np.all(em["t_true"][fix] >= 0.0)
    # fixes stop soon after the window closes: the robot dives at <= 0.1 m/s
    assert em["t_true"][fix].max() < window["end_s"] + 10.0
    north, east, _ = pymap3d.geodetic2ned(em["lat"][fix], em["lon"][fix], -pos[fix, 2],
                                          sc.origin_lat_deg, sc.origin_lon_deg, 0.0)
    err = np.concatenate([north - pos[fix, 0], east - pos[fix, 1]])
    m = err.size
    assert abs(err.mean()) < Z * gps_sigma / np.sqrt(m)
    assert err.std(ddof=1) == pytest.approx(gps_sigma, rel=Z / np.sqrt(2 * m))
    # heartbeats carry the fix
    hb_fix = [h for h in res.heartbeats if h.gps is not None]
    assert len(hb_fix) == int(fix.sum())
