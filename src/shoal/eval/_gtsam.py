"""The GTSAM peer: the whole log as a factor graph of poses, odometry and ranges, as a GTSAM user builds it.

The graph is :func:`shoal.io.pyfg.pose_graph`'s (what ``shoal export --to
pyfg`` writes): a ``Pose2`` (north, east, heading) per robot at each of its
heartbeats and each end of a range it took part in, so every range joins the
two robots at its own times; between a robot's consecutive poses a
``BetweenFactorPose2`` from its dead reckoning (speed along compass heading);
per range a ``RangeFactorPose2`` on the horizontal range, Huber-robust; per
pose a loose prior holding its heading to the compass; one prior fixing the
origin robot's first position (the gauge).

* **batch**: Levenberg-Marquardt on the whole graph (a smoothed estimate);
* **incremental**: ISAM2, fed cycle by cycle with the poses and the factors
  whose data were sent (in a heartbeat) before the cycle's centre, where it
  estimates the configuration (a live estimate: each from the data up to its time).

Initial guess: classical MDS of the first cycles' ranges gives the robots'
starting points up to a rotation and a reflection; each robot's dead reckoning
continues from its point.  The 2 x 12 reflections and rotations (30 degree
steps) are tried: the batch solves from the 3 with the smallest graph error
and keeps the solution with the smallest error.  ISAM2 starts after ``warmup`` cycles,
solved in one batch from each of the 24 starts, the solution with the smallest
error handed on; it gives no estimate before.
Each cycle's configuration is the poses interpolated at the cycle's centre
(carried on by dead reckoning past a robot's last pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["TrackEstimate", "gtsam_track"]

#: Huber threshold on the ranges, in standard deviations (95 % efficiency), as the snapshot factor graph
HUBER_K = 1.345
#: a loose prior's standard deviation on what it does not hold (m): no information
FREE_M = 1e4


@dataclass(frozen=True)
class TrackEstimate:
    """Positions of every robot at each cycle's centre.

    Attributes
    ----------
    ids : ndarray of int, shape (n,)
    cycle : ndarray of int, shape (k,)
        Cycle indices (those estimated).
    t_s : ndarray, shape (k,)
        Cycle centres, seconds.
    positions : ndarray, shape (k, n, 2)
        (north, east), metres, in the graph's frame.
    depth_m : ndarray, shape (k, n)
    """

    ids: np.ndarray
    cycle: np.ndarray
    t_s: np.ndarray
    positions: np.ndarray
    depth_m: np.ndarray


def _interp_poses(g, xy: np.ndarray, t: float, ep=None) -> np.ndarray:
    """Each robot's (north, east) at ``t``: linear between its poses (NaN rows: poses not estimated).

    Beyond a robot's estimated poses, its dead reckoning (``ep``) carries the
    nearest one on (held where it has none).
    """
    out = np.full((len(g.ids), 2), np.nan)
    for i in range(len(g.ids)):
        m = (g.pose_robot == i) & np.isfinite(xy[:, 0])
        if m.any():
            ts = g.pose_t[m]
            out[i] = [np.interp(t, ts, xy[m, 0]), np.interp(t, ts, xy[m, 1])]
            if ep is not None and (t > ts[-1] or t < ts[0]):
                edge = ts[-1] if t > ts[-1] else ts[0]
                d = ep.dead_reckon(np.array([i, i]), np.array([edge, t]))
                if np.all(np.isfinite(d)):
                    out[i] += d[1] - d[0]
    return out


def _start_points(heartbeats, ep, n_first: int):
    """Classical MDS of the first cycle with enough pairs: (positions (n, 2), centre time) or None."""
    from shoal.eval.peers import classical_mds, cycle_ranges

    for cyc in cycle_ranges(heartbeats)[:max(1, n_first)]:
        if len(cyc.ids) == ep.n_robots:
            return classical_mds(cyc.horizontal_m), cyc.t_s
    return None


def gtsam_track(heartbeats, *, incremental: bool = False, origin: int | None = None, sigma_r_m: float = 0.1,
                sigma_heading_deg: float = 2.0, warmup: int = 3, extra_iterations: int = 2) -> TrackEstimate:
    """Solve a log as a GTSAM factor graph (batch LM or ISAM2); positions at each cycle's centre.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    incremental : bool
        ISAM2 fed cycle by cycle (live) instead of one batch solve (smoothed).
    origin : int, optional
        Robot id whose first position is held (default: the smallest id).
    sigma_r_m : float
        Range noise standard deviation, metres.
    sigma_heading_deg : float
        Compass noise, degrees.
    warmup : int
        ISAM2: cycles gathered before its first estimate (solved in one batch, then incremental).
    extra_iterations : int
        ISAM2: relinearising iterations after each cycle's update.

    Raises
    ------
    ValueError
        No cycle in which every robot has ranges (no starting shape).
    """
    import gtsam

    from shoal.io.pyfg import pose_graph
    from shoal.solve.epochs import build_epochs

    hbs = list(heartbeats)
    ep = build_epochs(hbs)
    g = pose_graph(hbs, sigma_range_m=sigma_r_m, sigma_heading_deg=sigma_heading_deg)
    o = 0 if origin is None else ep.index_of(origin)
    start = _start_points(hbs, ep, warmup)
    if start is None:
        raise ValueError("no cycle in which every robot has ranges: no starting shape")
    X0, t0 = start
    dr = g.pose_xy                                   # dead reckoning from (0, 0) per robot
    dr_at_t0 = _interp_poses(g, dr, t0)
    heading = np.nan_to_num(g.pose_heading)
    compass_known = np.isfinite(g.pose_heading)

    Huber = gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K)
    range_noise = gtsam.noiseModel.Robust.Create(Huber, gtsam.noiseModel.Isotropic.Sigma(1, sigma_r_m))
    compass_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([FREE_M, FREE_M, math.radians(sigma_heading_deg)]))
    gauge_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, FREE_M]))
    first_of = {i: int(np.flatnonzero(g.pose_robot == i)[0]) for i in range(len(g.ids)) if (g.pose_robot == i).any()}

    def initial(Q: np.ndarray, rows) -> "gtsam.Values":
        start_xy = X0 @ Q.T
        v = gtsam.Values()
        for q in rows:
            i = int(g.pose_robot[q])
            x, y = start_xy[i] + dr[q] - dr_at_t0[i]
            v.insert(int(q), gtsam.Pose2(float(x), float(y), float(heading[q])))
        return v

    def factors(pose_sel: np.ndarray, odo_sel: np.ndarray, range_sel: np.ndarray) -> "gtsam.NonlinearFactorGraph":
        fg = gtsam.NonlinearFactorGraph()
        for q in np.flatnonzero(pose_sel):
            if compass_known[q]:
                fg.add(gtsam.PriorFactorPose2(int(q), gtsam.Pose2(0.0, 0.0, float(heading[q])), compass_noise))
            if q == first_of.get(o):
                fg.add(gtsam.PriorFactorPose2(int(q), gtsam.Pose2(0.0, 0.0, 0.0), gauge_noise))
        for k in np.flatnonzero(odo_sel):
            dx, dy, dth = g.odo_delta[k]
            fg.add(gtsam.BetweenFactorPose2(int(g.odo_from[k]), int(g.odo_to[k]),
                                            gtsam.Pose2(float(dx), float(dy), float(dth)),
                                            gtsam.noiseModel.Diagonal.Sigmas(np.asarray(g.odo_sigma[k], float))))
        for k in np.flatnonzero(range_sel):
            fg.add(gtsam.RangeFactorPose2(int(g.range_rx[k]), int(g.range_tx[k]), float(g.range_horizontal[k]),
                                          range_noise))
        return fg

    rotations = [np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) @ np.diag([1.0, s])
                 for s in (1.0, -1.0) for a in np.deg2rad(np.arange(0, 360, 30))]

    centres = 0.5 * (ep.boundaries[:-1] + ep.boundaries[1:])
    end_t = centres          # live: the estimate of a cycle's centre from the data up to it (DESIGN.md)

    def pose_xy_of(values, rows) -> np.ndarray:
        out = np.full((g.n_poses, 2), np.nan)
        for q in rows:
            p = values.atPose2(int(q))
            out[q] = (p.x(), p.y())
        return out

    cyc_out, t_out, pos_out = [], [], []
    if not incremental:
        rows = np.arange(g.n_poses)
        fg = factors(np.ones(g.n_poses, bool), np.ones(len(g.odo_from), bool), np.ones(len(g.range_rx), bool))
        starts = sorted((initial(Q, rows) for Q in rotations), key=fg.error)[:3]   # the 3 best starts, solved
        res = min((gtsam.LevenbergMarquardtOptimizer(fg, v0, gtsam.LevenbergMarquardtParams()).optimize()
                   for v0 in starts), key=fg.error)
        xy = pose_xy_of(res, rows)
        for k, t in enumerate(centres):
            cyc_out.append(k); t_out.append(t); pos_out.append(_interp_poses(g, xy, t, ep))
    else:
        isam = gtsam.ISAM2(gtsam.ISAM2Params())
        in_pose = np.zeros(g.n_poses, bool)
        in_odo = np.zeros(len(g.odo_from), bool)
        in_rng = np.zeros(len(g.range_rx), bool)
        latest = None
        for k, t_end in enumerate(end_t):
            pose_now = g.pose_t < t_end
            odo_now = pose_now[g.odo_from] & pose_now[g.odo_to]
            rng_now = pose_now[g.range_rx] & pose_now[g.range_tx] & (g.range_sent_t < t_end)
            if k + 1 < warmup and k + 1 < len(end_t):
                continue
            new_pose, new_odo, new_rng = pose_now & ~in_pose, odo_now & ~in_odo, rng_now & ~in_rng
            fg = factors(new_pose, new_odo, new_rng)
            rows = np.flatnonzero(new_pose)
            if latest is None:   # the first cycles: solved in one batch from every start, the best to ISAM2
                sols = [gtsam.LevenbergMarquardtOptimizer(fg, initial(Q, rows), gtsam.LevenbergMarquardtParams())
                        .optimize() for Q in rotations]
                v = min(sols, key=fg.error)
            else:   # the new poses continue each robot's latest estimate by its dead reckoning
                v = gtsam.Values()
                for q in rows:
                    i = int(g.pose_robot[q])
                    prev = np.flatnonzero(in_pose & (g.pose_robot == i))
                    if prev.size:
                        p = latest.atPose2(int(prev[-1]))
                        x, y = np.array([p.x(), p.y()]) + dr[q] - dr[prev[-1]]
                    else:
                        x, y = _interp_poses(g, pose_xy_of(latest, np.flatnonzero(in_pose)), g.pose_t[q])[i]
                        x, y = (0.0, 0.0) if not np.isfinite(x) else (x, y)
                    v.insert(int(q), gtsam.Pose2(float(x), float(y), float(heading[q])))
            isam.update(fg, v)
            for _ in range(extra_iterations):
                isam.update()
            in_pose |= new_pose
            in_odo |= new_odo
            in_rng |= new_rng
            latest = isam.calculateEstimate()
            xy = pose_xy_of(latest, np.flatnonzero(in_pose))
            cyc_out.append(k); t_out.append(centres[k]); pos_out.append(_interp_poses(g, xy, centres[k], ep))
    depth = ep.depth(np.arange(ep.n_robots)[None, :].repeat(len(t_out), 0),
                     np.asarray(t_out)[:, None].repeat(ep.n_robots, 1)) if t_out else np.zeros((0, ep.n_robots))
    return TrackEstimate(np.asarray(ep.ids), np.asarray(cyc_out, np.int64), np.asarray(t_out, float),
                         np.asarray(pos_out, float).reshape(len(t_out), ep.n_robots, 2), depth)
