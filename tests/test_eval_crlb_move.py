"""The Cramér-Rao bound with the heartbeats' movement vectors as displacement measurements."""

import dataclasses

import numpy as np
import pytest

import shoal
from shoal import SensorNoise
from shoal.eval.crlb import calibrate_extrapolation, crlb_for_sim


@pytest.fixture(scope="module")
def with_moves():
    sc = shoal.default_scenario().with_updates(duration_s=40.0, swarm={"n_robots": 8}, sensors={"move": "all"})
    return shoal.simulate(sc, rng=1)


@pytest.mark.parametrize("mode", ["smoothing", "filtering"])
def test_the_vectors_lower_the_bound_and_never_raise_it(with_moves, mode):
    assert sum(h.move is not None for h in with_moves.heartbeats) > 0.8 * len(with_moves.heartbeats)
    noise = calibrate_extrapolation(with_moves) if mode == "filtering" else None
    without = crlb_for_sim(with_moves, mode=mode, noise=noise, moves=False).rms_m
    with_ = crlb_for_sim(with_moves, mode=mode, noise=noise, moves=True).rms_m
    assert np.all(with_ <= without * (1 + 1e-9))
    # the smoothing bound is the samples' own: a vector of 0.03 m per axis over 1.6 m halves what is left of it
    assert np.median(with_ / without) < (0.85 if mode == "smoothing" else 0.99)


def test_vectors_of_no_weight_give_the_bound_without_them(with_moves):
    noise = dataclasses.replace(SensorNoise(), move_floor_m=1e4)
    np.testing.assert_allclose(crlb_for_sim(with_moves, noise=noise, moves=True).rms_m,
                               crlb_for_sim(with_moves, noise=noise, moves=False).rms_m, rtol=1e-6)


def test_a_log_without_vectors_is_bounded_the_same_either_way():
    res = shoal.simulate(shoal.default_scenario().with_updates(duration_s=24.0, swarm={"n_robots": 6}), rng=2)
    assert all(h.move is None for h in res.heartbeats)
    np.testing.assert_array_equal(crlb_for_sim(res, moves=True).rms_m, crlb_for_sim(res, moves=False).rms_m)


def test_bad_vector_noise(with_moves):
    with pytest.raises(ValueError, match="move_floor_m"):
        SensorNoise(move_floor_m=-0.1)
    with pytest.raises(ValueError, match="the bound needs SensorNoise.move_floor_m > 0"):   # a vector without noise
        crlb_for_sim(with_moves, noise=SensorNoise(move_floor_m=0.0), cycles=[2])
