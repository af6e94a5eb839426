"""Encoding a heartbeat into a frame, and the frame's size."""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
from typing import Any, Mapping, Sequence

from shoal.model import Heartbeat, Move
from shoal.io.wire.bits import _BitWriter, crc16
from shoal.io.wire.frame import (
    Field, WIRE_VERSION, WireLayout, _BY_NAME, _FieldValueError, _PAYLOAD, _RANGE_GROUP,
    _TAG_DOMAIN, _V_MOVE, _V_MOVE1, _from_code, _to_code)


def _check_key(key: bytes | None) -> bytes | None:
    if key is None:
        return None
    if not isinstance(key, (bytes, bytearray)):
        raise TypeError(f"key must be bytes; got {type(key).__name__}")
    if len(key) < 16:
        raise ValueError(f"a swarm key needs at least 16 bytes (128 bits); got {len(key)}")
    return bytes(key)


def _finite(x: Any, where: str, unit: str) -> float:
    if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
        raise _FieldValueError(f"must be a finite number ({unit}); got {x!r}", where)
    return float(x)


def _cycle_of(layout: WireLayout, idx: int, t: float) -> int:
    return round((t - layout.t0_s - layout.slot_offsets_s[idx]) / layout.cycle_period_s)


def _latest_ping_cycle(layout: WireLayout, j: int, t_emit: float, tof: float) -> int:
    """Cycle of neighbour ``j``'s latest ping that arrived by ``t_emit`` (+ twice the tolerance)."""
    return math.floor((t_emit + 2 * layout.tolerance_s - tof - layout.t0_s - layout.slot_offsets_s[j])
                      / layout.cycle_period_s)


def _plan(hb: Heartbeat, layout: WireLayout, tagged: bool) -> tuple[dict[str, int], list[dict[str, int]], int]:
    """Validate ``hb`` and turn it into field codes: (values, range items, absolute cycle)."""
    if not isinstance(hb, Heartbeat):
        raise TypeError(f"encode expects a Heartbeat; got {type(hb).__name__}")
    if hb.id not in layout._index:
        raise _FieldValueError(f"robot {hb.id!r} is not in the wire layout (ids {_ids_text(layout)})", "id")
    idx = layout._index[hb.id]
    if layout.slot_offsets_s[idx] is None:
        raise _FieldValueError(f"robot {hb.id} has no TDMA slot in the wire layout, so it cannot send", "id")
    t = _finite(hb.t, "t", "s")
    cycle = _cycle_of(layout, idx, t)
    if not -(2 ** 62) < cycle < 2 ** 62:
        raise _FieldValueError(f"emission time {t!r} s is too far from the layout's t0 ({layout.t0_s} s)", "t")
    t_sched = layout.emission_time(hb.id, cycle)
    if abs(t - t_sched) > layout.tolerance_s:
        raise _FieldValueError(
            f"emission time {t!r} s is {t - t_sched:+.4g} s off robot {hb.id}'s TDMA slot "
            f"(nearest slot {t_sched:.6g} s, tolerance {layout.tolerance_s} s)", "t")
    v: dict[str, int] = {"version": WIRE_VERSION, "sender": idx, "cycle": cycle % (1 << layout.counter_bits),
                         "move_x": 0, "move_v": 0, "move_h": 0}
    if hb.move is not None:
        _plan_move(hb.move, layout, v)
    for flag, attr in (("has_depth", "depth"), ("has_heading", "heading"), ("has_speed", "speed")):
        x = getattr(hb, attr)
        if attr == "speed" and v.get("move_v"):
            x = None  # the displacement replaces the speed: the receiver has its mean, |move| / dt
        v[flag] = int(x is not None)
        if x is not None:
            f = _BY_NAME[attr]
            v[attr] = _to_code(f, _finite(x, attr, f.unit), layout, attr)
    v["has_gps"] = int(hb.gps is not None)
    if hb.gps is not None:
        v["gps_lat"] = _to_code(_BY_NAME["gps_lat"], _finite(hb.gps.lat, "gps.lat", "deg"), layout, "gps.lat")
        v["gps_lon"] = _to_code(_BY_NAME["gps_lon"], _finite(hb.gps.lon, "gps.lon", "deg"), layout, "gps.lon")
    v["tagged"] = int(tagged)

    escape = (1 << layout.range_bits) - 1
    items: dict[int, dict[str, int]] = {}
    f_ext = _BY_NAME["range_ext"]
    for k, rg in enumerate(hb.ranges):
        where = f"ranges[{k}]"
        if rg.id == hb.id:
            raise _FieldValueError(f"range to itself (robot {rg.id})", f"{where}.id")
        if rg.id not in layout._index:
            raise _FieldValueError(f"neighbour {rg.id!r} is not in the wire layout (ids {_ids_text(layout)})",
                                   f"{where}.id")
        j = layout._index[rg.id]
        if j in items:
            raise _FieldValueError(f"second range to robot {rg.id} in one heartbeat: a frame carries one range "
                                   f"per neighbour (its latest, the TDMA link's format); send one heartbeat "
                                   f"per range or keep the latest", f"{where}.id")
        r = _finite(rg.r, f"{where}.r", "m")
        if r < 0:
            raise _FieldValueError(f"range to robot {rg.id} is {r} m; ranges must be >= 0", f"{where}.r")
        if r > layout._lo["range_ext"] + layout._top["range_ext"] * layout.range_resolution_m + layout.range_resolution_m / 2:
            raise _FieldValueError(f"range to robot {rg.id} is {r} m; the wire carries at most "
                                   f"{layout.max_range_m} m", f"{where}.r")
        code = round(r / layout.range_resolution_m)
        item = {"range": min(code, escape)}
        if code >= escape:
            item["range_ext"] = _to_code(f_ext, r, layout, f"{where}.r")
        item["escaped"] = int(code >= escape)
        rq = _range_value(item, layout)
        age = 0
        if layout.slot_offsets_s[j] is not None:
            tof_q = rq / layout.sound_speed_mps
            m_latest = _latest_ping_cycle(layout, j, t_sched, tof_q)
            if rg.t is not None:
                rt = _finite(rg.t, f"{where}.t", "s")
                m_r = round((rt - r / layout.sound_speed_mps - layout.t0_s - layout.slot_offsets_s[j])
                            / layout.cycle_period_s)
                age = m_latest - m_r
                if age < 0:
                    raise _FieldValueError(
                        f"range to robot {rg.id} measured at {rt!r} s, after the heartbeat's slot "
                        f"({t_sched:.6g} s)", f"{where}.t")
                t_rec = layout.emission_time(rg.id, m_r) + tof_q
                if abs(rt - t_rec) > layout.tolerance_s + layout.range_resolution_m / layout.sound_speed_mps:
                    raise _FieldValueError(
                        f"range to robot {rg.id} measured at {rt!r} s, {rt - t_rec:+.4g} s off the arrival "
                        f"of robot {rg.id}'s ping ({t_rec:.6g} s = slot + r / {layout.sound_speed_mps} m/s); "
                        f"tolerance {layout.tolerance_s} s", f"{where}.t")
                if age > layout.max_age_cycles:
                    if layout.on_stale == "drop":
                        continue
                    raise _FieldValueError(
                        f"range to robot {rg.id} is {age} cycles old; the wire carries at most "
                        f"{layout.max_age_cycles} (age_bits={layout.age_bits}; or on_stale='drop')", f"{where}.t")
        item["range_age"] = age
        items[j] = item
    ordered = [items[j] for j in sorted(items)]
    v["has_ages"] = int(any(it["range_age"] for it in ordered))
    bitmap = 0
    for j in items:
        pos = j if j < idx else j - 1  # the sender has no bit
        bitmap |= 1 << (layout.bitmap_bits - 1 - pos)
    v["neighbours"] = bitmap
    return v, ordered, cycle


def _plan_move(mv: Move, layout: WireLayout, v: dict[str, int]) -> None:
    """Codes of a move: its version, form and length in cycles, then the mean velocity or the mean heading."""
    dt = _finite(mv.dt, "move.dt", "s")
    T = layout.cycle_period_s
    k = round(dt / T)
    f_k = _BY_NAME["move_cycles"]
    k_max = int(f_k.lo) + (1 << f_k.width(layout)) - 1
    tol = 2 * layout.tolerance_s  # both ends of the interval are snapped to their slots
    if not 1 <= k <= k_max or abs(dt - k * T) > tol:
        raise _FieldValueError(
            f"dt = {dt!r} s is not a whole number of TDMA cycles: the wire carries a move over 1 to {k_max} "
            f"cycles of {T:.6g} s (the interval since a previous slot), within {tol:.3g} s", "move.dt")
    vector = mv.north is not None and mv.east is not None
    v["move_v"], v["move_h"] = int(vector), int(not vector)
    v["version"] = _V_MOVE1 if vector and k == 1 else _V_MOVE
    v["move_x"] = int(v["version"] == _V_MOVE)
    v["move_form"] = int(not vector)
    v["move_cycles"] = _to_code(f_k, float(k), layout, "move.dt")
    if vector:
        for name in ("north", "east"):
            x = _finite(getattr(mv, name), f"move.{name}", "m")
            try:
                v[f"move_{name}"] = _to_code(_BY_NAME[f"move_{name}"], x / (k * T), layout, f"move.{name}")
            except _FieldValueError as exc:
                raise _FieldValueError(f"{x!r} m in {k * T:.6g} s is a mean velocity of {exc.message}",
                                       exc.field) from None
    else:
        v["move_heading"] = _to_code(_BY_NAME["move_heading"], _finite(mv.heading, "move.heading", "deg"),
                                     layout, "move.heading")


def _ids_text(layout: WireLayout) -> str:
    ids = layout.ids
    if len(ids) > 8:
        return f"[{ids[0]}, {ids[1]}, ..., {ids[-1]}]"
    return str(list(ids))


def _range_value(item: Mapping[str, int], layout: WireLayout) -> float:
    if item["escaped"]:
        return _from_code(_BY_NAME["range_ext"], item["range_ext"], layout)
    return _from_code(_BY_NAME["range"], item["range"], layout)


def _move_flags(values: dict[str, int]) -> None:
    """The move's presence flags, read off the version (and, in version 3, ``move_form``)."""
    ver = values["version"]
    values["move_x"] = int(ver == _V_MOVE)
    form = values.get("move_form", 0) if ver == _V_MOVE else 0
    values["move_v"] = int(ver == _V_MOVE1 or (ver == _V_MOVE and form == 0))
    values["move_h"] = int(ver == _V_MOVE and form == 1)


def _present(f: Field, scope: Mapping[str, int], outer: Mapping[str, int]) -> bool:
    if f.when is None:
        return True
    return bool(scope[f.when] if f.when in scope else outer[f.when])


def _pack(values: Mapping[str, int], items: Sequence[Mapping[str, int]], layout: WireLayout) -> bytes:
    w = _BitWriter()
    for f in _PAYLOAD:
        if f.group == "range":
            if f is _RANGE_GROUP[0]:
                for it in items:
                    for g in _RANGE_GROUP:
                        if _present(g, it, values):
                            w.put(it[g.name], layout._w[g.name])
            continue
        if _present(f, values, values):
            w.put(values[f.name], layout._w[f.name])
    return w.to_bytes()


def _tag(key: bytes, cycle: int, payload: bytes, n: int) -> bytes:
    msg = _TAG_DOMAIN + struct.pack(">q", cycle) + payload
    return hmac.new(key, msg, hashlib.sha256).digest()[:n]


def _payload_bits(values: Mapping[str, int], items: Sequence[Mapping[str, int]], layout: WireLayout) -> int:
    n = 0
    for f in _PAYLOAD:
        if f.group == "range":
            if f is _RANGE_GROUP[0]:
                n += sum(layout._w[g.name] for it in items for g in _RANGE_GROUP if _present(g, it, values))
            continue
        if _present(f, values, values):
            n += layout._w[f.name]
    return n


def _trailer_bytes(layout: WireLayout, tagged: bool) -> int:
    return (layout.tag_bytes if tagged else 0) + (2 if (not tagged or layout.crc_with_tag) else 0)


def encode(hb: Heartbeat, layout: WireLayout, *, key: bytes | None = None) -> bytes:
    """Encode one heartbeat as a frame.

    Parameters
    ----------
    hb : Heartbeat
        The heartbeat; its ``t`` must sit on the sender's TDMA slot (within
        ``layout.tolerance_s``), and each range's ``t``, when given, on
        the arrival of a recent ping of that neighbour.
    layout : WireLayout
        The swarm and its schedule.
    key : bytes, optional
        Shared swarm key (>= 16 bytes): append a ``layout.tag_bytes`` HMAC tag.

    Returns
    -------
    bytes
        The frame (31 bytes for a 20-robot heartbeat with 19 ranges, depth,
        heading and speed; 32 with a movement vector in place of the speed;
        see ``docs/wire.md``).  A ``move`` with a displacement travels as its
        mean velocity over ``dt`` and replaces ``speed``; a move with both a
        displacement and a heading travels as the displacement.

    Raises
    ------
    ValueError
        A value the wire cannot carry (off-schedule time, unknown robot,
        range beyond ``layout.max_range_m``, a move whose ``dt`` is not 1 to 8
        cycles within twice ``layout.tolerance_s``, a mean velocity beyond
        the ``move_bits`` field, ...); the message names the field.

    Examples
    --------
    >>> from shoal.model import Range
    >>> lay = WireLayout.tdma(4, cycle_period_s=8.0)
    >>> hb = Heartbeat(id=1, t=18.0, depth=12.3, heading=90.0, ranges=(Range(0, 20.0),))
    >>> encode(hb, lay).hex()
    '55846407b4005229'
    """
    key = _check_key(key)
    values, items, cycle = _plan(hb, layout, key is not None)
    payload = _pack(values, items, layout)
    out = payload
    if key is not None:
        out += _tag(key, cycle, payload, layout.tag_bytes)
    if key is None or layout.crc_with_tag:
        out += crc16(out).to_bytes(2, "big")
    return out


def frame_size_bytes(hb: Heartbeat, layout: WireLayout, *, key: bytes | None = None) -> int:
    """Length in bytes of ``encode(hb, layout, key=key)``, without building the frame.

    Only whether a key is given matters (any non-None ``key`` adds the tag).
    Raises like :func:`encode`.
    """
    tagged = key is not None
    values, items, _ = _plan(hb, layout, tagged)
    return (_payload_bits(values, items, layout) + 7) // 8 + _trailer_bytes(layout, tagged)


def max_frame_size_bytes(layout: WireLayout, *, key: bytes | None = None, gps: bool = False,
                         ages: bool = False, move: bool = False) -> int:
    """Largest frame a robot of ``layout`` sends: all ranges (none escaped), depth, heading, speed.

    Needs no schedule, so a simulator can size its TDMA slots with it before
    the cycle period is known (the period does not change the size).

    Parameters
    ----------
    gps : bool
        Include a GPS fix (a surfaced robot): 51 more bits.
    ages : bool
        Include range ages (some range older than the latest ping).
    move : bool
        Include a movement vector over one cycle, in place of the speed: two
        ``move_bits`` mean-velocity components (8 more bits by default).  A
        move over several cycles, or a mean heading, adds 4 bits more.

    Examples
    --------
    >>> lay = WireLayout.tdma(20, cycle_period_s=60.0)
    >>> max_frame_size_bytes(lay), max_frame_size_bytes(lay, key=b"k" * 16), max_frame_size_bytes(lay, move=True)
    (31, 35, 32)
    >>> max_frame_size_bytes(WireLayout.tdma(20, 60.0, tag_bytes=3, crc_with_tag=False), key=b"k" * 16)
    32
    """
    n = layout.n_robots - 1
    bits = sum(layout._w[f.name] for f in _PAYLOAD if f.group is None and f.when is None)
    bits += n * (layout.range_bits + (layout.age_bits if ages else 0))
    bits += sum(_BY_NAME[x].width(layout) for x in ("depth", "heading") + (("move_north", "move_east") if move
                                                                          else ("speed",)))
    if gps:
        bits += _BY_NAME["gps_lat"].width(layout) + _BY_NAME["gps_lon"].width(layout)
    return (bits + 7) // 8 + _trailer_bytes(layout, key is not None)
