"""Absolute position from GPS fixes (issue 5): exact reference, a surfaced scout, re-anchoring, CLI."""

import json
from dataclasses import replace

import numpy as np
import pymap3d
import pytest

from shoal.io.tables import read_estimate
from shoal.model import GpsFix
from shoal.sim import default_scenario, simulate
from shoal.solve import EXACT_SPEED_NOISE, exact_log, solve
from shoal.solve.georef import georeference

LAT0, LON0 = 42.14, 12.24
atol_m = 0.01  # a centimetre: exact-data answers
P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2]])


def _horizontal_error_m(lat, lon, lat_t, lon_t):
    """Horizontal distance (m) between two sets of geodetic points."""
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, lat_t, lon_t, 0.0)
    return np.hypot(n, e)


def _with_fixes(hbs, truth, robot, cycles, period=4.0, depth_of=None):
    """The log with exact GPS fixes in ``robot``'s heartbeats of the given cycles."""
    out = []
    for hb in hbs:
        if hb.id == robot and int(hb.t // period) in cycles:
            p = truth(hb.t)[robot - 1]
            la, lo, _ = pymap3d.ned2geodetic(p[0], p[1], hb.depth, LAT0, LON0, 0.0)
            hb = replace(hb, gps=GpsFix(float(la), float(lo)))
        out.append(hb)
    return tuple(out)


def _exact_case(robot=3, cycles=(2,)):
    hbs, truth = exact_log(P0, V, Z, n_cycles=5)
    hbs = _with_fixes(hbs, truth, robot, cycles)
    return hbs, truth, solve(hbs, noise=EXACT_SPEED_NOISE)


def test_an_exact_fix_places_every_committed_robot_exactly():
    hbs, truth, sol = _exact_case()
    geo = georeference(sol, hbs, gps_noise_m=0.001)
    assert geo.n_fixes_used == 1 and geo.reference == pytest.approx((geo.fixes[0].lat, geo.fixes[0].lon))
    n_known = 0
    for k, c in enumerate(sol.cycles):
        ok = geo.known[k]
        # lat/lon exactly where committed (and for the origin), nowhere else
        assert np.array_equal(ok, (c.robot_status == "unique") | (sol.ids == sol.origin))
        if not ok.any():
            continue
        p = truth(c.t)
        la, lo, _ = pymap3d.ned2geodetic(p[:, 0], p[:, 1], Z, LAT0, LON0, 0.0)
        assert np.all(_horizontal_error_m(geo.lat[k, ok], geo.lon[k, ok], la[ok], lo[ok]) < atol_m)
        n_known += int(ok.sum())
    # smoothing carries the one fix backward to the cycles before it as well
    assert n_known == sum(int(np.sum((c.robot_status == "unique") | (sol.ids == sol.origin))) for c in sol.cycles)


def test_without_fixes_or_with_unusable_ones_nothing_is_known():
    hbs, truth = exact_log(P0, V, Z, n_cycles=5)
    sol = solve(hbs, noise=EXACT_SPEED_NOISE)
    geo = georeference(sol, hbs)
    assert not geo.known.any() and geo.message == "no GPS fix in the log"
    # parallel tracks leave a mirror candidate: never committed, so a member's fix cannot be used ...
    par = np.array([[0.5, 0.5], [0.2, 0.2], [0.8, 0.8], [0.4, 0.4]])
    hbs, truth = exact_log(P0, par, Z, n_cycles=3)
    sol = solve(hbs, noise=EXACT_SPEED_NOISE)
    assert "unique" not in sol.status
    hbs2 = _with_fixes(hbs, truth, 3, (1,))
    geo = georeference(sol, hbs2)
    assert geo.n_fixes_used == 0 and not geo.known.any()
    assert "not committed" in geo.fixes[0].reason
    # ... but the origin's own fix places the origin (and nobody else)
    geo = georeference(sol, _with_fixes(hbs, truth, 1, (1,)))
    assert geo.n_fixes_used == 1
    assert np.all(geo.known[:, 0]) and not geo.known[:, 1:].any()
    with pytest.raises(ValueError, match="gps_noise_m"):
        georeference(sol, hbs2, gps_noise_m=-1.0)


def test_causal_filter_knows_nothing_before_the_first_fix():
    hbs, truth, sol = _exact_case(cycles=(3,))
    causal = georeference(sol, hbs, smooth=False)
    smooth = georeference(sol, hbs)
    first = min(f.cycle for f in causal.fixes if f.used)
    assert not causal.known[:first].any() and causal.known[first:].any()
    assert smooth.known[:first].any()
    # after the last fix both agree; the causal sigma grows with dead reckoning
    s = causal.sigma_m[first:, 0, 0]
    assert np.all(np.diff(s[np.isfinite(s)]) >= -1e-12)


def _scout_scenario(**motion):
    # robots start near 6 m so a scout reaches the surface (0.5 m) about 30 s after it starts to ascend
    return default_scenario().with_updates(
        swarm={"n_robots": 10, "start_depth_m": 6.0, "start_depth_spread_m": 1.0},
        motion=motion or {}, duration_s=100.0,
        faults={"surface": [{"robot": 4, "start_s": 0.0, "end_s": 60.0}]})


def _truth_latlon(res, t, ids):
    sc = res.scenario
    p = res.positions_at(np.full(len(ids), t), ids)
    la, lo, _ = pymap3d.ned2geodetic(p[:, 0], p[:, 1], p[:, 2], sc.origin_lat_deg, sc.origin_lon_deg, 0.0)
    return la, lo


def test_a_surfaced_member_places_the_whole_swarm_within_the_gps_error_plus_half_a_metre():
    res = simulate(_scout_scenario(), rng=5)
    hbs = res.heartbeats
    assert sum(hb.gps is not None for hb in hbs) >= 5
    sol = solve(hbs, method="speed")
    gps = res.scenario.sensors.gps_noise_m
    geo = georeference(sol, hbs, gps_noise_m=gps)
    assert geo.n_fixes_used >= 5
    committed = np.array([c.robot_status == "unique" for c in sol.cycles])
    assert committed.sum() >= 0.6 * committed.size            # the swarm is solved ...
    assert np.all(geo.known[committed])                        # ... and every committed row is placed
    worst = 0.0
    for k, c in enumerate(sol.cycles):
        ok = geo.known[k]
        if ok.any():
            la, lo = _truth_latlon(res, c.t, sol.ids)
            err = _horizontal_error_m(geo.lat[k, ok], geo.lon[k, ok], la[ok], lo[ok])
            worst = max(worst, float(err.max()))
            # and the reported uncertainty covers the error (3 sigma of a 2-D Gaussian)
            assert np.all(err <= 3.5 * np.hypot(*geo.sigma_m[k, ok].T))
    assert worst <= gps + 0.5


def test_a_second_surfacing_re_anchors_a_drifting_swarm():
    # a 0.25 m/s current that dead reckoning through the water cannot see: the anchor drifts
    # until the second scout surfaces and re-anchors it
    sc = default_scenario().with_updates(
        swarm={"n_robots": 8, "start_depth_m": 6.0, "start_depth_spread_m": 1.0},
        motion={"current_north_mps": 0.25}, duration_s=140.0,
        faults={"surface": [{"robot": 2, "start_s": 0.0, "end_s": 45.0},
                            {"robot": 6, "start_s": 70.0, "end_s": 140.0}]})
    res = simulate(sc, rng=2)
    hbs = res.heartbeats
    sol = solve(hbs, method="speed")
    geo = georeference(sol, hbs, smooth=False, current_std_mps=0.25)
    used = [f for f in geo.fixes if f.used]
    assert {f.robot for f in used} == {2, 6}
    last_first = max(f.cycle for f in used if f.robot == 2)
    first_second = min(f.cycle for f in used if f.robot == 6)
    assert first_second - last_first >= 5

    def err(k):
        la, lo = _truth_latlon(res, sol.cycles[k].t, sol.ids)
        o = int(np.searchsorted(sol.ids, sol.origin))
        return float(_horizontal_error_m(geo.lat[k, o], geo.lon[k, o], la[o], lo[o]))

    k_before, k_after = first_second - 1, max(f.cycle for f in used if f.robot == 6)
    before = err(k_before)                 # carried by dead reckoning for a while: drifted with the current
    after = err(k_after)                   # re-anchored by the second scout
    assert before > 3.0 and after < before / 2
    # the uncertainty grew with the allowed current, so the drift stayed inside it, and shrank again
    sig = lambda k: float(np.hypot(*geo.sigma_m[k, 0]))  # noqa: E731
    assert before <= 3.5 * sig(k_before) and after <= 3.5 * sig(k_after)
    assert sig(k_after) < sig(k_before)
    # (with an unknown current the filter cannot average fixes over long: each surfacing's few
    # fixes count, so "within the GPS error + 0.5 m" is shown without current, above)


def test_shoal_solve_writes_lat_lon_columns_when_the_log_has_fixes(tmp_path):
    from shoal.cli import main
    from shoal.io.log import write_log

    hbs, truth, sol = _exact_case(cycles=(3, 4))   # the CLI's default noise commits from cycle 3
    log = tmp_path / "hb.jsonl"
    write_log(log, hbs)
    out, summ = tmp_path / "est.csv", tmp_path / "summary.json"
    assert main(["solve", str(log), "--method", "speed", "--out", str(out), "--summary", str(summ)]) == 0
    tab = read_estimate(out)
    assert {"lat", "lon", "sigma_lat_m", "sigma_lon_m"} <= set(tab.names)
    known = np.isfinite(tab["lat"])
    assert np.array_equal(known, (tab["status"] == "unique") | (tab["id"] == sol.origin))
    rec = json.loads(summ.read_text())
    assert rec["georeference"]["fixes_used"] == 2
    assert rec["georeference"]["robot_cycles_known"] == int(known.sum())
    # lat/lon are written to 1e-9 deg (0.1 mm), not the 1e-6 deg (0.1 m) of the metre columns
    assert any(len(s.split(",")[-4].split(".")[-1]) > 6 for s in out.read_text().splitlines()[1:] if s.split(",")[-4])
    # without fixes: no such columns
    write_log(log, exact_log(P0, V, Z, n_cycles=5)[0])
    assert main(["solve", str(log), "--method", "speed", "--out", str(out), "--no-sound-speed"]) == 0
    assert "lat" not in read_estimate(out).names


def test_method_2_recovered_speeds_carry_the_anchor_like_a_speed_log():
    # equivalence of two routes: the same exact log dead-reckoned from the speed log, and with the
    # speed log removed and the speeds given as Method 2 recovers them (HeadingCycleEstimate.speed_mps)
    from dataclasses import fields

    from shoal.solve import HeadingCycleEstimate

    hbs, truth, sol = _exact_case(cycles=(4,))
    speeds = np.linalg.norm(V, axis=1)
    cyc = tuple(HeadingCycleEstimate(**{f.name: getattr(c, f.name) for f in fields(c)}, speed_mps=speeds)
                for c in sol.cycles)
    m2 = replace(sol, method="heading", cycles=cyc)
    no_speed = tuple(replace(hb, speed=None) for hb in hbs)
    a = georeference(sol, hbs, dr_frac=0.05)
    b = georeference(m2, no_speed, dr_frac=0.05)
    assert np.array_equal(a.known, b.known) and a.known.sum() > 0
    assert np.all(_horizontal_error_m(a.lat[a.known], a.lon[a.known], b.lat[b.known], b.lon[b.known]) < 1e-3)
    # without any speed the anchor can only be bounded by the top speed: far larger sigma before the fix
    c = georeference(sol, no_speed)
    assert np.all(c.sigma_m[0][c.known[0]] > 3 * a.sigma_m[0][a.known[0]])
