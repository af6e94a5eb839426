"""Read, validate and write the heartbeat log (JSON Lines, one heartbeat a line).

Format (``docs/formats.md`` has the full text)::

    {"id": 3, "t": 12.50, "depth": 21.3, "heading": 47.0, "speed": 0.8,
     "ranges": [{"id": 1, "r": 12.31, "t": 12.29}, {"id": 4, "r": 33.05}],
     "gps": {"lat": 42.14, "lon": 12.24}}

``id`` and ``t`` are required; ``depth`` (m, positive down), ``heading`` (deg
clockwise from north, [0, 360)), ``speed`` (m/s through water), ``ranges``,
``gps`` and ``move`` (the sender's own movement estimate, ``{north, east, dt}``
in metres and seconds, or ``{heading, dt}``) are optional.  Any other key is kept in :attr:`Heartbeat.extra` and
otherwise ignored.

A heartbeat may carry several ranges to the same neighbour, each at its own
``t`` (a modem that heard that neighbour more than once since the sender's
previous heartbeat): each is a measurement and is kept, in file order.  An
exact repeat (same neighbour, ``r`` and ``t``) is still a valid line;
screening (:mod:`shoal.io.screen`, kind ``duplicate_range``) keeps the first
copy so that no measurement counts twice.

A heartbeat's ``move`` is also checked against the sender's previous
heartbeat (its interval must not reach back before it, its speed must be
plausible): :func:`shoal.io.screen.move_problems` holds those rules.

Every reader in shoal goes through :func:`read_log`, which either stops at the
first bad line (``on_error="raise"``, a :class:`~shoal.errors.LogFormatError`
naming file, line and field) or skips bad lines (``on_error="skip"``), counting
them and writing each rejected line, with its reasons, to a rejects file.
Nothing is dropped silently.
"""

from __future__ import annotations

import bisect
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Literal

from shoal.errors import LogFormatError
from shoal.io._text import decode_utf8
from shoal.io.screen import MOVE_MAX_SPEED_MPS, move_problems
from shoal.model import GpsFix, Heartbeat, Move, Range

__all__ = ["LogReadResult", "Problem", "parse_heartbeat", "read_log", "validate_log", "write_log", "write_rejects"]

OnError = Literal["raise", "skip", "collect"]


@dataclass(frozen=True, slots=True)
class Problem:
    """One problem found in an input file."""

    file: str
    line: int
    field: str | None
    message: str

    def __str__(self) -> str:
        f = f": {self.field}" if self.field else ""
        return f"{self.file} line {self.line}{f}: {self.message}"

    def as_error(self) -> LogFormatError:
        return LogFormatError(self.message, file=self.file, line=self.line, field=self.field)


@dataclass(frozen=True, slots=True)
class LogReadResult:
    """What :func:`read_log` read.

    Attributes
    ----------
    heartbeats : tuple of Heartbeat
        The valid heartbeats, in file order.
    problems : tuple of Problem
        Every problem found (empty when the log is clean).
    n_lines : int
        Non-blank lines read.
    n_rejected : int
        Lines rejected (each may have several problems).
    rejects_path : str or None
        Where rejected lines were written, if anywhere.
    line_numbers : tuple of int
        The 1-based file line of each heartbeat (same order).
    """

    heartbeats: tuple[Heartbeat, ...]
    problems: tuple[Problem, ...]
    n_lines: int
    n_rejected: int
    rejects_path: str | None = None
    line_numbers: tuple[int, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.problems


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def parse_heartbeat(obj: Any, *, file: str = "<log>", line: int = 0) -> tuple[Heartbeat | None, list[Problem]]:
    """Validate one decoded JSON value and build a :class:`Heartbeat`.

    Returns ``(heartbeat, [])`` when valid, ``(None, problems)`` otherwise; it
    never raises on bad input.

    Examples
    --------
    >>> hb, probs = parse_heartbeat({"id": 1, "t": 0.0, "ranges": [{"id": 1, "r": 3.0}]})
    >>> hb is None, [p.message for p in probs]
    (True, ['range to itself (robot 1)'])
    """
    probs: list[Problem] = []

    def bad(field: str | None, msg: str) -> None:
        probs.append(Problem(file, line, field, msg))

    if not isinstance(obj, dict):
        bad(None, f"a heartbeat must be a JSON object, got {type(obj).__name__}")
        return None, probs

    rid = obj.get("id")
    if "id" not in obj:
        bad("id", "missing required field 'id'")
    elif not _is_int(rid) or rid < 0:
        bad("id", f"must be a non-negative integer robot id, got {rid!r}")

    t = obj.get("t")
    if "t" not in obj:
        bad("t", "missing required field 't'")
    elif not _is_num(t) or not math.isfinite(t):
        bad("t", f"must be a finite number of seconds, got {t!r}")

    def opt_num(name: str, lo: float | None, hi: float | None, hi_open: bool, unit: str) -> float | None:
        if name not in obj or obj[name] is None:
            return None
        v = obj[name]
        if not _is_num(v) or not math.isfinite(v):
            bad(name, f"must be a finite number ({unit}), got {v!r}")
            return None
        if lo is not None and v < lo:
            bad(name, f"is {v} {unit}; must be >= {lo}")
            return None
        if hi is not None and (v >= hi if hi_open else v > hi):
            bad(name, f"is {v} {unit}; must be {'<' if hi_open else '<='} {hi}")
            return None
        return float(v)

    depth = opt_num("depth", 0.0, None, False, "m")
    heading = opt_num("heading", 0.0, 360.0, True, "deg")
    speed = opt_num("speed", 0.0, None, False, "m/s")

    ranges: list[Range] = []
    raw_ranges = obj.get("ranges", [])
    if raw_ranges is None:
        raw_ranges = []
    if not isinstance(raw_ranges, list):
        bad("ranges", f"must be a list of {{id, r[, t]}} objects, got {type(raw_ranges).__name__}")
        raw_ranges = []
    for k, rr in enumerate(raw_ranges):
        fld = f"ranges[{k}]"
        if not isinstance(rr, dict):
            bad(fld, f"must be an object {{id, r[, t]}}, got {rr!r}")
            continue
        nid, r, rt = rr.get("id"), rr.get("r"), rr.get("t")
        ok = True
        if "id" not in rr:
            bad(f"{fld}.id", "missing neighbour id"); ok = False
        elif not _is_int(nid) or nid < 0:
            bad(f"{fld}.id", f"must be a non-negative integer robot id, got {nid!r}"); ok = False
        elif _is_int(rid) and nid == rid:
            bad(f"{fld}.id", f"range to itself (robot {nid})"); ok = False
        if "r" not in rr:
            bad(f"{fld}.r", "missing range 'r'"); ok = False
        elif not _is_num(r) or not math.isfinite(r):
            who = f" to robot {nid}" if _is_int(nid) else ""
            bad(f"{fld}.r", f"range{who} is {r!r}; ranges must be finite numbers of metres"); ok = False
        elif r < 0:
            bad(f"{fld}.r", f"range to robot {nid} is {r} m; ranges must be >= 0"); ok = False
        if rt is not None and (not _is_num(rt) or not math.isfinite(rt)):
            bad(f"{fld}.t", f"must be a finite number of seconds, got {rt!r}"); ok = False
        if ok:
            ranges.append(Range(int(nid), float(r), None if rt is None else float(rt)))

    gps = None
    g = obj.get("gps")
    if g is not None:
        if not isinstance(g, dict) or "lat" not in g or "lon" not in g:
            bad("gps", f"must be an object {{lat, lon}}, got {g!r}")
        else:
            lat, lon = g["lat"], g["lon"]
            if not _is_num(lat) or not math.isfinite(lat) or not -90 <= lat <= 90:
                bad("gps.lat", f"must be a latitude in [-90, 90] deg, got {lat!r}")
            elif not _is_num(lon) or not math.isfinite(lon) or not -180 <= lon <= 180:
                bad("gps.lon", f"must be a longitude in [-180, 180] deg, got {lon!r}")
            else:
                gps = GpsFix(float(lat), float(lon))

    move = _parse_move(obj.get("move"), bad)

    if probs:
        return None, probs
    known = {"id", "t", "depth", "heading", "speed", "ranges", "gps", "move"}
    extra = {k: v for k, v in obj.items() if k not in known}
    return Heartbeat(int(rid), float(t), depth, heading, speed, tuple(ranges), gps, extra, move=move), []


def _parse_move(m: Any, bad) -> Move | None:
    """Check one heartbeat's ``move`` object on its own; report through ``bad(field, message)``."""
    if m is None:
        return None
    if not isinstance(m, dict):
        bad("move", f"must be an object {{north, east, dt}} or {{heading, dt}}, got {m!r}")
        return None
    ok = True
    vals: dict[str, float | None] = {}
    for k, unit in (("dt", "s"), ("north", "m"), ("east", "m"), ("heading", "deg")):
        v = m.get(k)
        if v is None:
            vals[k] = None
        elif not _is_num(v) or not math.isfinite(v):
            bad(f"move.{k}", f"must be a finite number ({unit}), got {v!r}"); ok = False
        else:
            vals[k] = float(v)
    if ok:
        if vals["dt"] is None:
            bad("move.dt", "missing the interval 'dt' (s) the movement covers"); ok = False
        elif vals["dt"] <= 0:
            bad("move.dt", f"is {vals['dt']} s; must be > 0"); ok = False
        if (vals["north"] is None) != (vals["east"] is None):
            which = "east" if vals["east"] is None else "north"
            bad(f"move.{which}", "missing: a displacement needs both 'north' and 'east'"); ok = False
        elif vals["north"] is None and vals["heading"] is None:
            bad("move", "needs a displacement {north, east} or a mean heading"); ok = False
        if vals["heading"] is not None and not 0.0 <= vals["heading"] < 360.0:
            bad("move.heading", f"is {vals['heading']} deg; must be in [0, 360)"); ok = False
    if not ok:
        return None
    return Move(dt=vals["dt"], north=vals["north"], east=vals["east"], heading=vals["heading"])


def read_log(path: str | os.PathLike, *, on_error: OnError = "raise",
             rejects: str | os.PathLike | None = None,
             move_max_speed_mps: float = MOVE_MAX_SPEED_MPS) -> LogReadResult:
    """Read a heartbeat log, validating every line.

    Parameters
    ----------
    path : path-like
        The JSON Lines log.
    on_error : {"raise", "skip", "collect"}
        ``"raise"``: stop at the first bad line with a
        :class:`~shoal.errors.LogFormatError` (file, line, field).
        ``"skip"``: reject bad lines, count them, and carry on.
        ``"collect"``: like skip; used by ``shoal validate`` to list everything.
    rejects : path-like, optional
        With ``"skip"``/``"collect"``, write each rejected line here as JSON
        ``{"line": N, "problems": [...], "text": "<the raw line>"}``.
    move_max_speed_mps : float
        Largest speed (m/s) a heartbeat's ``move`` may imply (default 5 m/s).
        Each ``move`` is checked against the same robot's previous valid
        heartbeat (:func:`shoal.io.screen.move_problems`); a bad one rejects
        its line like any other bad field.

    Raises
    ------
    LogFormatError
        With ``on_error="raise"`` on the first bad line; also if the file
        cannot be read or is not UTF-8 text.
    """
    if on_error not in ("raise", "skip", "collect"):
        raise ValueError(f"on_error must be 'raise', 'skip' or 'collect'; got {on_error!r}")
    fname = os.fspath(path)
    try:
        fh = open(fname, "rb")
    except OSError as exc:
        raise LogFormatError(f"cannot open: {exc.strerror}", file=fname) from None
    heartbeats: list[Heartbeat] = []
    problems: list[Problem] = []
    rejected: list[dict[str, Any]] = []
    linenos: list[int] = []
    sent: dict[int, list[tuple[float, int]]] = {}   # each robot's valid (t, line), sorted by t
    n_lines = 0
    with fh:
        for lineno, raw in enumerate(fh, start=1):
            try:
                text = decode_utf8(raw, fname, first_line=lineno)   # a spreadsheet's byte-order mark dropped
            except LogFormatError as exc:
                text = raw.decode("utf-8", errors="replace")
                probs = [Problem(fname, lineno, None, exc.message)]
                hb = None
            else:
                if not text.strip():
                    continue
                try:
                    obj = json.loads(text)
                except json.JSONDecodeError as exc:
                    probs = [Problem(fname, lineno, None, f"bad JSON: {exc.msg} at column {exc.colno}")]
                    hb = None
                else:
                    hb, probs = parse_heartbeat(obj, file=fname, line=lineno)
                    if hb is not None and hb.move is not None:
                        probs = _move_against_previous(hb, sent.get(hb.id, ()), fname, lineno, move_max_speed_mps)
                        if probs:
                            hb = None
            n_lines += 1
            if probs:
                if on_error == "raise":
                    raise probs[0].as_error()
                problems.extend(probs)
                rejected.append({"line": lineno, "problems": [str(p) for p in probs],
                                 "text": text.rstrip("\r\n")})
            else:
                heartbeats.append(hb)
                linenos.append(lineno)
                bisect.insort(sent.setdefault(hb.id, []), (hb.t, lineno))
    rej_path = write_rejects(rejects, rejected) if rejects is not None and rejected else None
    return LogReadResult(tuple(heartbeats), tuple(problems), n_lines, len(rejected), rej_path, tuple(linenos))


def _move_against_previous(hb: Heartbeat, sent: list[tuple[float, int]], fname: str, line: int,
                           max_speed_mps: float) -> list[Problem]:
    """The cross-line ``move`` check, against the robot's latest valid heartbeat emitted before ``hb``."""
    k = bisect.bisect_left(sent, (hb.t - 1e-9, -1))   # a repeat at the same t is not a previous heartbeat
    prev_t, prev_line = sent[k - 1] if k else (None, None)
    return [Problem(fname, line, f, m) for f, m in
            move_problems(hb, prev_t, prev=f"previous heartbeat (line {prev_line})", max_speed_mps=max_speed_mps)]


def write_rejects(path: str | os.PathLike, records: Iterable[dict]) -> str:
    """Write rejected input aside, one JSON object a line (its folder made if missing); return the path.

    The rejects file of every reader (:func:`read_log`'s lines, :func:`shoal.io.wire.read_frames`'
    frames): each record says where the input was and why it was refused.
    """
    out_path = os.fspath(path)
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    with open(out_path, "w", encoding="utf-8") as out:
        for r in records:
            out.write(json.dumps(r) + "\n")
    return out_path


def validate_log(path: str | os.PathLike, *, move_max_speed_mps: float = MOVE_MAX_SPEED_MPS) -> LogReadResult:
    """Check a log and collect every problem (``shoal validate``)."""
    return read_log(path, on_error="collect", move_max_speed_mps=move_max_speed_mps)


def write_log(path: str | os.PathLike, heartbeats: Iterable[Heartbeat]) -> int:
    """Write heartbeats as JSON Lines; return the number of bytes written."""
    n = 0
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        for hb in heartbeats:
            s = json.dumps(hb.to_dict(), separators=(",", ":"), allow_nan=False) + "\n"
            fh.write(s)
            n += len(s.encode("utf-8"))
    return n
