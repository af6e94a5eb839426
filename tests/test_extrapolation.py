"""The live estimate's extrapolation past each robot's last heartbeat: how far it misses, from navigation alone."""

import numpy as np
import pytest

from shoal.model import Heartbeat
from shoal.solve import SensorNoise, build_epochs
from shoal.solve.extrapolation import extrapolation_misses_m
from shoal.solve.extrapolation import extrapolation_inflation


def _log(headings_by_robot, speeds_by_robot, period_s=4.0):
    """Heartbeats of robots at ``period_s``, robot i in slot i/10 of the period, headings (deg) and speeds (m/s) given."""
    hbs = []
    for i, (hs, ss) in enumerate(zip(headings_by_robot, speeds_by_robot)):
        for k, (h, s) in enumerate(zip(hs, ss)):
            hbs.append(Heartbeat(id=i + 1, t=k * period_s + 0.1 * i, depth=5.0, heading=float(h), speed=float(s)))
    return build_epochs(sorted(hbs, key=lambda h: h.t), period_s=period_s)


def test_a_robot_driving_straight_at_constant_speed_is_extrapolated_exactly():
    ep = _log([[30.0] * 8, [200.0] * 8], [[0.5] * 8, [0.3] * 8])
    miss = extrapolation_misses_m(ep, np.arange(2), horizon_s=4.0, exponent=1.8)
    np.testing.assert_allclose(miss, 0.0, atol=1e-12)


def test_a_steady_turn_is_extrapolated_exactly_but_a_change_of_turn_is_missed():
    steady = [10.0 * k for k in range(8)]                  # 10 deg per interval: the turn rate carries on
    weave = [0.0, 20.0, 0.0, 20.0, 0.0, 20.0, 0.0, 20.0]   # the rate flips sign every interval
    ep = _log([steady, weave], [[0.5] * 8, [0.5] * 8])
    miss = extrapolation_misses_m(ep, np.arange(2), horizon_s=4.0, exponent=1.8, prior_count=0.0)
    assert miss[0] < 1e-9
    # by hand: heading 0 -> 20 deg over 4 s, extrapolated at +5 deg/s from the last interval's -20 deg
    # (from 20 deg at -5 deg/s, the other way): the miss is that of a 40 deg/4 s wrong turn rate at 0.5 m/s
    tau = np.linspace(0.0, 4.0, 2001)
    h_ex = np.deg2rad(-5.0 * tau)
    h_in = np.deg2rad(5.0 * tau)
    d = np.trapezoid(0.5 * np.stack([np.cos(h_ex) - np.cos(h_in), np.sin(h_ex) - np.sin(h_in)]), tau, axis=1)
    assert miss[1] == pytest.approx(np.sqrt(0.5 * np.sum(d ** 2)), rel=1e-2)


def test_a_robot_with_few_intervals_takes_the_swarm_s_misses():
    weave = [0.0, 20.0, 0.0, 20.0, 0.0, 20.0, 0.0, 20.0]
    ep = _log([weave, [30.0, 30.0, 30.0]], [[0.5] * 8, [0.5] * 3])    # robot 2: one interval, missed by 0
    miss = extrapolation_misses_m(ep, np.arange(2), horizon_s=4.0, exponent=1.8, prior_count=4.0)
    assert 0.0 < miss[1] < miss[0]
    alone = extrapolation_misses_m(ep, np.arange(2), horizon_s=4.0, exponent=1.8, prior_count=0.0)
    assert alone[1] == 0.0 and alone[0] > miss[1]


def test_without_three_heartbeats_nothing_is_judged():
    ep = _log([[0.0, 10.0]], [[0.5, 0.5]])
    assert np.isnan(extrapolation_misses_m(ep, np.arange(1), horizon_s=4.0, exponent=1.8)).all()


def test_a_weaving_robot_s_live_covariance_grows_beyond_the_fixed_model_and_gain_zero_keeps_it():
    weave = [0.0, 40.0] * 4
    ep = _log([[0.0] * 8, weave], [[0.5] * 8, [1.0] * 8])
    noise = SensorNoise()
    t = float(ep.hb_t.max()) + 3.0          # both robots 3 s or so past their last heartbeat
    adaptive = extrapolation_inflation(ep, np.arange(2), 0, t, noise)
    fixed = extrapolation_inflation(ep, np.arange(2), 0, t, SensorNoise(extrapolation_gain=0.0))
    assert adaptive[1, 0, 0] > 2.0 * fixed[1, 0, 0] > 0.0
    from dataclasses import replace
    assert np.all(adaptive >= fixed - 1e-15)
    # the model's floor: a quiet swarm keeps the fixed model's figure
    quiet = _log([[0.0] * 8, [90.0] * 8], [[0.5] * 8, [0.5] * 8])
    np.testing.assert_allclose(extrapolation_inflation(quiet, np.arange(2), 0, t, noise),
                               extrapolation_inflation(quiet, np.arange(2), 0, t, replace(noise, extrapolation_gain=0)))

