"""From a heartbeat log to measurement arrays: cycles, ranges at their times, tracks.

Heartbeats arrive one robot at a time: in a TDMA log every robot broadcasts
once per cycle, in its slot; a real log may keep no cycle at all (robots at
their own rates, several ranges to one neighbour in one heartbeat, pairs
ranged now and then).  Each heartbeat carries the ranges the sender measured
since its previous one, each stamped with when the neighbour's ping arrived.
The "cycle" here is the output grid: estimates at regular times, every
``period_s``, whatever the schedule.
Everyone moves during a cycle, so a solver must use each range at its own
time: the receiver at ``t_rx`` and the sender at its emission time
``t_tx = t_rx - r / c``.

* :func:`infer_cycle_period` -- the cycle period from the log, robust to lost
  heartbeats;
* :func:`build_epochs` -- group heartbeats into cycles and collect every range
  and every robot's depth / heading / speed samples into arrays
  (:class:`Epochs`);
* :meth:`Epochs.dead_reckon` -- each robot's displacement from speed along
  heading (heading interpolated on the circle), the known motion of Method 1.

Robots are referred to by *index* into :attr:`Epochs.ids` everywhere in the
arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from shoal.model import Heartbeat

__all__ = ["Epochs", "RangeArrays", "build_epochs", "extrapolation_covariance_m2", "infer_cycle_period"]


def infer_cycle_period(heartbeats: Sequence[Heartbeat]) -> float:
    """The heartbeat cycle period (s), from the gaps between each robot's heartbeats.

    Every robot broadcasts once per cycle, so most gaps between a robot's
    consecutive heartbeats equal the period; a lost heartbeat makes a gap of
    two (or more) periods.  The estimate is the median gap, refined by
    dividing every gap by its nearest integer multiple of it.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat

    Returns
    -------
    float
        Seconds.

    Raises
    ------
    ValueError
        If no robot has two heartbeats at different times.

    Examples
    --------
    >>> from shoal.model import Heartbeat
    >>> hbs = [Heartbeat(id=i, t=4.0 * k + 0.2 * i) for k in range(6) for i in range(3)
    ...        if (k, i) != (2, 1)]
    >>> round(infer_cycle_period(hbs), 9)
    4.0
    """
    by: dict[int, list[float]] = {}
    for hb in heartbeats:
        by.setdefault(hb.id, []).append(hb.t)
    gaps = []
    for ts in by.values():
        d = np.diff(np.sort(np.asarray(ts, dtype=float)))
        gaps.append(d[d > 1e-9])
    g = np.concatenate(gaps) if gaps else np.zeros(0)
    if g.size == 0:
        raise ValueError("cannot infer the cycle period: no robot has two heartbeats at different times")
    p0 = float(np.median(g))
    k = np.maximum(np.round(g / p0), 1.0)
    keep = np.abs(g / k - p0) < 0.25 * p0
    return float(np.median(g[keep] / k[keep])) if keep.any() else p0


@dataclass(frozen=True)
class RangeArrays:
    """Every range of a log, one row each (arrays of equal length ``n``).

    Attributes
    ----------
    rx, tx : ndarray of int, shape (n,)
        Robot index of the receiver (the heartbeat's sender, who measured the
        range) and of the transmitter (the neighbour whose ping was heard).
    t_rx, t_tx : ndarray, shape (n,)
        Arrival time of the ping, and its emission time ``t_rx - r / c`` (s).
    r : ndarray, shape (n,)
        Slant range, metres.
    cycle : ndarray of int, shape (n,)
        Cycle of the reception time.
    heartbeat : ndarray of int, shape (n,)
        Index of the heartbeat (in the input order) that carried the range.
    carrier : ndarray of int, shape (n,), optional
        Index of that heartbeat in :class:`Epochs`' arrays (emission order);
        non-decreasing, so what a cut keeps is a prefix.  Defaults to
        ``heartbeat``.
    uid : ndarray of int, shape (n,), optional
        The range's number in the whole log, kept by every view and subset
        (a causal cut, a tracker's tail, a cluster's robots), so that a range
        is recognised across them.  Defaults to ``0..n-1``.
    """

    rx: np.ndarray
    tx: np.ndarray
    t_rx: np.ndarray
    t_tx: np.ndarray
    r: np.ndarray
    cycle: np.ndarray
    heartbeat: np.ndarray
    carrier: np.ndarray | None = None
    uid: np.ndarray | None = None

    def __post_init__(self):
        if self.carrier is None:
            object.__setattr__(self, "carrier", self.heartbeat)
        if self.uid is None:
            object.__setattr__(self, "uid", np.arange(len(self.r), dtype=np.int64))

    def __len__(self) -> int:
        return len(self.r)

    def select(self, mask: np.ndarray) -> "RangeArrays":
        """The rows where ``mask`` is true (or at the given indices)."""
        return RangeArrays(*(getattr(self, f)[mask] for f in _RANGE_FIELDS))


_RANGE_FIELDS = ("rx", "tx", "t_rx", "t_tx", "r", "cycle", "heartbeat", "carrier", "uid")


@dataclass(frozen=True)
class Epochs:
    """A heartbeat log cut into cycles, as arrays.

    Attributes
    ----------
    ids : ndarray of int, shape (n_robots,)
        Robot ids, sorted; arrays below use indices into it.
    period_s : float
        Cycle period, seconds.
    boundaries : ndarray, shape (n_cycles + 1,)
        Cycle ``k`` spans ``[boundaries[k], boundaries[k + 1])`` (s).
    hb_robot, hb_t, hb_cycle : ndarray, shape (n_heartbeats,)
        Each heartbeat's robot index, emission time and cycle.
    depth_m, heading_deg, speed_mps : ndarray, shape (n_heartbeats,)
        Each heartbeat's sensors (NaN where absent).
    ranges : RangeArrays
        Every range.
    sound_speed_mps : float
        Sound speed used for ``t_tx``.
    """

    ids: np.ndarray
    period_s: float
    boundaries: np.ndarray
    hb_robot: np.ndarray
    hb_t: np.ndarray
    hb_cycle: np.ndarray
    depth_m: np.ndarray
    heading_deg: np.ndarray
    speed_mps: np.ndarray
    ranges: RangeArrays
    sound_speed_mps: float = 1500.0
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n_robots(self) -> int:
        return len(self.ids)

    @property
    def n_cycles(self) -> int:
        return len(self.boundaries) - 1

    def index_of(self, robot_id: int) -> int:
        """Index of robot ``robot_id`` in :attr:`ids` (ValueError if absent)."""
        k = int(np.searchsorted(self.ids, robot_id))
        if k >= len(self.ids) or self.ids[k] != robot_id:
            raise ValueError(f"robot {robot_id} is not in the log (robots: {_fmt_ids(self.ids)})")
        return k

    def has_speed(self) -> np.ndarray:
        """Per robot: whether it reported both speed and heading at least once."""
        out = np.zeros(self.n_robots, bool)
        ok = np.isfinite(self.speed_mps) & np.isfinite(self.heading_deg)
        out[np.unique(self.hb_robot[ok])] = True
        return out

    @property
    def start_s(self) -> float:
        """Time of the first cycle boundary (s): with :attr:`period_s`, the cycle grid."""
        return float(self.boundaries[0])

    def until(self, t_s: float) -> "Epochs":
        """What was known just before time ``t_s``: the heartbeats emitted before it.

        The heartbeats emitted before ``t_s`` (s) and the ranges they carried,
        on the same cycle grid and with the same robot ids: a causal view, equal
        to :func:`build_epochs` of the log cut before ``t_s`` with this
        ``period_s`` and ``start_s`` (ids aside: a robot not heard yet is still
        listed, with no data).  Heartbeats are stored in emission order, so the
        view is a prefix of every array, and a range's index (``gid``) is the
        same in the view as in the whole log.

        Parameters
        ----------
        t_s : float
            Cut time (s); typically a cycle boundary, ``boundaries[k + 1]`` for
            what the origin knows at the end of cycle ``k``.

        Returns
        -------
        Epochs
            With at least one cycle; no heartbeat at all when ``t_s`` precedes the log.
        """
        n_hb = int(np.searchsorted(self.hb_t, t_s, side="left"))
        if n_hb == len(self.hb_t):
            return self
        R = self.ranges
        n_r = int(np.searchsorted(R.carrier, n_hb, side="left"))
        last = self.hb_t[n_hb - 1] if n_hb else self.boundaries[0]
        n_cycles = max(int(np.floor((last - self.boundaries[0]) / self.period_s)) + 1,
                       int(np.ceil((t_s - self.boundaries[0]) / self.period_s - 1e-9)))
        n_cycles = max(1, min(self.n_cycles, n_cycles))
        hb = slice(0, n_hb)
        rs = RangeArrays(*(getattr(R, f)[:n_r] for f in _RANGE_FIELDS))
        return Epochs(self.ids, self.period_s, self.boundaries[:n_cycles + 1], self.hb_robot[hb], self.hb_t[hb],
                      np.minimum(self.hb_cycle[hb], n_cycles - 1), self.depth_m[hb], self.heading_deg[hb],
                      self.speed_mps[hb], replace(rs, cycle=np.minimum(rs.cycle, n_cycles - 1)),
                      self.sound_speed_mps)

    def depth(self, robot: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Depth (m) of robots ``robot`` at times ``t``, linear between its samples.

        Held constant beyond the first/last sample; 0 for a robot with no depth.
        """
        robot = np.asarray(robot, int)
        t = np.asarray(t, float)
        rb, tb = np.broadcast_arrays(robot, t)
        tf = tb.ravel()
        out = np.zeros(tf.size)
        for i, idx in _by_robot(rb.ravel()):
            ts, ds = self._series(i, "depth")
            if ts.size:
                out[idx] = np.interp(tf[idx], ts, ds)
        return out.reshape(rb.shape)

    def _series(self, i: int, what: str):
        key = (i, what)
        if key not in self._cache:
            sel = self.hb_robot == i
            t = self.hb_t[sel]
            if what == "depth":
                v = self.depth_m[sel]
                ok = np.isfinite(v)
                self._cache[key] = (t[ok], v[ok])
            else:
                s, h = self.speed_mps[sel], self.heading_deg[sel]
                ok = np.isfinite(s) & np.isfinite(h)
                self._cache[key] = (t[ok], s[ok], np.unwrap(np.deg2rad(h[ok])))
        return self._cache[key]

    def _dr_grid(self, i: int, step_s: float):
        key = (i, "dr", step_s)
        if key not in self._cache:
            ts, s, h = self._series(i, "motion")
            if ts.size == 0:
                self._cache[key] = None
                return None
            # a lattice of step_s anchored at the first boundary, from a period before the robot's
            # first sample (earlier times: the held velocity, in dead_reckon): the same grid points
            # and zero for the robot in any log holding its samples (a cluster's, a tracker's tail)
            b0 = float(self.boundaries[0])
            lo = b0 + step_s * np.floor((float(ts[0]) - self.period_s - b0) / step_s)
            hi = max(self.boundaries[-1], self.hb_t.max()) + self.period_s
            n = int(np.ceil((hi - lo) / step_s)) + 1
            grid = lo + step_s * np.arange(n)
            sp = np.interp(grid, ts, s)
            hd = np.interp(grid, ts, h)
            if ts.size >= 2 and ts[-1] - ts[-2] >= 0.5 * self.period_s:
                # beyond its last heartbeat the robot keeps turning at the rate between its last two
                # (constant turn rate, for one period at most, then the heading holds): a live
                # solver's last node lies up to a period past the samples, where a held heading is
                # 1.3 times as far off (sparse60, per axis 0.26 m against 0.20 m; docs/benchmarks/swarm.md)
                rate = (h[-1] - h[-2]) / (ts[-1] - ts[-2])
                hd = hd + rate * np.clip(grid - ts[-1], 0.0, self.period_s)
            v = sp[:, None] * np.column_stack([np.cos(hd), np.sin(hd)])
            cum = np.zeros((n, 2))
            cum[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * step_s, axis=0)
            self._cache[key] = (grid, cum, v[0])
        return self._cache[key]

    def dead_reckon(self, robot: np.ndarray, t: np.ndarray, *, step_s: float = 0.1) -> np.ndarray:
        """Dead-reckoned position of robots at times, from speed along heading.

        The velocity is ``speed * (cos psi, sin psi)`` in (north, east), speed
        interpolated linearly and heading on the circle between the robot's
        heartbeats (both held before its first; beyond its last the speed
        holds and the heading turns on at the rate between its last two
        heartbeats, at most ``period_s`` long, then holds), integrated with the
        trapezoid rule on a ``step_s`` grid.  Only differences are
        meaningful: the zero is arbitrary (but fixed per robot).

        Parameters
        ----------
        robot : ndarray of int
            Robot indices.
        t : ndarray
            Times (s), broadcast against ``robot``.

        Returns
        -------
        ndarray, shape (..., 2)
            (north, east), metres; NaN for a robot without speed/heading.
        """
        robot = np.asarray(robot, int)
        t = np.asarray(t, float)
        rb, tb = np.broadcast_arrays(robot, t)
        tf = tb.ravel()
        out = np.full((tf.size, 2), np.nan)
        for i, idx in _by_robot(rb.ravel()):
            g = self._dr_grid(i, step_s)
            if g is None:
                continue
            grid, cum, v0 = g
            tt = tf[idx]
            out[idx, 0] = np.interp(tt, grid, cum[:, 0])
            out[idx, 1] = np.interp(tt, grid, cum[:, 1])
            early = tt < grid[0]
            if early.any():   # before the grid: the velocity held from the first sample, backwards
                out[idx[early]] = cum[0] + v0 * (tt[early] - grid[0])[:, None]
        return out.reshape(rb.shape + (2,))


def extrapolation_covariance_m2(gap_s, *, sigma_m: float, horizon_s: float, exponent: float,
                                correlation: float = 0.0, origin: int | None = None) -> np.ndarray:
    """Covariance (m^2, per axis) of the motion a dead reckoning misses ``gap_s`` past each robot's last sample.

    The model of the live estimate's extrapolation (:meth:`Epochs.dead_reckon`
    past a robot's last heartbeat): per axis zero-mean with std
    ``sigma_m * (gap / horizon_s) ** exponent`` (0 for ``gap <= 0``), correlated
    ``correlation`` between two robots (a swarm turning together), independent
    of every measurement.  With ``origin``, the covariance of ``e_i - e_origin``
    (a configuration's), zero in the origin's row and column.  The solver
    inflates its live covariance by it (``SensorNoise.extrapolation_sigma_m``)
    and the filtering Cramér-Rao bound adds it (``shoal.eval.crlb``).

    Parameters
    ----------
    gap_s : ndarray, shape (..., n_robots)
        Each robot's time since its last sample, s.
    sigma_m, horizon_s, exponent, correlation : float
        The model: std (m) at a gap of ``horizon_s`` (s), its growth exponent, the correlation.
    origin : int, optional

    Returns
    -------
    ndarray, shape (..., n_robots, n_robots)

    Examples
    --------
    >>> E = extrapolation_covariance_m2([0.0, 4.0, 2.0], sigma_m=0.2, horizon_s=4.0, exponent=1.0, origin=0)
    >>> E.diagonal().round(4).tolist()
    [0.0, 0.04, 0.01]
    """
    g = np.clip(np.asarray(gap_s, float), 0.0, None)
    sd = float(sigma_m) * (g / float(horizon_s)) ** float(exponent)
    E = float(correlation) * sd[..., :, None] * sd[..., None, :]
    idx = np.arange(sd.shape[-1])
    E[..., idx, idx] = sd ** 2
    if origin is not None:
        eo = E[..., :, origin]
        E = E - eo[..., :, None] - eo[..., None, :] + E[..., origin, origin][..., None, None]
        E[..., origin, :] = 0.0
        E[..., :, origin] = 0.0
    return E


def _by_robot(rb: np.ndarray):
    """``(robot, positions)`` for each distinct robot index in the flat array ``rb``.

    One stable sort instead of a full-array mask per robot (same elements, same
    order within a robot, so the per-robot interpolations are bit-identical).
    """
    if rb.size == 0:
        return []
    o = np.argsort(rb, kind="stable")
    rs = rb[o]
    cut = np.flatnonzero(rs[1:] != rs[:-1]) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [rs.size]])
    return [(int(rs[a]), o[a:b]) for a, b in zip(starts, ends)]


def _fmt_ids(ids) -> str:
    ids = list(map(int, ids))
    return ", ".join(map(str, ids[:12])) + (" ..." if len(ids) > 12 else "")


def build_epochs(heartbeats: Sequence[Heartbeat], *, period_s: float | None = None,
                 sound_speed_mps: float = 1500.0, start_s: float | None = None,
                 ids: Sequence[int] | None = None, range_base: int = 0, end_s: float | None = None) -> Epochs:
    """Group heartbeats into cycles and collect every measurement into arrays.

    Cycle boundaries are placed in the widest gap of the TDMA schedule (the
    phase, modulo the period, where no heartbeat is ever emitted), preferring
    the gap just before the smallest id's slot, so emission jitter never moves
    a heartbeat across a boundary.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
        In any order.
    period_s : float, optional
        Cycle period (s); inferred with :func:`infer_cycle_period` when None.
    sound_speed_mps : float
        Sound speed (m/s) for the ping emission time ``t_rx - r / c``.
    start_s : float, optional
        The first cycle boundary (s), e.g. another log's :attr:`Epochs.start_s`,
        so that a cut log, or the latest cycles of a long one, keep the whole
        log's cycle numbers; moved back by whole periods if it follows the
        first heartbeat.  Default: placed from the schedule as above.
    ids : sequence of int, optional
        Robot ids to index the arrays by (sorted here; must include every id
        in the heartbeats): a roster known in advance.  Default: the ids seen.
    range_base : int
        Number of this log's first range in a longer log it is the tail of:
        the ranges' :attr:`RangeArrays.uid` start there.
    end_s : float, optional
        The grid covers at least up to this time (s), as :meth:`Epochs.until`
        keeps it: a log cut at a cycle boundary whose last cycles heard no
        heartbeat still has those cycles (a tracker's tail after a silence).

    Returns
    -------
    Epochs
        Heartbeats in emission order (stable for equal times).

    Raises
    ------
    ValueError
        If there are no heartbeats, or the period is not positive.

    Examples
    --------
    >>> from shoal.model import Heartbeat, Range
    >>> hbs = [Heartbeat(id=1, t=0.0), Heartbeat(id=2, t=0.5, ranges=(Range(1, 10.0, 0.007),)),
    ...        Heartbeat(id=1, t=4.0), Heartbeat(id=2, t=4.5)]
    >>> ep = build_epochs(hbs)
    >>> ep.period_s, ep.n_cycles, ep.ranges.rx.tolist(), ep.ranges.tx.tolist()
    (4.0, 2, [1], [0])
    """
    hbs = list(heartbeats)
    if not hbs:
        raise ValueError("no heartbeats")
    order = sorted(range(len(hbs)), key=lambda i: hbs[i].t)   # emission order: every causal cut a prefix
    hbs = [hbs[i] for i in order]
    if period_s is None:
        period_s = infer_cycle_period(hbs)
    if not period_s > 0:
        raise ValueError(f"period_s must be > 0; got {period_s!r}")
    seen = {hb.id for hb in hbs} | {rg.id for hb in hbs for rg in hb.ranges}
    if ids is not None:
        missing = seen - set(map(int, ids))
        if missing:
            raise ValueError(f"robot(s) {_fmt_ids(sorted(missing))} are not in the given ids")
        seen = set(map(int, ids))
    ids = np.array(sorted(seen), dtype=np.int64)
    index = {int(v): k for k, v in enumerate(ids)}
    hb_t = np.array([hb.t for hb in hbs], float)
    hb_robot = np.array([index[hb.id] for hb in hbs], np.int64)
    nan = float("nan")
    depth = np.array([nan if hb.depth is None else hb.depth for hb in hbs], float)
    heading = np.array([nan if hb.heading is None else hb.heading for hb in hbs], float)
    speed = np.array([nan if hb.speed is None else hb.speed for hb in hbs], float)

    tmin = float(hb_t.min())
    if start_s is not None:
        start = float(start_s)
        if start > tmin:
            start -= period_s * np.ceil((start - tmin) / period_s)
        return _assemble(hbs, order, ids, index, hb_t, hb_robot, depth, heading, speed, float(period_s),
                         float(start), sound_speed_mps, range_base, end_s)
    # Phase of the cycle boundary: middle of the widest schedule gap.
    ph = np.sort(np.mod(hb_t - tmin, period_s))
    gaps = np.diff(np.concatenate([ph, [ph[0] + period_s]]))
    k = int(np.argmax(gaps))
    first_ph = np.median(np.mod(hb_t[hb_robot == hb_robot.min()] - tmin, period_s))
    # Prefer the gap that ends at the smallest id's slot when it is nearly as wide.
    ends = np.mod(ph + gaps, period_s)
    circ = np.abs(np.mod(ends - first_ph + period_s / 2, period_s) - period_s / 2)
    cand = np.flatnonzero((gaps >= 0.5 * gaps[k]) & (circ < 0.5 * gaps[k] + 1e-9))
    if cand.size:
        k = int(cand[0])
    boundary_phase = ph[k] + 0.5 * gaps[k]
    start = tmin + boundary_phase - period_s * np.ceil(boundary_phase / period_s)
    if start > tmin:
        start -= period_s
    while start + period_s <= tmin:
        start += period_s
    return _assemble(hbs, order, ids, index, hb_t, hb_robot, depth, heading, speed, float(period_s),
                     float(start), sound_speed_mps, range_base, end_s)


def _assemble(hbs, order, ids, index, hb_t, hb_robot, depth, heading, speed, period_s: float, start: float,
              sound_speed_mps: float, range_base: int = 0, end_s: float | None = None) -> Epochs:
    """:class:`Epochs` of heartbeats ``hbs`` (emission order; ``order``: their input positions) on the grid."""
    n_cycles = int(np.floor((hb_t.max() - start) / period_s)) + 1
    if end_s is not None:   # as Epochs.until counts the cycles of a cut
        n_cycles = max(n_cycles, int(np.ceil((float(end_s) - start) / period_s - 1e-9)))
    boundaries = start + period_s * np.arange(n_cycles + 1)
    hb_cycle = np.clip(np.floor((hb_t - start) / period_s).astype(np.int64), 0, n_cycles - 1)

    rx, tx, trx, rr, hbi = [], [], [], [], []
    for h, hb in enumerate(hbs):
        for rg in hb.ranges:
            rx.append(index[hb.id])
            tx.append(index[rg.id])
            trx.append(hb.t if rg.t is None else rg.t)
            rr.append(rg.r)
            hbi.append(h)
    hbi_a = np.array(hbi, np.int64)
    rx_a = np.array(rx, np.int64)
    trx_a = np.array(trx, float)
    r_a = np.array(rr, float)
    cyc = np.clip(np.floor((trx_a - start) / period_s).astype(np.int64), 0, n_cycles - 1) if len(rr) else \
        np.zeros(0, np.int64)
    ranges = RangeArrays(rx_a, np.array(tx, np.int64), trx_a, trx_a - r_a / sound_speed_mps, r_a, cyc,
                         np.asarray(order, np.int64)[hbi_a] if hbi_a.size else hbi_a, hbi_a,
                         int(range_base) + np.arange(len(rr), dtype=np.int64))
    return Epochs(ids, float(period_s), boundaries, hb_robot, hb_t, hb_cycle, depth, heading, speed,
                  ranges, float(sound_speed_mps))
