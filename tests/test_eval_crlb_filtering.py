"""The filtering Cramer-Rao bound: the live estimate's bound at each cycle's end (shoal.eval.crlb)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from shoal import SensorNoise
from shoal.eval.crlb import (BoundUnknowns, calibrate_extrapolation, crlb_for_sim, crlb_sensors,
                             extrapolation_errors_m, extrapolation_residual_sigma_m)

#: The sensors' defaults with the motion past each last sample known (the genie of the strict bound).
GENIE = SensorNoise(extrapolation_sigma_m=0.0)

#: Two routes to one bound agree to this relative tolerance (rounding only).
RTOL_ROUTES = 1e-8
#: Covariances (m^2) within this of each other count as equal.
ATOL_COV_M2 = 1e-10


@pytest.fixture(scope="module")
def lossy_sim():
    """A small swarm logged by one robot over a lossy channel: some pings heard whose heartbeat is not logged."""
    from shoal.sim import default_scenario, simulate

    sc = default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=24.0, output={"log_receiver": 1},
                                         acoustics={"loss_base": 0.3})
    res = simulate(sc, rng=4)
    logged = np.zeros(len(res.emissions["robot"]), bool)
    logged[res.logged] = True
    rc = res.receptions
    assert (rc["reported"] & ~logged[rc["emission"]]).sum() > 0  # the case the cumulative route re-linearises
    return res


@pytest.fixture(scope="module")
def small_sim():
    from shoal.sim import default_scenario, simulate

    return simulate(default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=28.0), rng=2)


@pytest.mark.parametrize("mode", ["smoothing", "filtering"])
@pytest.mark.parametrize("noise, unknowns", [
    (SensorNoise(extrapolation_sigma_m=0.2), BoundUnknowns()),
    (GENIE, BoundUnknowns(compass_bias_std_deg=0.5, range_scale_sigma=0.05)),
    (SensorNoise(extrapolation_sigma_m=0.2, extrapolation_exponent=2.0),
     BoundUnknowns(speed="free", speed_change_sigma_mps=0.05, process_sigma_m=0.1))])
def test_information_summed_cycle_by_cycle_equals_each_cycle_bounded_alone(lossy_sim, mode, noise, unknowns):
    """Equivalence of two routes: the cumulative information (window=0) and crlb_sensors on each cycle's data."""
    kw = dict(noise=noise, unknowns=unknowns, mode=mode, model_error=True, sound_speed_error=True)
    inc = crlb_for_sim(lossy_sim, **kw)
    alone = crlb_for_sim(lossy_sim, window=10 ** 6, **kw)  # a window longer than the log: all the data so far
    fin = np.isfinite(alone.per_robot_m)
    np.testing.assert_array_equal(np.isfinite(inc.per_robot_m), fin)
    np.testing.assert_allclose(inc.per_robot_m[fin], alone.per_robot_m[fin], rtol=RTOL_ROUTES)
    np.testing.assert_allclose(inc.model_rms_m, alone.model_rms_m, rtol=1e-6)
    np.testing.assert_allclose(inc.gap_s, alone.gap_s)
    # a subset of cycles, out of order, at other query times
    kw.update(cycles=[4, 1], query_t_s=[float(inc.t_s[4]) - 0.5, float(inc.t_s[1]) - 1.5])
    a, b = crlb_for_sim(lossy_sim, **kw), crlb_for_sim(lossy_sim, window=10 ** 6, **kw)
    np.testing.assert_array_equal(a.cycle, [4, 1])
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=RTOL_ROUTES, atol=ATOL_COV_M2)


def test_filtering_bound_is_at_least_the_smoothing_bound(small_sim):
    """Less data and the motion since the last heartbeat unknown: never a smaller bound, robot by robot."""
    nz = calibrate_extrapolation(small_sim)
    smooth = crlb_for_sim(small_sim)
    for noise in (nz, GENIE):  # with the extrapolation and the strict part alone
        filt = crlb_for_sim(small_sim, mode="filtering", noise=noise)
        assert filt.mode == "filtering" and filt.lookahead_cycles == 0
        d = filt.covariance - smooth.covariance
        fin = np.isfinite(filt.per_robot_m) & np.isfinite(smooth.per_robot_m)
        eig = np.linalg.eigvalsh(d[fin])
        assert eig.min() > -1e-9  # PSD per robot
        assert np.all(filt.rms_m >= smooth.rms_m - 1e-12)
    assert np.all(filt.rms_m[:-1] > smooth.rms_m[:-1])  # one cycle less of data is a real loss
    with_ext = crlb_for_sim(small_sim, mode="filtering", noise=nz)
    assert np.all(with_ext.rms_m > filt.rms_m)  # every cycle has robots heard before its end
    np.testing.assert_allclose(with_ext.strict_rms_m, filt.rms_m, rtol=1e-9)


def test_filtering_equals_smoothing_at_the_last_cycle(small_sim):
    """At the log's last cycle both bounds have the same data; with one noise model they are one bound."""
    nz = calibrate_extrapolation(small_sim)
    filt = crlb_for_sim(small_sim, mode="filtering", noise=nz)
    smooth = crlb_for_sim(small_sim, noise=nz)
    np.testing.assert_allclose(filt.covariance[-1], smooth.covariance[-1], atol=ATOL_COV_M2)
    assert not np.allclose(filt.covariance[-2], smooth.covariance[-2], atol=1e-4)


def _three_robots(query_t, tau_last=0.0):
    """A static origin sampled at every query time, robot 2 moving straight, robot 1 sampled once (at ``tau_last``)."""
    p0 = np.array([0.0, 0.0])
    u2 = np.array([math.cos(math.radians(80.0)), math.sin(math.radians(80.0))])
    p2 = lambda t: np.array([10.0, 0.0]) + 0.8 * t * u2  # noqa: E731
    p1 = np.array([5.0, 8.0])
    t_o = np.unique(np.r_[-8.0, -4.0, 0.0, np.asarray(query_t, float)])  # the origin: no gap at a query
    t2 = np.array([-8.0, -4.0, 0.0])
    rob = np.r_[np.zeros(len(t_o), int), np.full(3, 2), 1]
    ts = np.r_[t_o, t2, tau_last]
    hd = np.r_[np.zeros(len(t_o)), np.full(3, 80.0), 30.0]
    sp = np.r_[np.zeros(len(t_o)), np.full(3, 0.8), 1.0]
    rx, tx, trx, ttx, sep = [], [], [], [], []
    for t in t2:  # origin-robot 2 ranges over robot 2's track fix the rotation
        rx.append(2), tx.append(0), trx.append(t), ttx.append(t), sep.append(np.r_[p2(t) - p0, 0.0])
    for j, pj in ((0, p0), (2, p2(0.0))):  # robot 1 placed at its only sample
        rx.append(1), tx.append(j), trx.append(0.0), ttx.append(0.0), sep.append(np.r_[p1 - pj, 0.0])
    return rob, ts, hd, sp, np.array(rx), np.array(tx), np.array(trx), np.array(ttx), np.array(sep)


@pytest.mark.parametrize("speed", ["log", "known"])
def test_one_robot_dead_reckoned_forward_grows_as_the_model_says(speed):
    """Robot 1 heard once (t=0), bounded at t=tau: its covariance grows by exactly the held dead
    reckoning's sample noise plus the extrapolation model, by hand:

    ``(tau v sigma_psi)^2 w w^T + tau^2 var(v) u u^T + sigma^2 (tau / h)^(2 gamma) I``,
    ``var(v) = 1 / (1 / (f v)^2 + 2 / v^2)`` (the speed log's information), ``u`` the heading, ``w`` its normal.
    Its position at t=0 is uncorrelated with its heading and speed (the ranges at its first sample do
    not depend on them), and the origin is sampled at every query time.
    """
    taus = np.array([0.0, 1.0, 2.5, 4.0, 6.0])
    noise = SensorNoise(compass_noise_deg=2.0, speed_noise_frac=0.03, range_noise_m=0.1,
                        extrapolation_sigma_m=0.2, extrapolation_horizon_s=4.0, extrapolation_exponent=1.5,
                        extrapolation_correlation=0.0)
    args = _three_robots(taus)
    b = crlb_sensors(*args, taus, n_robots=3, origin=0, noise=noise, unknowns=BoundUnknowns(speed=speed))
    c1 = b.covariance[:, 2:4, 2:4]
    assert np.all(np.isfinite(b.per_robot_m))
    v, psi = 1.0, math.radians(30.0)
    u = np.array([math.cos(psi), math.sin(psi)])
    w = np.array([-u[1], u[0]])
    var_v = 0.0 if speed == "known" else 1.0 / (1.0 / (0.03 * v) ** 2 + 2.0 / v ** 2)
    for q, tau in enumerate(taus):
        grow = ((tau * v * math.radians(2.0)) ** 2 * np.outer(w, w) + tau ** 2 * var_v * np.outer(u, u)
                + 0.2 ** 2 * (tau / 4.0) ** 3 * np.eye(2))
        np.testing.assert_allclose(c1[q] - c1[0], grow, atol=1e-6)  # the origin's speed (0 m/s) known to 3e-5 m/s
    # the genie (no extrapolation model) grows by the sample noise alone
    strict = crlb_sensors(*args, taus, n_robots=3, origin=0,
                          noise=SensorNoise(compass_noise_deg=2.0, range_noise_m=0.1, extrapolation_sigma_m=0.0),
                          unknowns=BoundUnknowns(speed=speed))
    np.testing.assert_allclose(c1 - strict.covariance[:, 2:4, 2:4],
                               0.2 ** 2 * (taus[:, None, None] / 4.0) ** 3 * np.eye(2), atol=1e-12)


def test_no_extrapolation_when_every_robot_was_heard_at_the_query_time():
    """A query at every robot's last sample: the extrapolation model adds nothing."""
    taus = np.array([0.0])
    args = _three_robots(taus)
    base = SensorNoise(compass_noise_deg=2.0, range_noise_m=0.1, extrapolation_sigma_m=0.0)
    a = crlb_sensors(*args, taus, n_robots=3, origin=0, noise=base)
    b = crlb_sensors(*args, taus, n_robots=3, origin=0, noise=SensorNoise(
        compass_noise_deg=2.0, range_noise_m=0.1, extrapolation_sigma_m=0.5))
    np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-14)


def test_origin_gap_moves_every_robot():
    """The origin's own motion since its last sample enters every relative position (e_i - e_origin)."""
    taus = np.array([2.0])
    rob, ts, hd, sp, *rng = _three_robots(np.zeros(0))
    nz = SensorNoise(extrapolation_sigma_m=0.2, extrapolation_correlation=0.0)
    known = BoundUnknowns(speed="known")
    b = crlb_sensors(rob, ts, hd, sp, *rng, taus, n_robots=3, origin=0, noise=nz, unknowns=known)
    g = crlb_sensors(rob, ts, hd, sp, *rng, taus, n_robots=3, origin=0, noise=GENIE, unknowns=known)
    var = nz.extrapolation_variance_m2(2.0)  # every robot, the origin included, last sampled at t=0
    d = b.covariance[0] - g.covariance[0]
    np.testing.assert_allclose(d[2:4, 2:4], 2 * var * np.eye(2), atol=1e-12)  # robot 1: e_1 - e_0
    np.testing.assert_allclose(d[2:4, 4:6], var * np.eye(2), atol=1e-12)  # robots 1 and 2 share -e_0
    np.testing.assert_allclose(d[0:2], 0.0, atol=1e-12)


def test_correlated_extrapolation_by_hand():
    """Correlation rho between robots: cov(e_i - e_o, e_j - e_o) = rho s_i s_j - rho s_i s_o - rho s_j s_o + s_o^2."""
    nz = SensorNoise(extrapolation_sigma_m=0.3, extrapolation_horizon_s=4.0, extrapolation_exponent=1.0,
                     extrapolation_correlation=0.4)
    gaps = np.array([4.0, 2.0, 1.0])  # stds 0.3, 0.15, 0.075 m
    s = np.array([0.3, 0.15, 0.075])
    A = nz.extrapolation_covariance_m2(gaps)
    np.testing.assert_allclose(np.diag(A), s ** 2)
    np.testing.assert_allclose(A[1, 2], 0.4 * 0.15 * 0.075)
    R = nz.extrapolation_covariance_m2(gaps, origin=0)
    np.testing.assert_allclose(R[1, 1], 0.15 ** 2 + 0.3 ** 2 - 2 * 0.4 * 0.15 * 0.3)
    np.testing.assert_allclose(R[1, 2], 0.4 * 0.15 * 0.075 - 0.4 * 0.15 * 0.3 - 0.4 * 0.075 * 0.3 + 0.09)
    np.testing.assert_allclose(R[0], 0.0)
    assert np.linalg.eigvalsh(R[1:, 1:]).min() > 0


def test_calibrated_extrapolation_follows_the_measured_residual(small_sim):
    nz = calibrate_extrapolation(small_sim)
    T = nz.extrapolation_horizon_s
    gaps = T * np.array([0.25, 0.5, 0.75, 1.0])
    meas = extrapolation_residual_sigma_m(small_sim, gaps)
    assert np.all(np.diff(meas) > 0)
    model = np.sqrt(nz.extrapolation_variance_m2(gaps))
    np.testing.assert_allclose(model, meas, rtol=0.25)
    assert 1.0 < nz.extrapolation_exponent < 3.0
    assert 0.0 <= nz.extrapolation_correlation < 1.0
    # the default noise of a filtering bound is this calibration
    assert crlb_for_sim(small_sim, mode="filtering", cycles=[3]).noise == nz


def test_extrapolation_errors_vanish_at_the_heartbeat_and_grow_after_it(small_sim):
    from shoal.solve.epochs import build_epochs

    ep = build_epochs(small_sim.heartbeats)
    em = small_sim.emissions
    j = int(np.flatnonzero(em["robot"] == 2)[3])  # robot 2's 4th heartbeat
    t0 = float(em["t_true"][j])
    err, gap = extrapolation_errors_m(small_sim, [t0 + 1e-4, t0 + 0.5 * ep.period_s])
    np.testing.assert_allclose(gap[:, 2], [1e-4, 0.5 * ep.period_s], atol=1e-9)
    assert np.abs(err[0, 2]).max() < 1e-3  # 0.1 ms past its sample: nothing to miss yet
    assert np.linalg.norm(err[1, 2]) > 10 * np.linalg.norm(err[0, 2])


@pytest.mark.parametrize("kwargs, match", [
    (dict(mode="live"), "mode must be"),
    (dict(mode="filtering", lookahead_cycles=1), "no look-ahead"),
])
def test_bad_arguments(small_sim, kwargs, match):
    with pytest.raises(ValueError, match=match):
        crlb_for_sim(small_sim, **kwargs)


@pytest.mark.parametrize("kwargs", [dict(extrapolation_sigma_m=-0.1), dict(extrapolation_horizon_s=0.0),
                                    dict(extrapolation_exponent=float("nan")), dict(extrapolation_correlation=1.0)])
def test_bad_extrapolation_noise(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        SensorNoise(**kwargs)


def test_bound_live_benchmark_runs(tmp_path, capsys):
    """benchmarks/bound_live.py on a small swarm: the table, and the JSON with its command, machine and date."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bound_live.py"
    spec = importlib.util.spec_from_file_location("bound_live", path)
    mod = importlib.util.module_from_spec(spec)
    env = dict(os.environ)
    try:   # the script sets thread counts in os.environ for its own processes: not for this test process
        spec.loader.exec_module(mod)
    finally:
        os.environ.clear()
        os.environ.update(env)
    out = tmp_path / "live.json"
    mod.main(["--seeds", "1", "--robots", "10", "--cycles", "6", "--json", str(out)])
    d = json.loads(out.read_text())
    assert {"command", "machine", "date"} <= set(d["meta"])
    live = d["summary"]["live"]
    assert live["rows"] > 0 and live["filtering_bound_m"] > live["strict_bound_m"] > 0
    assert d["summary"]["window"]["smoothing_bound_m"] > 0
    assert "filt" in capsys.readouterr().out
