"""Decoding a frame into a heartbeat, the replay guard, and the quantisation a round trip applies."""

from __future__ import annotations

import hmac
import math
from typing import Any

from shoal.errors import AuthenticationError, ChecksumError, DecodeError, KeyRequiredError, ReplayError
from shoal.model import GpsFix, Heartbeat, Move, Range
from shoal.io.wire.bits import _BitReader, crc16
from shoal.io.wire.encode import (
    _check_key, _latest_ping_cycle, _move_flags, _present, _range_value, _tag, _trailer_bytes,
    encode)
from shoal.io.wire.frame import (
    WireLayout, _BY_NAME, _FLAGS, _PAYLOAD, _RANGE_GROUP, _VERSIONS, _V_MOVE, _V_MOVE1, _from_code)


class ReplayGuard:
    """Remembers which (sender, cycle) frames were accepted; a second one is a replay.

    The one mutable object of the codec: a receiver keeps one guard and passes
    it to every :func:`decode`.  Cycles are *absolute* (resolved with the
    receiver's clock), so a frame replayed after the counter wrapped resolves
    to another cycle, and its tag (which covers the absolute cycle) fails.

    Parameters
    ----------
    window_cycles : int
        Frames more than this many cycles older than the newest accepted from
        the same sender are refused as replays (memory stays bounded).

    Examples
    --------
    >>> g = ReplayGuard()
    >>> g.check(3, 10); g.record(3, 10)
    >>> g.check(3, 10)
    Traceback (most recent call last):
    ...
    shoal.errors.ReplayError: replayed frame: robot 3 cycle 10 was already accepted
    """

    def __init__(self, window_cycles: int = 64):
        if not isinstance(window_cycles, int) or window_cycles < 1:
            raise ValueError(f"The 'window_cycles' parameter of ReplayGuard must be an int >= 1. Got {window_cycles!r} instead.")
        self.window_cycles = window_cycles
        self._seen: dict[int, set[int]] = {}
        self._newest: dict[int, int] = {}

    def check(self, sender_id: int, cycle: int) -> None:
        """Raise :class:`~shoal.errors.AuthenticationError` if (sender, cycle) must be refused."""
        newest = self._newest.get(sender_id)
        if newest is not None and cycle <= newest - self.window_cycles:
            raise ReplayError(f"replayed frame: robot {sender_id} cycle {cycle} is older than the "
                                      f"replay window ({self.window_cycles} cycles behind cycle {newest})")
        if cycle in self._seen.get(sender_id, ()):
            raise ReplayError(f"replayed frame: robot {sender_id} cycle {cycle} was already accepted")

    def record(self, sender_id: int, cycle: int) -> None:
        """Remember an accepted (sender, cycle)."""
        seen = self._seen.setdefault(sender_id, set())
        seen.add(cycle)
        newest = max(cycle, self._newest.get(sender_id, cycle))
        self._newest[sender_id] = newest
        if len(seen) > 2 * self.window_cycles:
            self._seen[sender_id] = {c for c in seen if c > newest - self.window_cycles}


def rejection_reason(exc: DecodeError) -> str:
    """Why :func:`decode` refused a frame, as one word: what a receiver counts refusals by.

    ``"replay"`` (a (sender, cycle) already accepted or too old:
    :class:`~shoal.errors.ReplayError`), ``"key_required"`` (a tagged frame
    and no key), ``"authentication"`` (a wrong or missing tag), ``"checksum"``
    (CRC mismatch), ``"truncated"`` (shorter than any frame, or cut), or
    ``"malformed"`` (any other decoding error: bad version, unknown sender,
    trailing bytes, bad padding, out-of-range field).

    Examples
    --------
    >>> lay = WireLayout.tdma(4, cycle_period_s=8.0)
    >>> try:
    ...     decode(b"\\x55", lay, now=0.0)
    ... except DecodeError as exc:
    ...     rejection_reason(exc)
    'truncated'
    """
    if isinstance(exc, ReplayError):
        return "replay"
    if isinstance(exc, KeyRequiredError):
        return "key_required"
    if isinstance(exc, AuthenticationError):
        return "authentication"
    if isinstance(exc, ChecksumError):
        return "checksum"
    if str(exc).startswith("frame truncated"):
        return "truncated"
    return "malformed"


def decode(frame: bytes, layout: WireLayout, *, key: bytes | None = None, now: float | None = None,
           replay_guard: ReplayGuard | None = None) -> Heartbeat:
    """Decode one frame.

    Parameters
    ----------
    frame : bytes
        The frame, as :func:`encode` made it.
    layout : WireLayout
        The swarm and its schedule (the same as the sender's).
    key : bytes, optional
        Shared swarm key; required for a tagged frame, and a frame without a
        tag is refused when a key is given.
    now : float
        The receiver's clock (s): the cycle counter's wrap is resolved to the
        cycle whose emission time is nearest to ``now``.  Must be within
        ``2**(counter_bits - 1)`` cycles of the emission (4 by default).
    replay_guard : ReplayGuard, optional
        Refuse a (sender, cycle) already accepted.

    Returns
    -------
    Heartbeat
        Emission time on the schedule; each range's ``t`` at its ping's
        arrival (``emission + r / sound_speed``); ranges in layout order.
        A move's ``dt`` is a whole number of cycle periods; with a
        displacement, ``speed`` is its mean speed ``|displacement| / dt``.

    Raises
    ------
    DecodeError
        Truncated, malformed or inconsistent frame (bad version, unknown
        sender, trailing bytes, non-zero padding).
    ChecksumError
        CRC mismatch.
    AuthenticationError
        Wrong tag (forged, wrong key, tampered), missing or unexpected tag,
        or a replay.

    Examples
    --------
    >>> lay = WireLayout.tdma(4, cycle_period_s=8.0)
    >>> hb = decode(bytes.fromhex("55846407b4005229"), lay, now=18.1)
    >>> hb.t, hb.depth, hb.heading, hb.ranges
    (18.0, 12.3, 90.0, (Range(id=0, r=20.0, t=16.0133...),))
    """
    key = _check_key(key)
    if now is None:
        raise ValueError("decode needs the receiver's clock 'now' (s) to resolve the "
                         f"{layout.counter_bits}-bit cycle counter")
    now = float(now)
    if not math.isfinite(now):
        raise ValueError(f"now must be a finite time in seconds; got {now!r}")
    if not isinstance(frame, (bytes, bytearray, memoryview)):
        raise TypeError(f"frame must be bytes; got {type(frame).__name__}")
    frame = bytes(frame)
    head_bits = sum(_BY_NAME[n].width(layout) for n in ("version", "sender", "cycle")) + len(_FLAGS)
    if len(frame) * 8 < head_bits + 16:
        raise DecodeError(f"frame truncated: {len(frame)} bytes, shorter than any frame")
    hr = _BitReader(frame[: (head_bits + 7) // 8])
    head: dict[str, int] = {}
    for f in _PAYLOAD[: 3 + len(_FLAGS)]:
        head[f.name] = hr.get(layout._w[f.name], f.name)
    tagged = bool(head["tagged"])
    n_trailer = _trailer_bytes(layout, tagged)
    if len(frame) <= n_trailer:
        raise DecodeError(f"frame truncated: {len(frame)} bytes, no room for the payload")
    if not tagged or layout.crc_with_tag:
        body, crc = frame[:-2], int.from_bytes(frame[-2:], "big")
        if crc16(body) != crc:
            raise ChecksumError(f"CRC mismatch: frame says {crc:#06x}, contents give {crc16(body):#06x}")
    if head["version"] not in _VERSIONS:
        raise DecodeError(f"unsupported wire version {head['version']} (this decoder reads versions "
                          f"{', '.join(map(str, _VERSIONS))})")
    idx = head["sender"]
    if idx >= layout.n_robots:
        raise DecodeError(f"sender index {idx} is not in the layout ({layout.n_robots} robots)")
    if layout.slot_offsets_s[idx] is None:
        raise DecodeError(f"sender robot {layout.ids[idx]} has no TDMA slot in the layout")
    sender = layout.ids[idx]
    m = 1 << layout.counter_bits
    c_est = (now - layout.t0_s - layout.slot_offsets_s[idx]) / layout.cycle_period_s
    cycle = head["cycle"] + m * round((c_est - head["cycle"]) / m)
    if not -(2 ** 62) < cycle < 2 ** 62:
        raise ValueError(f"now = {now!r} s is too far from the layout's t0 ({layout.t0_s} s)")
    payload = frame[: len(frame) - n_trailer]
    if tagged:
        if key is None:
            raise KeyRequiredError(f"frame from robot {sender} carries an authentication tag but no key was given")
        tag = frame[len(payload): len(payload) + layout.tag_bytes]
        if not hmac.compare_digest(tag, _tag(key, cycle, payload, layout.tag_bytes)):
            raise AuthenticationError(f"authentication tag mismatch on a frame claiming robot {sender} cycle {cycle} "
                                      "(forged, wrong key, tampered, or replayed from another cycle)")
    elif key is not None:
        raise AuthenticationError(f"frame claiming robot {sender} has no authentication tag, and a key is required")

    # the full payload
    rd = _BitReader(payload)
    values: dict[str, int] = {}
    items: list[dict[str, int]] = []
    for f in _PAYLOAD:
        if f.group == "range":
            if f is _RANGE_GROUP[0]:
                for _ in range(values["neighbours"].bit_count()):
                    it: dict[str, int] = {}
                    for g in _RANGE_GROUP:
                        if g.name == "range_ext":
                            it["escaped"] = int(it["range"] == (1 << layout.range_bits) - 1)
                        if _present(g, it, values):
                            it[g.name] = rd.get(layout._w[g.name], g.name)
                    it.setdefault("range_age", 0)
                    items.append(it)
            continue
        if _present(f, values, values):
            values[f.name] = rd.get(layout._w[f.name], f.name)
            if f.name in ("version", "move_form"):
                _move_flags(values)
    spare = rd.n - rd.pos
    if spare >= 8:
        raise DecodeError(f"frame has {spare // 8} unexpected trailing bytes (payload is {(rd.pos + 7) // 8} bytes)")
    if spare and rd.get(spare, "pad"):
        raise DecodeError("frame padding bits are not zero")
    if layout.n_robots == 1 and values["neighbours"]:
        raise DecodeError("neighbour bitmap names a robot in a one-robot swarm")
    if values["has_ages"] and not any(it["range_age"] for it in items):
        raise DecodeError("frame says ranges carry ages, but every age is 0 (not a canonical frame)")
    if values["move_v"] and values["has_speed"]:
        raise DecodeError("frame carries a speed and a movement vector, which replaces it (not a canonical frame)")
    if values["move_x"] and values["move_v"] and values["move_cycles"] == 0:
        raise DecodeError(f"frame of version {_V_MOVE} carries a displacement over one cycle, which is version "
                          f"{_V_MOVE1} (not a canonical frame)")
    if replay_guard is not None:
        replay_guard.check(sender, cycle)

    t_emit = layout.emission_time(sender, cycle)
    positions = [k for k in range(layout.bitmap_bits) if values["neighbours"] >> (layout.bitmap_bits - 1 - k) & 1]
    ranges = []
    for pos, it in zip(positions, items):
        j = pos if pos < idx else pos + 1
        rq = _range_value(it, layout)
        rt = None
        if layout.slot_offsets_s[j] is None:
            if it["range_age"]:
                raise DecodeError(f"range to robot {layout.ids[j]} carries an age, but that robot has no TDMA slot")
        else:
            tof = rq / layout.sound_speed_mps
            m_ping = _latest_ping_cycle(layout, j, t_emit, tof) - it["range_age"]
            rt = layout.emission_time(layout.ids[j], m_ping) + tof
        ranges.append(Range(layout.ids[j], rq, rt))
    opt: dict[str, Any] = {}
    for flag, attr in (("has_depth", "depth"), ("has_heading", "heading"), ("has_speed", "speed")):
        opt[attr] = _from_code(_BY_NAME[attr], values[attr], layout) if values[flag] else None
    gps = None
    if values["has_gps"]:
        lat = _from_code(_BY_NAME["gps_lat"], values["gps_lat"], layout)
        lon = _from_code(_BY_NAME["gps_lon"], values["gps_lon"], layout)
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise DecodeError(f"GPS fix out of range: lat {lat}, lon {lon}")
        gps = GpsFix(lat, lon)
    move = None
    if values["move_v"] or values["move_h"]:
        dt = (_from_code(_BY_NAME["move_cycles"], values["move_cycles"], layout) if values["move_x"] else 1.0)
        dt *= layout.cycle_period_s
        if values["move_v"]:
            vn = _from_code(_BY_NAME["move_north"], values["move_north"], layout)
            ve = _from_code(_BY_NAME["move_east"], values["move_east"], layout)
            move = Move(dt=dt, north=round(vn * dt, 9), east=round(ve * dt, 9))
            opt["speed"] = round(math.hypot(vn, ve), 9)  # the mean speed, carried by the vector
        else:
            move = Move(dt=dt, heading=_from_code(_BY_NAME["move_heading"], values["move_heading"], layout))
    if replay_guard is not None:
        replay_guard.record(sender, cycle)
    return Heartbeat(sender, t_emit, opt["depth"], opt["heading"], opt["speed"], tuple(ranges), gps, move=move)


def quantise(hb: Heartbeat, layout: WireLayout) -> Heartbeat:
    """What a receiver sees of ``hb``: ``decode(encode(hb, layout), layout, now=hb.t)``.

    Times move to the schedule, values to their wire steps, ranges to layout
    order; a move's ``dt`` to whole cycles, a displacement to its mean-velocity
    step times ``dt``, and ``speed`` to the displacement's mean speed;
    ``extra`` keys do not travel.  Raises like :func:`encode`.

    Examples
    --------
    >>> lay = WireLayout.tdma(4, cycle_period_s=8.0)
    >>> q = quantise(Heartbeat(id=1, t=18.002, depth=12.34, heading=47.0, speed=0.81), lay)
    >>> q.t, q.depth, q.heading, q.speed
    (18.0, 12.3, 47.109375, 0.8)
    """
    return decode(encode(hb, layout), layout, now=hb.t)
