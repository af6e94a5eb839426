"""The heartbeat on the wire: a bit-packed binary frame for slow acoustic modems.

A heartbeat travels as one small frame, declared field by field in
:data:`FIELDS` (name, width in bits, unit, resolution, range, when present).
The encoder and the decoder both walk that one table; ``docs/wire.md`` shows it
bit by bit and a test checks the document against the code.

What makes the frame small:

* **emission time** is not sent as a number: in the TDMA schedule robot ``i``
  emits at ``t0_s + c * cycle_period_s + slot_offsets_s[i]``; the frame carries
  only ``c mod 2**counter_bits`` (3 bits) and the receiver resolves the wrap
  from its own clock (``now``);
* **neighbour ids** are a bitmap, one bit per other robot of the swarm, in
  layout order; the ranges follow in that order;
* **ranges** are 9-bit codes of 0.1 m (0 to 51.0 m); code 511 is an escape
  followed by a 14-bit extension for longer ranges (51.1 to 1689.4 m), so the
  usual swarm (at most 50 m apart, the paper's figure) pays nothing for the
  rare long range;
* **range times** are not sent: the receiver puts each range at the arrival of
  the neighbour's latest ping before the heartbeat, ``emission_j + r / c``
  (``c`` = the layout's assumed sound speed, the same one that turned time of
  flight into ``r``); a range from an older ping carries a 2-bit age in cycles;
* **optional fields** (depth, heading, speed, GPS) have presence bits;
* the sender's **move** (:class:`~shoal.model.Move`) is told by the version
  field, which has the room: version 2 is a displacement over one cycle, its
  ``dt`` implied by the schedule (the interval since the sender's previous
  slot) and its value sent as a mean velocity, 7 bits a component in steps of
  0.02 m/s, *in place of the speed* (``|displacement| / dt`` is the mean
  speed, which the decoder puts in ``speed``); version 3 is any other move, with
  its form (displacement or mean heading) and its length in cycles (1 to 8).
  Frames without a move are version 1, unchanged.

A 20-robot heartbeat with all 19 ranges, depth, heading and speed is 29 bytes
plus a 2-byte CRC-16: **31 bytes**, one WHOI Micro-Modem 32-byte frame.  With
a movement vector in place of the speed it is **32 bytes**.  With
the default 4-byte authentication tag it is 35 bytes; with a 3-byte tag that
replaces the CRC (``WireLayout(tag_bytes=3, crc_with_tag=False)``) it is 32.

Integrity: CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, as
:func:`binascii.crc_hqx`): Hamming distance 4 for frames this short, so every
1-, 2- and 3-bit error and every burst of up to 16 bits is detected.
Authentication: truncated HMAC-SHA256 over the frame and the *absolute* cycle
number, with a :class:`ReplayGuard` keyed on (sender, cycle).

Files of frames (:func:`write_frames`, :func:`read_frames`) are a header that
holds the layout, then length-prefixed records with a sync word and their own
CRC, so a corrupted frame costs only itself.
"""

from __future__ import annotations

import binascii
import hashlib
import hmac
import json
import math
import os
import struct
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Iterator, Literal, Mapping, Sequence

from shoal.errors import AuthenticationError, ChecksumError, DecodeError, KeyRequiredError, ReplayError
from shoal.io.log import write_rejects
from shoal.model import GpsFix, Heartbeat, Move, Range

__all__ = [
    "FIELDS",
    "WIRE_VERSION",
    "Field",
    "FrameProblem",
    "LinkBudget",
    "ReplayGuard",
    "WireReadResult",
    "WireLayout",
    "crc16",
    "cycle_length_s",
    "decode",
    "encode",
    "field_table_markdown",
    "frame_size_bytes",
    "link_budget",
    "max_frame_size_bytes",
    "quantise",
    "read_frames",
    "read_raw_frames",
    "rejection_reason",
    "write_frames",
]

#: Version number of a frame without a movement (2 bits; 0 is reserved).  A frame
#: with the sender's ``move`` is version :data:`_V_MOVE1` (a displacement over one
#: cycle, the usual case, in the fewest bits) or :data:`_V_MOVE` (any other move:
#: its form and its length in cycles follow), so frames without a move are
#: unchanged and a decoder that knows only version 1 refuses the others.
WIRE_VERSION = 1
_V_MOVE1 = 2
_V_MOVE = 3
_VERSIONS = (WIRE_VERSION, _V_MOVE1, _V_MOVE)

_TAG_DOMAIN = b"shoal-wire/1"


# ---------------------------------------------------------------------------
# The field table
# ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Field:
    """One field of the frame.

    Parameters
    ----------
    name : str
        Field name (also the key the codec uses for its value).
    bits : int or str
        Width in bits, or the name of the :class:`WireLayout` attribute that
        gives it (``"id_bits"``, ``"range_bits"``, ...).
    unit : str
        Physical unit of the decoded value ("" for codes and flags).
    resolution : float or str or None
        Physical value of one code step (or the layout attribute that gives
        it); ``None`` for raw integers and flags.
    lo : float
        Physical value of code 0 (for the range extension: added to the
        escape threshold).
    hi : float or None
        Highest physical value accepted, where it is below what the code
        could carry (latitude 90 deg); for wrapping fields the exclusive end.
    when : str or None
        The flag that makes the field present; ``None``: always present.
        ``move_x``, ``move_v`` and ``move_h`` are not sent: they are read off
        ``version`` (and ``move_form``), see :data:`WIRE_VERSION`.
    group : str or None
        ``"range"``: repeated once per neighbour set in the bitmap, in layout
        order.  ``"trailer"``: byte-aligned bytes after the payload.
    wrap : bool
        Angles: codes wrap modulo ``2**bits`` (359.9 deg encodes as 0).
    description : str
        What the field means.
    """

    name: str
    bits: int | str
    unit: str = ""
    resolution: float | str | None = None
    lo: float = 0.0
    hi: float | None = None
    when: str | None = None
    group: str | None = None
    wrap: bool = False
    description: str = ""

    def width(self, layout: "WireLayout") -> int:
        """Width in bits under ``layout``."""
        return self.bits if isinstance(self.bits, int) else int(getattr(layout, self.bits))

    def step(self, layout: "WireLayout") -> float | None:
        """Physical value of one code step under ``layout``."""
        if self.resolution is None or isinstance(self.resolution, float):
            return self.resolution
        return float(getattr(layout, self.resolution))


_HEADING_STEP = 360.0 / 512

#: The frame, in transmission order (most significant bit first).
FIELDS: tuple[Field, ...] = (
    Field("version", 2, description=f"wire format version: {WIRE_VERSION} no move, {_V_MOVE1} a displacement over "
          f"one cycle, {_V_MOVE} any other move (0 reserved)"),
    Field("sender", "id_bits", description="index of the sender in the layout's id list"),
    Field("cycle", "counter_bits", unit="cycles",
          description="TDMA cycle number modulo 2**counter_bits; emission time = t0 + cycle * period + slot"),
    Field("has_depth", 1, description="depth follows"),
    Field("has_heading", 1, description="heading follows"),
    Field("has_speed", 1, description="speed follows (0 when a displacement is sent: it replaces the speed)"),
    Field("has_gps", 1, description="GPS fix follows"),
    Field("has_ages", 1, description="each range carries an age"),
    Field("tagged", 1, description="an authentication tag follows the payload"),
    Field("neighbours", "bitmap_bits",
          description="one bit per other robot, in layout order (sender skipped): a range follows"),
    Field("range", "range_bits", unit="m", resolution="range_resolution_m", group="range",
          description="range to the neighbour; all-ones code is the escape to range_ext"),
    Field("range_ext", "range_ext_bits", unit="m", resolution="range_resolution_m", when="escaped",
          group="range", description="long range: r = escape threshold + code * resolution"),
    Field("range_age", "age_bits", unit="cycles", when="has_ages", group="range",
          description="how many cycles older than the neighbour's latest ping the range is"),
    Field("depth", 11, unit="m", resolution=0.1, when="has_depth", description="depth, positive down"),
    Field("heading", 9, unit="deg", resolution=_HEADING_STEP, hi=360.0, when="has_heading", wrap=True,
          description="compass heading, clockwise from north"),
    Field("speed", 6, unit="m/s", resolution=0.04, when="has_speed", description="speed through water"),
    Field("move_form", 1, when="move_x", description="0: the move is a displacement, 1: a mean heading"),
    Field("move_cycles", 3, unit="cycles", resolution=1.0, lo=1.0, when="move_x",
          description="the move's dt in cycles (dt = cycles * cycle period)"),
    Field("move_north", "move_bits", unit="m/s", resolution="move_resolution_mps", when="move_v",
          description="mean velocity north over the move, displacement north / dt (offset binary: code "
                      "2**(move_bits - 1) is 0)"),
    Field("move_east", "move_bits", unit="m/s", resolution="move_resolution_mps", when="move_v",
          description="mean velocity east over the move, displacement east / dt"),
    Field("move_heading", 9, unit="deg", resolution=_HEADING_STEP, hi=360.0, when="move_h", wrap=True,
          description="circular mean of the compass over the move, clockwise from north"),
    Field("gps_lat", 25, unit="deg", resolution=1e-5, lo=-90.0, hi=90.0, when="has_gps", description="WGS84 latitude"),
    Field("gps_lon", 26, unit="deg", resolution=1e-5, lo=-180.0, hi=180.0, when="has_gps", description="WGS84 longitude"),
    Field("pad", "(to byte)", group="trailer", description="0 to 7 zero bits up to a byte boundary"),
    Field("tag", "tag_bits", when="tagged", group="trailer",
          description="HMAC-SHA256(key, domain + absolute cycle + payload), first tag_bytes bytes"),
    Field("crc", 16, group="trailer",
          description="CRC-16/CCITT-FALSE of everything before it (absent if tagged and not crc_with_tag)"),
)

_BY_NAME = {f.name: f for f in FIELDS}
_PAYLOAD = tuple(f for f in FIELDS if f.group != "trailer")
_RANGE_GROUP = tuple(f for f in FIELDS if f.group == "range")
_FLAGS = ("has_depth", "has_heading", "has_speed", "has_gps", "has_ages", "tagged")
_MOVE_FLAGS = ("move_x", "move_v", "move_h")   # not sent: read off the version and move_form
_OPTIONAL = {"has_depth": ("depth",), "has_heading": ("heading",), "has_speed": ("speed",),
             "has_gps": ("gps_lat", "gps_lon")}


class _FieldValueError(ValueError):
    """A heartbeat value the wire cannot carry; ``field`` names it (dotted)."""

    def __init__(self, message: str, field: str | None = None):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)


def _max_code(f: Field, layout: "WireLayout") -> int:
    top = (1 << layout._w[f.name]) - 1
    return top - 1 if f.name == "range" else top  # all-ones range code is the escape


def field_range(f: Field, layout: "WireLayout") -> tuple[float, float] | None:
    """Physical (lowest, highest) value a quantised field can carry."""
    step = f.step(layout)
    if step is None:
        return None
    lo = layout._lo[f.name]
    if f.wrap:
        return lo, lo + ((1 << layout._w[f.name]) - 1) * step
    top = lo + _max_code(f, layout) * step
    return lo, top if f.hi is None else min(top, f.hi)


def _to_code(f: Field, x: float, layout: "WireLayout", where: str) -> int:
    step = layout._step[f.name]
    lo = layout._lo[f.name]
    if f.wrap:
        if not lo <= x < f.hi:
            raise _FieldValueError(f"{x!r} {f.unit} is outside [{_fmt(lo)}, {_fmt(f.hi)}) {f.unit}", where)
        return round((x - lo) / step) % (1 << layout._w[f.name])
    q = round((x - lo) / step)
    if q < 0 or q > layout._top[f.name] or (f.hi is not None and x > f.hi):
        a, b = field_range(f, layout)
        raise _FieldValueError(
            f"{x!r} {f.unit} is outside what the {layout._w[f.name]}-bit wire field carries "
            f"([{_fmt(a)}, {_fmt(b)}] {f.unit} in steps of {_fmt(step)})", where)
    return q


def _from_code(f: Field, q: int, layout: "WireLayout") -> float:
    return round(layout._lo[f.name] + q * layout._step[f.name], 9)


def _fmt(x: float) -> str:
    return f"{x:.6g}"


# ---------------------------------------------------------------------------
# Layout: who is in the swarm and when each robot speaks
# ---------------------------------------------------------------------------

StalePolicy = Literal["raise", "drop"]


@dataclass(frozen=True)
class WireLayout:
    """What sender and receivers agree on: the swarm, its TDMA schedule, the field widths.

    Robot ``ids[i]`` emits its heartbeat of cycle ``c`` at
    ``t0_s + c * cycle_period_s + slot_offsets_s[i]`` (seconds, common clock).

    Parameters
    ----------
    ids : tuple of int
        Robot ids of the swarm, in bitmap order.
    cycle_period_s : float
        TDMA cycle period, seconds (> 0).
    slot_offsets_s : tuple of float or None
        Each robot's slot offset within the cycle, seconds; ``None`` for a
        robot whose slot is unknown (it cannot send; ranges to it decode with
        ``t=None``).
    t0_s : float
        Start of cycle 0, seconds.
    sound_speed_mps : float
        The sound speed (m/s) that turned times of flight into ranges; used to
        put each range back at its ping's arrival time.  Default 1500 m/s.
    range_resolution_m : float
        One range step, metres (default 0.1).
    range_bits : int
        Width of a range code (default 9: 0 to 51.0 m, code 511 = escape).
    range_ext_bits : int
        Width of the long-range extension (default 14: up to 1689.4 m).
    counter_bits : int
        Width of the cycle counter (default 3: wraps every 8 cycles; the
        receiver's clock must be within 4 cycles of the emission time, and
        TDMA keeps clocks within milliseconds).
    age_bits : int
        Width of a range's age in cycles (default 2: up to 3 cycles old).
    time_tolerance_s : float or None
        Largest accepted distance (seconds) between a heartbeat's ``t`` (or a
        range's ``t``) and the schedule; beyond it :func:`encode` refuses.
        Within it the time is snapped to the slot: the wire assumes modems
        that start on their slot (synchronous-clock one-way-travel-time
        ranging), so the snap is the emission jitter.  ``None`` (default): a
        quarter of the shortest gap between two slots (:attr:`tolerance_s`).
    tag_bytes : int
        Length of the authentication tag, bytes (2 to 32; default 4).
    crc_with_tag : bool
        Keep the CRC in authenticated frames (default True).  False: the tag
        alone protects the frame (a corrupted frame then raises
        :class:`~shoal.errors.AuthenticationError`, not ``ChecksumError``).
    on_stale : {"raise", "drop"}
        A range older than ``2**age_bits - 1`` cycles: refuse (``"raise"``) or
        leave it out of the frame (``"drop"``).
    move_bits : int
        Width of each component of a move's mean velocity (default 7: -1.28
        to 1.26 m/s, two's complement in steps of ``move_resolution_mps``).
    move_resolution_mps : float
        One step of a move's mean velocity, m/s (default 0.02: the
        displacement over one cycle of ``T`` seconds is within ``0.01 * T`` m
        on each axis).

    Examples
    --------
    >>> lay = WireLayout.tdma(20, cycle_period_s=10.0)
    >>> lay.n_robots, lay.id_bits, lay.slot_offsets_s[3], lay.emission_time(3, 2)
    (20, 5, 1.5, 21.5)
    """

    ids: tuple[int, ...]
    cycle_period_s: float
    slot_offsets_s: tuple[float | None, ...]
    t0_s: float = 0.0
    sound_speed_mps: float = 1500.0
    range_resolution_m: float = 0.1
    range_bits: int = 9
    range_ext_bits: int = 14
    counter_bits: int = 3
    age_bits: int = 2
    time_tolerance_s: float | None = None
    tag_bytes: int = 4
    crc_with_tag: bool = True
    on_stale: StalePolicy = "raise"
    move_bits: int = 7
    move_resolution_mps: float = 0.02
    _index: Mapping[int, int] = field(init=False, repr=False, compare=False, hash=False)
    _tol: float = field(init=False, repr=False, compare=False, hash=False)
    _w: Mapping[str, int] = field(init=False, repr=False, compare=False, hash=False)
    _step: Mapping[str, float] = field(init=False, repr=False, compare=False, hash=False)
    _lo: Mapping[str, float] = field(init=False, repr=False, compare=False, hash=False)
    _top: Mapping[str, int] = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        ids = tuple(self.ids)
        offs = tuple(self.slot_offsets_s)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "slot_offsets_s", offs)
        if not ids:
            raise ValueError("WireLayout needs at least one robot id; got an empty id list")
        for i in ids:
            if not isinstance(i, int) or isinstance(i, bool) or i < 0:
                raise TypeError(f"WireLayout ids must be non-negative integers; got {i!r}")
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"WireLayout ids must be distinct; repeated: {dup}")
        if len(offs) != len(ids):
            raise ValueError(f"WireLayout needs one slot offset per id: {len(ids)} ids, {len(offs)} offsets")

        def pos(name: str, v: Any) -> None:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"The '{name}' parameter of WireLayout must be a finite number > 0. Got {v!r} instead.")

        def num(name: str, v: Any) -> None:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"The '{name}' parameter of WireLayout must be a finite number. Got {v!r} instead.")

        def integer(name: str, v: Any, lo: int, hi: int) -> None:
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise ValueError(f"The '{name}' parameter of WireLayout must be an int in the range "
                                 f"[{lo}, {hi}]. Got {v!r} instead.")

        pos("cycle_period_s", self.cycle_period_s)
        num("t0_s", self.t0_s)
        pos("sound_speed_mps", self.sound_speed_mps)
        pos("range_resolution_m", self.range_resolution_m)
        pos("move_resolution_mps", self.move_resolution_mps)
        for k, o in enumerate(offs):
            if o is not None:
                num(f"slot_offsets_s[{k}]", o)
        tol = self.time_tolerance_s
        if tol is not None and (not isinstance(tol, (int, float)) or isinstance(tol, bool)
                                or not 0 <= tol < self.cycle_period_s / 4):
            raise ValueError(f"The 'time_tolerance_s' parameter of WireLayout must be None or in "
                             f"[0, cycle_period_s / 4 = {self.cycle_period_s / 4:g}). Got {tol!r} instead.")
        integer("range_bits", self.range_bits, 2, 24)
        integer("range_ext_bits", self.range_ext_bits, 1, 24)
        integer("counter_bits", self.counter_bits, 1, 16)
        integer("age_bits", self.age_bits, 1, 8)
        integer("tag_bytes", self.tag_bytes, 2, 32)
        integer("move_bits", self.move_bits, 2, 16)
        if not isinstance(self.crc_with_tag, bool):
            raise TypeError(f"The 'crc_with_tag' parameter of WireLayout must be a bool. Got {self.crc_with_tag!r} instead.")
        if self.on_stale not in ("raise", "drop"):
            raise ValueError(f"The 'on_stale' parameter of WireLayout must be 'raise' or 'drop'. Got {self.on_stale!r} instead.")
        object.__setattr__(self, "_index", {rid: k for k, rid in enumerate(ids)})
        if tol is None:
            known = sorted(o % self.cycle_period_s for o in offs if o is not None)
            gaps = [b - a for a, b in zip(known, known[1:]) if b - a > 1e-9]
            if len(known) > 1:
                gaps.append(known[0] + self.cycle_period_s - known[-1])
            tol = 0.25 * min([g for g in gaps if g > 1e-9] or [self.cycle_period_s])
            tol = min(tol, self.cycle_period_s / 8)
        object.__setattr__(self, "_tol", float(tol))
        # per-field widths, steps, offsets and top codes under this layout (the codec's hot path)
        w = {f.name: f.width(self) for f in _PAYLOAD}
        object.__setattr__(self, "_w", w)
        object.__setattr__(self, "_step", {f.name: f.step(self) for f in _PAYLOAD})
        lo = {f.name: f.lo for f in _PAYLOAD}
        lo["range_ext"] = self.range_escape_m
        lo["move_north"] = lo["move_east"] = -(1 << (self.move_bits - 1)) * self.move_resolution_mps
        object.__setattr__(self, "_lo", lo)
        object.__setattr__(self, "_top", {n: (1 << b) - 1 - (n == "range") for n, b in w.items()})

    # -- derived widths -----------------------------------------------------
    @property
    def n_robots(self) -> int:
        """Number of robots in the swarm."""
        return len(self.ids)

    @property
    def id_bits(self) -> int:
        """Width of the sender index, ``ceil(log2(n_robots))`` (at least 1)."""
        return max(1, (self.n_robots - 1).bit_length())

    @property
    def bitmap_bits(self) -> int:
        """Width of the neighbour bitmap: ``n_robots - 1`` (at least 1)."""
        return max(1, self.n_robots - 1)

    @property
    def tolerance_s(self) -> float:
        """The time tolerance in force: ``time_tolerance_s``, or a quarter of the shortest slot gap."""
        return self._tol

    @property
    def tag_bits(self) -> int:
        return 8 * self.tag_bytes

    @property
    def range_escape_m(self) -> float:
        """Shortest range that needs the escape (51.1 m by default)."""
        return round(((1 << self.range_bits) - 1) * self.range_resolution_m, 9)

    @property
    def max_range_m(self) -> float:
        """Longest range the wire carries (1689.4 m by default)."""
        return round(self.range_escape_m + ((1 << self.range_ext_bits) - 1) * self.range_resolution_m, 9)

    @property
    def max_age_cycles(self) -> int:
        return (1 << self.age_bits) - 1

    def index(self, robot_id: int) -> int:
        """Position of ``robot_id`` in :attr:`ids`; ``KeyError`` if unknown."""
        return self._index[robot_id]

    def emission_time(self, robot_id: int, cycle: int) -> float:
        """Scheduled emission time (s) of ``robot_id``'s heartbeat in ``cycle``."""
        off = self.slot_offsets_s[self._index[robot_id]]
        if off is None:
            raise ValueError(f"robot {robot_id} has no TDMA slot in this layout")
        return self.t0_s + cycle * self.cycle_period_s + off

    # -- constructors -------------------------------------------------------
    @classmethod
    def tdma(cls, robots: int | Sequence[int], cycle_period_s: float, *, t0_s: float = 0.0,
             **kwargs: Any) -> "WireLayout":
        """Evenly spaced TDMA: robot ``k`` of ``n`` speaks at ``k * cycle_period_s / n``.

        Parameters
        ----------
        robots : int or sequence of int
            ``n`` (ids ``0..n-1``) or the ids themselves, in slot order.
        cycle_period_s : float
            Cycle period, seconds.
        t0_s : float
            Start of cycle 0, seconds.
        **kwargs
            Any other :class:`WireLayout` parameter.
        """
        if isinstance(robots, int) and not isinstance(robots, bool):
            if robots < 1:
                raise ValueError(f"The 'robots' parameter of WireLayout.tdma must be >= 1. Got {robots} instead.")
            ids = tuple(range(robots))
        else:
            ids = tuple(robots)
        n = len(ids)
        if not isinstance(cycle_period_s, (int, float)) or not cycle_period_s > 0:
            raise ValueError(f"The 'cycle_period_s' parameter of WireLayout must be a finite number > 0. Got {cycle_period_s!r} instead.")
        offs = tuple(round(k * cycle_period_s / n, 12) for k in range(n))
        return cls(ids, float(cycle_period_s), offs, t0_s=float(t0_s), **kwargs)

    @classmethod
    def from_heartbeats(cls, heartbeats: Iterable[Heartbeat], *, cycle_period_s: float | None = None,
                        t0_s: float | None = None, sound_speed_mps: float = 1500.0,
                        **kwargs: Any) -> "WireLayout":
        """Infer the swarm and its schedule from a heartbeat log.

        * ``ids``: every sender and every neighbour, sorted.
        * ``cycle_period_s`` (unless given): the gaps between successive
          heartbeats of each robot are whole multiples of the period (lost
          heartbeats make 2x, 3x gaps); with ``d`` the shortest gap (ignoring
          gaps under half the median), a first period is
          ``sum(gaps) / sum(round(gap / d))``; it numbers every robot's
          cycles, and the period is the least-squares slope of emission time
          against cycle number (one intercept per robot).
        * ``t0_s`` (unless given): the earliest emission in the log.
        * each robot's slot offset: the circular mean of its emission times
          modulo the period; emission times come from its own heartbeats and
          from ranges to it that carry a ``t`` (``t - r / sound_speed``).

        Raises
        ------
        ValueError
            If the log is empty or no robot sent two heartbeats and no period
            was given.
        """
        hbs = list(heartbeats)
        if not hbs:
            raise ValueError("cannot infer a wire layout from an empty log")
        ids: set[int] = set()
        sent: dict[int, list[float]] = {}
        samples: dict[int, list[float]] = {}
        for hb in hbs:
            ids.add(hb.id)
            sent.setdefault(hb.id, []).append(hb.t)
            samples.setdefault(hb.id, []).append(hb.t)
            for rg in hb.ranges:
                ids.add(rg.id)
                if rg.t is not None:
                    samples.setdefault(rg.id, []).append(rg.t - rg.r / sound_speed_mps)
        if cycle_period_s is None:
            gaps = []
            for ts in sent.values():
                ts = sorted(ts)
                gaps.extend(b - a for a, b in zip(ts, ts[1:]) if b - a > 1e-6)
            if not gaps:
                raise ValueError("cannot infer the TDMA cycle period: no robot sent two heartbeats "
                                 "at different times; give cycle_period_s")
            med = sorted(gaps)[len(gaps) // 2]
            d = min(g for g in gaps if g >= 0.5 * med)  # near-duplicates do not set the period
            period0 = sum(g for g in gaps if g >= 0.5 * d) / sum(round(g / d) for g in gaps if g >= 0.5 * d)
            # refine: least-squares slope of emission time against cycle number, one intercept per robot
            sxy = sxx = 0.0
            for ts in sent.values():
                ts = sorted(ts)
                cyc = [round((x - ts[0]) / period0) for x in ts]
                if cyc[-1] == 0:
                    continue
                mc, mt = sum(cyc) / len(cyc), sum(ts) / len(ts)
                sxy += sum((c - mc) * (x - mt) for c, x in zip(cyc, ts))
                sxx += sum((c - mc) ** 2 for c in cyc)
            cycle_period_s = sxy / sxx if sxx > 0 else period0
        period = float(cycle_period_s)
        if t0_s is None:
            t0_s = min(hb.t for hb in hbs)
        id_list = tuple(sorted(ids))
        n_ids = len(id_list)
        offs: list[float | None] = []
        for rid in id_list:
            s = sent.get(rid) or samples.get(rid)  # a robot's own heartbeats, else the pings heard from it
            if not s:
                offs.append(None)
                continue
            ang = [2 * math.pi * ((x - t0_s) % period) / period for x in s]
            c = sum(math.cos(a) for a in ang)
            si = sum(math.sin(a) for a in ang)
            off = (math.atan2(si, c) % (2 * math.pi)) * period / (2 * math.pi)
            if off > period - 0.5 * min(period / n_ids, period / 8):  # just before t0: the first slot
                off -= period
            offs.append(round(off, 9))
        return cls(id_list, period, tuple(offs), t0_s=float(t0_s), sound_speed_mps=sound_speed_mps, **kwargs)

    # -- (de)serialisation for the frame-file header --------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters (the frame-file header)."""
        return {"ids": list(self.ids), "cycle_period_s": self.cycle_period_s,
                "slot_offsets_s": list(self.slot_offsets_s), "t0_s": self.t0_s,
                "sound_speed_mps": self.sound_speed_mps, "range_resolution_m": self.range_resolution_m,
                "range_bits": self.range_bits, "range_ext_bits": self.range_ext_bits,
                "counter_bits": self.counter_bits, "age_bits": self.age_bits,
                "time_tolerance_s": self.time_tolerance_s, "tag_bytes": self.tag_bytes,
                "crc_with_tag": self.crc_with_tag, "on_stale": self.on_stale,
                "move_bits": self.move_bits, "move_resolution_mps": self.move_resolution_mps}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "WireLayout":
        """Inverse of :meth:`to_dict`; ``ValueError``/``TypeError`` on a bad value."""
        if not isinstance(d, Mapping):
            raise TypeError(f"a wire layout must be a JSON object; got {type(d).__name__}")
        known = set(cls.__dataclass_fields__) - {"_index"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown wire layout parameters: {sorted(unknown)}")
        for req in ("ids", "cycle_period_s", "slot_offsets_s"):
            if req not in d:
                raise ValueError(f"wire layout is missing '{req}'")
        if not isinstance(d["ids"], list) or not isinstance(d["slot_offsets_s"], list):
            raise TypeError("wire layout 'ids' and 'slot_offsets_s' must be lists")
        kw = dict(d)
        kw["ids"] = tuple(d["ids"])
        kw["slot_offsets_s"] = tuple(d["slot_offsets_s"])
        return cls(**kw)


# ---------------------------------------------------------------------------
# CRC, bit packing
# ---------------------------------------------------------------------------


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

    Examples
    --------
    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    return binascii.crc_hqx(data, 0xFFFF)


class _BitWriter:
    __slots__ = ("acc", "n")

    def __init__(self) -> None:
        self.acc = 0
        self.n = 0

    def put(self, value: int, bits: int) -> None:
        self.acc = (self.acc << bits) | value
        self.n += bits

    def to_bytes(self) -> bytes:
        pad = -self.n % 8
        return (self.acc << pad).to_bytes((self.n + pad) // 8, "big")


class _BitReader:
    __slots__ = ("acc", "n", "pos")

    def __init__(self, data: bytes) -> None:
        self.acc = int.from_bytes(data, "big")
        self.n = 8 * len(data)
        self.pos = 0

    def get(self, bits: int, name: str) -> int:
        if self.pos + bits > self.n:
            raise DecodeError(f"frame truncated: field '{name}' needs bits {self.pos}..{self.pos + bits - 1} "
                              f"but the payload has {self.n} bits")
        self.pos += bits
        return (self.acc >> (self.n - self.pos)) & ((1 << bits) - 1)


# ---------------------------------------------------------------------------
# Encoding
# ---------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------
# Decoding
# ---------------------------------------------------------------------------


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


def cycle_length_s(frame_bytes: int, n_robots: int, bitrate_bps: float, *, guard_s: float = 0.0) -> float:
    """TDMA cycle length: every robot sends one frame, each slot padded with ``guard_s``.

    ``guard_s`` is usually the longest propagation time in the swarm
    (max range / sound speed), so a slot's last bit has arrived everywhere
    before the next slot starts.  Modem preambles and FEC are not counted.

    Examples
    --------
    >>> cycle_length_s(32, 20, 80.0, guard_s=50 / 1500)
    64.66...
    """
    if not bitrate_bps > 0:
        raise ValueError(f"bitrate must be > 0 bit/s; got {bitrate_bps!r}")
    return n_robots * (8 * frame_bytes / bitrate_bps + guard_s)


@dataclass(frozen=True, slots=True)
class LinkBudget:
    """What a heartbeat log costs on the acoustic link (:func:`link_budget`, ``shoal link``).

    Attributes
    ----------
    n_heartbeats, n_robots : int
        Heartbeats in the log; robots in the layout.
    wire_bytes_mean, wire_bytes_max : float, int
        Encoded frame size per heartbeat, bytes.
    json_bytes_mean, json_bytes_max : float, int
        The same heartbeat as one compact JSON log line (no newline), bytes.
    guard_m, guard_s : float
        Guard per slot: the longest range (m) and its propagation time (s).
    cycles : tuple of (float, float, float)
        ``(bit rate in bit/s, wire cycle length s, JSON cycle length s)``.
    n_moves : int
        Heartbeats that carry a ``move``.
    wire_bytes_mean_without_move, wire_bytes_max_without_move : float, int
        The wire sizes with every ``move`` left out (the speed then travels
        in its place); equal to the sizes above when no heartbeat has a move.
    json_bytes_mean_without_move, json_bytes_max_without_move : float, int
        The same for the JSON lines.
    """

    n_heartbeats: int
    n_robots: int
    wire_bytes_mean: float
    wire_bytes_max: int
    json_bytes_mean: float
    json_bytes_max: int
    guard_m: float
    guard_s: float
    cycles: tuple[tuple[float, float, float], ...]
    n_moves: int = 0
    wire_bytes_mean_without_move: float = 0.0
    wire_bytes_max_without_move: int = 0
    json_bytes_mean_without_move: float = 0.0
    json_bytes_max_without_move: int = 0

    @property
    def wire_bits_per_cycle_max(self) -> int:
        """Bits one TDMA cycle carries with every robot sending its largest frame."""
        return 8 * self.n_robots * self.wire_bytes_max

    @property
    def json_bits_per_cycle_max(self) -> int:
        return 8 * self.n_robots * self.json_bytes_max


def link_budget(heartbeats: Sequence[Heartbeat], layout: WireLayout, *, bitrates_bps: Sequence[float] = (80.0, 1000.0),
                key: bytes | None = None, guard_m: float | None = None) -> LinkBudget:
    """Bytes per heartbeat, wire and JSON, and the TDMA cycle length at each bit rate.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
        The log (each must be encodable under ``layout``).
    layout : WireLayout
        The swarm and its schedule.
    bitrates_bps : sequence of float
        Link bit rates, bit/s.
    key : bytes, optional
        Size authenticated frames (only its presence matters).
    guard_m : float, optional
        Range (m) whose propagation time pads every slot; default: the longest
        range in the log.

    Raises
    ------
    ValueError
        An empty log, a bit rate <= 0, or a heartbeat the wire cannot carry.
    """
    hbs = list(heartbeats)
    if not hbs:
        raise ValueError("link_budget needs at least one heartbeat")
    def sizes(hbs: Sequence[Heartbeat]) -> tuple[list[int], list[int]]:
        return ([frame_size_bytes(hb, layout, key=key) for hb in hbs],
                [len(json.dumps(hb.to_dict(), separators=(",", ":"), allow_nan=False).encode("utf-8")) for hb in hbs])

    wire, js = sizes(hbs)
    n_moves = sum(hb.move is not None for hb in hbs)
    wire0, js0 = sizes([replace(hb, move=None) for hb in hbs]) if n_moves else (wire, js)
    if guard_m is None:
        guard_m = max((rg.r for hb in hbs for rg in hb.ranges), default=0.0)
    guard_s = guard_m / layout.sound_speed_mps
    n = layout.n_robots
    cycles = tuple((float(b), cycle_length_s(max(wire), n, b, guard_s=guard_s),
                    cycle_length_s(max(js), n, b, guard_s=guard_s)) for b in bitrates_bps)
    return LinkBudget(len(hbs), n, sum(wire) / len(wire), max(wire), sum(js) / len(js), max(js),
                      float(guard_m), guard_s, cycles, n_moves, sum(wire0) / len(wire0), max(wire0),
                      sum(js0) / len(js0), max(js0))


# ---------------------------------------------------------------------------
# Files of frames
# ---------------------------------------------------------------------------

_MAGIC = b"SHOALWF\x01"
_SYNC = b"\xa5\x5a"
_REC = struct.Struct("<Bd")  # frame length, receive time (s)
_REC_HEAD = len(_SYNC) + _REC.size + 2


@dataclass(frozen=True, slots=True)
class FrameProblem:
    """A frame (or a stretch of a frame file) that could not be decoded."""

    file: str
    frame: int | None
    offset: int
    kind: str
    message: str
    data: bytes = b""

    def __str__(self) -> str:
        where = f"frame {self.frame}" if self.frame is not None else "record"
        return f"{self.file} {where} (byte {self.offset}): {self.message}"

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.file, "frame": self.frame, "offset": self.offset, "kind": self.kind,
                "error": self.message, "hex": self.data.hex()}


@dataclass(frozen=True, slots=True)
class WireReadResult:
    """What :func:`read_frames` read.

    Attributes
    ----------
    layout : WireLayout
        The layout from the file header.
    heartbeats : tuple of Heartbeat
        Decoded heartbeats, in file order.
    problems : tuple of FrameProblem
        Every frame or stretch refused.
    n_frames : int
        Records found (decoded + refused frames).
    rejects_path : str or None
        Where refused frames were written.
    """

    layout: WireLayout
    heartbeats: tuple[Heartbeat, ...]
    problems: tuple[FrameProblem, ...]
    n_frames: int
    rejects_path: str | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def counts(self) -> dict[str, int]:
        """Refusals by kind (``checksum``, ``authentication``, ``decode``, ``record``)."""
        out: dict[str, int] = {}
        for p in self.problems:
            out[p.kind] = out.get(p.kind, 0) + 1
        return out


def write_frames(path: str | os.PathLike, layout: WireLayout, frames: Iterable[tuple[float, bytes]]) -> int:
    """Write frames to a file; return how many.

    Format (all integers little-endian)::

        "SHOALWF\\x01"   magic, 8 bytes (last byte: file format version)
        u32 L           length of the layout JSON
        L bytes         WireLayout.to_dict() as UTF-8 JSON
        u16             CRC-16 of the JSON
        then per frame:
        A5 5A           sync word
        u8 n            frame length
        f64             receive time, s (resolves the cycle counter)
        u16             CRC-16 of (n, receive time)
        n bytes         the frame

    A reader that meets a corrupted record header scans for the next sync word,
    so one damaged frame loses only itself.

    Parameters
    ----------
    frames : iterable of (float, bytes)
        ``(receive_time_s, frame)``; ``shoal encode`` uses the emission time.
    """
    head = json.dumps(layout.to_dict(), separators=(",", ":")).encode("utf-8")
    n = 0
    with open(path, "wb") as fh:
        fh.write(_MAGIC + struct.pack("<I", len(head)) + head + struct.pack("<H", crc16(head)))
        for rx, fr in frames:
            if not 0 < len(fr) < 256:
                raise ValueError(f"frame {n} is {len(fr)} bytes; a record holds 1 to 255")
            rec = _REC.pack(len(fr), float(rx))
            fh.write(_SYNC + rec + struct.pack("<H", crc16(rec)) + fr)
            n += 1
    return n


def _read_header(data: bytes, fname: str) -> tuple[WireLayout, int]:
    if data[:8] != _MAGIC:
        raise DecodeError(f"{fname}: not a shoal frame file (magic {data[:8]!r}, expected {_MAGIC!r})")
    if len(data) < 12:
        raise DecodeError(f"{fname}: file header truncated")
    (L,) = struct.unpack_from("<I", data, 8)
    if len(data) < 14 + L:
        raise DecodeError(f"{fname}: file header truncated (layout of {L} bytes announced, file has {len(data)})")
    head = data[12: 12 + L]
    (crc,) = struct.unpack_from("<H", data, 12 + L)
    if crc16(head) != crc:
        raise ChecksumError(f"{fname}: file header (the layout) is corrupted: CRC mismatch")
    try:
        layout = WireLayout.from_dict(json.loads(head.decode("utf-8")))
    except (ValueError, TypeError, UnicodeDecodeError) as exc:
        raise DecodeError(f"{fname}: file header has a bad layout: {exc}") from None
    return layout, 14 + L


def _open_frame_file(path: str | os.PathLike) -> tuple[str, bytes, WireLayout, int]:
    """``(file name, its bytes, the layout of its header, where the records start)``; DecodeError if unreadable."""
    fname = os.fspath(path)
    try:
        data = Path(fname).read_bytes()
    except OSError as exc:
        raise DecodeError(f"{fname}: cannot open: {exc.strerror}") from None
    layout, start = _read_header(data, fname)
    return fname, data, layout, start


def _records(data: bytes, start: int, fname: str) -> Iterator[tuple[int, float, bytes] | FrameProblem]:
    """Yield (offset, rx time, frame) for each sound record, FrameProblem for damage."""
    p = start
    n = len(data)
    while p < n:
        if data[p:p + 2] != _SYNC:
            q = data.find(_SYNC, p + 1)
            q = n if q < 0 else q
            yield FrameProblem(fname, None, p, "record", f"{q - p} bytes without a record sync word skipped",
                               data[p:q])
            p = q
            continue
        if p + _REC_HEAD > n:
            yield FrameProblem(fname, None, p, "record", "record header truncated at end of file", data[p:])
            return
        rec = data[p + 2: p + 2 + _REC.size]
        (crc,) = struct.unpack_from("<H", data, p + 2 + _REC.size)
        if crc16(rec) != crc:
            q = data.find(_SYNC, p + 1)
            q = n if q < 0 else q
            yield FrameProblem(fname, None, p, "record", "record header corrupted (CRC mismatch); "
                               f"{q - p} bytes skipped to the next sync word", data[p:q])
            p = q
            continue
        length, rx = _REC.unpack(rec)
        body = data[p + _REC_HEAD: p + _REC_HEAD + length]
        if len(body) < length:
            yield FrameProblem(fname, None, p, "record", f"frame truncated at end of file "
                               f"({len(body)} of {length} bytes)", data[p:])
            return
        yield p, rx, body
        p += _REC_HEAD + length


def read_frames(path: str | os.PathLike, *, key: bytes | None = None, on_error: Literal["raise", "skip"] = "skip",
                rejects: str | os.PathLike | None = None, replay_guard: ReplayGuard | None = None) -> WireReadResult:
    """Read and decode a file written by :func:`write_frames`.

    Parameters
    ----------
    key : bytes, optional
        Swarm key for tagged frames.
    on_error : {"skip", "raise"}
        ``"skip"``: refuse bad frames, count them and carry on; ``"raise"``:
        stop at the first with its :class:`~shoal.errors.DecodeError`
        (message: file, frame index, byte offset, reason).
    rejects : path-like, optional
        Write each refused frame or stretch here, one JSON object a line
        (``file, frame, offset, kind, error, hex``).
    replay_guard : ReplayGuard, optional
        Defaults to a fresh guard when a key is given (a repeated frame is a
        replay), none otherwise.

    Raises
    ------
    DecodeError
        The file is not a frame file or its header is damaged (nothing can
        be decoded); with ``on_error="raise"``, the first bad frame.
    KeyRequiredError
        Without ``key``, frames carry authentication tags and either
        ``on_error="raise"`` or no frame decoded: one error for the file,
        with how many frames are tagged (not one per frame).
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip'; got {on_error!r}")
    fname, data, layout, start = _open_frame_file(path)
    if replay_guard is None and key is not None:
        replay_guard = ReplayGuard()
    hbs: list[Heartbeat] = []
    problems: list[FrameProblem] = []
    k = 0
    n_keyless = 0     # tagged frames refused for want of a key: judged once the whole file is read
    for rec in _records(data, start, fname):
        if isinstance(rec, FrameProblem):
            prob = rec
        else:
            off, rx, body = rec
            try:
                hbs.append(decode(body, layout, key=key, now=rx, replay_guard=replay_guard))
                k += 1
                continue
            except DecodeError as exc:
                kind = ("checksum" if isinstance(exc, ChecksumError) else
                        "authentication" if isinstance(exc, AuthenticationError) else "decode")
                prob = FrameProblem(fname, k, off, kind, str(exc), body)
                k += 1
                if isinstance(exc, KeyRequiredError):
                    n_keyless += 1
                    problems.append(prob)
                    continue
        if on_error == "raise":
            err = {"checksum": ChecksumError, "authentication": AuthenticationError}.get(prob.kind, DecodeError)
            raise err(str(prob))
        problems.append(prob)
    if n_keyless and (on_error == "raise" or not hbs):
        raise KeyRequiredError(f"{fname}: frames are authenticated (a tag on {n_keyless} of {k} frames) "
                               "and no key was given")
    rej = write_rejects(rejects, (p.to_dict() for p in problems)) if rejects is not None and problems else None
    return WireReadResult(layout, tuple(hbs), tuple(problems), k, rej)


def read_raw_frames(path: str | os.PathLike) -> tuple[WireLayout, list[tuple[float, bytes]], int]:
    """The layout and the undecoded frames of a frame file: what a sender puts on the link again.

    Returns ``(layout, [(receive_time_s, frame), ...], n_damaged)``: every
    sound record in file order, and how many damaged stretches were skipped.

    Raises
    ------
    DecodeError
        The file is not a frame file or its header is damaged.
    """
    fname, data, layout, start = _open_frame_file(path)
    out, bad = [], 0
    for rec in _records(data, start, fname):
        if isinstance(rec, FrameProblem):
            bad += 1
        else:
            out.append((rec[1], rec[2]))
    return layout, out, bad


# ---------------------------------------------------------------------------
# Documentation
# ---------------------------------------------------------------------------


def field_table_markdown(layout: WireLayout | None = None) -> str:
    """The field table as Markdown (``docs/wire.md`` holds it; a test compares).

    Widths that depend on the layout show the attribute and its value under
    ``layout`` (default: 20 robots, default parameters).
    """
    lay = layout if layout is not None else WireLayout.tdma(20, cycle_period_s=60.0)
    rows = ["| # | field | bits | unit | resolution | range | present when | meaning |",
            "|---|---|---|---|---|---|---|---|"]
    for k, f in enumerate(FIELDS):
        if f.name == "pad":
            bits = "0-7"
        elif isinstance(f.bits, int):
            bits = str(f.bits)
        else:
            bits = f"`{f.bits}` = {f.width(lay)}"
        step = f.step(lay) if f.name != "pad" else None
        res = "" if step is None else _fmt(step)
        rng = field_range(f, lay) if f.name != "pad" else None
        rtxt = "" if rng is None else f"{_fmt(rng[0])} .. {_fmt(rng[1])}"
        if f.name == "range":
            rtxt += f"; code {(1 << f.width(lay)) - 1} = escape"
        when = "per range" if f.group == "range" else ""
        if f.when == "escaped":
            when += f", `range` = {(1 << lay.range_bits) - 1}"
        elif f.when:
            when = (when + ", " if when else "") + f"`{f.when}`"
        if f.name == "crc":
            when = "untagged, or `crc_with_tag`"
        when = {"move_x": f"`version` = {_V_MOVE}",
                "move_v": f"`version` = {_V_MOVE1}, or {_V_MOVE} with `move_form` = 0",
                "move_h": f"`version` = {_V_MOVE} with `move_form` = 1"}.get(f.when, when)
        rows.append(f"| {k} | `{f.name}` | {bits} | {f.unit} | {res} | {rtxt} | {when} | {f.description} |")
    return "\n".join(rows) + "\n"
