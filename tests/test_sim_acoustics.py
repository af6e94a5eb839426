"""Statistical tests of the simulator's acoustic ranging against its parameters.

Every tolerance is derived from the sampling distribution of the statistic it
bounds (``Z`` standard errors), so a real deviation of the model fails while
the randomness of one fixed-seed run essentially never does:

- mean of N samples with std sigma: SE = sigma / sqrt(N);
- sample std of N Gaussian samples: SE ~= sigma / sqrt(2 N);
- a rate p estimated from N Bernoulli trials: SE = sqrt(p (1 - p) / N).

Issue 2, "What must be shown": range residuals vs truth have the configured
std, outlier and loss rates match, the sound-speed bias equals the predicted
ratio.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.sim import default_scenario, detection_loss_probability, mackenzie_sound_speed, simulate, sound_speed

Z = 5.0  # standard errors allowed: a false alarm about once in 1.7 million runs
PERFECT_CLOCKS = {"offset_std_s": 0.0, "drift_std_ppm": 0.0}
EXACT_RATIO = 1e-9  # relative; double-precision arithmetic on ~100 m, ~0.1 s numbers


def _residual(res):
    """Measured range minus the true path scaled by assumed/true sound speed (m)."""
    rc = res.receptions
    a = res.scenario.acoustics.assumed_sound_speed_mps
    return rc["r"] - rc["path_m"] * a / rc["c_true"]


def _clock_error(res):
    """Per-robot clock error e_k(t) = stamp - true time, fitted exactly from the emissions.

    The clock model is offset + drift * t, so a line per robot reproduces it.
    Returns ``(offset_s, drift)`` arrays indexed by robot index.
    """
    em = res.emissions
    n = len(res.ids)
    off = np.zeros(n)
    drift = np.zeros(n)
    for k in range(n):
        m = em["robot"] == k
        t, e = em["t_true"][m], em["t_stamp"][m] - em["t_true"][m]
        drift[k], off[k] = np.polyfit(t, e, 1)
    return off, drift


# ---------------------------------------------------------------- range noise

@pytest.mark.parametrize("sigma", [0.1, 0.5])
def test_range_residuals_have_configured_std_and_zero_mean(sigma):
    sc = default_scenario().with_updates(acoustics={"range_noise_m": sigma}, clocks=PERFECT_CLOCKS,
                                         duration_s=600.0)
    res = simulate(sc, rng=11)
    rc = res.receptions
    resid = _residual(res)[~rc["outlier"]]
    n = resid.size
    assert n > 40_000
    assert abs(resid.mean()) < Z * sigma / np.sqrt(n)
    assert resid.std(ddof=1) == pytest.approx(sigma, rel=Z / np.sqrt(2 * n))
    assert resid.std(ddof=1) == pytest.approx(sigma, rel=0.03)  # "within a few percent", and tighter
    # Gaussian shape: the fraction within one sigma is 68.27 %
    p1 = 0.682689
    frac = np.mean(np.abs(resid) < sigma)
    assert abs(frac - p1) < Z * np.sqrt(p1 * (1 - p1) / n)


def test_noise_free_range_is_path_times_assumed_over_true_speed():
    sc = default_scenario().with_updates(acoustics={"range_noise_m": 0.0, "outlier_rate": 0.0},
                                         clocks=PERFECT_CLOCKS, duration_s=60.0)
    res = simulate(sc, rng=2)
    rc = res.receptions
    a = sc.acoustics.assumed_sound_speed_mps
    np.testing.assert_allclose(rc["r"] / rc["path_m"], a / rc["c_true"], rtol=EXACT_RATIO)
    # the bias is real: the true speed in the default water (13.5 C, 38 PSU) is ~1504 m/s, not 1500
    ratio = a / rc["c_true"]
    assert np.all(ratio < 1.0)
    assert 0.995 < ratio.mean() < 0.999


def test_true_sound_speed_is_mean_of_mackenzie_at_both_ends():
    ac = default_scenario().acoustics
    sc = default_scenario().with_updates(duration_s=40.0)
    res = simulate(sc, rng=4)
    rc = res.receptions
    z_tx = res.trajectory.positions_at(res.emissions["t_true"][rc["emission"]], rc["tx"])[:, 2]
    z_rx = res.trajectory.positions_at(rc["t_arrival"], rc["rx"])[:, 2]

    def mack(z):
        return mackenzie_sound_speed(np.maximum(ac.temperature_c + ac.temperature_gradient_c_per_m * z, 2.0),
                                     ac.salinity_psu, z)

    expected = 0.5 * (mack(z_tx) + mack(z_rx))
    # the receiver's depth changes by < 0.1 m/s * 0.1 s during a flight: < 1e-3 m/s of sound speed
    np.testing.assert_allclose(rc["c_true"], expected, atol=1e-3)


def test_constant_sound_speed_gives_ratio_1500_over_1530():
    sc = default_scenario().with_updates(
        acoustics={"sound_speed_model": "constant", "sound_speed_mps": 1530.0, "range_noise_m": 0.0,
                   "outlier_rate": 0.0},
        clocks=PERFECT_CLOCKS, duration_s=30.0)
    res = simulate(sc, rng=5)
    rc = res.receptions
    assert len(rc["r"]) > 1000
    np.testing.assert_array_equal(rc["c_true"], 1530.0)
    np.testing.assert_allclose(rc["r"] / rc["path_m"], 1500.0 / 1530.0, rtol=EXACT_RATIO)


def test_mackenzie_check_value():
    # Mackenzie (1981): 1550.744 m/s at 25 deg C, 35 PSU, 1000 m
    assert float(mackenzie_sound_speed(25.0, 35.0, 1000.0)) == pytest.approx(1550.744, abs=1e-3)


def test_teos10_agrees_with_mackenzie_in_the_default_water():
    pytest.importorskip("gsw")
    from shoal.sim.acoustics import teos10_sound_speed

    c_teos = float(teos10_sound_speed(13.5, 38.0, 30.0))
    c_mack = float(mackenzie_sound_speed(13.5, 38.0, 30.0))
    assert c_teos == pytest.approx(c_mack, abs=0.5)
    kw = dict(temperature_c=13.5, temperature_gradient_c_per_m=0.0, salinity_psu=38.0)
    assert float(sound_speed("teos10", 30.0, **kw)) == pytest.approx(c_teos, abs=1e-9)
    # and the simulator uses it when asked
    sc = default_scenario().with_updates(acoustics={"sound_speed_model": "teos10"}, duration_s=10.0)
    res = simulate(sc, rng=1)
    assert np.all(np.abs(res.receptions["c_true"] - c_mack) < 3.0)  # depths 5-60 m: within ~1 m/s


# ---------------------------------------------------------- motion during flight

def test_range_is_distance_from_sender_at_emission_to_receiver_at_arrival():
    # fast robots (2 m/s) make the receiver's motion during the ~20 ms flight visible
    sc = default_scenario().with_updates(
        acoustics={"range_noise_m": 0.0, "outlier_rate": 0.0}, clocks=PERFECT_CLOCKS,
        motion={"max_speed_mps": 2.0, "cruise_speed_mps": 2.0, "speed_spread": 0.0}, duration_s=60.0)
    res = simulate(sc, rng=6)
    rc, em, tr = res.receptions, res.emissions, res.trajectory
    a = sc.acoustics.assumed_sound_speed_mps
    te = em["t_true"][rc["emission"]]
    p_tx = tr.positions_at(te, rc["tx"])
    p_rx = tr.positions_at(rc["t_arrival"], rc["rx"])
    dynamic = np.linalg.norm(p_rx - p_tx, axis=1)
    # The arrival time solves t_a = t_e + |p_rx(t_a) - p_tx(t_e)| / c by fixed-point iteration;
    # each step gains a factor v/c ~ 1e-3, so after one the path is within v * (v/c) * tof (~1e-4 m
    # here, a thousandth of the default range noise); allow twice that bound.
    tof_max = (rc["t_arrival"] - te).max()
    atol_path = 2.0 * 2.0**2 * tof_max / 1500.0
    np.testing.assert_allclose((rc["t_arrival"] - te) * rc["c_true"], dynamic, rtol=0, atol=atol_path)
    np.testing.assert_allclose(rc["r"] * rc["c_true"] / a, dynamic, rtol=0, atol=atol_path)
    snapshot = np.linalg.norm(tr.positions_at(te, rc["rx"]) - p_tx, axis=1)
    diff = np.abs(dynamic - snapshot)
    # the receiver moves up to 2 m/s * 0.03 s = 6 cm during a flight: the snapshot is wrong by mm to cm,
    # ten to a hundred times more than the simulator's own approximation
    assert np.median(diff) > 10 * atol_path
    assert diff.max() < 2.0 * 0.2  # at most max speed * longest flight


# ---------------------------------------------------------------- clocks

def test_range_error_is_assumed_speed_times_clock_difference():
    sc = default_scenario().with_updates(
        acoustics={"range_noise_m": 0.0, "outlier_rate": 0.0},
        clocks={"offset_std_s": 1e-3, "drift_std_ppm": 10.0}, duration_s=120.0)
    res = simulate(sc, rng=7)
    rc = res.receptions
    a = sc.acoustics.assumed_sound_speed_mps
    off, drift = _clock_error(res)
    te = res.emissions["t_true"][rc["emission"]]
    e_rx = off[rc["rx"]] + drift[rc["rx"]] * rc["t_arrival"]
    e_tx = off[rc["tx"]] + drift[rc["tx"]] * te
    err = rc["r"] - rc["path_m"] * a / rc["c_true"]
    assert err.std() > 1.0  # 1 ms of offset is 1.5 m of range: a real effect
    np.testing.assert_allclose(err, a * (e_rx - e_tx), atol=1e-6)
    # the receiver's stamp is its own clock at the true arrival time
    np.testing.assert_allclose(rc["t_stamp"], rc["t_arrival"] + e_rx, atol=1e-9)


def test_clock_offsets_and_drifts_have_configured_spread():
    n = 200
    sc = default_scenario().with_updates(
        swarm={"n_robots": n, "formation": "grid", "spacing_m": 4.0},
        clocks={"offset_std_s": 2e-3, "drift_std_ppm": 5.0}, duration_s=12.0)
    res = simulate(sc, rng=8)
    off, drift = _clock_error(res)
    tol = Z / np.sqrt(2 * n)  # 25 %: only n robots, one draw each
    assert off.std(ddof=1) == pytest.approx(2e-3, rel=tol)
    assert drift.std(ddof=1) == pytest.approx(5e-6, rel=tol)
    assert abs(off.mean()) < Z * 2e-3 / np.sqrt(n)
    # a robot pair's range bias is c * (offset_rx - offset_tx): std sqrt(2) * c * offset_std
    rc = res.receptions
    a = sc.acoustics.assumed_sound_speed_mps
    pair = rc["rx"] * n + rc["tx"]
    err = _residual(res)
    ok = ~rc["outlier"]
    uniq, inv = np.unique(pair[ok], return_inverse=True)
    bias = np.bincount(inv, err[ok]) / np.bincount(inv)
    expected = a * (off[uniq // n] - off[uniq % n])
    # a pair heard a few times: mean noise ~0.1 m, drift over 12 s < 1e-3 m
    assert np.corrcoef(bias, expected)[0, 1] > 0.99
    # pairs share robots, so compare with this draw's offsets (their spread was checked above)
    assert bias.std() == pytest.approx(np.sqrt(2) * a * off.std(), rel=0.05)


# ---------------------------------------------------------- multipath outliers

def test_outlier_rate_matches_and_outliers_are_late():
    rate, extra = 0.05, 3.0
    sc = default_scenario().with_updates(
        acoustics={"range_noise_m": 0.0, "outlier_rate": rate, "outlier_extra_m": extra},
        clocks=PERFECT_CLOCKS, duration_s=600.0)
    res = simulate(sc, rng=9)
    rc = res.receptions
    n = len(rc["r"])
    k = int(rc["outlier"].sum())
    assert k == res.stats["n_outliers"]
    assert abs(k / n - rate) < Z * np.sqrt(rate * (1 - rate) / n)
    resid = _residual(res)
    # without noise a direct arrival is exact and a late one is always long
    np.testing.assert_allclose(resid[~rc["outlier"]], 0.0, atol=1e-9)
    late = resid[rc["outlier"]]
    assert np.all(late > 0)
    # the extra path is exponential with mean outlier_extra_m: mean and std both = extra
    assert late.mean() == pytest.approx(extra, abs=Z * extra / np.sqrt(k))
    assert late.std(ddof=1) == pytest.approx(extra, rel=0.12)
    # exponential shape: P(extra > x) = exp(-x / mean) at x = mean / 2, mean, 2 mean
    for x in (0.5 * extra, extra, 2.0 * extra):
        q = np.exp(-x / extra)
        assert abs(np.mean(late > x) - q) < Z * np.sqrt(q * (1 - q) / k), x


def test_outlier_bias_with_noise():
    sc = default_scenario().with_updates(acoustics={"range_noise_m": 0.1, "outlier_rate": 0.1,
                                                    "outlier_extra_m": 5.0},
                                         clocks=PERFECT_CLOCKS, duration_s=300.0)
    res = simulate(sc, rng=10)
    rc = res.receptions
    late = _residual(res)[rc["outlier"]]
    k = late.size
    assert k > 2000
    assert late.mean() == pytest.approx(5.0, abs=Z * np.sqrt(25.0 + 0.01) / np.sqrt(k))
    assert np.median(late) > 0


# ---------------------------------------------------------------- packet loss

def _all_pings(res):
    """Every (emission, receiver) pair, with its path length, rebuilt from the true trajectory.

    Independent of what the simulator keeps: the sender's position at emission,
    the receiver's at emission + flight time (two fixed-point iterations at
    1500 m/s; the true speed differs by < 0.5 %, i.e. < 1 mm of path).
    Returns ``emission, rx, path_m, heard`` arrays.
    """
    em, tr, rc = res.emissions, res.trajectory, res.receptions
    n = len(res.ids)
    e = np.repeat(np.arange(len(em["robot"])), n)
    rx = np.tile(np.arange(n), len(em["robot"]))
    ok = rx != em["robot"][e]
    e, rx = e[ok], rx[ok]
    te = em["t_true"][e]
    ps = tr.positions_at(te, em["robot"][e])
    ta = te
    for _ in range(3):
        path = np.linalg.norm(tr.positions_at(ta, rx) - ps, axis=1)
        ta = te + path / 1500.0
    heard = np.zeros(len(e), bool)
    key = e * n + rx
    got = rc["emission"] * n + rc["rx"]
    heard[np.isin(key, got)] = True
    return e, rx, path, heard


def test_packet_loss_per_range_bin_matches_model():
    ac = {"max_range_m": 40.0, "loss_base": 0.05, "loss_exponent": 2.0}
    sc = default_scenario().with_updates(acoustics=ac, duration_s=240.0)
    res = simulate(sc, rng=12)
    e, rx, path, heard = _all_pings(res)
    inr = path < ac["max_range_m"] - 0.01  # away from the boundary, where a mm decides
    assert not np.any(heard[path >= ac["max_range_m"] + 0.01])
    p = detection_loss_probability(path, base=ac["loss_base"], exponent=ac["loss_exponent"],
                                   max_range_m=ac["max_range_m"])
    edges = np.arange(0.0, 41.0, 5.0)
    checked = 0
    for lo, hi in zip(edges[:-1], edges[1:]):
        b = inr & (path >= lo) & (path < hi)
        if b.sum() < 500:
            continue
        lost = 1.0 - heard[b].mean()
        pred = p[b].mean()
        se = np.sqrt(np.sum(p[b] * (1 - p[b]))) / b.sum()
        assert abs(lost - pred) < Z * se, (lo, hi, lost, pred)
        checked += 1
    assert checked >= 5
    # loss really grows with range: far bins lose several times more than near ones
    near = 1 - heard[inr & (path < 10)].mean()
    far = 1 - heard[inr & (path > 30)].mean()
    assert far > 3 * near
    # the aggregate counts agree with the reconstruction
    st = res.stats
    assert st["n_pings_in_range"] == pytest.approx(int((path < ac["max_range_m"]).sum()), abs=5)
    agg = st["n_lost"] / st["n_pings_in_range"]
    pm = p[inr]
    assert abs(agg - pm.mean()) < Z * np.sqrt(np.sum(pm * (1 - pm))) / pm.size


def test_loss_probabilities_recorded_by_the_simulator_follow_the_formula():
    ac = {"max_range_m": 40.0, "loss_base": 0.05, "loss_exponent": 2.0}
    res = simulate(default_scenario().with_updates(acoustics=ac, duration_s=60.0), rng=13)
    rc = res.receptions
    np.testing.assert_allclose(rc["p_loss"], 0.05 + 0.95 * (rc["path_m"] / 40.0) ** 2, rtol=1e-12)
    pings = getattr(res, "pings", None)
    if not pings:
        pytest.skip("SimResult does not expose the lost pings")
    assert len(pings["heard"]) == res.stats["n_pings_in_range"]
    assert int((~pings["heard"]).sum()) == res.stats["n_lost"]
    np.testing.assert_allclose(pings["p_loss"], 0.05 + 0.95 * (pings["path_m"] / 40.0) ** 2, rtol=1e-12)


def test_nothing_heard_beyond_max_range():
    sc = default_scenario().with_updates(acoustics={"max_range_m": 20.0}, duration_s=120.0)
    res = simulate(sc, rng=14)
    rc = res.receptions
    assert rc["path_m"].max() < 20.0
    e, rx, path, heard = _all_pings(res)
    assert (path > 20.5).sum() > 1000  # there were robots out of range
    assert not np.any(heard[path > 20.01])


def test_loss_burst_raises_loss_in_its_window():
    burst = {"start_s": 60.0, "end_s": 120.0, "loss": 0.8}
    sc = default_scenario().with_updates(faults={"loss_bursts": [burst]}, duration_s=180.0)
    res = simulate(sc, rng=15)
    ac = sc.acoustics
    e, rx, path, heard = _all_pings(res)
    te = res.emissions["t_true"][e]
    inr = path < ac.max_range_m
    inb = inr & (te >= 60.0) & (te < 120.0)
    out = inr & ~((te >= 60.0) & (te < 120.0))
    p = detection_loss_probability(path, base=ac.loss_base, exponent=ac.loss_exponent,
                                   max_range_m=ac.max_range_m)
    n_b = inb.sum()
    lost_b = 1 - heard[inb].mean()
    pred_b = np.maximum(p[inb], 0.8).mean()
    assert abs(lost_b - pred_b) < Z * np.sqrt(0.8 * 0.2 / n_b)
    lost_o = 1 - heard[out].mean()
    po = p[out]
    assert abs(lost_o - po.mean()) < Z * np.sqrt(np.sum(po * (1 - po))) / po.size
    assert lost_o < 0.1


def test_large_swarm_pair_culling_misses_no_ping_in_range():
    # above 200 robots the simulator culls pairs with a KD-tree at mid-cycle positions;
    # every ping within max_range must still be attempted
    sc = default_scenario().with_updates(
        swarm={"n_robots": 250, "formation": "grid", "spacing_m": 4.0},
        motion={"max_speed_mps": 2.0, "cruise_speed_mps": 2.0},
        acoustics={"max_range_m": 20.0}, duration_s=12.0)
    res = simulate(sc, rng=16)
    e, rx, path, heard = _all_pings(res)
    assert res.stats["n_pings_in_range"] == pytest.approx(int((path < 20.0).sum()), abs=5)
    assert not np.any(heard[path >= 20.01])
