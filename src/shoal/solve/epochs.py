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

__all__ = ["Epochs", "RangeArrays", "build_epochs",
           "infer_cycle_period", "schedule_heartbeats", "schedule_mask", "screen_moves", "turn_past_last"]


def infer_cycle_period(heartbeats: Sequence[Heartbeat]) -> float:
    """The heartbeat cycle period (s), from the gaps between each robot's heartbeats.

    Every robot broadcasts once per cycle, so most gaps between a robot's
    consecutive heartbeats equal the period; a lost heartbeat makes a gap of
    two (or more) periods.  The estimate is the median gap, refined by
    dividing every gap by its nearest integer multiple of it.  Navigation
    records between a robot's heartbeats are left out
    (:func:`schedule_mask`: not slots of the schedule).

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
    for hb in schedule_heartbeats(heartbeats):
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


def schedule_heartbeats(heartbeats: Sequence[Heartbeat]) -> list[Heartbeat]:
    """The heartbeats that show the broadcast schedule (:func:`schedule_mask`), in their order.

    >>> from shoal.model import Heartbeat, Range
    >>> r = (Range(2, 9.0),)
    >>> hbs = [Heartbeat(id=1, t=0.0), Heartbeat(id=1, t=4.0, ranges=r), Heartbeat(id=1, t=5.0),
    ...        Heartbeat(id=1, t=6.0), Heartbeat(id=1, t=8.0, ranges=r)]
    >>> [hb.t for hb in schedule_heartbeats(hbs)]
    [0.0, 4.0, 8.0]
    """
    hbs = list(heartbeats)
    return [hb for hb, keep in zip(hbs, schedule_mask(hbs)) if keep]


def schedule_mask(heartbeats: Sequence[Heartbeat]) -> np.ndarray:
    """Per heartbeat, whether it is a slot of the broadcast schedule rather than a navigation record.

    A heartbeat without ranges that lies closer than half its robot's usual
    gap (the median between its heartbeats with ranges) to another heartbeat
    of the same robot is a navigation record, one of several between its
    slots (the origin's own, ``output.own_navigation_hz`` of the simulator):
    it does not move the cycle period or its phase.  Every other heartbeat is
    a slot; in a log without records, all of them.
    """
    hbs = list(heartbeats)
    keep = np.ones(len(hbs), bool)
    times: dict[int, list[float]] = {}
    ranged: dict[int, list[float]] = {}
    bare: dict[int, list[int]] = {}
    for k, hb in enumerate(hbs):
        times.setdefault(hb.id, []).append(hb.t)
        if hb.ranges:
            ranged.setdefault(hb.id, []).append(hb.t)
        else:
            bare.setdefault(hb.id, []).append(k)
    for rid, qs in bare.items():
        d = np.diff(np.sort(np.asarray(ranged.get(rid, ()), float)))
        d = d[d > 1e-9]
        if d.size == 0:
            continue
        ts = np.sort(np.asarray(times[rid], float))
        q = np.asarray(qs, np.int64)
        t = np.array([hbs[k].t for k in q])
        j = np.searchsorted(ts, t)          # t == ts[j]; its neighbours are ts[j - 1] and ts[j + 1]
        prev = np.where(j > 0, t - ts[np.maximum(j - 1, 0)], np.inf)
        nxt = np.where(j + 1 < ts.size, ts[np.minimum(j + 1, ts.size - 1)] - t, np.inf)
        keep[q[np.minimum(prev, nxt) < 0.5 * float(np.median(d))]] = False
    return keep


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
    move : ndarray, shape (n_heartbeats, 4), optional
        Each heartbeat's movement vector (``Heartbeat.move``): ``north``,
        ``east`` (m), ``dt`` (s) and ``heading`` (deg), NaN where absent.
    move_check : ndarray, shape (n_heartbeats, 4), optional
        The verdict of :func:`screen_moves` on each vector: used (1.0) or
        rejected (0.0; NaN: no vector, or not checked), its length over that
        of the dead reckoning from the samples over the same interval, its
        direction minus that one's (deg, (-180, 180]), and the gate's
        chi-square.  None until screened: :meth:`dead_reckon` uses the
        vectors marked used only.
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
    move: np.ndarray | None = None
    move_check: np.ndarray | None = None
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
                      self.sound_speed_mps, **self.move_rows(hb))

    def move_rows(self, rows) -> dict[str, np.ndarray | None]:
        """The movement-vector fields (``move``, ``move_check``) of heartbeats ``rows``, for a view's constructor."""
        return {"move": None if self.move is None else self.move[rows],
                "move_check": None if self.move_check is None else self.move_check[rows]}

    def has_moves(self) -> bool:
        """Whether any heartbeat carries a movement vector."""
        return self.move is not None and bool(np.isfinite(self.move[:, 2]).any())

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
            if ts.size >= 2:
                # a live solver's last node lies up to a period past the samples, where a held heading
                # is 1.3 times as far off (sparse60, per axis 0.26 m against 0.20 m; docs/benchmarks/swarm.md)
                hd = hd + turn_past_last(h[-1] - h[-2], ts[-1] - ts[-2], grid - ts[-1], self.period_s)
            v = sp[:, None] * np.column_stack([np.cos(hd), np.sin(hd)])
            cum = np.zeros((n, 2))
            cum[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * step_s, axis=0)
            self._cache[key] = (grid, cum, v[0], self._move_corrections(i, grid, cum))
        return self._cache[key]

    def _used_moves(self, i: int):
        """Robot ``i``'s movement vectors that :func:`screen_moves` accepted: starts, ends (s), (north, east) (m)."""
        if self.move_check is None:
            return None
        key = (i, "used_moves")
        if key not in self._cache:
            sel = np.flatnonzero((self.hb_robot == i) & (self.move_check[:, 0] == 1.0))
            self._cache[key] = None if sel.size == 0 else (self.hb_t[sel] - self.move[sel, 2], self.hb_t[sel],
                                                           self.move[sel, :2])
        return self._cache[key]

    def _move_corrections(self, i: int, grid: np.ndarray, cum: np.ndarray):
        """Per used vector of robot ``i``: its interval and what it adds to the samples' dead reckoning over it."""
        mv = self._used_moves(i)
        if mv is None:
            return None
        a, b, d = mv
        def at(t):
            return np.column_stack([np.interp(t, grid, cum[:, 0]), np.interp(t, grid, cum[:, 1])])
        c = d - (at(b) - at(a))
        return a, b, c, np.vstack([np.zeros((1, 2)), np.cumsum(c, axis=0)])

    def motion_samples(self, robots: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """Per robot and interval ``[nodes[j], nodes[j + 1])``: how many of its heartbeats carry both speed and heading.

        Parameters
        ----------
        robots : ndarray of int, shape (n,)
            Robot indices.
        nodes : ndarray, shape (M + 1,)
            Increasing times (s).

        Returns
        -------
        ndarray of int, shape (n, M)
        """
        key = ("motion_keys",)
        if key not in self._cache:   # (robot, time) of every motion sample as one sorted key
            ok = np.isfinite(self.speed_mps) & np.isfinite(self.heading_deg)
            t = self.hb_t[ok]
            lo, span = (float(t.min()) - 1.0, float(t.max() - t.min()) + 3.0) if t.size else (0.0, 3.0)
            self._cache[key] = (np.sort(self.hb_robot[ok] * span + (t - lo)), lo, span)
        keys, lo, span = self._cache[key]
        robots = np.asarray(robots, np.int64)
        q = np.clip(np.asarray(nodes, float) - lo, 0.5, span - 0.5)   # beyond the samples: no sample between
        pos = np.searchsorted(keys, robots[:, None] * span + q[None, :], side="left")
        return np.diff(pos, axis=1)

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
            grid, cum, v0, corr = g
            tt = tf[idx]
            out[idx, 0] = np.interp(tt, grid, cum[:, 0])
            out[idx, 1] = np.interp(tt, grid, cum[:, 1])
            early = tt < grid[0]
            if early.any():   # before the grid: the velocity held from the first sample, backwards
                out[idx[early]] = cum[0] + v0 * (tt[early] - grid[0])[:, None]
            if corr is not None:   # each used vector's interval: the samples' path moved to end on it
                a, b, c, S = corr
                j = np.searchsorted(b, tt, side="left")          # the first interval not ended before t
                jj = np.minimum(j, len(b) - 1)
                f = np.clip((tt - a[jj]) / np.maximum(b[jj] - a[jj], 1e-12), 0.0, 1.0) * (j < len(b))
                out[idx] += S[j] + f[:, None] * c[jj]
        return out.reshape(rb.shape + (2,))

    def move_coverage(self, robot: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """Fraction of each interval ``[t0, t1]`` (s) that robot ``robot``'s used movement vectors cover.

        0 where the dead reckoning there is the samples' alone, 1 where it is
        the vectors' (:meth:`dead_reckon`).  Shapes broadcast.
        """
        rb, a0, a1 = np.broadcast_arrays(np.asarray(robot, int), np.asarray(t0, float), np.asarray(t1, float))
        out = np.zeros(rb.shape)
        if self.move_check is None:
            return out
        flat = out.reshape(-1)
        r, x0, x1 = rb.ravel(), a0.ravel(), a1.ravel()
        for i, idx in _by_robot(r):
            mv = self._used_moves(i)
            if mv is None:
                continue
            a, b, _ = mv
            cov = np.clip(np.minimum(b[None, :], x1[idx, None]) - np.maximum(a[None, :], x0[idx, None]), 0.0, None)
            flat[idx] = np.clip(cov.sum(axis=1) / np.maximum(x1[idx] - x0[idx], 1e-12), 0.0, 1.0)
        return out

    def move_split(self, robot: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``u (1 - u)`` where time ``t`` (s) cuts a used movement vector of ``robot`` at fraction ``u``; 0 elsewhere.

        Where a vector is cut (a node inside its interval), how its
        displacement splits between the two sides is the samples' guess: its
        error is largest mid-interval and zero at the ends (a bridge).
        """
        rb, tb = np.broadcast_arrays(np.asarray(robot, int), np.asarray(t, float))
        out = np.zeros(rb.shape)
        if self.move_check is None:
            return out
        flat, r, tf = out.reshape(-1), rb.ravel(), tb.ravel()
        for i, idx in _by_robot(r):
            mv = self._used_moves(i)
            if mv is None:
                continue
            a, b, _ = mv
            j = np.minimum(np.searchsorted(b, tf[idx], side="left"), len(b) - 1)
            u = np.clip((tf[idx] - a[j]) / np.maximum(b[j] - a[j], 1e-12), 0.0, 1.0)
            flat[idx] = u * (1.0 - u)
        return out

    def move_rejections(self, t_s: float | None = None) -> dict[int, str]:
        """Robots whose movement vectors :func:`screen_moves` rejected, with the reason.

        Over the heartbeats emitted before ``t_s`` (s; all when None).  A robot
        is listed when at least two, and at least a quarter, of its checked
        vectors were rejected (an occasional rejection of a sharp turn or a
        hard acceleration between samples is the gate's false alarm):
        ``{robot index: "movement vector rejected in 12 of 14 intervals: ..."}``.
        """
        if self.move_check is None:
            return {}
        n_hb = len(self.hb_t) if t_s is None else int(np.searchsorted(self.hb_t, t_s, side="left"))
        mc = self.move_check[:n_hb]
        rob = self.hb_robot[:n_hb]
        out = {}
        for i in np.unique(rob[np.isfinite(mc[:, 0])]):
            sel = (rob == i) & np.isfinite(mc[:, 0])
            bad = sel & (mc[:, 0] == 0.0)
            nb, nc = int(bad.sum()), int(sel.sum())
            if nb < 2 or 4 * nb < nc:
                continue
            r, a = mc[bad, 1], np.abs(mc[bad, 2])
            ratio = float(np.median(r[np.isfinite(r)])) if np.isfinite(r).any() else float("nan")
            ang = float(np.median(a[np.isfinite(a)])) if np.isfinite(a).any() else float("nan")
            if np.isfinite(ratio) and (ratio > 1.5 or ratio < 1 / 1.5):
                why = f"length {ratio:.2g}x the dead reckoning from its heading and speed samples (median)"
            elif np.isfinite(ang):
                why = f"direction {ang:.0f} deg off the dead reckoning from its heading samples (median)"
            else:
                why = "longer than the time since its previous heartbeat"
            out[int(i)] = f"movement vector rejected in {nb} of {nc} intervals: {why}"
        return out


def turn_past_last(dh_rad, dt_prev_s, tau_s, period_s: float):
    """The heading change (rad) a robot's dead reckoning assumes ``tau_s`` seconds past its last sample.

    It keeps turning at the rate between its last two samples (``dh_rad`` over
    ``dt_prev_s`` seconds) for at most ``period_s``, then the heading holds;
    samples closer than half a period give no rate (a held heading): their
    difference is mostly compass noise.  Broadcasts over its arguments;
    ``tau_s <= 0`` gives 0 (at or before the last sample).
    """
    dh, dtp = np.broadcast_arrays(np.asarray(dh_rad, float), np.asarray(dt_prev_s, float))
    rate = np.divide(dh, dtp, out=np.zeros(dh.shape), where=dtp >= 0.5 * period_s)
    return rate * np.clip(tau_s, 0.0, period_s)


def screen_moves(ep: Epochs, noise) -> Epochs:
    """``ep`` with each movement vector checked against the robot's own samples: which :meth:`~Epochs.dead_reckon` uses.

    A vector ``m`` over ``[t - dt, t]`` is compared with the dead reckoning
    ``d`` from the robot's heading and speed samples over the same interval
    (what the solver would use without it).  Per axis their difference has
    variance ``((k2 + move_frac^2) |d|^2 + odo_floor_m^2 + move_floor_m^2) / 2``
    with ``k2 = speed_noise_frac^2 + sigma_heading^2 + odo_frac^2`` (the odometry
    model of the window, ``shoal.solve._window``); the vector is used when
    ``|m - d|^2 / variance <= noise.move_gate_chi2`` (chi-square, 2 dof).  A
    vector whose robot has no earlier heartbeat in ``ep``, or no samples at
    both ends (nothing to check it against), or whose ``dt`` is longer than
    the time since that heartbeat, is not used.  A heading-only vector (no speed log) is checked against the mean
    of the two heading samples around it: ``(delta / std)^2 <=
    move_gate_chi2`` with ``std = sqrt(sigma_heading^2 / 2 +
    sigma_move_heading^2 + odo_frac^2)`` (rad).

    The verdict depends on the vector and the robot's two samples around it
    only, so it is the same in any view holding both (:meth:`Epochs.until`,
    a tracker's tail).  A dead reckoning that failed on board (a scale error,
    a stuck compass) is rejected where it departs from the samples by more
    than their own error; :meth:`Epochs.move_rejections` says which robots.

    Parameters
    ----------
    ep : Epochs
    noise : SensorNoise
        ``move_frac``, ``move_floor_m``, ``sigma_move_heading_deg``,
        ``move_gate_chi2`` and the odometry model's fields.

    Returns
    -------
    Epochs
        ``ep`` itself when it has no vector or was screened with this
        ``noise`` already; else a copy with :attr:`Epochs.move_check` set.
    """
    if not ep.has_moves():
        return ep
    key = ("screened", noise)
    if ep._cache.get("screened_with") == noise:
        return ep
    hit = ep._cache.get(key)
    if hit is not None:
        return hit
    n_hb = len(ep.hb_t)
    mv = ep.move
    check = np.full((n_hb, 4), np.nan)
    has = np.flatnonzero(np.isfinite(mv[:, 2]))
    prev = np.full(n_hb, -1, np.int64)
    order = np.lexsort((np.arange(n_hb), ep.hb_robot))
    same = ep.hb_robot[order][1:] == ep.hb_robot[order][:-1]
    prev[order[1:][same]] = order[:-1][same]
    has = has[prev[has] >= 0]
    gap = ep.hb_t[has] - ep.hb_t[prev[has]]
    dt = mv[has, 2]
    fits = (dt > 0) & (dt <= gap + 1e-6)
    check[has[~fits], 0] = 0.0              # a vector over more than the time since the previous heartbeat
    has = has[fits]
    dt = dt[fits]
    k2 = noise.speed_noise_frac ** 2 + np.deg2rad(noise.compass_noise_deg) ** 2 + noise.odo_frac ** 2
    p = prev
    vec = has[np.isfinite(mv[has, 0]) & np.isfinite(ep.speed_mps[has]) & np.isfinite(ep.heading_deg[has])
              & np.isfinite(ep.speed_mps[p[has]]) & np.isfinite(ep.heading_deg[p[has]])]
    if vec.size:
        # the samples' dead reckoning over the vector's interval, from the two samples around it only
        # (speed linear, heading linear on the circle between them; 8-point Gauss-Legendre), so the
        # verdict is the same in every view that holds both
        t0, t1 = ep.hb_t[p[vec]], ep.hb_t[vec]
        h0 = np.deg2rad(ep.heading_deg[p[vec]])
        dh = np.deg2rad(_wrap_deg(ep.heading_deg[vec] - ep.heading_deg[p[vec]]))
        s0, s1 = ep.speed_mps[p[vec]], ep.speed_mps[vec]
        x, wq = np.polynomial.legendre.leggauss(8)
        a = t1 - mv[vec, 2]
        tq = a[:, None] + (t1 - a)[:, None] * (x[None, :] + 1.0) / 2.0
        u = (tq - t0[:, None]) / np.maximum(t1 - t0, 1e-12)[:, None]
        sp = s0[:, None] + u * (s1 - s0)[:, None]
        hq = h0[:, None] + u * dh[:, None]
        half = ((t1 - a) / 2.0)[:, None]
        d = np.stack([np.sum(wq * sp * np.cos(hq) * half, axis=1), np.sum(wq * sp * np.sin(hq) * half, axis=1)], 1)
        m = mv[vec, :2]
        D2 = np.sum(d * d, axis=1)
        var = ((k2 + noise.move_frac ** 2) * D2 + noise.odo_floor_m ** 2 + noise.move_floor_m ** 2) / 2.0
        chi2 = np.sum((m - d) ** 2, axis=1) / var
        check[vec, 0] = (chi2 <= noise.move_gate_chi2).astype(float)
        check[vec, 3] = chi2
        check[vec, 1] = np.linalg.norm(m, axis=1) / np.maximum(np.sqrt(D2), 1e-9)
        check[vec, 2] = _wrap_deg(np.rad2deg(np.arctan2(m[:, 1], m[:, 0]) - np.arctan2(d[:, 1], d[:, 0])))
    hdg = has[np.isfinite(mv[has, 3]) & ~np.isfinite(mv[has, 0])]
    if hdg.size:
        h0, h1 = ep.heading_deg[prev[hdg]], ep.heading_deg[hdg]
        ok = np.isfinite(h0) & np.isfinite(h1)
        hdg, h0, h1 = hdg[ok], h0[ok], h1[ok]
        mid = h0 + 0.5 * _wrap_deg(h1 - h0)
        delta = _wrap_deg(mv[hdg, 3] - mid)
        sd = np.rad2deg(np.sqrt(np.deg2rad(noise.compass_noise_deg) ** 2 / 2
                                + np.deg2rad(noise.sigma_move_heading_deg) ** 2 + noise.odo_frac ** 2))
        check[hdg, 0] = ((delta / sd) ** 2 <= noise.move_gate_chi2).astype(float)
        check[hdg, 3] = (delta / sd) ** 2
        check[hdg, 2] = delta
    from dataclasses import replace
    out = replace(ep, move_check=check, _cache={"screened_with": noise})
    ep._cache[key] = out
    return out


def _wrap_deg(a):
    return -np.mod(-np.asarray(a, float) + 180.0, 360.0) + 180.0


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
    # Phase of the cycle boundary: middle of the widest schedule gap (navigation records aside).
    slot = schedule_mask(hbs)
    t_sl, r_sl = hb_t[slot], hb_robot[slot]
    ph = np.sort(np.mod(t_sl - tmin, period_s))
    gaps = np.diff(np.concatenate([ph, [ph[0] + period_s]]))
    k = int(np.argmax(gaps))
    first_ph = np.median(np.mod(t_sl[r_sl == r_sl.min()] - tmin, period_s))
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
    move = None
    if any(hb.move is not None for hb in hbs):
        nan = float("nan")
        move = np.array([(nan, nan, nan, nan) if hb.move is None else
                         (nan if hb.move.north is None else hb.move.north, nan if hb.move.east is None else hb.move.east,
                          hb.move.dt, nan if hb.move.heading is None else hb.move.heading) for hb in hbs], float)
    return Epochs(ids, float(period_s), boundaries, hb_robot, hb_t, hb_cycle, depth, heading, speed,
                  ranges, float(sound_speed_mps), move=move)
