"""Sound speed (issue 5): the global range scale, recovered where observable, refused where not."""

from dataclasses import replace

import numpy as np
import pytest

from shoal.sim import default_scenario, simulate
from shoal.solve import SensorNoise, solve
from shoal.solve._synthetic import exact_log
from shoal.solve.sound_speed import correct_sound_speed, estimate_range_scale, rescale_ranges

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [6.0, -10.0]])
Z = np.array([10.0, 22.0, 6.0, 30.0, 15.0])            # depths differ by up to 24 m
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.2, 0.2]])
NEAR_EXACT = SensorNoise(sigma_range_m=0.01, sigma_depth_m=0.01, speed_frac=0.001, sigma_heading_deg=0.05,
                         odo_frac=0.0, odo_floor_m=0.005, range_scale_frac=0.02, sigma_common_heading_deg=0.05)


@pytest.fixture(scope="module")
def exact_short():
    """An exact log whose ranges are all 1 % short (the water carries sound 1 % faster than assumed)."""
    hbs, truth = exact_log(P0, V, Z, n_cycles=6)
    short = rescale_ranges(hbs, 1 / 1.01)
    return hbs, truth, short, solve(short, method="speed", noise=NEAR_EXACT)


def test_exact_ranges_one_percent_short_give_back_exactly_one_percent(exact_short):
    hbs, _, short, sol = exact_short
    est = estimate_range_scale(sol, short, noise=replace(NEAR_EXACT, range_scale_frac=0.0))
    assert est.status == "estimated" and est.n_windows >= 1
    assert est.scale == pytest.approx(1.01, abs=1e-4)
    assert est.sound_speed_mps == pytest.approx(1515.0, abs=0.15)
    assert 0 < est.std < 1e-3
    # and the unscaled log gives 1
    sol = solve(hbs, method="speed", noise=NEAR_EXACT)
    assert estimate_range_scale(sol, hbs).scale == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("true_over_assumed", [1.0, 1.01])
def test_a_simulated_sound_speed_error_is_recovered(true_over_assumed):
    # the simulated water carries sound at 1500 or 1515 m/s; the robots assume 1500 m/s
    sc = default_scenario().with_updates(
        swarm={"n_robots": 12}, duration_s=80.0,
        acoustics={"sound_speed_model": "constant", "sound_speed_mps": 1500.0 * true_over_assumed,
                   "assumed_sound_speed_mps": 1500.0})
    res = simulate(sc, rng=3)
    rc = res.receptions
    assert np.median(rc["path_m"] / rc["r"]) == pytest.approx(true_over_assumed, abs=2e-3)  # what the log holds
    sol = solve(res.heartbeats, method="speed")
    est = estimate_range_scale(sol, res.heartbeats)
    assert est.status == "estimated", est.message
    assert abs(est.scale - true_over_assumed) <= 3 * est.std     # within its uncertainty ...
    assert abs(est.scale - true_over_assumed) <= 0.003           # ... and within 0.3 %
    assert est.std < 0.003


def test_method_2_and_undetermined_logs_say_unobservable_never_a_number(exact_short):
    _, _, hbs, sol = exact_short
    est = estimate_range_scale(replace(sol, method="heading"), hbs)
    assert est.status == "unobservable" and np.isnan(est.scale) and np.isnan(est.std)
    assert "no speed log" in est.message
    est = estimate_range_scale(replace(sol, method="auto", options={**sol.options, "picked": "heading"}), hbs)
    assert est.status == "unobservable"
    # nothing committed (e.g. a uniform translation, which never commits): nothing to estimate from
    sol = replace(sol, cycles=tuple(replace(c, status="ambiguous") for c in sol.cycles))
    est = estimate_range_scale(sol, hbs)
    assert est.status == "unobservable" and np.isnan(est.scale) and "consecutive committed" in est.message
    with pytest.raises(ValueError, match="bounds"):
        estimate_range_scale(sol, hbs, bounds=(1.01, 1.1))
    with pytest.raises(ValueError, match="scale"):
        rescale_ranges(hbs, 0.0)


def test_correct_sound_speed_re_solves_on_corrected_ranges(exact_short):
    hbs, truth, short, first = exact_short
    sol, est, fixed = correct_sound_speed(short, noise=NEAR_EXACT, solution=first)
    assert est.status == "estimated" and est.scale == pytest.approx(1.01, abs=1e-4)
    assert fixed[5].ranges[0].r == pytest.approx(hbs[5].ranges[0].r, rel=1e-4)
    last = sol.cycles[-1]
    assert last.status == "unique"
    rel = truth(last.t) - truth(last.t)[0]
    assert np.sqrt(np.mean(np.sum((last.positions - rel) ** 2, axis=1))) < 0.01
