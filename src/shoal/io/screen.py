"""Screening a heartbeat log across lines: what no single line can show.

:func:`~shoal.io.log.read_log` checks each line on its own.  A log can still be
wrong as a whole, and a real one always is a little: heartbeats repeated by a
relay, heartbeats out of order, a clock that jumped, ranges to robots that
never speak, ranges measured *after* the heartbeat that carries them, ranges
beyond the modem's reach, ranges that break the triangle inequality beyond
what noise and motion allow, robots that vanish.  :func:`screen_heartbeats`
finds these, excludes what cannot be used (a heartbeat, or one range of it),
and returns every finding as a :class:`Flag` with a kind and a reason, so that
the solver keeps running on what remains and nothing is lost silently.

Kinds (``excluded`` says whether the item is removed):

================================  ==========  =================================================
kind                              excluded    what
================================  ==========  =================================================
``duplicate``                     heartbeat   same robot and emission time as an earlier one
``out_of_order``                  no          arrived before an earlier-emitted one; re-sorted
``clock_jump``                    heartbeat   emission time off the robot's TDMA slot phase (*)
``unknown_neighbour``             range       range to an id that never sends heartbeats
``duplicate_range``               range       same pair, ``r`` and time as a range already kept
``range_after_emission``          range       measured after the heartbeat carrying it was sent
``stale_range``                   range       measured more than ``max_age_cycles`` before it
``beyond_max_range``              range       longer than ``max_range_m``
``triangle_inequality``           range       breaks r_ik <= r_ij + r_jk beyond noise + motion
``vanished``                      no          a robot's last heartbeat is long before the end
``no_depth``                      no          never reports depth while others do (taken at 0 m)
``bad_move``                      move        ``move`` overlaps the previous heartbeat or is too fast
================================  ==========  =================================================

(*) Only in a log that keeps a TDMA schedule: when more than 5 % of the
heartbeats are off their robot's slot, the robots send when they like (as in
many real experiments, or a radio's jittered 1 Hz) and no heartbeat is judged
by a slot.

Several ranges to the same neighbour in one heartbeat, each at its own time,
are separate measurements and all kept; so are the two ends' ranges of a pair
(two-way ranging reported by either end, or both).  Only an exact repeat is a
``duplicate_range``: the same two robots, whichever end reported it, the same
range and the same measurement time (to 1e-6 m and 1e-6 s), which is one
measurement written twice; its first copy is kept.

The movement check (:func:`move_problems`) is the one place that judges a
heartbeat's ``move`` against the sender's previous heartbeat;
:func:`~shoal.io.log.read_log` runs it line by line (a bad move rejects its
line, with file, line and field) and :func:`screen_heartbeats` runs it on
heartbeats that did not come through a log (decoded frames, a simulation),
where it removes the move and keeps the heartbeat.  Its rules:

* the displacement ``hypot(north, east)`` is at most ``max_speed_mps * dt``
  (default :data:`MOVE_MAX_SPEED_MPS`, 5 m/s: far above any swarm AUV, so only
  a unit or sign slip trips it);
* the interval ``[t - dt, t]`` does not reach back before the robot's
  previous heartbeat: ``dt <= t - t_prev + tolerance``, the tolerance
  :func:`move_dt_tolerance_s` being 0.1 s or 1 % of the gap, whichever is
  larger (emission jitter and clock resolution).  A ``dt`` *shorter* than the
  gap is accepted: the heartbeats in between may have been lost on the way,
  and the robot still reports its own interval.  A robot's first heartbeat has
  no previous one and is checked for speed only.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import dataclass, replace
from typing import Iterable, Sequence

import numpy as np

from shoal.model import Heartbeat

__all__ = ["MOVE_MAX_SPEED_MPS", "Flag", "ScreenResult", "move_dt_tolerance_s", "move_problems",
           "screen_heartbeats", "write_flags"]

EXCLUDING = frozenset({"duplicate", "clock_jump", "unknown_neighbour", "duplicate_range", "range_after_emission",
                       "stale_range", "beyond_max_range", "triangle_inequality", "bad_move"})

#: Default largest speed (m/s) a heartbeat's ``move`` may imply: generous (the
#: paper's robots make 4 km/h = 1.1 m/s), so it catches unit slips, not fast robots.
MOVE_MAX_SPEED_MPS = 5.0


def move_dt_tolerance_s(gap_s: float) -> float:
    """How far (s) a move's ``dt`` may exceed the gap since the robot's previous heartbeat.

    0.1 s, or 1 % of the gap when that is larger: emission jitter (a few
    milliseconds in TDMA), time stamps rounded to the log's microsecond, and a
    robot clock that drifts over a long gap.

    >>> move_dt_tolerance_s(4.0), move_dt_tolerance_s(64.0)
    (0.1, 0.64)
    """
    return max(0.1, 0.01 * gap_s)


def move_problems(hb: Heartbeat, prev_t: float | None, *, prev: str = "previous heartbeat",
                  max_speed_mps: float = MOVE_MAX_SPEED_MPS) -> list[tuple[str, str]]:
    """Check ``hb.move`` against the sender's previous heartbeat; ``[(field, message), ...]``.

    Parameters
    ----------
    hb : Heartbeat
        The heartbeat; nothing to check when it has no ``move``.
    prev_t : float or None
        Emission time (s) of the same robot's previous heartbeat (the latest
        one emitted before ``hb.t``); ``None`` for its first.
    prev : str
        How a message names that heartbeat (``"line 12"``, ``"position 3"``).
    max_speed_mps : float
        Largest speed (m/s) the displacement may imply (default 5 m/s).

    Returns
    -------
    list of (str, str)
        The field (``move``, ``move.dt``) and what is wrong; empty when sound.

    Examples
    --------
    >>> from shoal.model import Move
    >>> move_problems(Heartbeat(3, 8.0, move=Move(dt=8.0, north=1.0, east=0.0)), 4.0)
    [('move.dt', "covers 8 s back to t=0 s, before robot 3's previous heartbeat, emitted at t=4 s, 4 s earlier (tolerance 0.1 s)")]
    >>> move_problems(Heartbeat(3, 8.0, move=Move(dt=4.0, north=30.0, east=0.0)), 4.0)
    [('move', 'displacement of 30 m in 4 s is 7.5 m/s, above the 5 m/s limit')]
    """
    mv = hb.move
    if mv is None:
        return []
    out: list[tuple[str, str]] = []
    if mv.has_vector:
        d = math.hypot(mv.north, mv.east)
        if d > max_speed_mps * mv.dt + 1e-6:
            out.append(("move", f"displacement of {d:.6g} m in {mv.dt:.6g} s is {d / mv.dt:.3g} m/s, "
                                f"above the {max_speed_mps:g} m/s limit"))
    if prev_t is not None:
        gap = hb.t - prev_t
        tol = move_dt_tolerance_s(gap)
        if mv.dt > gap + tol:
            out.append(("move.dt", f"covers {mv.dt:.6g} s back to t={hb.t - mv.dt:.6g} s, before robot {hb.id}'s "
                                   f"{prev}, emitted at t={prev_t:.6g} s, {gap:.6g} s earlier (tolerance {tol:.2g} s)"))
    return out


#: above this fraction of heartbeats off their robot's slot, the log keeps no TDMA schedule: no clock jumps judged
NO_SCHEDULE_FRACTION = 0.05   # a jittered 1 Hz radio log has about 19 % off: not clock jumps


@dataclass(frozen=True, slots=True)
class Flag:
    """One finding of :func:`screen_heartbeats`.

    ``position`` is the heartbeat's index in the input sequence (for a log
    read with :func:`~shoal.io.log.read_log`, its order among valid lines);
    ``neighbour`` is set when the flag concerns one range of the heartbeat.
    """

    kind: str
    robot: int
    t: float
    position: int
    detail: str
    neighbour: int | None = None

    @property
    def excluded(self) -> bool:
        return self.kind in EXCLUDING

    def __str__(self) -> str:
        what = f"robot {self.robot} heartbeat at t={self.t:.3f} s"
        if self.neighbour is not None:
            what += f", range to {self.neighbour}"
        return f"{self.kind}: {what}: {self.detail}"

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "robot": self.robot, "t": self.t, "position": self.position,
             "detail": self.detail, "excluded": self.excluded}
        if self.neighbour is not None:
            d["neighbour"] = self.neighbour
        return d


@dataclass(frozen=True)
class ScreenResult:
    """Accepted heartbeats (sorted by emission time) and every finding."""

    heartbeats: tuple[Heartbeat, ...]
    flags: tuple[Flag, ...]
    period_s: float | None

    @property
    def counts(self) -> dict[str, int]:
        """Number of findings of each kind."""
        return dict(Counter(f.kind for f in self.flags))

    @property
    def n_heartbeats_excluded(self) -> int:
        return sum(1 for f in self.flags if f.excluded and f.neighbour is None and f.kind != "bad_move")

    @property
    def n_moves_excluded(self) -> int:
        """Heartbeats kept without their ``move`` (kind ``bad_move``)."""
        return sum(1 for f in self.flags if f.kind == "bad_move")

    @property
    def n_ranges_excluded(self) -> int:
        return sum(1 for f in self.flags if f.excluded and f.neighbour is not None)

    def summary(self) -> str:
        if not self.flags:
            return "screening: nothing to report"
        parts = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
        moves = f", {self.n_moves_excluded} moves" if self.n_moves_excluded else ""
        return (f"screening: {self.n_heartbeats_excluded} heartbeats{moves} and {self.n_ranges_excluded} ranges "
                f"excluded ({parts})")


def _period(ts_by_robot: dict[int, np.ndarray]) -> float | None:
    gaps = [np.diff(ts) for ts in ts_by_robot.values() if len(ts) > 1]
    g = np.concatenate(gaps) if gaps else np.zeros(0)
    g = g[g > 1e-9]
    if g.size == 0:
        return None
    p0 = float(np.median(g))
    k = np.maximum(np.round(g / p0), 1.0)
    keep = np.abs(g / k - p0) < 0.25 * p0
    return float(np.median(g[keep] / k[keep])) if keep.any() else p0


def screen_heartbeats(
    heartbeats: Sequence[Heartbeat],
    *,
    known_ids: Iterable[int] | None = None,
    max_range_m: float | None = None,
    range_noise_m: float = 0.1,
    max_speed_mps: float = 1.2,
    slot_tolerance_s: float | None = None,
    max_age_cycles: float = 3.0,
    triangle: bool = True,
    move_max_speed_mps: float = MOVE_MAX_SPEED_MPS,
) -> ScreenResult:
    """Screen a log across heartbeats; see the module docstring for the kinds.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
        In the order received.
    known_ids : iterable of int, optional
        Robots known to be in the swarm even if they never transmit; by default
        the senders seen in the log.
    max_range_m : float, optional
        The modem's maximum range (m); longer ranges are excluded.
    range_noise_m : float
        Range noise std (m), for the triangle-inequality tolerance.
    max_speed_mps : float
        Speed limit (m/s): robots move between the three ranges of a triangle.
    slot_tolerance_s : float, optional
        How far (s) a heartbeat may be from its robot's usual TDMA phase;
        default a quarter of the cycle period.
    max_age_cycles : float
        A range older than this many cycles at emission is stale.
    triangle : bool
        Run the triangle-inequality test (per cycle, for swarms up to 300).
    move_max_speed_mps : float
        Largest speed (m/s) a heartbeat's ``move`` may imply
        (:func:`move_problems`); a bad move is removed, its heartbeat kept.

    Examples
    --------
    >>> from shoal.model import Range
    >>> hbs = [Heartbeat(1, 0.0), Heartbeat(2, 1.0, ranges=(Range(9, 5.0, 0.5),)), Heartbeat(1, 0.0)]
    >>> res = screen_heartbeats(hbs)
    >>> [str(f) for f in res.flags]  # doctest: +NORMALIZE_WHITESPACE
    ['duplicate: robot 1 heartbeat at t=0.000 s: repeats the heartbeat at position 0',
     'unknown_neighbour: robot 2 heartbeat at t=1.000 s, range to 9: robot 9 never sends a heartbeat']
    """
    flags: list[Flag] = []
    hbs = list(heartbeats)
    # 1. duplicates (first copy kept), then order among the rest
    seen: dict[tuple[int, float], int] = {}
    kept: list[int] = []
    for k, hb in enumerate(hbs):
        key = (hb.id, round(hb.t, 6))
        if key in seen:
            flags.append(Flag("duplicate", hb.id, hb.t, k, f"repeats the heartbeat at position {seen[key]}"))
            continue
        seen[key] = k
        kept.append(k)
    # 2. clock jumps against each robot's TDMA phase
    ts_by: dict[int, list[float]] = {}
    kept_sorted = sorted(kept, key=lambda k: hbs[k].t)
    for k in kept_sorted:
        ts_by.setdefault(hbs[k].id, []).append(hbs[k].t)
    ts_arr = {r: np.asarray(v) for r, v in ts_by.items()}
    period = _period(ts_arr)
    if period is not None:
        tol = slot_tolerance_s if slot_tolerance_s is not None else 0.25 * period
        phase_ref = {}
        for r, ts in ts_arr.items():
            ph = np.angle(np.exp(2j * np.pi * ts / period))
            phase_ref[r] = float(np.angle(np.median(np.cos(ph)) + 1j * np.median(np.sin(ph))))
        offs = [abs(np.angle(np.exp(1j * (2 * np.pi * hbs[k].t / period - phase_ref[hbs[k].id]))))
                * period / (2 * np.pi) for k in kept]
        # a log that keeps no TDMA schedule (robots sending when they like) has no slot to jump from
        if sum(off > tol for off in offs) <= NO_SCHEDULE_FRACTION * len(offs):
            good = []
            for k, off in zip(kept, offs):
                hb = hbs[k]
                if off > tol:
                    flags.append(Flag("clock_jump", hb.id, hb.t, k,
                                      f"{off:.2f} s off robot {hb.id}'s TDMA slot (cycle {period:.2f} s, "
                                      f"tolerance {tol:.2f} s)"))
                else:
                    good.append(k)
            kept = good
    # order, judged without the heartbeats whose clock jumped
    latest_t = -math.inf
    for k in kept:
        if hbs[k].t < latest_t - 1e-9:
            flags.append(Flag("out_of_order", hbs[k].id, hbs[k].t, k,
                              f"received after a heartbeat emitted at t={latest_t:.3f} s; re-sorted"))
        latest_t = max(latest_t, hbs[k].t)
    kept.sort(key=lambda k: (hbs[k].t, k))
    senders = {hbs[k].id for k in kept}
    known = senders | set(known_ids or ())
    # 3. per-range checks
    out: list[Heartbeat] = []
    out_pos: list[int] = []
    measured: dict[tuple[int, int, float, float], tuple[int, float]] = {}   # one measurement: pair, time, range
    last_t: dict[int, tuple[float, int]] = {}
    for k in kept:
        hb = hbs[k]
        prev = last_t.get(hb.id)
        last_t[hb.id] = (hb.t, k)
        bad_move = move_problems(hb, None if prev is None else prev[0], max_speed_mps=move_max_speed_mps,
                                 prev=f"previous heartbeat (position {prev[1]})" if prev else "")
        if bad_move:
            flags.append(Flag("bad_move", hb.id, hb.t, k, "; ".join(f"{f}: {m}" for f, m in bad_move)))
            hb = replace(hb, move=None)
        keep_r = []
        for rg in hb.ranges:
            t_m = hb.t if rg.t is None else rg.t
            why = None
            key = (min(hb.id, rg.id), max(hb.id, rg.id), round(t_m, 6), round(rg.r, 6))
            if rg.id not in known:
                why = ("unknown_neighbour", f"robot {rg.id} never sends a heartbeat")
            elif key in measured:
                who, t0 = measured[key]
                why = ("duplicate_range", f"repeats the range {rg.r:.3f} m at t={t_m:.3f} s that robot {who}'s "
                                          f"heartbeat at t={t0:.3f} s carries")
            elif t_m > hb.t + 1e-6:
                why = ("range_after_emission", f"measured at t={t_m:.3f} s, after the heartbeat was sent")
            elif period is not None and hb.t - t_m > max_age_cycles * period:
                why = ("stale_range", f"measured {hb.t - t_m:.1f} s before the heartbeat "
                                      f"(> {max_age_cycles:g} cycles)")
            elif max_range_m is not None and rg.r > max_range_m:
                why = ("beyond_max_range", f"{rg.r:.2f} m > max range {max_range_m:g} m")
            if why:
                flags.append(Flag(why[0], hb.id, hb.t, k, why[1], rg.id))
            else:
                measured[key] = (hb.id, hb.t)
                keep_r.append(rg)
        out.append(hb if len(keep_r) == len(hb.ranges) else replace(hb, ranges=tuple(keep_r)))
        out_pos.append(k)
    # 4. triangle inequality, per cycle
    if triangle and period is not None and len(known) <= 300:
        out = _triangle(out, out_pos, period, range_noise_m, max_speed_mps, flags)
    # 5. robots that vanish
    if period is not None and out:
        t_end = max(h.t for h in out)
        last: dict[int, tuple[float, int]] = {}
        for h, k in zip(out, out_pos):
            last[h.id] = (h.t, k)
        for r, (t_last, k) in sorted(last.items()):
            if t_end - t_last > 3 * period:
                flags.append(Flag("vanished", r, t_last, k,
                                  f"last heard at t={t_last:.1f} s, {t_end - t_last:.0f} s before the end of the log"))
    # 6. robots without depth among robots with it: the solver takes them at 0 m, which a slant range then misfits
    depths = [h.depth for h in out if h.depth is not None]
    if depths:
        deep = {h.id for h in out if h.depth is not None}
        first: dict[int, tuple[float, int]] = {}
        for h, k in zip(out, out_pos):
            first.setdefault(h.id, (h.t, k))
        d_max = max(depths)
        for r, (t_first, k) in sorted(first.items()):
            if r not in deep:
                flags.append(Flag("no_depth", r, t_first, k,
                                  f"never reports depth while other robots do (up to {d_max:.1f} m); taken at 0 m"))
    return ScreenResult(tuple(out), tuple(flags), period)


def _triangle(out, out_pos, period, sigma, vmax, flags):
    """Exclude, greedily, the ranges taking part in the most violated triangles, cycle by cycle."""
    ids = sorted({h.id for h in out} | {rg.id for h in out for rg in h.ranges})
    idx = {r: i for i, r in enumerate(ids)}
    n = len(ids)
    t0 = min(h.t for h in out)
    cyc = {}
    for q, h in enumerate(out):
        for m, rg in enumerate(h.ranges):   # (q, m): the heartbeat and the range's place in it
            t_m = h.t if rg.t is None else rg.t
            c = int(math.floor((t_m - t0) / period))
            cyc.setdefault(c, []).append((q, m, idx[h.id], idx[rg.id], rg.r, t_m))
    drop: set[tuple[int, int]] = set()
    for c, rows in cyc.items():
        D = np.full((n, n), np.nan)
        T = np.full((n, n), np.nan)
        src: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for q, m, i, j, r, t_m in rows:
            a, b = min(i, j), max(i, j)
            src.setdefault((a, b), []).append((q, m))
            if np.isnan(D[a, b]) or r < D[a, b]:  # the shorter of two directions (late echoes are long)
                D[a, b] = D[b, a] = r
                T[a, b] = T[b, a] = t_m
        while True:
            # violation of D[i,k] > D[i,j] + D[j,k] + tol, tol from noise and motion between measurements
            s = D[:, :, None] + D[None, :, :]  # s[i, j, k] = D[i,j] + D[j,k]
            dt = np.fmax(np.abs(T[:, :, None] - T[None, :, :]), np.abs(T[:, None, :] - T[:, :, None]))
            tol = 3.0 * sigma * math.sqrt(3.0) + 2.0 * vmax * np.nan_to_num(dt) + 0.05
            v = D[:, None, :] > s + tol
            v &= ~np.isnan(s)
            if not v.any():
                break
            count = v.sum(axis=1)  # per (i, k): triangles in which the long side (i,k) is too long
            a, b = np.unravel_index(np.argmax(count + count.T), count.shape)
            for q, m in src.get((min(a, b), max(a, b)), []):
                drop.add((q, m))
            D[a, b] = D[b, a] = np.nan
    if not drop:
        return out
    res = []
    for q, h in enumerate(out):
        bad = [rg for m, rg in enumerate(h.ranges) if (q, m) in drop]
        for rg in bad:
            flags.append(Flag("triangle_inequality", h.id, h.t, out_pos[q],
                              f"range {rg.r:.2f} m is longer than a path through two other robots allows", rg.id))
        res.append(h if not bad else replace(h, ranges=tuple(rg for m, rg in enumerate(h.ranges)
                                                             if (q, m) not in drop)))
    return res


def write_flags(path: str | os.PathLike, flags: Iterable[Flag]) -> int:
    """Write flags as JSON Lines (the rejects file of screening); returns how many."""
    n = 0
    with open(path, "w", encoding="utf-8") as fh:
        for f in flags:
            fh.write(json.dumps(f.to_dict()) + "\n")
            n += 1
    return n
