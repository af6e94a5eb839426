"""The simulator routed through the binary codec: the log holds what a receiver decodes."""

import numpy as np
import pytest

from shoal.io.wire import max_frame_size_bytes
from shoal.sim import cycle_period, default_scenario, simulate


@pytest.fixture(scope="module")
def pair():
    sc = default_scenario().with_updates(swarm={"n_robots": 10}, duration_s=60.0)
    raw = simulate(sc, rng=4)
    wired = simulate(sc.with_updates(schedule={"wire_codec": True}), rng=4)
    return raw, wired


def test_wire_log_is_quantised_and_on_the_schedule(pair):
    raw, wired = pair
    hbs = wired.heartbeats
    assert wired.wire_stats["refused"] == 0 and len(hbs) == len(raw.heartbeats)
    T = wired.cycle_period_s
    slot = T / 10
    for hb in hbs:
        k = hb.id - 1
        phase = (hb.t - k * slot) / T
        assert abs(phase - round(phase)) < 1e-9  # emission time rebuilt from the TDMA slot
        assert abs(hb.depth * 10 - round(hb.depth * 10)) < 1e-6
        assert abs(hb.heading / (360 / 512) - round(hb.heading / (360 / 512))) < 1e-6
        for rg in hb.ranges:
            assert abs(rg.r * 10 - round(rg.r * 10)) < 1e-6


def test_wire_log_differs_from_raw_only_by_the_quantisation(pair):
    raw, wired = pair
    for a, b in zip(raw.heartbeats, wired.heartbeats):
        assert a.id == b.id and abs(a.t - b.t) < 0.05
        ra = {r.id: r.r for r in a.ranges}
        rb = {r.id: r.r for r in b.ranges}
        assert set(ra) == set(rb)
        assert max((abs(ra[i] - rb[i]) for i in ra), default=0.0) <= 0.05 + 1e-9
        assert abs(((a.heading - b.heading + 180) % 360) - 180) <= 360 / 1024 + 1e-9


def test_tdma_slot_follows_the_encoded_size():
    sc = default_scenario().with_updates(schedule={"mode": "tdma", "bit_rate_bps": 80.0, "wire_codec": True,
                                                   "guard_s": 0.1})
    from shoal.io.wire import WireLayout

    nbytes = max_frame_size_bytes(WireLayout.tdma(sc.ids, 1.0))
    assert nbytes <= 32
    expected = 20 * (nbytes * 8 / 80.0 + 150.0 / 1500.0 + 0.1)
    assert cycle_period(sc) == pytest.approx(expected)
    assert cycle_period(sc) < cycle_period(sc.with_updates(schedule={"wire_codec": False, "heartbeat_bytes": 64}))
