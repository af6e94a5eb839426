"""The frame's shape: the field table (each field's width, unit, resolution, range and codes) and the
:class:`WireLayout` both ends share (who is in the swarm, when each robot speaks), which sizes it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Literal, Mapping, Sequence

from shoal.model import Heartbeat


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


# The layout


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
