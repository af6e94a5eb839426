"""Score an estimate table against a truth table.

The estimate holds, for each cycle time ``t`` and robot ``id``, the robot's
horizontal position relative to the origin robot at the same ``t`` (NED metres)
and a ``status``: ``unique`` rows are *committed*, ``ambiguous`` rows hold the
best of several candidates, ``unresolved`` rows are not yet determined.  The
truth holds absolute NED positions at its own times.

:func:`evaluate` interpolates the truth (linearly, per robot) at every estimate
time, makes it relative to the origin robot at that time, and measures the
horizontal error of every row.  Figures are computed over the rows of the
robots *other than the origin*: the origin's own row is zero on both sides by
construction and would only dilute the error.

How to read the figures (20 robots, 3-50 m apart, ranges good to ~0.1 m):
an RMSE near the Cramer-Rao bound (ratio ~1-2) is as good as the data allow;
a wrong-commit rate above zero means the solver committed a mirror image, a
rotation or a ghost -- the worst failure, since it was *sure*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from shoal.io.tables import Table

__all__ = ["Evaluation", "RowErrors", "default_origin", "evaluate", "horizontal_errors", "row_errors", "truth_relative"]

#: Estimate north/east within this of zero (metres) count as "the origin row".
ORIGIN_ATOL_M = 1e-6
#: Estimate times may lie this far outside the truth's time span (seconds).
TIME_ATOL_S = 1e-6


@dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate` measured.

    Attributes
    ----------
    origin : int
        Id of the origin robot the configuration is relative to.
    wrong_threshold_m : float
        A committed row off by more than this (metres) is a wrong commit.
    n_rows : int
        Estimate rows scored (all robots but the origin).
    n_committed : int
        Of those, rows with status ``unique``.
    rmse_m : float
        Root mean square horizontal error of committed rows, metres
        (NaN when nothing was committed).
    p95_m : float
        95th percentile (linear interpolation) of that error, metres.
    max_error_m : float
        Largest horizontal error of a committed row, metres.
    wrong_commit_rate : float
        Fraction of committed rows off by more than ``wrong_threshold_m``.
    committed_fraction : float
        Fraction of robot-cycles (rows) committed.
    time_to_unique_s : float or None
        Seconds from the first estimate cycle to the first cycle in which every
        robot is committed; None if that never happens.
    cycles_to_unique : int or None
        Number of cycles up to and including that first fully committed cycle
        (1: committed at the first cycle; ``cycles_to_unique - 1`` is the
        number of motion steps it took).
    cycle_times_s : ndarray, shape (n_cycles,)
        Distinct estimate times, ascending.
    candidates_per_cycle : ndarray of int, shape (n_cycles,)
        Largest ``candidates`` count among each cycle's rows.
    crlb_m : float or None
        The RMS Cramer-Rao bound given to :func:`evaluate`, metres.
    rmse_to_crlb : float or None
        ``rmse_m / crlb_m`` (1 is the best any unbiased estimator can do).
    errors_m : ndarray, shape (n_rows,)
        Horizontal error of each scored row, metres, in estimate order.
    n_outside : int
        Rows left out because their time lies outside the truth
        (``outside="drop"``).
    """

    origin: int
    wrong_threshold_m: float
    n_rows: int
    n_committed: int
    rmse_m: float
    p95_m: float
    max_error_m: float
    wrong_commit_rate: float
    committed_fraction: float
    time_to_unique_s: float | None
    cycles_to_unique: int | None
    cycle_times_s: np.ndarray = field(repr=False)
    candidates_per_cycle: np.ndarray = field(repr=False)
    crlb_m: float | None = None
    rmse_to_crlb: float | None = None
    errors_m: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    n_outside: int = 0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN becomes None; arrays become lists)."""

        def clean(v):
            if isinstance(v, np.ndarray):
                return [clean(x) for x in v.tolist()]
            if isinstance(v, (float, np.floating)):
                return None if not math.isfinite(v) else float(v)
            if isinstance(v, np.integer):
                return int(v)
            return v

        out = {k: clean(getattr(self, k)) for k in (
            "origin", "wrong_threshold_m", "n_rows", "n_committed", "rmse_m", "p95_m",
            "max_error_m", "wrong_commit_rate", "committed_fraction", "time_to_unique_s",
            "cycles_to_unique", "crlb_m", "rmse_to_crlb", "n_outside")}
        out["cycle_times_s"] = clean(self.cycle_times_s)
        out["candidates_per_cycle"] = clean(self.candidates_per_cycle)
        return out


def default_origin(estimate: Table) -> int:
    """The origin robot of an estimate: the smallest id whose north/east are all ~0, else the smallest id."""
    ids = np.asarray(estimate["id"])
    n, e = np.asarray(estimate["north"], float), np.asarray(estimate["east"], float)
    placed = np.isfinite(n) & np.isfinite(e)  # rows without a position (NaN) say nothing
    zero = (np.abs(n) <= ORIGIN_ATOL_M) & (np.abs(e) <= ORIGIN_ATOL_M)
    uniq = np.unique(ids)
    all_zero = [int(i) for i in uniq if np.any(placed[ids == i]) and np.all(zero[(ids == i) & placed])]
    return all_zero[0] if all_zero else int(uniq[0])


def truth_relative(truth: Table, t_s: np.ndarray, ids: np.ndarray, origin: int) -> np.ndarray:
    """True horizontal positions relative to the origin robot, at given times.

    Parameters
    ----------
    truth : Table
        Columns ``t, id, north, east`` (absolute NED, metres).
    t_s : ndarray, shape (n,)
        Times, seconds.
    ids : ndarray of int, shape (n,)
        Robot of each query.
    origin : int
        Id of the origin robot.

    Returns
    -------
    ndarray, shape (n, 2)
        ``(north, east)`` of robot ``ids[k]`` minus that of ``origin``, both
        interpolated linearly at ``t_s[k]``, metres.

    Raises
    ------
    ValueError
        A robot is missing from the truth, or a time lies outside the span of
        that robot's truth.
    """
    t_s = np.asarray(t_s, float)
    ids = np.asarray(ids)
    tt = np.asarray(truth["t"], float)
    tid = np.asarray(truth["id"])
    tn = np.asarray(truth["north"], float)
    te = np.asarray(truth["east"], float)

    def interp(robot: int, times: np.ndarray) -> np.ndarray:
        sel = tid == robot
        if not np.any(sel):
            raise ValueError(f"robot {robot} has no rows in the truth table")
        order = np.argsort(tt[sel], kind="stable")
        ts = tt[sel][order]
        lo, hi = ts[0], ts[-1]
        bad = (times < lo - TIME_ATOL_S) | (times > hi + TIME_ATOL_S)
        if np.any(bad):
            raise ValueError(f"estimate time {times[bad][0]:g} s is outside the truth of robot {robot} "
                             f"({lo:g} to {hi:g} s); truth cannot be interpolated there")
        return np.column_stack([np.interp(times, ts, tn[sel][order]),
                                np.interp(times, ts, te[sel][order])])

    out = np.empty((len(t_s), 2))
    for robot in np.unique(ids):
        m = ids == robot
        out[m] = interp(int(robot), t_s[m])
    return out - interp(int(origin), t_s)


def horizontal_errors(estimate: Table, truth: Table, origin: int) -> np.ndarray:
    """Horizontal error (metres) of every estimate row against the truth.

    Returns an array of shape ``(len(estimate),)``: the distance between the
    row's ``(north, east)`` and the truth relative to ``origin`` at the row's
    ``t``.
    """
    est = np.column_stack([np.asarray(estimate["north"], float), np.asarray(estimate["east"], float)])
    ref = truth_relative(truth, estimate["t"], estimate["id"], origin)
    return np.hypot(*(est - ref).T)


def evaluate(estimate: Table, truth: Table, *, origin: int | None = None,
             wrong_threshold_m: float = 1.0, crlb_m: float | np.ndarray | None = None,
             outside: Literal["raise", "drop"] = "raise") -> Evaluation:
    """Score an estimate against the truth.

    Parameters
    ----------
    estimate : Table
        Estimate table (:func:`shoal.io.tables.read_estimate`): ``t, id, north,
        east, status, candidates``; north/east relative to the origin at ``t``.
    truth : Table
        Truth table (:func:`shoal.io.tables.read_truth`): ``t, id, north, east``,
        absolute NED metres.
    origin : int, optional
        Origin robot.  Default: the robot whose estimated north/east are all
        zero (the smallest such id), else the smallest id.
    wrong_threshold_m : float
        A committed row off by more than this many metres is a wrong commit.
    crlb_m : float or ndarray, shape (len(estimate),), optional
        Cramer-Rao bound for the same data (:mod:`shoal.eval.crlb`), metres:
        one RMS figure, or one bound per estimate row (then its RMS over the
        committed rows, ignoring rows the data cannot place, is used); when
        given, ``rmse_to_crlb`` is reported.
    outside : {"raise", "drop"}
        What to do with estimate rows whose time lies outside the truth's time
        span (for any robot they involve): raise ValueError, or leave them out
        and count them in ``n_outside``.

    Returns
    -------
    Evaluation

    Raises
    ------
    ValueError
        Empty estimate, bad threshold, origin or robot missing from the truth,
        estimate time outside the truth.

    Examples
    --------
    >>> import numpy as np
    >>> from shoal.io.tables import Table
    >>> truth = Table({"t": np.array([0., 0, 10, 10]), "id": np.array([1, 2, 1, 2]),
    ...                "north": np.array([5., 8, 5, 8]), "east": np.array([0., 4, 0, 4]),
    ...                "down": np.zeros(4)})
    >>> est = Table({"t": np.array([5., 5]), "id": np.array([1, 2]),
    ...              "north": np.array([0., 3]), "east": np.array([0., 4.5]),
    ...              "down": np.zeros(2), "status": np.array(["unique"] * 2, dtype=object),
    ...              "candidates": np.array([1, 1])})
    >>> ev = evaluate(est, truth)
    >>> ev.origin, round(ev.rmse_m, 3), ev.cycles_to_unique
    (1, 0.5, 1)
    """
    if not (isinstance(wrong_threshold_m, (int, float)) and wrong_threshold_m > 0
            and math.isfinite(wrong_threshold_m)):
        raise ValueError(f"wrong_threshold_m must be a positive number of metres; got {wrong_threshold_m!r}")
    if len(estimate) == 0:
        raise ValueError("the estimate table has no rows")
    if crlb_m is not None and np.ndim(crlb_m) == 0 and not (crlb_m > 0 and math.isfinite(crlb_m)):
        raise ValueError(f"crlb_m must be a positive number of metres; got {crlb_m!r}")
    if crlb_m is not None and np.ndim(crlb_m) > 0 and np.shape(crlb_m) != (len(estimate),):
        raise ValueError(f"crlb_m per row must have shape ({len(estimate)},); got {np.shape(crlb_m)}")
    if outside not in ("raise", "drop"):
        raise ValueError(f"outside must be 'raise' or 'drop'; got {outside!r}")
    if origin is None:
        origin = default_origin(estimate)
    origin = int(origin)
    if origin not in set(np.unique(np.asarray(truth["id"])).tolist()):
        raise ValueError(f"origin robot {origin} has no rows in the truth table")
    n_outside = 0
    if outside == "drop":
        inside = _inside_truth(estimate, truth, origin)
        n_outside = int((~inside).sum())
        if n_outside:
            estimate = Table({k: np.asarray(v)[inside] for k, v in estimate.columns.items()})
            if crlb_m is not None and np.ndim(crlb_m) > 0:
                crlb_m = np.asarray(crlb_m)[inside]
        if len(estimate) == 0:
            raise ValueError("no estimate row lies within the truth's time span")
    ids_all = np.asarray(estimate["id"])

    keep = ids_all != origin
    t = np.asarray(estimate["t"], float)
    status = np.asarray(estimate["status"])
    cands = np.asarray(estimate["candidates"], np.int64)
    sub = Table({k: np.asarray(estimate[k])[keep] for k in ("t", "id", "north", "east")})
    err = horizontal_errors(sub, truth, origin) if keep.any() else np.zeros(0)

    # a "unique" row without a position (NaN) commits nothing
    committed = (status[keep] == "unique") & np.isfinite(err)
    ec = err[committed]
    n_rows, n_comm = int(keep.sum()), int(committed.sum())
    if n_comm:
        rmse = float(np.sqrt(np.mean(ec ** 2)))
        p95 = float(np.percentile(ec, 95))
        emax = float(ec.max())
        wrong = float(np.mean(ec > wrong_threshold_m))
    else:
        rmse = p95 = emax = wrong = math.nan

    if crlb_m is not None and np.ndim(crlb_m) > 0:
        cb = np.asarray(crlb_m, float)[keep][committed]
        cb = cb[np.isfinite(cb)]
        crlb_m = float(np.sqrt(np.mean(cb ** 2))) if cb.size else None

    cycles = np.unique(t)
    cand_cycle = np.array([int(cands[t == c].max()) for c in cycles], dtype=np.int64)
    t_keep = t[keep]
    first = None
    for k, c in enumerate(cycles):
        rows = t_keep == c
        if rows.any() and np.all(committed[rows]):
            first = k
            break
    return Evaluation(
        origin=origin,
        wrong_threshold_m=float(wrong_threshold_m),
        n_rows=n_rows,
        n_committed=n_comm,
        rmse_m=rmse,
        p95_m=p95,
        max_error_m=emax,
        wrong_commit_rate=wrong,
        committed_fraction=(n_comm / n_rows) if n_rows else math.nan,
        time_to_unique_s=None if first is None else float(cycles[first] - cycles[0]),
        cycles_to_unique=None if first is None else first + 1,
        cycle_times_s=cycles,
        candidates_per_cycle=cand_cycle,
        crlb_m=None if crlb_m is None else float(crlb_m),
        rmse_to_crlb=None if (crlb_m is None or not n_comm or crlb_m <= 0) else rmse / float(crlb_m),
        errors_m=err,
        n_outside=n_outside,
    )


def _inside_truth(estimate: Table, truth: Table, origin: int) -> np.ndarray:
    """Rows whose time lies within the truth span of both their robot and the origin."""
    tt, tid = np.asarray(truth["t"], float), np.asarray(truth["id"])
    span = {int(i): (tt[tid == i].min(), tt[tid == i].max()) for i in np.unique(tid)}
    t = np.asarray(estimate["t"], float)
    ids = np.asarray(estimate["id"])
    lo_o, hi_o = span[origin]
    ok = (t >= lo_o - TIME_ATOL_S) & (t <= hi_o + TIME_ATOL_S)
    for i in np.unique(ids):
        if int(i) not in span:
            continue  # reported as a missing robot by the interpolation
        lo, hi = span[int(i)]
        m = ids == i
        ok[m] &= (t[m] >= lo - TIME_ATOL_S) & (t[m] <= hi + TIME_ATOL_S)
    return ok


@dataclass(frozen=True)
class RowErrors:
    """The committed rows of estimates against a simulation's truth, one entry per (cycle, robot).

    Rows: the robots other than the origin with a finite position, in the
    cycles whose status is among those asked for (``unique``: committed).

    Attributes
    ----------
    cycle : ndarray of int, shape (m,)
        The row's cycle.
    robot : ndarray of int, shape (m,)
        The row's robot, an index into the estimates' ids.
    t_s : ndarray, shape (m,)
        The cycle's time (s).
    error_m : ndarray, shape (m, 2)
        Estimate minus truth (north, east; metres), both relative to the origin at ``t_s``.
    covariance_m2 : ndarray, shape (m, 2, 2)
        The estimate's own covariance of the row (m^2; NaN where it gave none).
    """

    cycle: np.ndarray
    robot: np.ndarray
    t_s: np.ndarray
    error_m: np.ndarray
    covariance_m2: np.ndarray

    def __len__(self) -> int:
        return len(self.cycle)

    @property
    def variance_m2(self) -> np.ndarray:
        """(m, 2) the estimate's own per-axis variance (north, east)."""
        return np.stack([self.covariance_m2[:, 0, 0], self.covariance_m2[:, 1, 1]], axis=1)

    @property
    def rmse_m(self) -> float:
        """RMS horizontal error over the rows (m; NaN without rows)."""
        return float(np.sqrt(np.mean(np.sum(self.error_m ** 2, axis=1)))) if len(self) else float("nan")

    def per_cycle_rmse_m(self) -> dict[int, float]:
        """RMS horizontal error of each cycle's rows (m)."""
        d2 = np.sum(self.error_m ** 2, axis=1)
        return {int(k): float(np.sqrt(np.mean(d2[self.cycle == k]))) for k in np.unique(self.cycle)}

    @property
    def nees_per_axis(self) -> float:
        """Mean over rows and axes of ``e^2 / sigma^2`` with the row's own sigma: 1 when calibrated (NaN without rows)."""
        return float(np.mean(self.error_m ** 2 / self.variance_m2)) if len(self) else float("nan")

    def fraction_beyond(self, sigmas: float = 3.5) -> float:
        """Fraction of the rows with an axis more than ``sigmas`` of its own sigma off (0.05 % at 3.5 when calibrated)."""
        if not len(self):
            return float("nan")
        return float(np.mean(np.any(np.abs(self.error_m) > sigmas * np.sqrt(self.variance_m2), axis=1)))

    def subset(self, mask) -> "RowErrors":
        """The rows ``mask`` selects (bool or index array)."""
        return RowErrors(self.cycle[mask], self.robot[mask], self.t_s[mask], self.error_m[mask],
                         self.covariance_m2[mask])

    @staticmethod
    def concatenate(parts) -> "RowErrors":
        """The rows of several :class:`RowErrors` (e.g. one per seed) as one."""
        parts = list(parts)
        return RowErrors(*(np.concatenate([getattr(p, f) for p in parts])
                           for f in ("cycle", "robot", "t_s", "error_m", "covariance_m2")))


def row_errors(estimates, sim, *, ids=None, origin: int | None = None,
               statuses: tuple[str, ...] = ("unique",)) -> RowErrors:
    """Each committed row of ``estimates`` against the truth of the simulation ``sim``.

    Parameters
    ----------
    estimates : Solution or iterable of CycleEstimate
        A :class:`~shoal.solve.Solution` (its ids and origin are used), or
        estimates as a :class:`~shoal.Tracker` returns them (then give ``ids``
        and ``origin``: the rows' robot ids and the origin's id).
    sim : SimResult
        The simulation the log came from (``sim.positions_at``: true NED positions).
    statuses : tuple of str
        Cycle statuses whose rows count (default: committed only).

    Returns
    -------
    RowErrors

    Examples
    --------
    >>> import shoal
    >>> res = shoal.simulate(shoal.default_scenario().with_updates(swarm={"n_robots": 8}, duration_s=40.0), rng=4)
    >>> err = row_errors(shoal.solve(res.heartbeats, method="speed", estimate="window"), res)
    >>> len(err) > 0, err.error_m.shape[1], bool(err.rmse_m < 1.0)   # committed rows, north/east, metres
    (True, 2, True)
    """
    cycles = getattr(estimates, "cycles", None)
    if cycles is not None:
        ids, origin = estimates.ids, estimates.origin
    elif ids is None or origin is None:
        raise TypeError("row_errors: give ids= and origin= with estimates that are not a Solution")
    else:
        cycles = estimates
    ids = np.asarray(ids, np.int64)
    oi = int(np.searchsorted(ids, int(origin)))
    cyc, rob, ts, err, cov = [], [], [], [], []
    for c in cycles:
        if c.status not in statuses:
            continue
        tr = sim.positions_at(np.full(len(ids), c.t), ids)[:, :2]
        tr = tr - tr[oi]
        ok = np.all(np.isfinite(c.positions), axis=1)
        ok[oi] = False
        idx = np.flatnonzero(ok)
        cyc.append(np.full(idx.size, int(c.cycle)))
        rob.append(idx)
        ts.append(np.full(idx.size, float(c.t)))
        err.append(c.positions[idx] - tr[idx])
        cv = getattr(c, "covariance", None)
        cov.append(np.asarray(cv, float)[idx] if cv is not None else np.full((idx.size, 2, 2), np.nan))
    if not cyc:
        return RowErrors(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 2)),
                         np.zeros((0, 2, 2)))
    return RowErrors(np.concatenate(cyc), np.concatenate(rob), np.concatenate(ts), np.concatenate(err),
                     np.concatenate(cov))
