"""Real logs do not keep the simulator's tidy cycle: each irregularity is valid input, read, screened and solved.

Every log here is written in the test (straight tracks, exact ranges: :func:`shoal.solve.exact_log`),
then changed the way a real log differs: several ranges to the same neighbour in one heartbeat, each at
its own time; two-way ranges reported by either end, or by both; robots without depth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from shoal import read_log, write_log
from shoal.io.ingest import load_heartbeats
from shoal.io.screen import screen_heartbeats
from shoal.model import Range
from shoal.solve import EXACT_SPEED_NOISE, exact_log, solve
from shoal.solve.epochs import build_epochs

atol_m = 0.01   # a centimetre: exact data, near-exact noise model
P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2]])


def _carry_every_other(hbs):
    """Each robot's every other heartbeat keeps its navigation; its ranges travel in the robot's next one.

    That next heartbeat then carries two ranges to each neighbour, each at its own time.
    """
    held: dict[int, tuple[Range, ...]] = {}
    count: dict[int, int] = {}
    out = []
    for hb in hbs:
        c = count.get(hb.id, 0)
        count[hb.id] = c + 1
        if c % 2 == 0:
            held[hb.id] = hb.ranges
            out.append(replace(hb, ranges=()))
        else:
            out.append(replace(hb, ranges=held.pop(hb.id, ()) + hb.ranges))
    return out


def _rows(ep):
    """Every range row of an Epochs, sorted: (receiver id, transmitter id, t_rx, r), to the log's 1e-6."""
    R = ep.ranges
    return sorted((int(ep.ids[a]), int(ep.ids[b]), round(float(t), 6), round(float(r), 6))
                  for a, b, t, r in zip(R.rx, R.tx, R.t_rx, R.r))


def _max_error(sol, truth):
    errs = [np.max(np.linalg.norm(c.positions - (truth(c.t) - truth(c.t)[0]), axis=1))
            for c in sol.cycles if c.status == "unique"]
    assert errs, "no cycle committed"
    return max(errs)


def _through_the_file(tmp_path, hbs, name="log.jsonl"):
    p = tmp_path / name
    write_log(p, hbs)
    return load_heartbeats(p, on_error="raise")


def test_several_ranges_to_one_neighbour_are_read_each_at_its_own_time(tmp_path):
    p = tmp_path / "log.jsonl"
    p.write_text('{"id": 1, "t": 10.0, "ranges": [{"id": 2, "r": 7.5, "t": 8.1}, {"id": 3, "r": 4.0},'
                 ' {"id": 2, "r": 7.9, "t": 9.6}]}\n')
    (hb,) = read_log(p).heartbeats
    assert hb.ranges == (Range(2, 7.5, 8.1), Range(3, 4.0, None), Range(2, 7.9, 9.6))
    assert hb.range_times() == (8.1, 10.0, 9.6)


def test_ranges_carried_late_reach_the_solver_once_each_at_their_own_time(tmp_path):
    hbs, truth = exact_log(P0, V, Z, n_cycles=6)
    carried = _carry_every_other(list(hbs))
    assert any(len({r.id for r in h.ranges}) < len(h.ranges) for h in carried), "no repeated neighbour"
    ing = _through_the_file(tmp_path, carried)
    assert ing.screen.flags == ()                      # nothing to screen out: each is a measurement
    # the solver's range rows are exactly the regular log's: none dropped, none counted twice
    assert _rows(build_epochs(ing.heartbeats)) == _rows(build_epochs(hbs))
    sol = solve(ing.heartbeats, noise=EXACT_SPEED_NOISE)
    assert sol.status[-1] == "unique"
    assert _max_error(sol, truth) < atol_m


def test_exact_repeat_of_a_range_is_screened_out_once():
    hbs, _ = exact_log(P0, V, Z, n_cycles=3)
    hbs = list(hbs)
    k = next(i for i, h in enumerate(hbs) if len(h.ranges) >= 2)
    h = hbs[k]
    hbs[k] = replace(h, ranges=h.ranges + (h.ranges[1],))    # the same range written twice
    res = screen_heartbeats(hbs)
    assert [(f.kind, f.robot, f.neighbour) for f in res.flags] == [("duplicate_range", h.id, h.ranges[1].id)]
    kept = next(g for g in res.heartbeats if g.id == h.id and g.t == h.t)
    assert kept.ranges == h.ranges                           # the first copy stays, in place
    assert res.n_ranges_excluded == 1


def test_two_way_ranges_reported_by_either_end_or_both(tmp_path):
    hbs, truth = exact_log(P0, V, Z, n_cycles=6)
    hbs = list(hbs)
    # either end: each pair reported by one end only, the lower id in even cycles, the higher in odd ones
    period = 4.0
    either = [replace(h, ranges=tuple(r for r in h.ranges
                                      if (h.id < r.id) == (int(r.t // period) % 2 == 0)))
              for h in hbs]
    n_either = sum(len(h.ranges) for h in either)
    assert 0 < n_either < sum(len(h.ranges) for h in hbs)
    ing = _through_the_file(tmp_path, either, "either.jsonl")
    assert ing.screen.flags == ()
    sol = solve(ing.heartbeats, noise=EXACT_SPEED_NOISE)
    assert sol.status[-1] == "unique" and _max_error(sol, truth) < atol_m
    # both: the other end repeats the same measurement (same range, same time) in its next heartbeat
    both = [list(h.ranges) for h in either]
    n_echo = 0
    for q, h in enumerate(either):
        for r in h.ranges:
            q2 = next((u for u in range(q + 1, len(either)) if either[u].id == r.id), None)
            if q2 is not None:
                both[q2].append(Range(h.id, r.r, r.t))
                n_echo += 1
    both_hbs = [replace(h, ranges=tuple(rs)) for h, rs in zip(either, both)]
    ing2 = _through_the_file(tmp_path, both_hbs, "both.jsonl")
    assert ing2.screen.counts == {"duplicate_range": n_echo}   # one measurement, counted once
    assert _rows(build_epochs(ing2.heartbeats)) == _rows(build_epochs(ing.heartbeats))


def test_robots_without_depth_a_flat_swarm(tmp_path):
    hbs, truth = exact_log(P0, V, np.zeros(4), n_cycles=5)
    flat = [replace(h, depth=None) for h in hbs]             # no depth sensor at all: a 2-D experiment
    p = tmp_path / "flat.jsonl"
    write_log(p, flat)
    assert '"depth"' not in p.read_text()
    ing = load_heartbeats(p, on_error="raise")
    assert ing.screen.flags == ()
    sol = solve(ing.heartbeats, noise=EXACT_SPEED_NOISE)
    assert sol.status[-1] == "unique" and _max_error(sol, truth) < atol_m


def test_one_robot_without_depth_among_robots_with_it_is_flagged_not_dropped():
    hbs, _ = exact_log(P0, V, Z, n_cycles=3)
    mixed = [replace(h, depth=None) if h.id == 3 else h for h in hbs]
    res = screen_heartbeats(mixed)
    (f,) = res.flags
    assert (f.kind, f.robot, f.excluded) == ("no_depth", 3, False)
    assert "20.0 m" in f.detail and "taken at 0 m" in f.detail
    assert len(res.heartbeats) == len(mixed)


def test_triangle_screening_drops_only_the_bad_range_of_a_neighbour_ranged_twice():
    # five robots; robot 2's heartbeats carry two ranges to robot 4 (the previous cycle's and this one's)
    p0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [2.0, -11.0]])
    v = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.2, 0.5]])
    hbs, _ = exact_log(p0, v, np.full(5, 10.0), n_cycles=8)
    hbs = _carry_every_other(list(hbs))
    k = next(i for i, h in enumerate(hbs) if h.id == 2 and h.t > 12 and sum(r.id == 4 for r in h.ranges) == 2)
    h = hbs[k]
    late = max((m for m, r in enumerate(h.ranges) if r.id == 4), key=lambda m: h.ranges[m].t)
    bad = h.ranges[late]
    hbs[k] = replace(h, ranges=tuple(replace(r, r=r.r + 40.0) if m == late else r for m, r in enumerate(h.ranges)))
    # robot 4's own ranges back to 2 near that time would hide it (the shorter direction is kept)
    hbs = [replace(g, ranges=tuple(r for r in g.ranges if not (r.id == 2 and abs(r.t - bad.t) < 6.0)))
           if g.id == 4 else g for g in hbs]
    res = screen_heartbeats(hbs)
    tri = [f for f in res.flags if f.kind == "triangle_inequality"]
    assert [(f.robot, f.neighbour, f.t) for f in tri] == [(2, 4, h.t)]
    kept = next(g for g in res.heartbeats if g.id == 2 and g.t == h.t)
    assert [r for r in kept.ranges if r.id == 4] == [r for m, r in enumerate(h.ranges) if r.id == 4 and m != late]


def test_robots_at_different_rates_and_without_a_schedule(tmp_path):
    hbs, truth = exact_log(P0, V, Z, n_cycles=8)
    # robot 3 sends every other cycle, carrying the ranges it measured in between
    slow, held = [], ()
    for h in hbs:
        if h.id == 3 and int(h.t // 4.0) % 2 == 0:
            held = h.ranges
            continue
        slow.append(replace(h, ranges=held + h.ranges) if h.id == 3 else h)
        held = () if h.id == 3 else held
    ing = _through_the_file(tmp_path, slow, "slow.jsonl")
    assert ing.screen.flags == () and ing.screen.period_s == pytest.approx(4.0)
    sol = solve(ing.heartbeats, noise=EXACT_SPEED_NOISE)
    assert sol.status[-1] == "unique" and _max_error(sol, truth) < atol_m
    # no TDMA at all: each heartbeat sent up to 1.5 s off the cycle, so there is no slot to judge a clock by
    rng = np.random.default_rng(1)
    loose = [replace(h, t=h.t + rng.uniform(-1.5, 1.5)) for h in hbs]
    loose = [replace(h, ranges=tuple(r for r in h.ranges if r.t <= h.t)) for h in loose]
    res = screen_heartbeats(loose)
    assert "clock_jump" not in res.counts and len(res.heartbeats) == len(loose)
    sol = solve(res.heartbeats, noise=EXACT_SPEED_NOISE)
    assert sol.status[-1] == "unique" and _max_error(sol, truth) < atol_m


def test_a_jittered_radio_log_loses_no_heartbeat_to_clock_jumps():
    """Over a tenth of the radio preset's jittered 1 Hz heartbeats are off any slot: the log keeps no TDMA
    schedule, so none is a clock jump (judged by slots, 113 of 600 were dropped and the solve of what was left
    committed a robot 6.9 m off at 0.18 m sigma)."""
    from shoal.sim import preset_scenario, simulate
    hbs = list(simulate(preset_scenario("radio").with_updates(duration_s=60.0), rng=2).heartbeats)
    res = screen_heartbeats(hbs)
    assert "clock_jump" not in res.counts and len(res.heartbeats) == len(hbs)
