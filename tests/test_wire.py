"""The binary heartbeat codec (issue 7): golden frames, round trip, fuzz, authentication, files, CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from shoal.cli import main
from shoal.errors import AuthenticationError, ChecksumError, DecodeError
from shoal.io.log import read_log, write_log
from shoal.io.wire import (
    FIELDS,
    ReplayGuard,
    WireLayout,
    crc16,
    cycle_length_s,
    decode,
    encode,
    field_table_markdown,
    frame_size_bytes,
    link_budget,
    max_frame_size_bytes,
    quantise,
    read_frames,
    write_frames,
)
from shoal.model import GpsFix, Heartbeat, Move, Range

C = 1500.0  # m/s, the default assumed sound speed
KEY = b"shoal-test-swarm-key-0123456789!"
OTHER_KEY = b"an-intruder-key-0123456789abcdef"
atol_t = 1e-6  # 1 microsecond of float slack on times up to ~1e7 s

LAY4 = WireLayout.tdma(4, cycle_period_s=8.0)
LAY20 = WireLayout.tdma(20, cycle_period_s=64.0)


def _bits(frame: bytes) -> str:
    return "".join(f"{b:08b}" for b in frame)


def full20(sender=7, cycle=3, layout=LAY20, base=3.0, step=2.5):
    """A 20-robot heartbeat with all 19 ranges (3.0 .. 48.0 m), depth, heading, speed; times on the schedule."""
    t = layout.emission_time(sender, cycle)
    rs = []
    for k, j in enumerate(x for x in layout.ids if x != sender):
        r = base + step * k
        m = math.floor((t - r / C - layout.t0_s - layout.slot_offsets_s[layout.index(j)]) / layout.cycle_period_s)
        rs.append(Range(j, r, layout.emission_time(j, m) + r / C))
    return Heartbeat(sender, t, depth=42.0, heading=123.0, speed=0.8, ranges=tuple(rs))


def swarm_log(n=20, cycles=6, period=8.0, seed=0, loss=0.0, radius=20.0, t0=0.0, jitter=0.0):
    """A TDMA-consistent log: robots in a disc, moving together; each heartbeat carries the latest range
    heard from each neighbour (older ones when pings were lost).  ``jitter``: std (s) of the emission
    time around the slot (the log and the ranges then use the actual emission)."""
    rng = np.random.default_rng(seed)
    lay = WireLayout.tdma(n, period, t0_s=t0)
    a, rad = rng.uniform(0, 2 * np.pi, n), radius * np.sqrt(rng.uniform(0, 1, n))
    p0 = np.c_[rad * np.cos(a), rad * np.sin(a)]
    hd = (40.0 + rng.normal(0, 10, n)) % 360
    sp = rng.uniform(0.5, 1.0, n)
    vel = np.c_[np.cos(np.radians(hd)), np.sin(np.radians(hd))] * sp[:, None]
    dp = rng.uniform(5, 95, n)
    last: dict[tuple[int, int], Range] = {}
    hbs = []
    slots = [(lay.emission_time(i, k), i) for k in range(cycles) for i in range(n)]
    dt = np.clip(jitter * rng.standard_normal(len(slots)), -3 * jitter, 3 * jitter)
    for t, i in sorted((t + float(d), i) for (t, i), d in zip(slots, dt)):
        rs = tuple(last[(i, j)] for j in range(n) if (i, j) in last)
        hbs.append(Heartbeat(i, t, round(float(dp[i]), 2), round(float(hd[i]), 1), round(float(sp[i]), 2), rs))
        for j in range(n):
            if j != i and rng.uniform() >= loss:
                r = float(np.linalg.norm(p0[i] + vel[i] * (t - t0) - p0[j] - vel[j] * (t - t0)))
                last[(j, i)] = Range(i, r, t + r / C)
    return hbs, lay


# ---------------------------------------------------------------------------
# Golden frames
# ---------------------------------------------------------------------------

GOLDEN_SMALL = "55846407b4005229"
GOLDEN_FULL20 = "4ef8ffffe1e1b940d2824dad19ae67fc62634ab1df32baee3f80d22bd43f4f"
GOLDEN_FULL20_KEYED = "4ef9ffffe1e1b940d2824dad19ae67fc62634ab1df32baee3f80d22bd4b26a534842ee"
GOLDEN_EDGE = "6ab7ff28d02340064d09824aab809a2b"


def test_golden_small_frame_bit_by_bit():
    hb = Heartbeat(id=1, t=18.0, depth=12.3, heading=90.0, ranges=(Range(0, 20.0),))
    frame = encode(hb, LAY4)
    assert frame.hex() == GOLDEN_SMALL
    # read the bits by hand, independently of the codec (docs/wire.md order)
    b = _bits(frame)
    assert int(b[0:2], 2) == 1                 # version
    assert int(b[2:4], 2) == 1                 # sender index (2 bits for 4 robots)
    assert int(b[4:7], 2) == 2                 # cycle 2: 18.0 = 2 * 8.0 + 1 * 2.0
    assert b[7:13] == "110000"                 # depth, heading; no speed, gps, ages, tag
    assert b[13:16] == "100"                   # neighbour bitmap over robots 0, 2, 3
    assert int(b[16:25], 2) == 200             # 20.0 m in 0.1 m
    assert int(b[25:36], 2) == 123             # 12.3 m in 0.1 m
    assert int(b[36:45], 2) * 360 / 512 == 90.0
    assert b[45:48] == "000"                   # padding
    assert int(b[48:64], 2) == crc16(frame[:6])
    d = decode(frame, LAY4, now=18.05)
    assert (d.id, d.t, d.depth, d.heading, d.speed, d.gps) == (1, 18.0, 12.3, 90.0, None, None)
    (rg,) = d.ranges
    assert rg.id == 0 and rg.r == 20.0
    assert rg.t == pytest.approx(16.0 + 20.0 / C, abs=1e-12)  # robot 0's ping of cycle 2 + time of flight


def test_golden_full_20_robot_frame():
    hb = full20()
    frame = encode(hb, LAY20)
    assert len(frame) == 31
    assert frame.hex() == GOLDEN_FULL20
    b = _bits(frame)
    assert int(b[2:7], 2) == 7 and int(b[7:10], 2) == 3 and b[16:35] == "1" * 19
    r = [int(b[35 + 9 * k: 44 + 9 * k], 2) for k in range(19)]
    assert r == [30 + 25 * k for k in range(19)]  # 3.0 m + 2.5 m steps
    d = decode(bytes.fromhex(GOLDEN_FULL20), LAY20, now=hb.t + 0.1)
    assert d == quantise(hb, LAY20)
    assert [x.r for x in d.ranges] == pytest.approx([x.r for x in hb.ranges], abs=1e-9)


def test_golden_keyed_frame():
    hb = full20()
    frame = encode(hb, LAY20, key=KEY)
    assert frame.hex() == GOLDEN_FULL20_KEYED
    plain = bytearray(bytes.fromhex(GOLDEN_FULL20)[:29])
    plain[1] |= 0x01  # bit 15: the 'tagged' flag
    assert len(frame) == 35 and frame[:29] == bytes(plain)  # payload, then 4 tag bytes, then the CRC
    assert decode(frame, LAY20, key=KEY, now=hb.t) == quantise(hb, LAY20)


def test_golden_escape_age_gps_frame():
    lay = WireLayout.tdma([10, 11, 12], cycle_period_s=6.0, t0_s=100.0)
    t = lay.emission_time(12, 5)                                     # 100 + 30 + 4 = 134
    r_far, r_old = 312.34, 7.0
    hb = Heartbeat(12, t, heading=359.9, gps=GpsFix(42.14, 12.24), ranges=(
        Range(10, r_far, lay.emission_time(10, 5) + r_far / C),      # latest ping, escaped range
        Range(11, r_old, lay.emission_time(11, 3) + r_old / C),      # two cycles older than the latest
    ))
    frame = encode(hb, lay)
    assert frame.hex() == GOLDEN_EDGE
    d = decode(frame, lay, now=t)
    assert d.heading == 0.0 and d.gps == GpsFix(pytest.approx(42.14), pytest.approx(12.24))
    assert d.ranges[0].r == pytest.approx(312.3) and d.ranges[1].r == 7.0
    assert d.ranges[1].t == pytest.approx(hb.ranges[1].t, abs=atol_t)


GOLDEN_MOVE_VECTOR = "95846407b4059620ab18"
GOLDEN_MOVE_HEADING = "d5846407b4049000e43c"
GOLDEN_FULL20_MOVE = "8ef0ffffe1e1b940d2824dad19ae67fc62634ab1df32baee3f80d22bebb0659d"
SMALL_MOVE_VECTOR = Heartbeat(id=1, t=18.0, depth=12.3, heading=90.0, ranges=(Range(0, 20.0),),
                              move=Move(dt=8.0, north=4.0, east=-2.4))


def full20_move(**move):
    return dataclasses.replace(full20(), move=Move(**(move or dict(dt=64.0, north=30.0, east=-20.0))))


def test_golden_move_vector_frame_bit_by_bit():
    frame = encode(SMALL_MOVE_VECTOR, LAY4)
    assert frame.hex() == GOLDEN_MOVE_VECTOR
    b = _bits(frame)
    plain = _bits(bytes.fromhex(GOLDEN_SMALL))
    assert int(b[0:2], 2) == 2                 # version 2: a displacement over one cycle (dt implied)
    assert b[2:45] == plain[2:45]              # then the frame without a move, bit for bit
    assert int(b[45:52], 2) == 64 + 25         # north: 4.0 m / 8 s = +0.50 m/s, in 0.02 m/s (64 is zero)
    assert int(b[52:59], 2) == 64 - 15         # east: -2.4 m / 8 s = -0.30 m/s
    assert b[59:64] == "00000" and int(b[64:80], 2) == crc16(frame[:8])
    d = decode(frame, LAY4, now=18.0)
    assert d.move == Move(dt=8.0, north=4.0, east=-2.4)
    assert d.speed == pytest.approx(math.hypot(0.5, 0.3))   # the mean speed, which the vector replaces
    assert (d.depth, d.heading) == (12.3, 90.0)


def test_golden_move_heading_frame_bit_by_bit():
    hb = dataclasses.replace(SMALL_MOVE_VECTOR, move=Move(dt=16.0, heading=45.0))
    frame = encode(hb, LAY4)
    assert frame.hex() == GOLDEN_MOVE_HEADING
    b = _bits(frame)
    assert int(b[0:2], 2) == 3                 # version 3: form and length follow
    assert b[45] == "1"                        # move_form: a mean heading
    assert int(b[46:49], 2) == 1               # move_cycles: code 1 = 2 cycles = 16 s
    assert int(b[49:58], 2) * 360 / 512 == 45.0
    assert decode(frame, LAY4, now=18.0).move == Move(dt=16.0, heading=45.0)


def test_golden_full_20_robot_frame_with_a_movement_vector():
    hb = full20_move()
    frame = encode(hb, LAY20)
    assert frame.hex() == GOLDEN_FULL20_MOVE
    d = decode(frame, LAY20, now=hb.t)
    assert d == quantise(hb, LAY20) and d.heading == quantise(full20(), LAY20).heading
    assert d.move.dt == 64.0 and d.move.north == pytest.approx(29.44) and d.move.east == pytest.approx(-20.48)


def test_crc16_is_ccitt_false():
    assert crc16(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE
    assert crc16(b"") == 0xFFFF


# ---------------------------------------------------------------------------
# Sizes
# ---------------------------------------------------------------------------


def test_20_robots_19_ranges_fit_one_32_byte_frame():
    hb = full20()
    assert len(hb.ranges) == 19
    assert len(encode(hb, LAY20)) <= 32
    assert frame_size_bytes(hb, LAY20) == len(encode(hb, LAY20)) == 31
    # the same heartbeat as compact JSON is more than 20 times longer
    assert len(json.dumps(hb.to_dict(), separators=(",", ":"))) > 20 * 31


def test_20_robots_19_ranges_depth_heading_and_movement_vector_fit_32_bytes():
    hb = full20_move()
    assert len(hb.ranges) == 19 and hb.depth is not None and hb.heading is not None
    assert len(encode(hb, LAY20)) == frame_size_bytes(hb, LAY20) == max_frame_size_bytes(LAY20, move=True) == 32
    # the vector replaces the speed: the same frame whatever the speed was
    assert encode(dataclasses.replace(hb, speed=None), LAY20) == encode(hb, LAY20)
    # a mean heading (a robot without a speed log) fits too; a move over several cycles costs 4 bits more
    hd = dataclasses.replace(full20_move(dt=64.0, heading=200.0), speed=None)
    assert len(encode(hd, LAY20)) == 32
    assert len(encode(full20_move(dt=128.0, north=30.0, east=-20.0), LAY20)) == 33
    # frames without a move are unchanged
    assert encode(full20(), LAY20).hex() == GOLDEN_FULL20


def test_move_dt_comes_from_the_schedule():
    hbs, lay = swarm_log(n=6, cycles=4, period=8.0, jitter=0.005, seed=3)
    prev: dict[int, float] = {}
    out = []
    for h in hbs:   # each robot's displacement since its previous heartbeat, jittered time stamps and all
        dt = h.t - prev.get(h.id, h.t - 8.0)
        prev[h.id] = h.t
        out.append(dataclasses.replace(h, move=Move(dt=dt, north=0.7 * dt, east=-0.2 * dt)))
    for h in out:
        d = quantise(h, lay)
        assert d.move.dt == 8.0 and d.t == pytest.approx(h.t, abs=0.02)
        assert abs(d.move.north - h.move.north) <= 0.01 * 8.0 * (1 + 1e-9) + 0.7 * abs(h.move.dt - 8.0)


@pytest.mark.parametrize("move, field, words", [
    (dict(dt=5.0, north=1.0, east=0.0), "move.dt", "whole number of TDMA cycles"),
    (dict(dt=72.0, north=1.0, east=0.0), "move.dt", "1 to 8 cycles"),
    (dict(dt=8.0, north=10.5, east=0.0), "move.north", "mean velocity of 1.3125 m/s is outside"),
    (dict(dt=8.0, north=0.0, east=-10.5), "move.east", "[-1.28, 1.26] m/s"),
    (dict(dt=8.0, north=float("inf"), east=0.0), "move.north", "finite"),
])
def test_encode_refuses_a_move_the_wire_cannot_carry(move, field, words):
    hb = dataclasses.replace(SMALL_MOVE_VECTOR, move=Move(**move))
    with pytest.raises(ValueError) as exc:
        encode(hb, LAY4)
    assert exc.value.field == field and words in str(exc.value)


def test_sizes_with_tag():
    hb = full20()
    assert len(encode(hb, LAY20, key=KEY)) == frame_size_bytes(hb, LAY20, key=KEY) == 35
    compact = WireLayout.tdma(20, 64.0, tag_bytes=3, crc_with_tag=False)
    assert len(encode(hb, compact, key=KEY)) == 32


def test_max_frame_size_matches_encoded_size():
    for n in (2, 3, 7, 20, 33):
        lay = WireLayout.tdma(n, cycle_period_s=10.0)
        hb = full20(sender=0, cycle=4, layout=lay, base=1.0, step=50.0 / n)
        hb = Heartbeat(hb.id, hb.t, 99.0, 180.0, 1.0, hb.ranges)
        assert max_frame_size_bytes(lay) == len(encode(hb, lay))
        assert max_frame_size_bytes(lay, key=KEY) == len(encode(hb, lay, key=KEY))
        g = Heartbeat(hb.id, hb.t, 99.0, 180.0, 1.0, hb.ranges, GpsFix(-33.9, 151.2))
        assert max_frame_size_bytes(lay, gps=True) == len(encode(g, lay))


def test_link_budget_of_full_heartbeats():
    hbs = [full20(sender=i, cycle=2) for i in range(20)]
    lb = link_budget(hbs, LAY20, bitrates_bps=[80.0])
    js = [len(json.dumps(h.to_dict(), separators=(",", ":"))) for h in hbs]
    assert (lb.wire_bytes_max, lb.wire_bytes_mean, lb.json_bytes_max) == (31, 31.0, max(js))
    assert lb.guard_m == 48.0 and lb.wire_bits_per_cycle_max == 20 * 31 * 8
    ((b, wire_s, json_s),) = lb.cycles
    assert b == 80.0 and wire_s == pytest.approx(20 * (31 * 8 / 80 + 48 / C))
    assert json_s > 20 * wire_s
    assert link_budget(hbs, LAY20, key=KEY).wire_bytes_max == 35
    with pytest.raises(ValueError, match="at least one heartbeat"):
        link_budget([], LAY20)


def test_cycle_length():
    # 20 slots of 32 bytes at 80 bit/s (3.2 s each) plus a 50 m guard
    assert cycle_length_s(32, 20, 80.0, guard_s=50 / C) == pytest.approx(20 * (3.2 + 1 / 30))
    with pytest.raises(ValueError, match="bitrate"):
        cycle_length_s(32, 20, 0.0)


# ---------------------------------------------------------------------------
# Round trip (Hypothesis)
# ---------------------------------------------------------------------------

finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def layout_and_heartbeat(draw):
    n = draw(st.integers(1, 24))
    ids = sorted(draw(st.sets(st.integers(0, 5000), min_size=n, max_size=n)))
    period = draw(st.floats(1.0, 600.0, **finite))
    t0 = draw(st.floats(-1e5, 1e5, **finite))
    if draw(st.booleans()):
        lay = WireLayout.tdma(ids, period, t0_s=t0)
    else:  # uneven slots, any order
        fr = sorted(draw(st.lists(st.floats(0.0, 0.999), min_size=n, max_size=n)))
        assume(all(b - a > 0.01 for a, b in zip(fr, fr[1:])))
        perm = draw(st.permutations(range(n)))
        lay = WireLayout(tuple(ids), period, tuple(fr[perm[k]] * period for k in range(n)), t0_s=t0)
    tol = lay.tolerance_s
    sender = draw(st.sampled_from(ids))
    cycle = draw(st.integers(-20_000, 20_000))
    t_sched = lay.emission_time(sender, cycle)
    t = t_sched + draw(st.floats(-0.99, 0.99)) * tol
    ranges = []
    for j in draw(st.lists(st.sampled_from([i for i in ids if i != sender] or [None]), unique=True)):
        if j is None:
            break
        r = draw(st.one_of(st.floats(0.0, 60.0), st.floats(0.0, lay.max_range_m)))
        tof = r / C
        x = (t_sched - tof - t0 - lay.slot_offsets_s[lay.index(j)]) / period
        assume(abs(x - round(x)) > 3 * tol / period + 1e-6)  # not at the edge of "latest ping"
        age = draw(st.integers(0, lay.max_age_cycles))
        if draw(st.booleans()):
            rt = lay.emission_time(j, math.floor(x) - age) + tof + draw(st.floats(-0.9, 0.9)) * tol
        else:
            rt = None
        ranges.append(Range(j, r, rt))
    opt = draw(st.fixed_dictionaries({
        "depth": st.none() | st.floats(0.0, 204.7),
        "heading": st.none() | st.floats(0.0, 360.0, exclude_max=True),
        "speed": st.none() | st.floats(0.0, 2.52),
        "gps": st.none() | st.builds(GpsFix, st.floats(-90.0, 90.0), st.floats(-180.0, 180.0)),
    }))
    move = None
    form = draw(st.sampled_from(["none", "vector", "heading"]))
    if form != "none":   # over k cycles, dt off by up to the two slot snaps
        k = draw(st.integers(1, 8))
        dt = k * period + draw(st.floats(-0.99, 0.99)) * 2 * tol
        assume(dt > 0)
        if form == "vector":
            vn, ve = draw(st.floats(-1.28, 1.26)), draw(st.floats(-1.28, 1.26))
            move = Move(dt=dt, north=vn * k * period, east=ve * k * period)
        else:
            move = Move(dt=dt, heading=draw(st.floats(0.0, 360.0, exclude_max=True)))
    return lay, Heartbeat(sender, t, ranges=tuple(ranges), move=move, **opt)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(layout_and_heartbeat(), st.booleans())
def test_round_trip_within_quantisation_step(case, keyed):
    lay, hb = case
    key = KEY if keyed else None
    frame = encode(hb, lay, key=key)
    assert len(frame) == frame_size_bytes(hb, lay, key=key)
    # a receiver whose clock is up to 3 cycles off still resolves the counter
    now = hb.t + 3.4 * lay.cycle_period_s * (1 if hb.id % 2 else -1)
    d = decode(frame, lay, key=key, now=now)
    assert d.id == hb.id
    assert abs(d.t - hb.t) <= lay.tolerance_s + atol_t
    vector = hb.move is not None and hb.move.has_vector
    for name, step in (("depth", 0.1),) + ((("speed", 0.04),) if not vector else ()):
        a, b = getattr(hb, name), getattr(d, name)
        assert (a is None) == (b is None)
        if a is not None:
            assert abs(a - b) <= step / 2 + 1e-9
    if hb.heading is None:
        assert d.heading is None
    else:
        diff = (d.heading - hb.heading + 180.0) % 360.0 - 180.0
        assert abs(diff) <= 360 / 1024 + 1e-9 and 0 <= d.heading < 360
    if hb.move is None:
        assert d.move is None
    else:   # dt: a whole number of cycles; the move's values within half a step (of mean velocity * dt)
        k = round(hb.move.dt / lay.cycle_period_s)
        assert d.move.dt == pytest.approx(k * lay.cycle_period_s, rel=1e-12)
        assert abs(d.move.dt - hb.move.dt) <= 2 * lay.tolerance_s + atol_t
        if vector:
            half = lay.move_resolution_mps / 2 * d.move.dt + 1e-6
            assert abs(d.move.north - hb.move.north) <= half and abs(d.move.east - hb.move.east) <= half
            assert d.speed == pytest.approx(math.hypot(d.move.north, d.move.east) / d.move.dt, abs=1e-8)
            assert d.move.heading is None
        else:
            diff = (d.move.heading - hb.move.heading + 180.0) % 360.0 - 180.0
            assert abs(diff) <= 360 / 1024 + 1e-9 and 0 <= d.move.heading < 360 and not d.move.has_vector
    if hb.gps is None:
        assert d.gps is None
    else:
        assert abs(d.gps.lat - hb.gps.lat) <= 0.5e-5 + 1e-9 and abs(d.gps.lon - hb.gps.lon) <= 0.5e-5 + 1e-9
    assert sorted(r.id for r in d.ranges) == sorted(r.id for r in hb.ranges)
    assert [r.id for r in d.ranges] == sorted((r.id for r in hb.ranges), key=lay.index)
    by_id = {r.id: r for r in hb.ranges}
    for rg in d.ranges:
        orig = by_id[rg.id]
        assert abs(rg.r - orig.r) <= lay.range_resolution_m / 2 + 1e-9
        assert rg.t <= d.t + 2 * lay.tolerance_s + 1e-6  # heard before the heartbeat
        if orig.t is not None:
            # the documented error: the snap of the neighbour's emission to its slot + range step / c
            assert abs(rg.t - orig.t) <= lay.tolerance_s + lay.range_resolution_m / C + atol_t
    # canonical: the decoded heartbeat encodes to the same bytes; quantising twice changes nothing
    assert encode(d, lay, key=key) == frame
    if not keyed:
        assert quantise(d, lay) == d


def test_jittered_emissions_snap_to_their_slots():
    hbs, lay = swarm_log(n=20, cycles=10, period=4.0, jitter=0.005, loss=0.1, seed=11)
    inf = WireLayout.from_heartbeats(hbs)
    assert inf.cycle_period_s == pytest.approx(4.0, abs=2e-4)
    assert inf.tolerance_s == pytest.approx(0.05, rel=0.05)  # a quarter of the 0.2 s slot, as fitted
    for hb in hbs:
        q = quantise(hb, inf)
        assert abs(q.t - hb.t) <= 0.015 + 0.002  # the jitter (3 std at most) plus the fit
        assert [r.r for r in q.ranges] == pytest.approx([r.r for r in sorted(hb.ranges, key=lambda r: r.id)],
                                                         abs=0.05 + 1e-9)
        assert [r.t for r in q.ranges] == pytest.approx([r.t for r in sorted(hb.ranges, key=lambda r: r.id)],
                                                         abs=0.017 + 0.05 / C)
        assert len(encode(hb, inf)) == frame_size_bytes(hb, inf) <= 36  # 36: stale ranges carry ages


def test_range_time_comes_from_the_schedule_when_the_log_has_none():
    hb = full20()
    bare = Heartbeat(hb.id, hb.t, ranges=tuple(Range(r.id, r.r) for r in hb.ranges))
    q = quantise(bare, LAY20)
    assert [r.t for r in q.ranges] == pytest.approx([r.t for r in hb.ranges], abs=0.05 / C + atol_t)


def test_swarm_log_with_loss_round_trips_with_ages():
    hbs, lay = swarm_log(n=8, cycles=8, loss=0.4, seed=3)
    lay = dataclasses.replace(lay, age_bits=3)  # up to 7 cycles old: 40 % loss makes long gaps
    aged = 0
    for hb in hbs:
        d = quantise(hb, lay)
        assert [r.t for r in d.ranges] == pytest.approx([r.t for r in sorted(hb.ranges, key=lambda r: r.id)],
                                                         abs=0.05 / C + atol_t)
        aged += any(r.t < hb.t - lay.cycle_period_s for r in hb.ranges)
    assert aged > 0  # the log did exercise the age field


def test_stale_ranges_raise_or_drop():
    hbs, lay = swarm_log(n=3, cycles=8, loss=0.0)
    hb = hbs[-1]
    j = hb.ranges[0].id
    old = Range(j, hb.ranges[0].r, hb.ranges[0].t - 4 * lay.cycle_period_s)  # 4 cycles older; age field holds 3
    stale = Heartbeat(hb.id, hb.t, ranges=(old,) + hb.ranges[1:])
    with pytest.raises(ValueError, match=r"ranges\[0\].t: range to robot \d+ is 4 cycles old"):
        encode(stale, lay)
    dropped = quantise(stale, WireLayout.tdma(3, lay.cycle_period_s, on_stale="drop"))
    assert [r.id for r in dropped.ranges] == [r.id for r in hb.ranges[1:]]


# ---------------------------------------------------------------------------
# Bad values for the encoder
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("change, words", [
    (dict(t=18.6), r"t: emission time 18.6 s is \+0.6 s off robot 1's TDMA slot \(nearest slot 18 s, tolerance 0.5 s\)"),
    (dict(id=9), r"id: robot 9 is not in the wire layout"),
    (dict(depth=250.0), r"depth: 250.0 m is outside what the 11-bit wire field carries \(\[0, 204.7\] m"),
    (dict(depth=-1.0), r"depth: -1.0 m is outside"),
    (dict(speed=2.6), r"speed: 2.6 m/s is outside what the 6-bit wire field carries \(\[0, 2.52\] m/s"),
    (dict(heading=360.0), r"heading: 360.0 deg is outside \[0, 360\)"),
    (dict(heading=float("nan")), r"heading: must be a finite number"),
    (dict(gps=GpsFix(91.0, 0.0)), r"gps.lat: 91.0 deg is outside"),
    (dict(ranges=(Range(1, 3.0),)), r"ranges\[0\].id: range to itself"),
    (dict(ranges=(Range(7, 3.0),)), r"ranges\[0\].id: neighbour 7 is not in the wire layout"),
    (dict(ranges=(Range(0, 3.0), Range(0, 4.0))), r"ranges\[1\].id: second range to robot 0 in one heartbeat: a frame carries one range per neighbour"),
    (dict(ranges=(Range(0, -0.2),)), r"ranges\[0\].r: range to robot 0 is -0.2 m; ranges must be >= 0"),
    (dict(ranges=(Range(0, 2000.0),)), r"ranges\[0\].r: range to robot 0 is 2000.0 m; the wire carries at most 1689.4 m"),
    (dict(ranges=(Range(0, 20.0, 17.9),)), r"ranges\[0\].t: range to robot 0 measured at 17.9 s, \+1.887 s off the arrival"),
    (dict(ranges=(Range(0, 20.0, 24.0 + 20 / C),)), r"ranges\[0\].t: range to robot 0 measured at 24.01.* s, after"),
])
def test_encode_refuses_what_the_wire_cannot_carry(change, words):
    base = dict(id=1, t=18.0, depth=12.3, heading=90.0, ranges=(Range(0, 20.0),))
    base.update(change)
    with pytest.raises(ValueError, match=words):
        encode(Heartbeat(**base), LAY4)


def test_short_key_refused():
    with pytest.raises(ValueError, match="at least 16 bytes"):
        encode(full20(), LAY20, key=b"short")


@pytest.mark.parametrize("kw, words", [
    (dict(ids=(), cycle_period_s=1.0, slot_offsets_s=()), "at least one robot"),
    (dict(ids=(1, 1), cycle_period_s=1.0, slot_offsets_s=(0.0, 0.5)), r"distinct; repeated: \[1\]"),
    (dict(ids=(1, 2), cycle_period_s=1.0, slot_offsets_s=(0.0,)), "one slot offset per id"),
    (dict(ids=(1,), cycle_period_s=-4.0, slot_offsets_s=(0.0,)), r"'cycle_period_s' .* > 0. Got -4.0"),
    (dict(ids=(1,), cycle_period_s=4.0, slot_offsets_s=(0.0,), range_bits=1), r"'range_bits' .* \[2, 24\]. Got 1"),
    (dict(ids=(1,), cycle_period_s=4.0, slot_offsets_s=(0.0,), tag_bytes=1), r"'tag_bytes'"),
    (dict(ids=(1,), cycle_period_s=4.0, slot_offsets_s=(0.0,), time_tolerance_s=2.0), r"'time_tolerance_s'"),
    (dict(ids=(1,), cycle_period_s=4.0, slot_offsets_s=(0.0,), on_stale="ignore"), r"'on_stale'"),
    (dict(ids=(1,), cycle_period_s=4.0, slot_offsets_s=(0.0,), move_bits=1), r"'move_bits' .* \[2, 16\]. Got 1"),
    (dict(ids=(1,), cycle_period_s=4.0, slot_offsets_s=(0.0,), move_resolution_mps=0.0), r"'move_resolution_mps'"),
])
def test_layout_validation_names_parameter_and_value(kw, words):
    with pytest.raises((ValueError, TypeError), match=words):
        WireLayout(**kw)


def test_layout_inferred_from_log_matches_schedule():
    hbs, lay = swarm_log(n=12, cycles=6, period=7.5, t0=30.0, loss=0.3, seed=5)
    drop = {3, 4, 5, 17, 40}  # lost heartbeats make 2x gaps
    inf = WireLayout.from_heartbeats([h for k, h in enumerate(hbs) if k not in drop])
    assert inf.ids == lay.ids
    assert inf.cycle_period_s == pytest.approx(7.5, abs=1e-9)
    assert inf.t0_s == pytest.approx(30.0)
    assert [inf.emission_time(i, 2) for i in inf.ids] == pytest.approx([lay.emission_time(i, 2) for i in lay.ids])
    assert inf.tolerance_s == pytest.approx(0.25 * 7.5 / 12)
    with pytest.raises(ValueError, match="no robot sent two heartbeats"):
        WireLayout.from_heartbeats(hbs[:3])


def test_layout_json_round_trip():
    lay = WireLayout((4, 9, 2), 12.0, (0.0, None, 6.5), t0_s=3.0, tag_bytes=8, on_stale="drop", move_bits=9,
                     move_resolution_mps=0.005)
    assert WireLayout.from_dict(json.loads(json.dumps(lay.to_dict()))) == lay
    old = {k: v for k, v in lay.to_dict().items() if not k.startswith("move_")}  # a header without them
    assert WireLayout.from_dict(old).move_bits == 7
    with pytest.raises(ValueError, match="unknown wire layout parameters: \\['colour'\\]"):
        WireLayout.from_dict({**lay.to_dict(), "colour": 1})


# ---------------------------------------------------------------------------
# Corrupted and random frames: only DecodeError
# ---------------------------------------------------------------------------

FRAMES = [encode(full20(), LAY20), encode(full20(sender=0, cycle=9), LAY20),
          encode(Heartbeat(1, 18.0, depth=12.3, heading=90.0, ranges=(Range(0, 20.0),)), LAY4),
          bytes.fromhex(GOLDEN_FULL20_MOVE), encode(full20_move(dt=192.0, north=-50.0, east=3.0), LAY20),
          bytes.fromhex(GOLDEN_MOVE_VECTOR), bytes.fromhex(GOLDEN_MOVE_HEADING)]


def _decode_or_decode_error(frame, lay, key=None, now=200.0):
    try:
        hb = decode(frame, lay, key=key, now=now)
    except DecodeError:
        return None
    # anything accepted is a canonical frame
    assert encode(hb, lay, key=key) == frame
    return hb


def test_every_single_bit_flip_is_a_checksum_error():
    for frame in FRAMES:
        lay = LAY4 if len(frame) < 20 else LAY20
        for k in range(8 * len(frame)):
            bad = bytearray(frame)
            bad[k // 8] ^= 0x80 >> (k % 8)
            with pytest.raises(ChecksumError):
                decode(bytes(bad), lay, now=200.0)


def test_random_two_and_three_bit_errors_are_checksum_errors():
    rng = np.random.default_rng(7)
    frame = FRAMES[0]
    for _ in range(3000):
        bad = bytearray(frame)
        for k in rng.choice(8 * len(frame), size=int(rng.integers(2, 4)), replace=False):
            bad[k // 8] ^= 0x80 >> (k % 8)
        with pytest.raises(ChecksumError):
            decode(bytes(bad), LAY20, now=200.0)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=80), st.booleans())
def test_fuzz_random_bytes(data, fix_crc):
    if fix_crc:  # get past the CRC so the parser itself is exercised
        data = data + crc16(data).to_bytes(2, "big")
    for lay in (LAY4, LAY20):
        _decode_or_decode_error(data, lay)
        try:
            decode(data, lay, key=KEY, now=0.0)
        except DecodeError:
            pass


FRAMES_KEYED = [encode(full20(), LAY20, key=KEY),
                encode(Heartbeat(1, 18.0, depth=12.3, heading=90.0, ranges=(Range(0, 20.0),)), LAY4, key=KEY)]


@settings(max_examples=400, deadline=None)
@given(st.sampled_from([(f, None) for f in FRAMES] + [(f, KEY) for f in FRAMES_KEYED]), st.data())
def test_fuzz_mutated_frames(case, data):
    frame, key = case
    lay = LAY4 if len(frame) < 20 else LAY20
    body = bytearray(frame[:-2])
    op = data.draw(st.sampled_from(["flip", "truncate", "extend", "insert", "delete", "splice"]))
    if op == "flip":
        for k in data.draw(st.lists(st.integers(0, 8 * len(body) - 1), min_size=1, max_size=6)):
            body[k // 8] ^= 0x80 >> (k % 8)
    elif op == "truncate":
        body = body[: data.draw(st.integers(0, len(body)))]
    elif op == "extend":
        body += data.draw(st.binary(min_size=1, max_size=8))
    elif op == "insert":
        k = data.draw(st.integers(0, len(body)))
        body[k:k] = data.draw(st.binary(min_size=1, max_size=4))
    elif op == "delete":
        k = data.draw(st.integers(0, len(body) - 1))
        del body[k: k + data.draw(st.integers(1, 4))]
    else:
        other = data.draw(st.sampled_from(FRAMES))
        k = data.draw(st.integers(0, len(body)))
        body = body[:k] + bytearray(other[k:-2])
    bad = bytes(body) + crc16(bytes(body)).to_bytes(2, "big")  # valid CRC: the parser must cope
    _decode_or_decode_error(bad, lay, key=key, now=data.draw(st.floats(-1e6, 1e6)))
    _decode_or_decode_error(bytes(body) + frame[-2:], lay, key=key)


def test_decode_error_messages():
    f = FRAMES[0]
    with pytest.raises(DecodeError, match="truncated"):
        decode(f[:3], LAY20, now=200.0)
    b = bytearray(f[:-2]); b[0] = b[0] & 0x3F  # version 0, reserved
    with pytest.raises(DecodeError, match="unsupported wire version 0"):
        decode(bytes(b) + crc16(bytes(b)).to_bytes(2, "big"), LAY20, now=200.0)
    b = bytearray(f[:-2]); b[0] = (b[0] & 0xC1) | (25 << 1)  # sender index 25 of 20
    with pytest.raises(DecodeError, match="sender index 25 is not in the layout"):
        decode(bytes(b) + crc16(bytes(b)).to_bytes(2, "big"), LAY20, now=200.0)
    b = bytes.fromhex(GOLDEN_MOVE_VECTOR)[:-2]   # turned into version 3: a move's form and cycles should follow
    b = bytes([b[0] | 0x40]) + b[1:]
    with pytest.raises(DecodeError):
        decode(b + crc16(b).to_bytes(2, "big"), LAY4, now=18.0)
    from shoal.io.wire.encode import _pack, _plan

    for change, words in (({"has_speed": 1, "speed": 10}, "a speed and a movement vector"),
                          ({"version": 3, "move_x": 1, "move_form": 0, "move_cycles": 0}, "which is version 2")):
        v, items, _ = _plan(SMALL_MOVE_VECTOR, LAY4, False)   # a frame no encoder makes: one heartbeat, one frame
        b = _pack({**v, **change}, items, LAY4)
        with pytest.raises(DecodeError, match=words):
            decode(b + crc16(b).to_bytes(2, "big"), LAY4, now=18.0)
    b = f[:-2] + b"\0"
    with pytest.raises(DecodeError, match="unexpected trailing bytes"):
        decode(b + crc16(b).to_bytes(2, "big"), LAY20, now=200.0)
    with pytest.raises(ValueError, match="needs the receiver's clock"):
        decode(f, LAY20)


# ---------------------------------------------------------------------------
# Authentication: tampered, forged, replayed -> 100 % refused
# ---------------------------------------------------------------------------


def test_tampered_frames_all_refused_even_with_a_fixed_crc():
    hb = full20()
    frame = encode(hb, LAY20, key=KEY)
    payload_tag = frame[:-2]
    n = 0
    for k in range(8 * len(payload_tag)):
        bad = bytearray(payload_tag)
        bad[k // 8] ^= 0x80 >> (k % 8)
        bad = bytes(bad) + crc16(bytes(bad)).to_bytes(2, "big")  # the attacker recomputes the CRC
        with pytest.raises(DecodeError) as ei:
            decode(bad, LAY20, key=KEY, now=hb.t)
        if k >= 7:  # past the version and sender fields, which are checked before the tag
            assert isinstance(ei.value, AuthenticationError)
            n += 1
    assert n == 8 * len(payload_tag) - 7


def test_forged_frames_refused():
    hb = full20()
    forged = encode(hb, LAY20, key=OTHER_KEY)  # an intruder's modem without the swarm key
    with pytest.raises(AuthenticationError, match="tag mismatch"):
        decode(forged, LAY20, key=KEY, now=hb.t)
    rng = np.random.default_rng(1)
    good = encode(hb, LAY20, key=KEY)
    for _ in range(500):  # random tags never pass
        tag = rng.bytes(4)
        body = good[:29] + tag
        with pytest.raises(AuthenticationError):
            decode(body + crc16(body).to_bytes(2, "big"), LAY20, key=KEY, now=hb.t)
    with pytest.raises(AuthenticationError, match="no authentication tag, and a key is required"):
        decode(encode(hb, LAY20), LAY20, key=KEY, now=hb.t)
    with pytest.raises(AuthenticationError, match="carries an authentication tag but no key"):
        decode(good, LAY20, now=hb.t)


def test_replayed_frames_refused():
    guard = ReplayGuard()
    hbs, lay = swarm_log(n=5, cycles=40, period=8.0)
    frames = [(hb.t, encode(hb, lay, key=KEY)) for hb in hbs]
    for t, f in frames:
        decode(f, lay, key=KEY, now=t + 0.02, replay_guard=guard)
    # the same frames again: within the counter window (same cycle), and after the counter wrapped
    for t, f in frames:
        with pytest.raises(AuthenticationError, match="replayed"):
            decode(f, lay, key=KEY, now=t + 3 * lay.cycle_period_s, replay_guard=guard)
        with pytest.raises(AuthenticationError, match="tag mismatch"):
            decode(f, lay, key=KEY, now=t + 8 * lay.cycle_period_s, replay_guard=ReplayGuard())
    # a refused frame does not poison the guard: the genuine next cycle is accepted
    hb = hbs[-1]
    nxt = Heartbeat(hb.id, hb.t + lay.cycle_period_s, ranges=())
    decode(encode(nxt, lay, key=KEY), lay, key=KEY, now=nxt.t, replay_guard=guard)


def test_replay_guard_window():
    g = ReplayGuard(window_cycles=4)
    for c in range(10):
        g.check(2, c); g.record(2, c)
    with pytest.raises(AuthenticationError, match="older than the replay window"):
        g.check(2, 5)
    g.check(3, 5)  # another sender is independent


def test_compact_tag_without_crc():
    lay = WireLayout.tdma(20, 64.0, tag_bytes=3, crc_with_tag=False)
    hb = full20(layout=lay)
    f = encode(hb, lay, key=KEY)
    assert len(f) == 32 and decode(f, lay, key=KEY, now=hb.t) == quantise(hb, lay)
    for k in range(8 * len(f)):  # with no CRC, the tag catches every corruption
        bad = bytearray(f)
        bad[k // 8] ^= 0x80 >> (k % 8)
        with pytest.raises(DecodeError):
            decode(bytes(bad), lay, key=KEY, now=hb.t)


# ---------------------------------------------------------------------------
# Files of frames
# ---------------------------------------------------------------------------


def _frames_file(tmp_path, key=None, n=6, cycles=4):
    hbs, lay = swarm_log(n=n, cycles=cycles)
    p = tmp_path / "frames.bin"
    write_frames(p, lay, [(hb.t, encode(hb, lay, key=key)) for hb in hbs])
    return p, hbs, lay


def test_frame_file_round_trip(tmp_path):
    p, hbs, lay = _frames_file(tmp_path)
    res = read_frames(p)
    assert res.ok and res.n_frames == len(hbs) and res.layout == lay
    assert list(res.heartbeats) == [quantise(h, lay) for h in hbs]


def test_frame_file_corruption_loses_only_the_damaged_frames(tmp_path):
    p, hbs, lay = _frames_file(tmp_path)
    data = bytearray(p.read_bytes())
    recs = [m.start() for m in re.finditer(re.escape(b"\xa5\x5a"), bytes(data))]
    head_end = recs[0]
    # frame 3's body, frame 10's record header (its length), 5 garbage bytes before frame 15
    sizes = [len(encode(h, lay)) for h in hbs]
    starts = [head_end]
    for s in sizes[:-1]:
        starts.append(starts[-1] + 13 + s)
    data[starts[3] + 13 + 4] ^= 0x10
    data[starts[10] + 2] ^= 0x01
    data[starts[15]:starts[15]] = b"\x00\x01\x02\x03\x04"
    p.write_bytes(bytes(data))
    rej = tmp_path / "rej.jsonl"
    res = read_frames(p, rejects=rej)
    got = {h.t for h in res.heartbeats}
    want = {quantise(h, lay).t for k, h in enumerate(hbs) if k not in (3, 10)}
    assert got == want and len(res.heartbeats) == len(hbs) - 2
    assert res.counts()["checksum"] == 1 and res.counts()["record"] == 2
    lines = [json.loads(x) for x in rej.read_text().splitlines()]
    assert len(lines) == 3 and {"frame", "offset", "kind", "error", "hex"} <= set(lines[0])
    with pytest.raises(ChecksumError, match=r"frames.bin frame 3 \(byte \d+\): CRC mismatch"):
        read_frames(p, on_error="raise")


def test_frame_file_truncated_and_bad_header(tmp_path):
    p, hbs, lay = _frames_file(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data[:-5])
    res = read_frames(p)
    assert len(res.heartbeats) == len(hbs) - 1 and "truncated" in res.problems[0].message
    p.write_bytes(b"JUNKJUNK" + data[8:])
    with pytest.raises(DecodeError, match="not a shoal frame file"):
        read_frames(p)
    bad = bytearray(data); bad[20] ^= 0xFF
    p.write_bytes(bytes(bad))
    with pytest.raises(DecodeError, match="file header"):
        read_frames(p)


def test_frame_file_replays_and_wrong_key(tmp_path):
    p, hbs, lay = _frames_file(tmp_path, key=KEY)
    data = p.read_bytes()
    first = data.index(b"\xa5\x5a")
    second = data.index(b"\xa5\x5a", first + 1)
    p.write_bytes(data + data[first:second])  # an attacker re-sends the first frame
    res = read_frames(p, key=KEY)
    assert len(res.heartbeats) == len(hbs) and res.counts() == {"authentication": 1}
    res = read_frames(p, key=OTHER_KEY)
    assert not res.heartbeats and res.counts() == {"authentication": len(hbs) + 1}


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------


@pytest.fixture()
def log_file(tmp_path):
    hbs, _ = swarm_log(n=20, cycles=3, period=64.0, loss=0.05, seed=2)
    p = tmp_path / "log.jsonl"
    write_log(p, hbs)
    return p


def test_cli_encode_decode_round_trip(tmp_path, log_file, capsys):
    out, back = tmp_path / "f.bin", tmp_path / "back.jsonl"
    assert main(["encode", str(log_file), "--out", str(out)]) == 0
    assert "60 frames" in capsys.readouterr().out
    assert main(["decode", str(out), "--out", str(back)]) == 0
    orig = read_log(log_file).heartbeats
    got = read_log(back).heartbeats
    lay = WireLayout.from_heartbeats(orig)
    assert [h.to_dict() for h in got] == [quantise(h, lay).to_dict() for h in orig]  # the log keeps 1e-6


def test_cli_keyed_and_corrupted(tmp_path, log_file, capsys):
    key = tmp_path / "swarm.key"
    key.write_bytes(KEY)
    out, back = tmp_path / "f.bin", tmp_path / "back.jsonl"
    assert main(["encode", str(log_file), "--out", str(out), "--key", str(key)]) == 0
    data = bytearray(out.read_bytes())
    data[-3] ^= 0x04  # corrupt the last frame
    out.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(["decode", str(out), "--out", str(back), "--key", str(key)]) == 1
    err = capsys.readouterr().err
    assert "59 heartbeats decoded" in err and "1 refused (1 checksum)" in err
    rej = Path(str(back) + ".rejects.jsonl")
    assert rej.exists() and len(rej.read_text().splitlines()) == 1
    assert len(read_log(back).heartbeats) == 59
    assert main(["decode", str(out), "--out", str(back), "--key", str(key), "--strict"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shoal: error: ") and "frame 59" in err and "CRC mismatch" in err
    assert "Traceback" not in err
    other = tmp_path / "other.key"
    other.write_bytes(OTHER_KEY)
    assert main(["decode", str(out), "--out", str(back), "--key", str(other)]) == 1
    assert "60 refused (59 authentication, 1 checksum)" in capsys.readouterr().err
    assert main(["decode", str(out), "--out", str(back)]) == 2  # no key for tagged frames: one line, the hint
    err = capsys.readouterr().err
    assert err == (f"shoal: error: {out}: frames are authenticated (a tag on 59 of 60 frames) and no key was "
                   "given; pass --key KEYFILE\n")


@pytest.mark.parametrize("args, words", [
    (["encode", "{missing}", "--out", "{tmp}/f.bin"], "cannot open"),
    (["decode", "{log}", "--out", "{tmp}/x.jsonl"], "not a shoal frame file"),
    (["encode", "{log}", "--out", "{tmp}/f.bin", "--key", "{short}"], "key file holds 5 bytes"),
    (["encode", "{bad}", "--out", "{tmp}/f.bin"], "line 2: t: emission time 100.3 s is"),
    (["encode", "{log}", "--out", "{tmp}/f.bin", "--cycle-period", "-1"], "'cycle_period_s'"),
    (["link", "{log}", "--bitrate", "0"], "--bitrate must be > 0"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, log_file, capsys, args, words):
    short = tmp_path / "short.key"
    short.write_bytes(b"12345")
    hbs = read_log(log_file).heartbeats
    bad = tmp_path / "bad.jsonl"
    write_log(bad, [hbs[0], Heartbeat(hbs[1].id, 100.3), *hbs[2:]])
    names = dict(missing=tmp_path / "nope.jsonl", tmp=tmp_path, log=log_file, short=short, bad=bad)
    assert main([a.format(**names) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shoal: error: ") and words in err and err.count("\n") == 1


def test_cli_link_prints_sizes(log_file, capsys):
    assert main(["link", str(log_file), "--bitrate", "80", "--bitrate", "1000"]) == 0
    out = capsys.readouterr().out
    hbs = read_log(log_file).heartbeats
    lay = WireLayout.from_heartbeats(hbs)
    sizes = [frame_size_bytes(h, lay) for h in hbs]
    js = [len(json.dumps(h.to_dict(), separators=(",", ":"))) for h in hbs]
    assert "60 heartbeats from 20 robots" in out
    assert re.search(rf"bytes/heartbeat, max\s+{max(sizes)}\s+{max(js)}", out)
    assert re.search(rf"bits/cycle, max\s+{8 * 20 * max(sizes)}\s", out)
    guard = max(r.r for h in hbs for r in h.ranges) / C
    assert f"{cycle_length_s(max(sizes), 20, 80.0, guard_s=guard):.2f} s" in out
    assert main(["link", str(log_file), "--tag-bytes", "4"]) == 0
    assert re.search(rf"bytes/heartbeat, max\s+{max(sizes) + 4}\s", capsys.readouterr().out)


def _with_moves(hbs, period):
    prev: dict[int, float] = {}
    out = []
    for h in hbs:
        dt = h.t - prev.get(h.id, h.t - period)
        prev[h.id] = h.t
        out.append(dataclasses.replace(h, move=Move(dt=dt, north=0.6 * dt, east=-0.3 * dt)))
    return out


def test_link_budget_with_and_without_moves():
    hbs = [full20(sender=i, cycle=2) for i in range(20)]
    plain = link_budget(hbs, LAY20)
    assert plain.n_moves == 0 and plain.wire_bytes_max_without_move == plain.wire_bytes_max == 31
    lb = link_budget([dataclasses.replace(h, move=Move(dt=64.0, north=20.0, east=5.0)) for h in hbs], LAY20)
    assert lb.n_moves == 20 and lb.wire_bytes_max == 32 and lb.wire_bytes_max_without_move == 31
    assert lb.json_bytes_max_without_move == plain.json_bytes_max < lb.json_bytes_max


def test_cli_link_shows_the_cost_of_the_move(tmp_path, capsys):
    hbs, _ = swarm_log(n=20, cycles=3, period=64.0, loss=0.05, seed=2)
    p = tmp_path / "moves.jsonl"
    write_log(p, _with_moves(hbs, 64.0))
    assert main(["link", str(p)]) == 0
    out = capsys.readouterr().out
    back = read_log(p).heartbeats
    lay = WireLayout.from_heartbeats(back)
    with_move = [frame_size_bytes(h, lay) for h in back]
    without = [frame_size_bytes(dataclasses.replace(h, move=None), lay) for h in back]
    assert max(with_move) == max(without) + 1          # 8 more bits in place of 6 for the speed
    assert "move: 60 of 60 heartbeats carry one" in out
    assert re.search(rf"bytes/heartbeat, max\s+{max(with_move)}\s", out)
    assert re.search(rf"without it:\n.*\nbytes/heartbeat, max\s+{max(without)}\s", out)
    assert f"{cycle_length_s(max(without), 20, 80.0, guard_s=max(r.r for h in back for r in h.ranges) / C):.2f} s" in out
    # encode and decode carry it; a move the wire cannot carry names its line and field
    f, back_log = tmp_path / "m.bin", tmp_path / "back.jsonl"
    assert main(["encode", str(p), "--out", str(f)]) == 0 and main(["decode", str(f), "--out", str(back_log)]) == 0
    dec = read_log(back_log).heartbeats
    assert all(d.move is not None and d.move.dt == 64.0 for d in dec)
    capsys.readouterr()
    lines = p.read_text().splitlines()
    bad = json.loads(lines[4]); bad["move"]["dt"] = 50.0
    lines[4] = json.dumps(bad)
    p.write_text("\n".join(lines) + "\n")
    assert main(["encode", str(p), "--out", str(tmp_path / "x.bin")]) == 2
    err = capsys.readouterr().err
    assert f"{p} line 5: move.dt: dt = 50.0 s is not a whole number of TDMA cycles" in err and "Traceback" not in err


# ---------------------------------------------------------------------------
# The document matches the code
# ---------------------------------------------------------------------------


def test_docs_field_table_matches_code():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "wire.md").read_text()
    m = re.search(r"<!-- fields:begin -->\n(.*?)<!-- fields:end -->", doc, re.S)
    assert m, "docs/wire.md lost its field table markers"
    assert m.group(1) == field_table_markdown()
    assert [f.name for f in FIELDS][:3] == ["version", "sender", "cycle"]


def test_docs_size_tables_match_code():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "wire.md").read_text()
    rows = re.findall(r"^\| (\d+) \| (\d+) \| (\d+) \| (\d+) \| (\d+) \| (\d+) \| (\d+) \|$", doc, re.M)
    assert len(rows) >= 5
    for n, *sizes in rows:
        lay = WireLayout.tdma(int(n), 60.0)
        compact = WireLayout.tdma(int(n), 60.0, tag_bytes=3, crc_with_tag=False)
        want = [max_frame_size_bytes(lay), max_frame_size_bytes(lay, key=KEY), max_frame_size_bytes(compact, key=KEY),
                max_frame_size_bytes(lay, gps=True), max_frame_size_bytes(lay, ages=True),
                max_frame_size_bytes(lay, move=True)]
        assert [int(x) for x in sizes] == want, f"docs/wire.md size row for {n} robots"
    hb = full20()
    assert f"| no tag (CRC-16) | **{len(encode(hb, LAY20))}** |" in doc
    assert f"| 4-byte tag + CRC-16 (default) | {len(encode(hb, LAY20, key=KEY))} |" in doc
    assert "683 bytes" in doc and len(json.dumps(hb.to_dict(), separators=(",", ":"))) == 683
    moves = {"movement vector over one cycle, in place of the speed": full20_move(),
             "mean heading over one cycle, no speed": dataclasses.replace(full20_move(dt=64.0, heading=9.0), speed=None),
             "movement vector over 2 to 8 cycles": full20_move(dt=512.0, north=1.0, east=2.0)}
    for what, h in moves.items():
        assert re.search(rf"^\| {what} \| \**{len(encode(h, LAY20))}\** \|$", doc, re.M), what
    b = _bits(bytes.fromhex(GOLDEN_MOVE_VECTOR))
    assert " ".join(f"{x:02x}" for x in bytes.fromhex(GOLDEN_MOVE_VECTOR)[:-2]) in doc
    assert f"{b[0:2]} {b[2:4]} {b[4:7]} {b[7:13]} {b[13:16]} {b[16:25]} {b[25:36]} {b[36:45]} {b[45:52]} {b[52:59]}" in doc


def test_fault_injection_counts_match(tmp_path):
    """Issue 7: 20 robots, 30 % ping loss, 5 % of frames corrupted -> exactly those refused, the rest intact."""
    hbs, lay = swarm_log(n=20, cycles=5, period=64.0, loss=0.3, seed=21)
    lay = dataclasses.replace(lay, on_stale="drop")
    rng = np.random.default_rng(4)
    frames = [encode(h, lay, key=KEY) for h in hbs]
    bad = set(rng.choice(len(frames), size=len(frames) // 20, replace=False).tolist())
    sent = []
    for k, f in enumerate(frames):
        if k in bad:
            f = bytearray(f)
            for bit in rng.choice(8 * len(f), size=int(rng.integers(1, 4)), replace=False):
                f[bit // 8] ^= 0x80 >> (bit % 8)
            f = bytes(f)
        sent.append((hbs[k].t + 0.03, f))
    p = tmp_path / "frames.bin"
    write_frames(p, lay, sent)
    res = read_frames(p, key=KEY, rejects=tmp_path / "rej.jsonl")
    assert res.n_frames == len(frames) and res.counts() == {"checksum": len(bad)}
    assert sorted(pr.frame for pr in res.problems) == sorted(bad)
    assert list(res.heartbeats) == [quantise(h, lay) for k, h in enumerate(hbs) if k not in bad]
