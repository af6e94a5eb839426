"""Heartbeats from a robot's own logs: navigation samples and ranges, each at its own time.

The importers (:mod:`shoal.io.csvlog`, :mod:`shoal.io.pyfg`) read files that
keep navigation and ranges apart; :func:`assemble_heartbeats` puts them back
into heartbeats the way a robot sends them: one heartbeat per navigation
sample, carrying every range the robot measured since its previous heartbeat,
each with its own measurement time.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from shoal.model import GpsFix, Heartbeat, Move, Range

__all__ = ["NavSample", "RangeSample", "assemble_heartbeats", "decimate", "nearest_index", "split_heartbeats"]


@dataclass(frozen=True, slots=True)
class NavSample:
    """What one robot knew of itself at time ``t`` (s): the navigation fields of a heartbeat (None: not known)."""

    id: int
    t: float
    heading: float | None = None
    depth: float | None = None
    speed: float | None = None
    gps: GpsFix | None = None
    move: Move | None = None


@dataclass(frozen=True, slots=True)
class RangeSample:
    """One range ``r`` (m) that robot ``id`` measured to ``neighbour`` at time ``t`` (s)."""

    t: float
    id: int
    neighbour: int
    r: float


def assemble_heartbeats(nav: Iterable[NavSample], ranges: Iterable[RangeSample]) -> list[Heartbeat]:
    """Heartbeats, in emission order, from navigation samples and ranges.

    Each navigation sample becomes a heartbeat at its time; each range goes
    into the first heartbeat of the robot that measured it at or after the
    range's time (the heartbeat that would have carried it), with its own
    ``t``.  A range after a robot's last navigation sample, or of a robot
    with none, is carried by a heartbeat of its own at its time (no
    navigation fields); ranges of one robot at one time share it.

    Examples
    --------
    >>> hbs = assemble_heartbeats([NavSample(1, 0.0, heading=10.0), NavSample(1, 4.0, heading=12.0)],
    ...                           [RangeSample(1.5, 1, 2, 8.0), RangeSample(3.0, 1, 2, 8.2),
    ...                            RangeSample(5.0, 1, 2, 8.5)])
    >>> [(h.t, [(r.id, r.r, r.t) for r in h.ranges]) for h in hbs]
    [(0.0, []), (4.0, [(2, 8.0, 1.5), (2, 8.2, 3.0)]), (5.0, [(2, 8.5, 5.0)])]
    """
    by_robot: dict[int, list[NavSample]] = {}
    for s in nav:
        by_robot.setdefault(s.id, []).append(s)
    for v in by_robot.values():
        v.sort(key=lambda s: s.t)
    times = {rid: [s.t for s in v] for rid, v in by_robot.items()}
    carried: dict[tuple[int, int], list[Range]] = {}
    alone: dict[tuple[int, float], list[Range]] = {}
    for rg in sorted(ranges, key=lambda x: x.t):
        ts = times.get(rg.id, [])
        k = bisect.bisect_left(ts, rg.t)
        item = Range(rg.neighbour, rg.r, rg.t)
        if k < len(ts):
            carried.setdefault((rg.id, k), []).append(item)
        else:
            alone.setdefault((rg.id, rg.t), []).append(item)
    out: list[Heartbeat] = []
    for rid, v in by_robot.items():
        for k, s in enumerate(v):
            out.append(Heartbeat(rid, s.t, s.depth, s.heading, s.speed, tuple(carried.get((rid, k), ())),
                                 s.gps, move=s.move))
    for (rid, t), rs in alone.items():
        out.append(Heartbeat(rid, t, ranges=tuple(rs)))
    out.sort(key=lambda h: (h.t, h.id))
    return out


def split_heartbeats(heartbeats: Sequence[Heartbeat]) -> tuple[list[NavSample], list[RangeSample]]:
    """The inverse of :func:`assemble_heartbeats`: each heartbeat's navigation, and every range at its time."""
    nav = [NavSample(h.id, h.t, h.heading, h.depth, h.speed, h.gps, h.move) for h in heartbeats]
    rs = [RangeSample(t, h.id, rg.id, rg.r) for h in heartbeats for rg, t in zip(h.ranges, h.range_times())]
    return nav, rs


def decimate(nav: Sequence[NavSample], period_s: float, anchors: dict[int, float] | None = None) -> list[NavSample]:
    """One sample per robot every ``period_s``; a skipped sample's movement adds to the next kept one's.

    A robot's kept samples are those nearest to its grid: ``anchors[id]``
    (default its first sample's time) plus every multiple of ``period_s``,
    forward and back.
    """
    by: dict[int, list[NavSample]] = {}
    for s in nav:
        by.setdefault(s.id, []).append(s)
    out = []
    for rid, ss in by.items():
        ss.sort(key=lambda s: s.t)
        ts = np.array([s.t for s in ss])
        t_a = (anchors or {}).get(rid, ts[0])
        grid = t_a + period_s * np.arange(-int(np.floor((t_a - ts[0]) / period_s)),
                                          int(np.floor((ts[-1] - t_a) / period_s)) + 1)
        keep = set(np.unique(nearest_index(ts, grid)).tolist())
        north = east = dt = 0.0
        moved = False
        for q, s in enumerate(ss):
            if s.move is not None and s.move.has_vector:
                north, east, dt = north + s.move.north, east + s.move.east, dt + s.move.dt
                moved = True
            if q not in keep:
                continue
            if moved and dt > 0:
                s = NavSample(s.id, s.t, s.heading, s.depth, s.speed, s.gps, Move(dt=dt, north=north, east=east))
            out.append(s)
            north = east = dt = 0.0
            moved = False
    return out


def nearest_index(ts: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index into the sorted, non-empty ``ts`` of the element nearest to each of ``t``."""
    if len(ts) == 1:
        return np.zeros(len(t), np.int64)
    k = np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)
    return np.where(np.abs(ts[k - 1] - t) <= np.abs(ts[k] - t), k - 1, k)
