"""The simulator's motion models against their limits and the paper's numbers.

Speed, turn-rate, acceleration and depth limits hold at every step (they are
enforced each step, so the bound is exact up to rounding); separation and swarm
extent are checked over long flocking runs; a current makes the course differ
from the heading by exactly the vector sum; formations start where they should
and waypoint tracks visit their points.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.sim import default_scenario, simulate
from shoal.sim.motion import wrap_deg

EPS = 1e-9  # m/s or deg: rounding only


def _pair_distances(pos):
    """Horizontal distances of every pair at every step, shape (n_steps, n_pairs)."""
    n = pos.shape[1]
    i, j = np.triu_indices(n, 1)
    return np.hypot(pos[:, i, 0] - pos[:, j, 0], pos[:, i, 1] - pos[:, j, 1])


@pytest.fixture(scope="module")
def flock():
    """The default 20-robot flock for 10 minutes."""
    return simulate(default_scenario().with_updates(duration_s=600.0), rng=21)


@pytest.fixture(scope="module")
def formation():
    sc = default_scenario().with_updates(motion={"mode": "formation"}, swarm={"formation": "grid"},
                                         duration_s=600.0)
    return simulate(sc, rng=22)


@pytest.mark.parametrize("which", ["flock", "formation"])
def test_speed_turn_rate_and_acceleration_limits(which, request):
    res = request.getfixturevalue(which)
    m = res.scenario.motion
    tr = res.trajectory
    dt = tr.dt
    assert tr.speed.max() <= m.max_speed_mps + EPS
    assert tr.speed.min() >= 0.0
    # over ground with zero current the speed is the speed through water
    ground = np.linalg.norm(np.diff(tr.pos[:, :, :2], axis=0), axis=-1) / dt
    assert ground.max() <= m.max_speed_mps + EPS
    np.testing.assert_allclose(ground, tr.speed[1:], atol=1e-9)
    turn = np.abs(wrap_deg(np.diff(tr.heading, axis=0))) / dt
    assert turn.max() <= m.max_turn_rate_dps + EPS
    accel = np.abs(np.diff(tr.speed, axis=0)) / dt
    assert accel.max() <= m.max_accel_mps2 + EPS
    vz = np.abs(np.diff(tr.pos[:, :, 2], axis=0)) / dt
    assert vz.max() <= m.max_vertical_speed_mps + EPS
    # the robots do move, at the paper's pace (well under 4 km/h on average)
    assert 0.1 < tr.speed.mean() < m.max_speed_mps
    assert np.all((tr.heading >= 0) & (tr.heading < 360))


def test_depths_stay_within_limits(flock):
    sw = flock.scenario.swarm
    z = flock.trajectory.pos[:, :, 2]
    assert z.min() >= sw.depth_min_m - EPS
    assert z.max() <= sw.depth_max_m + EPS
    assert np.ptp(z, axis=0).max() > 1.0  # vertical motion is on


def test_depth_limits_bind_when_pushed():
    sc = default_scenario().with_updates(
        swarm={"depth_min_m": 10.0, "depth_max_m": 40.0, "start_depth_m": 35.0, "start_depth_spread_m": 5.0},
        motion={"depth_step_m": 60.0, "depth_change_period_s": 20.0, "max_vertical_speed_mps": 0.5},
        duration_s=600.0)
    z = simulate(sc, rng=23).trajectory.pos[:, :, 2]
    assert z.min() >= 10.0 - EPS and z.max() <= 40.0 + EPS
    assert z.max() > 39.0 and z.min() < 11.0  # the limits were actually reached


def test_separation_is_kept_over_long_flocking_runs():
    min_sep = []
    for seed in range(2):
        sc = default_scenario().with_updates(duration_s=1200.0)
        assert sc.swarm.min_separation_m == 3.0
        pos = simulate(sc, rng=100 + seed).trajectory.pos
        n = pos.shape[1]
        full = np.hypot(pos[:, :, None, 0] - pos[:, None, :, 0], pos[:, :, None, 1] - pos[:, None, :, 1])
        i, j = np.triu_indices(n, 1)
        d = full[:, i, j]
        min_sep.append(d.min())
        full[:, np.arange(n), np.arange(n)] = np.inf
        nn = full.min(axis=2)
        assert np.median(nn) >= 3.0
        assert np.mean(d < 3.0) < 1e-3  # brief, rare squeezes only
    assert min(min_sep) > 2.0, min_sep


def test_default_swarm_stays_within_the_papers_50_m():
    """Regression: a straggler that left the 30 m neighbour radius felt no cohesion and never
    rejoined (max pair distance > 50 m in 7 of 40 seeds within 10 minutes, up to 160 m)."""
    for seed in range(10):  # seeds 0 and 9 split before the fix
        res = simulate(default_scenario().with_updates(duration_s=600.0), rng=seed)
        worst = _pair_distances(res.trajectory.pos).max()
        assert worst <= 50.0, (seed, worst)


def test_default_swarm_extent_in_a_typical_run(flock):
    d = _pair_distances(flock.trajectory.pos)
    assert d.max() <= 50.0
    assert np.median(d.max(axis=1)) > 20.0  # it is a spread-out swarm, not a clump


def test_current_makes_course_differ_from_heading():
    cur = np.array([0.1, 0.0])
    sc = default_scenario().with_updates(motion={"current_north_mps": 0.1, "current_east_mps": 0.0},
                                         duration_s=300.0)
    res = simulate(sc, rng=24)
    tr = res.trajectory
    vel = np.diff(tr.pos[:, :, :2], axis=0) / tr.dt  # ground velocity, step k -> k+1
    h = np.radians(tr.heading[1:])
    water = tr.speed[1:, :, None] * np.stack([np.cos(h), np.sin(h)], axis=-1)
    np.testing.assert_allclose(vel - water, np.broadcast_to(cur, vel.shape), atol=1e-9)
    course = np.degrees(np.arctan2(vel[..., 1], vel[..., 0]))
    predicted = np.degrees(np.arctan2(water[..., 1] + cur[1], water[..., 0] + cur[0]))
    moving = tr.speed[1:] > 0.05
    np.testing.assert_allclose(wrap_deg(course - predicted)[moving], 0.0, atol=1e-6)
    drift = np.abs(wrap_deg(course - tr.heading[1:]))[moving]
    # 0.1 m/s across a ~0.4 m/s heading: degrees, often more than 5
    assert np.median(drift) > 2.0
    # and the drift is towards north: a robot heading east is set to the north (course < heading)
    east = moving & (np.abs(wrap_deg(tr.heading[1:] - 90.0)) < 30.0)
    if east.sum() > 20:
        assert np.all(wrap_deg(course - tr.heading[1:])[east] < 0)


# ---------------------------------------------------------------- formations

def test_grid_formation_initial_spacing():
    sc = default_scenario().with_updates(swarm={"formation": "grid", "n_robots": 16, "spacing_m": 7.0},
                                         duration_s=10.0)
    p0 = simulate(sc, rng=25).trajectory.pos[0, :, :2]
    d = np.hypot(*(p0[:, None, :] - p0[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(axis=1), 7.0, atol=1e-9)
    # a 4 x 4 patch: 24 neighbour pairs at one spacing, extent 3 * spacing on each axis
    assert int(np.sum(np.isclose(d, 7.0))) // 2 == 24
    np.testing.assert_allclose(np.ptp(p0, axis=0), [21.0, 21.0], atol=1e-9)


def test_line_formation_initial_spacing_and_bearing():
    sc = default_scenario().with_updates(
        swarm={"formation": "line", "n_robots": 10, "spacing_m": 6.0, "line_bearing_deg": 30.0}, duration_s=10.0)
    p0 = simulate(sc, rng=26).trajectory.pos[0, :, :2]
    step = np.diff(p0, axis=0)
    np.testing.assert_allclose(np.hypot(step[:, 0], step[:, 1]), 6.0, atol=1e-9)
    b = np.radians(30.0)
    np.testing.assert_allclose(step, np.broadcast_to([6 * np.cos(b), 6 * np.sin(b)], step.shape), atol=1e-9)


def test_cluster_start_respects_min_separation_and_radius():
    sc = default_scenario().with_updates(duration_s=5.0)
    p0 = simulate(sc, rng=27).trajectory.pos[0, :, :2]
    d = np.hypot(*(p0[:, None, :] - p0[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= sc.swarm.min_separation_m
    assert np.hypot(p0[:, 0], p0[:, 1]).max() <= sc.swarm.cluster_radius_m + EPS


def test_waypoints_mode_visits_its_points_in_order():
    tracks = {
        1: [[0.0, 0.0, 20.0], [30.0, 0.0, 20.0], [30.0, 30.0, 25.0]],
        2: [[0.0, 10.0, 30.0], [-20.0, 10.0, 30.0]],
        3: [[10.0, -10.0, 15.0], [10.0, 20.0, 15.0], [40.0, 20.0, 15.0], [40.0, -10.0, 15.0]],
    }
    sc = default_scenario().with_updates(
        swarm={"n_robots": 3},
        motion={"mode": "waypoints", "waypoints": [{"robot": r, "points": p} for r, p in tracks.items()]},
        duration_s=400.0)
    res = simulate(sc, rng=28)
    tr = res.trajectory
    for k, (rid, pts) in enumerate(tracks.items()):
        xy = tr.pos[:, k, :2]
        np.testing.assert_allclose(tr.pos[0, k], pts[0])
        t_visit = []
        for pt in pts[1:]:
            d = np.hypot(xy[:, 0] - pt[0], xy[:, 1] - pt[1])
            assert d.min() < 2.0 + 1.0, (rid, pt, d.min())
            t_visit.append(tr.times[np.argmax(d < 3.0)])
        assert t_visit == sorted(t_visit), (rid, t_visit)
        # it stops at the last point and holds its depth there
        last = pts[-1]
        assert np.hypot(*(xy[-1] - last[:2])) < 3.0
        assert tr.speed[-1, k] < 0.05
        assert tr.pos[-1, k, 2] == pytest.approx(last[2], abs=0.5)
