"""TDMA schedule, faults and heartbeat contents of the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from shoal.sim import cycle_period, default_scenario, simulate

Z = 5.0


def _nominal(res):
    """Slot start of every emission: start_s + cycle * T + robot_index * T / n."""
    sc, em = res.scenario, res.emissions
    T = cycle_period(sc)
    return sc.schedule.start_s + em["cycle"] * T + em["robot"] * T / sc.swarm.n_robots


# ---------------------------------------------------------------- schedule

def test_fixed_schedule_slots_and_jitter_std():
    jit = 0.01
    sc = default_scenario().with_updates(schedule={"jitter_std_s": jit, "start_s": 2.0}, duration_s=600.0)
    res = simulate(sc, rng=41)
    em = res.emissions
    T, n = 4.0, sc.swarm.n_robots
    assert res.stats["cycle_period_s"] == T == res.cycle_period_s
    dev = em["t_true"] - _nominal(res)
    assert np.all(np.abs(dev) <= 0.25 * T / n + 1e-12)  # jitter is clipped to a quarter slot
    m = dev.size
    assert m > 2900
    assert abs(dev.mean()) < Z * jit / np.sqrt(m)
    assert dev.std(ddof=1) == pytest.approx(jit, rel=Z / np.sqrt(2 * m))
    # every robot beats once per cycle, in id order, from start_s until the end
    counts = np.bincount(em["robot"], minlength=n)
    assert counts.max() - counts.min() <= 1
    assert em["t_true"].min() >= 2.0 - 0.25 * T / n
    for c in np.unique(em["cycle"])[:-1]:
        np.testing.assert_array_equal(em["robot"][em["cycle"] == c], np.arange(n))


def test_tdma_cycle_period_formula_and_slots():
    sched = {"mode": "tdma", "bit_rate_bps": 800.0, "heartbeat_bytes": 32, "guard_s": 0.1}
    sc = default_scenario().with_updates(schedule=sched, duration_s=300.0)
    n = sc.swarm.n_robots
    frame_s = 32 * 8 / 800.0
    slot = frame_s + sc.acoustics.max_range_m / 1500.0 + 0.1
    assert cycle_period(sc) == pytest.approx(n * slot, rel=1e-12)
    assert cycle_period(default_scenario().with_updates(schedule={"mode": "tdma", "bit_rate_bps": 80.0})) == pytest.approx(68.0)
    res = simulate(sc, rng=42)
    em, rc = res.emissions, res.receptions
    assert res.stats["cycle_period_s"] == pytest.approx(n * slot)
    dev = em["t_true"] - _nominal(res)
    assert np.all(np.abs(dev) < 5 * sc.schedule.jitter_std_s + 1e-12)
    # TDMA works: at every receiver, one frame has finished arriving before the next starts,
    # and no robot is hearing while it is talking
    for k in range(n):
        ta = np.sort(rc["t_arrival"][rc["rx"] == k])
        assert np.all(np.diff(ta) > frame_s), k
        own = em["t_true"][em["robot"] == k]
        j = np.searchsorted(own, ta) - 1
        ok = j >= 0
        assert np.all(ta[ok] > own[j[ok]] + frame_s), k


# ---------------------------------------------------------------- faults

def test_lost_robot_never_emits_after_start():
    sc = default_scenario().with_updates(faults={"lost": [{"robot": 5, "start_s": 50.0}]}, duration_s=120.0)
    res = simulate(sc, rng=43)
    em, rc = res.emissions, res.receptions
    k = 4  # robot id 5
    mine = em["robot"] == k
    assert em["t_true"][mine].max() < 50.0
    assert mine.sum() >= 12  # it did beat before
    assert not np.any(rc["tx"] == k) or res.emissions["t_true"][rc["emission"][rc["tx"] == k]].max() < 50.0
    assert all(h.t < 50.0 + 1e-3 for h in res.heartbeats if h.id == 5)
    # no one reports a range to it measured after it was lost (plus one flight time)
    late = [r for h in res.heartbeats if h.id != 5 for r in h.ranges if r.id == 5 and r.t > 50.2]
    assert late == []
    # and it heard nothing emitted after start_s
    assert not np.any((rc["rx"] == k) & (em["t_true"][rc["emission"]] >= 50.0))


def test_lost_robot_receives_nothing_after_start():
    """Regression: pings emitted just before start_s but arriving after it were 'received'
    (simulate() filtered on emission time, not arrival time)."""
    # robot index 10 emits at ~50.0 s (+- jitter): its ping reaches robot 5 just after start_s
    sc = default_scenario().with_updates(faults={"lost": [{"robot": 5, "start_s": 50.0}]}, duration_s=60.0)
    for seed in range(10):
        rc = simulate(sc, rng=seed).receptions
        assert not np.any((rc["rx"] == 4) & (rc["t_arrival"] >= 50.0)), seed


def test_silent_robot_stops_transmitting_in_its_window_and_reports_afterwards():
    win = {"robot": 3, "start_s": 40.0, "end_s": 80.0}
    sc = default_scenario().with_updates(faults={"silent": [win]}, duration_s=120.0)
    res = simulate(sc, rng=44)
    em, rc = res.emissions, res.receptions
    k = 2
    t = em["t_true"][em["robot"] == k]
    assert not np.any((t >= 40.0) & (t < 80.0))
    assert np.sum(t < 40.0) >= 9 and np.sum(t >= 80.0) >= 9
    # nobody hears it during the window
    heard_from = rc["t_arrival"][rc["tx"] == k]
    assert not np.any((heard_from > 40.0 + 0.2) & (heard_from < 80.0))
    # it kept listening: its first heartbeat after the window reports ranges measured during it
    hbs = [h for h in res.heartbeats if h.id == 3]
    after = next(h for h in hbs if h.t >= 80.0 - 0.1)
    assert len(after.ranges) >= 10
    assert any(40.0 < r.t < 80.0 for r in after.ranges)
    # and the others hear it again
    assert np.sum(heard_from > 80.0) > 100


# ---------------------------------------------------------------- heartbeats

@pytest.fixture(scope="module")
def run():
    sc = default_scenario().with_updates(duration_s=120.0, clocks={"offset_std_s": 1e-3, "drift_std_ppm": 5.0})
    return simulate(sc, rng=45)


def test_each_range_is_measured_between_the_senders_previous_heartbeat_and_this_one(run):
    prev = {}
    n_ranges = 0
    for h in run.heartbeats:
        lo = prev.get(h.id, -np.inf)
        ids = [r.id for r in h.ranges]
        assert len(ids) == len(set(ids)), h  # at most one range per neighbour per heartbeat
        assert h.id not in ids
        for r in h.ranges:
            assert lo < r.t < h.t, (h.id, h.t, lo, r)
            assert 0.0 <= r.r < run.scenario.acoustics.max_range_m + 5.0
        prev[h.id] = h.t
        n_ranges += len(ids)
    assert n_ranges > 10_000


def test_heartbeat_ranges_are_the_latest_reception_from_each_neighbour(run):
    em, rc, ids = run.emissions, run.receptions, run.ids
    rep = np.nonzero(rc["reported"])[0]
    # a reported range appears in the carrier's heartbeat with its value and stamp
    hbs = run.heartbeats  # log order == emission order (no log_receiver)
    assert len(hbs) == len(em["robot"])
    for q in rep[::50]:
        h = hbs[rc["carried_by"][q]]
        assert h.id == ids[rc["rx"][q]]
        got = {r.id: r for r in h.ranges}[int(ids[rc["tx"][q]])]
        assert got.r == rc["r"][q] and got.t == rc["t_stamp"][q]
    # nothing newer from the same neighbour arrived before the carrier was emitted
    carrier_t = em["t_true"][rc["carried_by"]]
    for q in rep[::50]:
        same = (rc["rx"] == rc["rx"][q]) & (rc["tx"] == rc["tx"][q])
        newer = same & (rc["t_arrival"] > rc["t_arrival"][q]) & (rc["t_arrival"] < carrier_t[q])
        assert not np.any(newer)
    # every reception is either reported or superseded or heard after the receiver's last beat
    assert run.stats["n_reported"] + run.stats["n_unreported"] == len(rc["r"])
    assert sum(len(h.ranges) for h in hbs) == run.stats["n_reported"]


def test_heartbeat_fields_come_from_the_emission(run):
    em = run.emissions
    for e, h in list(enumerate(run.heartbeats))[::37]:
        assert h.id == run.ids[em["robot"][e]]
        assert h.t == em["t_stamp"][e]
        assert h.heading == em["heading"][e] and h.depth == em["depth"][e] and h.speed == em["speed"][e]


def test_counts_add_up(run):
    st = run.stats
    assert st["n_received"] + st["n_lost"] + st.get("n_negative_dropped", 0) == st["n_pings_in_range"]
    assert st["n_received"] == len(run.receptions["r"])
    assert st["n_emissions"] == len(run.emissions["robot"]) == len(run.heartbeats)


def test_log_receiver_logs_only_what_that_robot_heard():
    sc = default_scenario().with_updates(output={"log_receiver": 3}, duration_s=60.0)
    res = simulate(sc, rng=46)
    rc, em = res.receptions, res.emissions
    heard = set(rc["emission"][rc["rx"] == 2].tolist())
    own = set(np.nonzero(em["robot"] == 2)[0].tolist())
    assert set(res.logged.tolist()) == heard | own
    assert len(res.heartbeats) < len(em["robot"])
    assert sum(h.id == 3 for h in res.heartbeats) == len(own)
