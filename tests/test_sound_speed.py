"""Sound speed (issue 5): the global range scale, recovered where observable, refused where not."""

from dataclasses import replace

import numpy as np
import pytest

from shoal.sim import default_scenario, simulate
from shoal.solve import SensorNoise, exact_log, solve
from shoal.solve.sound_speed import correct_sound_speed, estimate_range_scale, rescale_ranges

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [6.0, -10.0]])
Z = np.array([10.0, 22.0, 6.0, 30.0, 15.0])            # depths differ by up to 24 m
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.2, 0.2]])
NEAR_EXACT = SensorNoise(range_noise_m=0.01, depth_noise_m=0.01, speed_noise_frac=0.001, compass_noise_deg=0.05,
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


def _scale_of(pos, rel):
    """Best similarity scale of ``pos`` onto ``rel`` (both relative to the origin)."""
    P, T = pos - pos.mean(axis=0), rel - rel.mean(axis=0)
    return float(np.linalg.svd(P.T @ T, compute_uv=False).sum() / np.sum(P * P))


def test_online_scale_converges_causally_and_shrinks_the_scale_error(exact_short):
    hbs, truth, short, _ = exact_short
    off = solve(short, method="speed", noise=NEAR_EXACT, online_scale=False)
    on = solve(short, method="speed", noise=NEAR_EXACT, online_scale=True)
    assert all(c.range_scale == () for c in off.cycles)          # off: no field
    rs = [c.range_scale for c in on.cycles]
    assert all(len(r) == 3 for r in rs)
    k, std, applied = rs[-1]
    assert 0 < std < 1e-3 and abs(k - 1.01) <= 2 * std and abs(k - 1.01) < 3e-4
    assert applied == pytest.approx(1.01, abs=3e-4)
    # causal: a cycle's ranges are scaled by an estimate of the cycles before it (or 1 before any)
    assert rs[0][2] == 1.0
    assert all(r[2] in (p[2], p[0]) for p, r in zip(rs, rs[1:]))
    first = next(i for i, r in enumerate(rs) if r[2] != 1.0)
    assert rs[first][2] == rs[first - 1][0]
    # truncating the log after the first applied cycle gives the same estimate there
    cut = [hb for hb in short if hb.t <= on.cycles[first].t + on.period_s]   # the first heartbeats after it too
    part = solve(cut, method="speed", noise=NEAR_EXACT, online_scale=True)
    assert part.cycles[first].range_scale == pytest.approx(rs[first])
    # the positions' scale error falls: 1 % short ranges shrink the off solution ~1 %
    last_off, last_on = off.cycles[-1], on.cycles[-1]
    assert last_off.status == last_on.status == "unique"
    rel = truth(last_on.t) - truth(last_on.t)[0]
    err_off = abs(_scale_of(last_off.positions, rel) - 1.0)
    err_on = abs(_scale_of(last_on.positions, rel) - 1.0)
    assert err_off > 5e-3 and err_on < 0.2 * err_off, (err_off, err_on)
