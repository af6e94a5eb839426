"""Truth and estimate tables (CSV), as ``docs/formats.md`` defines them.

* truth: ``t,id,north,east,down`` -- absolute NED metres of each robot at ``t``.
* estimate: ``t,id,north,east,down,status,candidates`` plus optional
  ``sigma_north,sigma_east,lat,lon,sigma_lat_m,sigma_lon_m``; ``north,east``
  are relative to the origin robot at the same ``t``; ``status`` is
  ``unique``, ``ambiguous`` or ``unresolved``; ``candidates`` is how many
  configurations fit the data; ``lat,lon`` (WGS84 degrees) and their
  standard deviations in metres (north, east) are written by ``shoal solve``
  when the log has GPS fixes (:mod:`shoal.solve.georef`), empty where not known.

A :class:`Table` holds one numpy array per column.  Readers validate every row
and name file, line and column for any bad value; a file is UTF-8 text, with or
without the byte-order mark a spreadsheet writes.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from typing import Iterable, Mapping

import numpy as np

from shoal.errors import LogFormatError
from shoal.io._text import read_utf8

__all__ = [
    "ESTIMATE_COLUMNS",
    "ESTIMATE_OPTIONAL",
    "STATUSES",
    "TRUTH_COLUMNS",
    "Table",
    "estimate_columns",
    "estimate_rows",
    "read_estimate",
    "read_truth",
    "write_estimate",
    "write_truth",
]

TRUTH_COLUMNS = ("t", "id", "north", "east", "down")
ESTIMATE_COLUMNS = ("t", "id", "north", "east", "down", "status", "candidates")
ESTIMATE_OPTIONAL = ("sigma_north", "sigma_east", "lat", "lon", "sigma_lat_m", "sigma_lon_m", "speed_mps")
STATUSES = ("unique", "ambiguous", "unresolved")

_INT_COLS = {"id", "candidates", "neighbour"}
_STR_COLS = {"status"}


@dataclass(frozen=True)
class Table:
    """Columns of equal length, one numpy array each (``table["north"]``)."""

    columns: Mapping[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.columns)


def _read(path: str | os.PathLike, required: tuple[str, ...], optional: tuple[str, ...],
          nullable: tuple[str, ...] = (), bounds: Mapping[str, tuple] = ()) -> Table:
    """Read a CSV table: ``required`` columns (a missing one is an error), ``optional`` ones (empty cells NaN).

    ``bounds`` maps a numeric column to ``(lo, hi, hi_open, unit)``: a value
    below ``lo`` or above ``hi`` (or at it, with ``hi_open``) is an error naming
    file, line and column (``None``: no bound on that side).
    """
    fname = os.fspath(path)
    bounds = dict(bounds)
    with io.StringIO(read_utf8(fname), newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise LogFormatError("empty file; expected a header " + ",".join(required), file=fname, line=1) from None
        header = [h.strip() for h in header]
        missing = [c for c in required if c not in header]
        if missing:
            raise LogFormatError(f"header lacks column(s) {', '.join(missing)}; "
                                 f"expected {','.join(required)}", file=fname, line=1)
        cols = [c for c in header if c in required or c in optional]
        idx = {c: header.index(c) for c in cols}
        data: dict[str, list] = {c: [] for c in cols}
        for row in reader:
            lineno = reader.line_num
            if not row or all(not x.strip() for x in row):
                continue
            if len(row) != len(header):
                raise LogFormatError(f"has {len(row)} fields; the header has {len(header)}",
                                     file=fname, line=lineno)
            for c in cols:
                s = row[idx[c]].strip()
                if c in _STR_COLS:
                    if s not in STATUSES:
                        raise LogFormatError(f"is {s!r}; must be one of {', '.join(STATUSES)}",
                                             file=fname, line=lineno, field=c)
                    data[c].append(s)
                elif c in _INT_COLS:
                    try:
                        v = int(s)
                    except ValueError:
                        raise LogFormatError(f"is {s!r}; must be an integer", file=fname,
                                             line=lineno, field=c) from None
                    if v < 0:
                        raise LogFormatError(f"is {v}; must be >= 0", file=fname, line=lineno, field=c)
                    data[c].append(v)
                else:
                    if s == "" and (c in optional or c in nullable):
                        data[c].append(math.nan)
                        continue
                    try:
                        v = float(s)
                    except ValueError:
                        raise LogFormatError(f"is {s!r}; must be a number", file=fname,
                                             line=lineno, field=c) from None
                    if not math.isfinite(v) and (c not in optional or c in bounds):
                        raise LogFormatError(f"is {s!r}; must be finite", file=fname, line=lineno, field=c)
                    if c in bounds:
                        _check_bound(v, bounds[c], fname, lineno, c)
                    data[c].append(v)
    out = {}
    for c in cols:
        if c in _STR_COLS:
            out[c] = np.array(data[c], dtype=object)
        elif c in _INT_COLS:
            out[c] = np.array(data[c], dtype=np.int64)
        else:
            out[c] = np.array(data[c], dtype=float)
    return Table(out)


def _check_bound(v: float, bound: tuple, fname: str, lineno: int, column: str) -> None:
    lo, hi, hi_open, unit = bound
    if lo is not None and v < lo:
        raise LogFormatError(f"is {v:g} {unit}; must be >= {lo:g}", file=fname, line=lineno, field=column)
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise LogFormatError(f"is {v:g} {unit}; must be {'<' if hi_open else '<='} {hi:g}",
                             file=fname, line=lineno, field=column)


def read_truth(path: str | os.PathLike) -> Table:
    """Read a truth table ``t,id,north,east,down`` (s, -, m, m, m)."""
    return _read(path, TRUTH_COLUMNS, ())


def read_estimate(path: str | os.PathLike) -> Table:
    """Read an estimate table (see module docstring).

    ``north,east,down`` may be empty (NaN) for a robot that is not placed, but
    only when its status is not ``unique``: a committed row must have a position.
    """
    tab = _read(path, ESTIMATE_COLUMNS, ESTIMATE_OPTIONAL, nullable=("north", "east", "down"))
    missing = np.isnan(tab["north"]) | np.isnan(tab["east"])
    bad = np.nonzero(missing & (tab["status"] == "unique"))[0]
    if bad.size:
        k = int(bad[0])
        raise LogFormatError(f"robot {tab['id'][k]} at t={tab['t'][k]:g} s is 'unique' but has no position",
                             file=os.fspath(path), line=_data_line(path, k), field="north")
    return tab


def _data_line(path, k: int) -> int | None:
    """File line of data row ``k`` (skipping blank lines), for messages."""
    with io.StringIO(read_utf8(path)) as fh:
        n = -1
        for lineno, line in enumerate(fh, start=1):
            if lineno == 1 or not line.strip():
                continue
            n += 1
            if n == k:
                return lineno
    return None


#: decimals per column where 6 (a micrometre) is not the right resolution: 1e-9 deg is 0.1 mm
_DECIMALS = {"lat": 9, "lon": 9}


def _fmt(v, decimals: int = 6) -> str:
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else f"{v:.{decimals}f}".rstrip("0").rstrip(".") if v != 0 else "0"
    return str(v)


def _write(path: str | os.PathLike, cols: Iterable[str], data: Mapping[str, np.ndarray]) -> int:
    cols = list(cols)
    arrays = [np.asarray(data[c]) for c in cols]
    n = len(arrays[0]) if arrays else 0
    for c, a in zip(cols, arrays):
        if len(a) != n:
            raise ValueError(f"column {c!r} has {len(a)} rows; expected {n}")
    lines = [",".join(cols)]
    # Floats as plain decimals with micrometre resolution.
    conv = []
    for c, a in zip(cols, arrays):
        if a.dtype.kind == "f":
            dec = _DECIMALS.get(c, 6)
            conv.append([_fmt(float(x), dec) for x in a])
        else:
            conv.append([str(x) for x in a.tolist()])
    for i in range(n):
        lines.append(",".join(col[i] for col in conv))
    text = "\n".join(lines) + "\n"
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
    return len(text.encode("utf-8"))


def write_truth(path: str | os.PathLike, data: Mapping[str, np.ndarray]) -> int:
    """Write a truth table; ``data`` maps each of ``TRUTH_COLUMNS`` to an array. Returns bytes."""
    return _write(path, TRUTH_COLUMNS, data)


def estimate_columns(data: Mapping[str, np.ndarray]) -> list[str]:
    """The estimate table's columns for ``data``, in file order: the required ones, then the optional ones present."""
    return list(ESTIMATE_COLUMNS) + [c for c in ESTIMATE_OPTIONAL if c in data]


def write_estimate(path: str | os.PathLike, data: Mapping[str, np.ndarray]) -> int:
    """Write an estimate table; optional columns are written when present in ``data``."""
    return _write(path, estimate_columns(data), data)


def estimate_rows(data: Mapping[str, np.ndarray]) -> list[dict]:
    """The estimate table as JSON-ready rows, one dict per row with the CSV's columns.

    The same columns, in the same order, as :func:`write_estimate` writes;
    numbers as JSON numbers (full precision), a missing value (NaN) as None.

    Examples
    --------
    >>> estimate_rows({"t": np.array([4.0]), "id": np.array([1]), "north": np.array([np.nan]),
    ...                "east": np.array([0.5]), "down": np.array([10.0]),
    ...                "status": np.array(["unresolved"], object), "candidates": np.array([0])})
    [{'t': 4.0, 'id': 1, 'north': None, 'east': 0.5, 'down': 10.0, 'status': 'unresolved', 'candidates': 0}]
    """
    cols = estimate_columns(data)
    lists = []
    for c in cols:
        a = np.asarray(data[c])
        if a.dtype.kind == "f":
            lists.append([float(x) if math.isfinite(x) else None for x in a.tolist()])
        else:
            lists.append(a.tolist())
    n = len(lists[0]) if lists else 0
    for c, col in zip(cols, lists):
        if len(col) != n:
            raise ValueError(f"column {c!r} has {len(col)} rows; expected {n}")
    return [dict(zip(cols, row)) for row in zip(*lists)]
