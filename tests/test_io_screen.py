"""Screening a log across heartbeats: each fault is found, excluded with a reason, and counted."""

import numpy as np
import pytest

from shoal.io.screen import screen_heartbeats, write_flags
from shoal.model import Heartbeat, Range
from shoal.sim import default_scenario, simulate


@pytest.fixture(scope="module")
def clean():
    sc = default_scenario().with_updates(
        swarm={"n_robots": 8}, duration_s=40.0,
        acoustics={"outlier_rate": 0.0, "loss_base": 0.0})
    return simulate(sc, rng=11)


def test_clean_simulated_log_has_nothing_excluded(clean):
    res = screen_heartbeats(clean.heartbeats, max_range_m=150.0)
    assert res.flags == () and len(res.heartbeats) == len(clean.heartbeats)
    assert res.period_s == pytest.approx(4.0, abs=0.01)


def test_each_injected_fault_is_flagged_once(clean):
    hbs = list(clean.heartbeats)
    n = len(hbs)
    hbs.append(hbs[10])                                        # a relay repeats a heartbeat
    hbs[20], hbs[21] = hbs[21], hbs[20]                        # two arrive out of order
    h = hbs[30]
    hbs[30] = Heartbeat(h.id, h.t + 1.7, h.depth, h.heading, h.speed, ())  # clock jumped 1.7 s
    h = hbs[40]
    hbs[40] = Heartbeat(h.id, h.t, h.depth, h.heading, h.speed, h.ranges + (Range(99, 10.0, h.t - 0.5),))
    h = hbs[41]
    r0 = h.ranges[0]
    hbs[41] = Heartbeat(h.id, h.t, h.depth, h.heading, h.speed, (Range(r0.id, r0.r, h.t + 0.3),) + h.ranges[1:])
    h = hbs[42]
    r0 = h.ranges[0]
    hbs[42] = Heartbeat(h.id, h.t, h.depth, h.heading, h.speed, (Range(r0.id, 400.0, r0.t),) + h.ranges[1:])
    res = screen_heartbeats(hbs, max_range_m=150.0)
    c = res.counts
    assert c.pop("duplicate") == 1
    assert c.pop("out_of_order") == 1
    assert c.pop("clock_jump") == 1
    assert c.pop("unknown_neighbour") == 1
    assert c.pop("range_after_emission") == 1
    assert c.pop("beyond_max_range") == 1
    assert c == {}, c
    assert len(res.heartbeats) == n - 1  # the duplicate is gone and the jumped one excluded; order restored
    assert all(a.t <= b.t for a, b in zip(res.heartbeats, res.heartbeats[1:]))
    assert res.n_heartbeats_excluded == 2 and res.n_ranges_excluded == 3


def test_triangle_inequality_catches_a_gross_range(clean):
    hbs = list(clean.heartbeats)
    k = next(i for i, h in enumerate(hbs) if h.t > 12 and len(h.ranges) >= 6)
    h = hbs[k]
    r0 = h.ranges[2]
    hbs[k] = Heartbeat(h.id, h.t, h.depth, h.heading, h.speed,
                       h.ranges[:2] + (Range(r0.id, r0.r + 60.0, r0.t),) + h.ranges[3:])
    # the neighbour's own range back to the sender in that cycle would hide it (the shorter direction is kept):
    # remove it so the long range is the only one for that pair
    for q, g in enumerate(hbs):
        if g.id == r0.id and abs(g.t - h.t) < 4.0:
            hbs[q] = Heartbeat(g.id, g.t, g.depth, g.heading, g.speed, tuple(x for x in g.ranges if x.id != h.id))
    res = screen_heartbeats(hbs)
    tri = [f for f in res.flags if f.kind == "triangle_inequality"]
    assert [(f.robot, f.neighbour) for f in tri] == [(h.id, r0.id)]


def test_vanished_robot_and_stale_range(tmp_path):
    hbs = [Heartbeat(r, 4.0 * c + r * 0.5) for c in range(10) for r in (1, 2, 3) if not (r == 3 and c > 3)]
    hbs.append(Heartbeat(1, 40.0, ranges=(Range(2, 5.0, 20.0),)))
    res = screen_heartbeats(hbs)
    kinds = sorted(f.kind for f in res.flags)
    assert kinds == ["stale_range", "vanished"]
    v = next(f for f in res.flags if f.kind == "vanished")
    assert v.robot == 3 and not v.excluded
    p = tmp_path / "flags.jsonl"
    assert write_flags(p, res.flags) == 2 and "stale_range" in p.read_text()


def test_simulated_multipath_flags_are_true_outliers():
    res = simulate(default_scenario().with_updates(acoustics={"outlier_rate": 0.05, "outlier_extra_m": 15.0}), rng=5)
    scr = screen_heartbeats(res.heartbeats)
    rc = res.receptions
    rep = np.nonzero(rc["reported"])[0]
    truth = {(int(res.ids[rc["rx"][q]]), int(res.ids[rc["tx"][q]]), round(float(rc["t_stamp"][q]), 6)): bool(rc["outlier"][q])
             for q in rep}
    by = {(h.id, round(h.t, 6)): h for h in res.heartbeats}
    tri = [f for f in scr.flags if f.kind == "triangle_inequality"]
    assert tri, "15 m late echoes must break some triangles"
    hits = []
    for f in tri:
        rg = next(r for r in by[(f.robot, round(f.t, 6))].ranges if r.id == f.neighbour)
        hits.append(truth[(f.robot, f.neighbour, round(rg.t, 6))])
    assert all(hits), f"{hits.count(False)} of {len(hits)} flagged ranges were not outliers"


def test_bad_move_is_removed_and_its_heartbeat_kept():
    from shoal.model import Move

    rg = (Range(2, 10.0),)
    hbs = [Heartbeat(1, 0.0, ranges=rg, move=Move(dt=4.0, north=1.0, east=0.0)),
           Heartbeat(2, 1.0, ranges=(Range(1, 10.0),)),
           Heartbeat(1, 4.0, ranges=rg, move=Move(dt=9.0, heading=30.0)),          # reaches before t=0
           Heartbeat(1, 8.0, ranges=rg, move=Move(dt=4.0, north=0.0, east=-30.0)),  # 7.5 m/s
           Heartbeat(1, 12.0, ranges=rg, move=Move(dt=4.0, north=2.0, east=1.0))]
    res = screen_heartbeats(hbs, triangle=False)
    bad = [f for f in res.flags if f.kind == "bad_move"]
    assert [(f.position, f.excluded, f.neighbour) for f in bad] == [(2, True, None), (3, True, None)]
    assert "move.dt" in bad[0].detail and "position 0" in bad[0].detail and "7.5 m/s" in bad[1].detail
    by_t = {h.t: h for h in res.heartbeats}
    assert len(res.heartbeats) == 5 and by_t[4.0].move is None and by_t[8.0].move is None
    assert by_t[4.0].ranges == rg and by_t[12.0].move == hbs[4].move
    assert res.n_moves_excluded == 2 and res.n_heartbeats_excluded == 0
    assert "0 heartbeats, 2 moves and 0 ranges excluded" in res.summary()
    assert screen_heartbeats(hbs, triangle=False, move_max_speed_mps=8.0).n_moves_excluded == 1


def test_every_copy_of_a_heartbeat_keeps_its_move():
    """Screening (a range dropped), the sound-speed rescale and the wire all rebuild heartbeats."""
    from shoal.io.wire import WireLayout, quantise
    from shoal.model import Move
    from shoal.solve.sound_speed import rescale_ranges

    mv = Move(dt=4.0, north=1.2, east=-0.4)
    hbs = [Heartbeat(1, 0.0, ranges=(Range(2, 10.0),)), Heartbeat(2, 2.0, ranges=(Range(1, 10.0),)),
           Heartbeat(1, 4.0, ranges=(Range(2, 10.0), Range(9, 5.0)), move=mv)]
    res = screen_heartbeats(hbs, triangle=False)
    (kept,) = [h for h in res.heartbeats if h.t == 4.0]
    assert kept.ranges == (Range(2, 10.0),) and kept.move == mv          # range to 9 excluded, move kept
    assert rescale_ranges([kept], 1.01)[0].move == mv
    q = quantise(kept, WireLayout.tdma([1, 2], cycle_period_s=4.0))
    assert q.move.dt == 4.0 and abs(q.move.north - 1.2) <= 0.04 and abs(q.move.east + 0.4) <= 0.04
