"""A heartbeat log as two CSV files: ranges, and navigation (``docs/formats.md``, "Your own logs as CSV").

Real robots keep a modem log and a navigation log; these two tables are
what a spreadsheet or a few lines of pandas make of them:

* ranges: ``t,id,neighbour,r`` -- at time ``t`` (s, when the neighbour's ping
  arrived) robot ``id`` measured range ``r`` (m) to robot ``neighbour``;
* navigation: ``t,id`` plus any of ``heading,depth,speed,lat,lon`` -- what
  robot ``id`` knew of itself at ``t``: compass heading (degrees clockwise
  from north, [0, 360)), depth (m, positive down), speed through water
  (m/s), a GPS fix (WGS84 degrees, both or neither); an empty cell is "not
  known".

:func:`read_csv_log` makes one heartbeat per navigation row, carrying the
ranges the robot measured since its previous one, each at its own time
(:func:`~shoal.io._assemble.assemble_heartbeats`); :func:`write_csv_log`
writes a log back as the two tables.  Rows may come in any order.  A bad
value is one :class:`~shoal.errors.LogFormatError` naming file, line and column.
"""

from __future__ import annotations

import math
import os
from typing import Iterable, Sequence

import numpy as np

from shoal.errors import LogFormatError
from shoal.io._assemble import NavSample, RangeSample, assemble_heartbeats, decimate, split_heartbeats
from shoal.io.tables import _data_line, _read, _write
from shoal.model import GpsFix, Heartbeat

__all__ = ["NAV_COLUMNS", "NAV_OPTIONAL", "RANGE_COLUMNS", "read_csv_log", "write_csv_log"]

RANGE_COLUMNS = ("t", "id", "neighbour", "r")
NAV_COLUMNS = ("t", "id")
NAV_OPTIONAL = ("heading", "depth", "speed", "lat", "lon")

_RANGE_BOUNDS = {"r": (0.0, None, False, "m")}
_NAV_BOUNDS = {"heading": (0.0, 360.0, True, "deg"), "depth": (0.0, None, False, "m"),
               "speed": (0.0, None, False, "m/s"), "lat": (-90.0, 90.0, False, "deg"),
               "lon": (-180.0, 180.0, False, "deg")}


def _opt(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def read_csv_log(ranges_path: str | os.PathLike, nav_path: str | os.PathLike | None = None, *,
                 period_s: float | None = None) -> list[Heartbeat]:
    """Heartbeats from a ranges CSV and, optionally, a navigation CSV.

    Parameters
    ----------
    ranges_path : path-like
        ``t,id,neighbour,r`` (s, -, -, m); other columns are ignored.
    nav_path : path-like, optional
        ``t,id`` and any of ``heading,depth,speed,lat,lon``; without it, every
        robot's heartbeats are its range times, with no navigation (ranges alone).
    period_s : float, optional
        At most one heartbeat per robot every ``period_s`` seconds: its
        navigation rows nearest a grid of that step through its first row
        (a 10 Hz navigation log would make cycles of 0.1 s); the ranges in
        between travel in the next heartbeat, each at its own time.  Default:
        one heartbeat per navigation row.

    Returns
    -------
    list of Heartbeat
        In emission order.

    Raises
    ------
    LogFormatError
        A missing column, a value that is not a number, out of its range
        (``r < 0``, heading outside [0, 360), ...), a range to the robot
        itself, or a GPS fix with only one of ``lat, lon``: file, line and column.
    """
    rfile = os.fspath(ranges_path)
    rt = _read(rfile, RANGE_COLUMNS, (), bounds=_RANGE_BOUNDS)
    self_range = np.flatnonzero(rt["id"] == rt["neighbour"])
    if self_range.size:
        k = int(self_range[0])
        raise LogFormatError(f"range to itself (robot {rt['id'][k]})", file=rfile, line=_data_line(rfile, k),
                             field="neighbour")
    ranges = [RangeSample(float(t), int(i), int(n), float(r))
              for t, i, n, r in zip(rt["t"], rt["id"], rt["neighbour"], rt["r"])]
    nav: list[NavSample] = []
    if nav_path is not None:
        nfile = os.fspath(nav_path)
        nt = _read(nfile, NAV_COLUMNS, NAV_OPTIONAL, bounds=_NAV_BOUNDS)
        n = len(nt)
        col = {c: nt[c] if c in nt else np.full(n, np.nan) for c in NAV_OPTIONAL}
        half = np.flatnonzero(np.isnan(col["lat"]) != np.isnan(col["lon"]))
        if half.size:
            k = int(half[0])
            which = "lon" if np.isnan(col["lon"][k]) else "lat"
            raise LogFormatError("a GPS fix needs both lat and lon", file=nfile, line=_data_line(nfile, k),
                                 field=which)
        for k in range(n):
            gps = None if np.isnan(col["lat"][k]) else GpsFix(float(col["lat"][k]), float(col["lon"][k]))
            nav.append(NavSample(int(nt["id"][k]), float(nt["t"][k]), _opt(col["heading"][k]),
                                 _opt(col["depth"][k]), _opt(col["speed"][k]), gps))
    if period_s is not None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0; got {period_s!r}")
        nav = decimate(nav, float(period_s))
    return assemble_heartbeats(nav, ranges)


def write_csv_log(heartbeats: Sequence[Heartbeat] | Iterable[Heartbeat], ranges_path: str | os.PathLike,
                  nav_path: str | os.PathLike) -> tuple[int, int]:
    """Write a log as the two tables; returns ``(n_ranges, n_nav_rows)``.

    Every heartbeat is one navigation row (empty cells for what it lacks);
    every range one row at its measurement time (the heartbeat's ``t`` where
    the range has none).  ``move`` and unknown keys are not written.
    """
    nav, rs = split_heartbeats(list(heartbeats))
    nan = math.nan

    def col(vals):
        return np.array([nan if v is None else v for v in vals], float)

    _write(ranges_path, RANGE_COLUMNS, {
        "t": np.array([r.t for r in rs], float), "id": np.array([r.id for r in rs], np.int64),
        "neighbour": np.array([r.neighbour for r in rs], np.int64), "r": np.array([r.r for r in rs], float)})
    data = {"t": np.array([s.t for s in nav], float), "id": np.array([s.id for s in nav], np.int64),
            "heading": col(s.heading for s in nav), "depth": col(s.depth for s in nav),
            "speed": col(s.speed for s in nav)}
    cols = list(NAV_COLUMNS) + ["heading", "depth", "speed"]
    if any(s.gps is not None for s in nav):
        data["lat"] = col(None if s.gps is None else s.gps.lat for s in nav)
        data["lon"] = col(None if s.gps is None else s.gps.lon for s in nav)
        cols += ["lat", "lon"]
    _write(nav_path, cols, data)
    return len(rs), len(nav)
