"""The Cramer-Rao bound when pairs are ranged at their own rate (``ranging.mode = "pairs"``, shoal.eval.crlb).

A two-way ranging has no heartbeat emission: it measures the distance between
both ends at its own time, many times per pair and heartbeat, and is carried
by the initiator's next heartbeat.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.eval.crlb import calibrate_extrapolation, crlb_for_sim, crlb_sensors

#: Output period (s) the radio's 1 Hz log is solved and bounded at (``docs/concepts.md``).
PERIOD_S = 4.0
#: Two routes to one bound agree to this relative tolerance (rounding only).
RTOL_ROUTES = 1e-8
#: The bound may exceed the achieved RMSE by this factor and still count as "near" it.
NEAR_FACTOR = 1.1


def _radio(rate_hz: float = 10.0, seed: int = 1):
    from shoal.sim import preset_scenario, simulate

    sc = preset_scenario("radio").with_updates(duration_s=16.0, ranging={"pair_rate_hz": rate_hz})
    return simulate(sc, rng=seed)


@pytest.fixture(scope="module")
def radio():
    res = _radio()
    assert res.scenario.ranging.mode == "pairs"
    assert np.all(res.receptions["emission"] < 0)  # no range comes from a heartbeat ping
    return res


def _direct(res, last_cycle: int, tq: float, noise):
    """crlb_sensors on the heartbeats of cycles <= last_cycle and the ranges they carry, each at its own time."""
    from shoal.solve.epochs import build_epochs

    em, rc, tr = res.emissions, res.receptions, res.trajectory
    logged = np.asarray(res.logged)
    cyc = build_epochs(res.heartbeats, period_s=PERIOD_S).hb_cycle
    hb_of_em = np.full(len(em["robot"]), -1)
    hb_of_em[logged] = np.arange(len(logged))
    keep = cyc <= last_cycle
    s_rob, s_t = em["robot"][logged][keep], em["t_true"][logged][keep]
    s_h, s_v = tr.heading_speed_at(s_t, s_rob)
    carrier = hb_of_em[np.maximum(rc["carried_by"], 0)]
    use = rc["reported"] & (carrier >= 0)
    use[use] = cyc[carrier[use]] <= last_cycle
    rx, tx, t = rc["rx"][use], rc["tx"][use], rc["t_arrival"][use]
    sep = tr.positions_at(t, rx) - tr.positions_at(t, tx)  # both ends at the ranging time
    n = len(res.ids)
    truth_q = tr.positions_at(np.full(n, tq), np.arange(n))[None]
    return crlb_sensors(s_rob, s_t, s_h, s_v, rx, tx, t, t, sep, [tq], truth_q, n_robots=n, origin=0, noise=noise)


@pytest.mark.parametrize("mode", ["smoothing", "filtering"])
def test_two_way_ranges_enter_at_their_own_time(radio, mode):
    """crlb_for_sim's cycle-by-cycle route equals crlb_sensors with every ranging at its own time at both ends."""
    from shoal.solve.epochs import build_epochs

    ep = build_epochs(radio.heartbeats, period_s=PERIOD_S)
    k = 2
    la = 1 if mode == "smoothing" else 0
    noise = calibrate_extrapolation(radio) if mode == "filtering" else None
    b = crlb_for_sim(radio, mode=mode, noise=noise, cycles=[k], period_s=PERIOD_S)
    tq = float(ep.boundaries[k + 1])
    d = _direct(radio, k + la, tq, b.noise)
    assert b.t_s[0] == pytest.approx(tq)
    np.testing.assert_allclose(b.per_robot_m[0], d.per_robot_m[0], rtol=RTOL_ROUTES)


def test_pairs_bound_is_finite_positive_and_below_the_window_rmse(radio):
    """Both bounds exist at every cycle, and the smoothing one is below shoal's window RMSE on its rows."""
    from shoal.eval import row_errors
    from shoal.solve import SensorNoise, solve

    sol = solve(radio.heartbeats, method="speed", estimate="window", live=False, period_s=PERIOD_S,
                noise=SensorNoise(range_noise_m=radio.scenario.acoustics.range_noise_m))
    ks, tqs = [c.cycle for c in sol.cycles], [c.t for c in sol.cycles]
    smooth = crlb_for_sim(radio, cycles=ks, query_t_s=tqs, period_s=PERIOD_S)
    filt = crlb_for_sim(radio, mode="filtering", cycles=ks, query_t_s=tqs, period_s=PERIOD_S)
    for b in (smooth, filt):
        others = b.per_robot_m[:, 1:]
        assert np.all(np.isfinite(b.rms_m)) and np.all(b.rms_m > 0)
        assert np.all(np.isfinite(others)) and np.all(others > 0)
    assert np.all(filt.rms_m > smooth.rms_m)  # no look-ahead, and the motion since the last heartbeat unknown
    rows = row_errors(sol, radio)
    assert len(rows) > 0
    q = {int(k): i for i, k in enumerate(smooth.cycle)}
    bound = np.sqrt(np.mean([smooth.per_robot_m[q[int(k)], i] ** 2 for k, i in zip(rows.cycle, rows.robot)]))
    assert bound <= NEAR_FACTOR * rows.rmse_m


def test_pairs_bound_falls_when_the_pair_rate_doubles(radio):
    """Twice the rangings per pair: a smaller bound at every cycle, smoothing and filtering."""
    slow = _radio(rate_hz=5.0)
    np.testing.assert_allclose(slow.positions_at(8.0, slow.ids), radio.positions_at(8.0, radio.ids))  # same motion
    assert len(radio.receptions["rx"]) > 1.8 * len(slow.receptions["rx"])
    for mode in ("smoothing", "filtering"):
        fast_b = crlb_for_sim(radio, mode=mode, period_s=PERIOD_S)
        slow_b = crlb_for_sim(slow, mode=mode, period_s=PERIOD_S)
        assert np.all(fast_b.rms_m < slow_b.rms_m), mode
