"""The per-cycle arrays the figures and the page are drawn from.

Built either from a :class:`~shoal.solve.Solution` or from the files
``shoal solve`` writes (``estimate.csv`` + ``candidates.jsonl``), so both
routes give the same figures.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass

import numpy as np

from shoal.io._text import read_utf8

__all__ = ["RunData", "from_files", "from_solution", "read_candidates", "read_estimate_table", "truth_relative_at"]

#: A candidates.jsonl record matches an estimate cycle when their times agree this well (s).
TIME_MATCH_S = 1e-3


@dataclass(frozen=True)
class RunData:
    """Everything the report draws, cycle by cycle.

    Attributes
    ----------
    ids : ndarray of int, shape (n_robots,)
    origin : int
        Origin robot id; ``origin_index`` is its column.
    times_s : ndarray, shape (n_cycles,)
    status : ndarray of str, shape (n_cycles,)
        Cycle status: ``unique``, ``ambiguous`` or ``unresolved``.
    n_candidates : ndarray of int, shape (n_cycles,)
    messages : tuple of str
    positions : ndarray, shape (n_cycles, n_robots, 2)
        Reported (north, east) relative to the origin, metres (NaN unplaced).
    robot_status : ndarray of str, shape (n_cycles, n_robots)
    candidates : tuple of ndarray, shape (n_cand_k, n_robots, 2)
        Every stored candidate configuration of each cycle (NaN unplaced).
    truth_rel : ndarray, shape (n_cycles, n_robots, 2)
        True (north, east) relative to the origin at each cycle time, metres
        (NaN outside the truth's time span).
    method : str
    """

    ids: np.ndarray
    origin: int
    times_s: np.ndarray
    status: np.ndarray
    n_candidates: np.ndarray
    messages: tuple[str, ...]
    positions: np.ndarray
    robot_status: np.ndarray
    candidates: tuple[np.ndarray, ...]
    truth_rel: np.ndarray
    method: str = ""

    @property
    def origin_index(self) -> int:
        return int(np.flatnonzero(self.ids == self.origin)[0])

    @property
    def first_unique(self) -> int | None:
        k = np.flatnonzero(self.status == "unique")
        return int(k[0]) if k.size else None


def truth_relative_at(truth, times_s: np.ndarray, ids: np.ndarray, origin: int) -> np.ndarray:
    """True (north, east) of every robot relative to ``origin`` at each time.

    Returns shape ``(n_times, n_robots, 2)``, metres; linear interpolation per
    robot, NaN outside that robot's truth (or a robot missing from it).
    """
    tt = np.asarray(truth["t"], float)
    tid = np.asarray(truth["id"])
    tn, te = np.asarray(truth["north"], float), np.asarray(truth["east"], float)
    times_s = np.asarray(times_s, float)
    out = np.full((len(times_s), len(ids), 2), np.nan)
    for j, rid in enumerate(ids):
        sel = tid == rid
        if not sel.any():
            continue
        order = np.argsort(tt[sel], kind="stable")
        ts = tt[sel][order]
        lo, hi = ts[0] - 1e-6, ts[-1] + 1e-6
        inside = (times_s >= lo) & (times_s <= hi)
        out[inside, j, 0] = np.interp(times_s[inside], ts, tn[sel][order])
        out[inside, j, 1] = np.interp(times_s[inside], ts, te[sel][order])
    oi = int(np.flatnonzero(np.asarray(ids) == origin)[0])
    return out - out[:, oi:oi + 1, :]


def from_solution(sol, truth) -> RunData:
    """RunData from a :class:`~shoal.solve.Solution` and the truth table."""
    ids = np.asarray(sol.ids)
    n = len(ids)
    times = np.asarray(sol.times, float)
    cands = tuple(np.asarray(c.candidates, float).reshape(-1, n, 2) for c in sol.cycles)
    return RunData(
        ids=ids, origin=int(sol.origin), times_s=times,
        status=np.array([c.status for c in sol.cycles], dtype=str).reshape(-1),
        n_candidates=np.asarray(sol.n_candidates, int).reshape(-1),
        messages=tuple(c.message for c in sol.cycles),
        positions=sol.configurations.reshape(len(times), n, 2).astype(float),
        robot_status=np.array([np.asarray(c.robot_status, dtype=str) for c in sol.cycles], dtype=str
                              ).reshape(len(times), n),
        candidates=cands,
        truth_rel=truth_relative_at(truth, times, ids, int(sol.origin)),
        method=str(sol.method),
    )


def read_candidates(path: str | os.PathLike) -> list[dict]:
    """The records of a ``candidates.jsonl`` file (``shoal solve --candidates``)."""
    from shoal.errors import LogFormatError

    fname = os.fspath(path)
    out = []
    for i, line in enumerate(read_utf8(fname).split("\n"), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise LogFormatError(f"not JSON: {exc.msg}", file=fname, line=i) from None
        for key in ("t", "status", "n_candidates", "ids", "candidates"):
            if key not in rec:
                raise LogFormatError(f"missing key {key!r}; a candidates record has t, status, "
                                     "n_candidates, ids, candidates", file=fname, line=i)
        rec["_line"] = i
        out.append(rec)
    return out


def read_estimate_table(path: str | os.PathLike):
    """:func:`shoal.io.tables.read_estimate`, also accepting empty ``north, east`` (a robot not placed).

    ``Solution.to_estimate_table`` gives NaN for unplaced robots and
    ``write_estimate`` writes them as empty fields; where the table reader
    refuses those, they are read here as NaN (every other check stays).
    """
    import csv
    import tempfile

    from shoal.errors import LogFormatError
    from shoal.io.tables import read_estimate

    try:
        return read_estimate(path)
    except LogFormatError as exc:
        if exc.field not in ("north", "east") or "''" not in exc.message:
            raise
    # Re-read with the unplaced rows' positions replaced by a sentinel, then put NaN back.
    fname = os.fspath(path)
    with io.StringIO(read_utf8(fname), newline="") as fh:
        rows = list(csv.reader(fh))
    header = [h.strip() for h in rows[0]]
    cols = [header.index(c) for c in ("north", "east") if c in header]
    blank = []
    for i, row in enumerate(rows[1:]):
        hit = any(j < len(row) and not row[j].strip() for j in cols)
        blank.append(hit)
        if hit:
            for j in cols:
                if j < len(row) and not row[j].strip():
                    row[j] = "0"
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = os.path.join(tmp, os.path.basename(fname))
        with open(tmp_path, "w", newline="", encoding="utf-8") as fh:
            csv.writer(fh, lineterminator="\n").writerows(rows)
        table = read_estimate(tmp_path)
    # rows the reader skipped (blank lines) are not in ``blank``'s order: map by non-empty rows
    keep = [not (not r or all(not x.strip() for x in r)) for r in rows[1:]]
    mask = np.array([b for b, k in zip(blank, keep) if k], bool)
    from shoal.io.tables import Table

    cols_out = dict(table.columns)
    for c in ("north", "east"):
        v = np.array(cols_out[c], float)
        v[mask] = np.nan
        cols_out[c] = v
    return Table(cols_out)


def from_files(estimate, candidate_records: list[dict], truth, *, origin: int | None = None,
               source: str = "candidates.jsonl") -> RunData:
    """RunData from an estimate table and the candidates records of the same solve."""
    from shoal.errors import LogFormatError
    from shoal.eval.metrics import default_origin

    et = np.asarray(estimate["t"], float)
    eid = np.asarray(estimate["id"]).astype(int)
    times = np.unique(et)
    ids = np.unique(eid)
    o = default_origin(estimate) if origin is None else int(origin)
    n, k = len(ids), len(times)
    ti = np.searchsorted(times, et)
    ri = np.searchsorted(ids, eid)
    pos = np.full((k, n, 2), np.nan)
    pos[ti, ri, 0] = np.asarray(estimate["north"], float)
    pos[ti, ri, 1] = np.asarray(estimate["east"], float)
    rst = np.full((k, n), "unresolved", dtype=object)
    rst[ti, ri] = np.asarray(estimate["status"]).astype(str)
    est_nc = np.ones(k, int)
    np.maximum.at(est_nc, ti, np.asarray(estimate["candidates"]).astype(int))
    status = np.full(k, "unresolved", dtype=object)
    n_cand = est_nc.copy()
    messages = [""] * k
    cands: list[np.ndarray] = [np.zeros((0, n, 2)) for _ in range(k)]
    for rec in candidate_records:
        j = int(np.argmin(np.abs(times - float(rec["t"])))) if k else -1
        if j < 0 or abs(times[j] - float(rec["t"])) > TIME_MATCH_S:
            raise LogFormatError(f"t = {rec['t']} s matches no cycle of the estimate table",
                                 file=source, line=rec.get("_line"))
        col = np.searchsorted(ids, np.asarray(rec["ids"], int))
        col = np.clip(col, 0, n - 1)
        arr = np.full((len(rec["candidates"]), n, 2), np.nan)
        for c, cand in enumerate(rec["candidates"]):
            for r, p in zip(col, cand):
                if p is not None:
                    arr[c, r] = p
        cands[j] = arr
        status[j] = str(rec["status"])
        n_cand[j] = int(rec["n_candidates"])
        messages[j] = str(rec.get("message", ""))
    # cycles without a record: status from the robots' rows
    have = np.zeros(k, bool)
    for rec in candidate_records:
        have[int(np.argmin(np.abs(times - float(rec["t"]))))] = True
    for j in np.flatnonzero(~have):
        s = set(rst[j])
        status[j] = "unique" if s <= {"unique"} else ("ambiguous" if "ambiguous" in s else "unresolved")
    return RunData(ids=ids, origin=o, times_s=times, status=status.astype(str), n_candidates=n_cand,
                   messages=tuple(messages), positions=pos, robot_status=rst.astype(str),
                   candidates=tuple(cands), truth_rel=truth_relative_at(truth, times, ids, o))
