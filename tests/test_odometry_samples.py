"""Odometry between nodes sampled several times: the model error of one sample per interval, divided among them."""

import numpy as np
import pytest

import shoal
from shoal.model import Heartbeat
from shoal.sim import preset_scenario
from shoal.solve import SensorNoise, build_epochs


def test_motion_samples_counts_each_robot_s_heading_and_speed_samples_per_interval():
    hbs = [Heartbeat(id=1, t=0.5 + k, depth=1.0, heading=10.0, speed=0.3) for k in range(8)]      # 1 Hz
    hbs += [Heartbeat(id=2, t=1.0 + 4 * k, depth=1.0, heading=10.0, speed=0.3) for k in range(2)]  # 0.25 Hz
    hbs += [Heartbeat(id=2, t=2.0, depth=1.0, heading=10.0)]                                       # no speed
    ep = build_epochs(sorted(hbs, key=lambda h: h.t), period_s=4.0, start_s=0.0)
    counts = ep.motion_samples(np.arange(2), np.array([0.0, 4.0, 8.0, 12.0]))
    assert counts.tolist() == [[4, 4, 0], [1, 1, 0]]
    assert ep.motion_samples(np.arange(2), np.array([-10.0, -5.0])).tolist() == [[0], [0]]


@pytest.mark.parametrize("seed", [3, 9])
def test_a_1_hz_log_commits_its_rotation_early_at_4_s_nodes(seed):
    """The radio preset: heartbeats at 1 Hz, nodes every 4 s.  Taking each interval's four samples as one
    (the model error of a TDMA cycle) left the rotation std above 2 deg until 27-37 s on these seeds."""
    sc = preset_scenario("radio").with_updates(duration_s=40.0)
    res = shoal.simulate(sc, rng=seed)
    sol = shoal.solve(res.heartbeats, method="speed", estimate="window", live=False, period_s=4.0,
                      noise=SensorNoise(range_noise_m=0.05))
    first = next(c.t for c in sol.cycles if c.status == "unique")
    assert first <= 20.0
    rows = shoal.row_errors(sol, res)
    assert len(rows.error_m) > 0 and float(np.max(np.linalg.norm(rows.error_m, axis=1))) < 1.0
