"""The GTSAM peer: the whole log as a factor graph of poses, odometry and ranges, as a GTSAM user builds it.

The graph is :func:`shoal.io.pyfg.pose_graph`'s (what ``shoal export --to
pyfg`` writes): a ``Pose2`` (north, east, heading) per robot at each of its
heartbeats and each end of a range it took part in, so every range joins the
two robots at its own times, however many ranges a heartbeat carries and
whatever the schedule; between a robot's consecutive poses a
``BetweenFactorPose2`` from its dead reckoning (speed along compass heading);
per range a ``RangeFactorPose2`` on the horizontal range, Huber-robust; per
pose a loose prior holding its heading to the compass; one prior fixing the
origin robot's first position (the gauge).

The log is cut into cycles (:func:`shoal.solve.epochs.build_epochs`: the TDMA
cycle, or ``period_s``); a cycle's centre is where an estimate is reported.

* **incremental**: ISAM2, fed cycle by cycle with the poses before the
  cycle's centre and the factors whose data were sent (in a heartbeat) before
  it; it estimates the configuration at the centre (a live estimate: each
  from the data up to its time).
* **batch**: Levenberg-Marquardt on the whole graph, started from the
  incremental pass's last estimate of every pose (a smoothed estimate).

Warm-up and starting point: the incremental pass begins at the first cycle,
from the ``warmup``-th on, by whose centre every robot has been ranged with at
least three others (all the others in a swarm of three): with two, a robot
may sit at the mirror image of itself across its partners, and ISAM2 would
carry it there (in TDMA logs, cycle ``warmup - 1``).  Classical MDS of each
pair's median horizontal range so far gives the robots' points up to a
rotation and a reflection; each robot's dead reckoning continues from its
point.  Of 72 rotations (5 degree steps) of each reflection, the two with
the smallest range error are solved in one batch on the warm-up graph, and
the solution with the smallest graph error is handed to ISAM2; there is no
estimate before it.  After the warm-up, new poses continue each robot's
latest estimate by its dead reckoning.  Each cycle's configuration is the poses
interpolated at the cycle's centre (carried on by dead reckoning past a robot's
last pose).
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
#: rotations of the starting shape ranked per reflection (degrees apart)
START_STEP_DEG = 5.0
#: starts solved per reflection on the warm-up graph
STARTS_PER_REFLECTION = 2
#: others a robot must have been ranged with before the first estimate (fewer in a smaller swarm: all of them)
MIN_PARTNERS = 3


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


def _interp_poses(g, xy: np.ndarray, ts: np.ndarray, ep) -> np.ndarray:
    """Each robot's (north, east) at times ``ts``: linear between its estimated poses.

    Beyond a robot's estimated poses (rows of ``xy`` that are finite), its
    dead reckoning (``ep``'s) carries the nearest one on.  NaN for a robot
    without an estimated pose.

    Returns
    -------
    ndarray, shape (len(ts), n_robots, 2)
    """
    ts = np.asarray(ts, float)
    out = np.full((ts.size, len(g.ids), 2), np.nan)
    for i in range(len(g.ids)):
        m = np.flatnonzero((g.pose_robot == i) & np.isfinite(xy[:, 0]))
        if not m.size:
            continue
        tp = g.pose_t[m]
        out[:, i, 0] = np.interp(ts, tp, xy[m, 0])
        out[:, i, 1] = np.interp(ts, tp, xy[m, 1])
        for edge, beyond in ((tp[0], ts < tp[0]), (tp[-1], ts > tp[-1])):
            if beyond.any():
                d = ep.dead_reckon(np.full(int(beyond.sum()) + 1, i), np.r_[edge, ts[beyond]])
                out[beyond, i] += np.where(np.isfinite(d[1:] - d[0]), d[1:] - d[0], 0.0)
    return out


def _start_shape(g, rng_sel: np.ndarray, min_partners: int = MIN_PARTNERS):
    """Classical MDS of the selected ranges: (positions (n, 2), median range time) or None.

    None unless every robot is paired with ``min_partners`` others (fewer
    robots: all of them) and the pairs connect every robot.  Each pair's
    median horizontal range over the selection.
    """
    from shoal.geometry import classical_mds, complete_distances

    n = len(g.ids)
    a, b = g.pose_robot[g.range_rx], g.pose_robot[g.range_tx]
    sel = rng_sel & (a != b) & np.isfinite(g.range_horizontal)
    if not sel.any():
        return None
    lo, hi = np.minimum(a[sel], b[sel]), np.maximum(a[sel], b[sel])
    key = lo * n + hi
    D = np.full((n, n), np.nan)
    h = g.range_horizontal[sel]
    for k in np.unique(key):
        i, j = divmod(int(k), n)
        D[i, j] = D[j, i] = float(np.median(h[key == k]))
    np.fill_diagonal(D, 0.0)
    partners = np.isfinite(D).sum(axis=1) - 1
    if np.any(partners < min(min_partners, n - 1)):
        return None
    try:
        return classical_mds(complete_distances(D)), float(np.median(g.range_t[sel]))
    except ValueError:   # not connected
        return None


def _rotations() -> list[np.ndarray]:
    """Every rotation of the starting shape at :data:`START_STEP_DEG`, each reflection: 2 x 72 matrices."""
    return [np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) @ np.diag([1.0, s])
            for s in (1.0, -1.0) for a in np.deg2rad(np.arange(0.0, 360.0, START_STEP_DEG))]


def _huber(u: np.ndarray) -> np.ndarray:
    """GTSAM's Huber loss of whitened residuals (:data:`HUBER_K`)."""
    a = np.abs(u)
    return np.where(a <= HUBER_K, 0.5 * u ** 2, HUBER_K * a - 0.5 * HUBER_K ** 2)


def gtsam_track(heartbeats, *, incremental: bool = False, origin: int | None = None, range_noise_m: float = 0.1,
                compass_noise_deg: float = 2.0, warmup: int = 3, extra_iterations: int = 2,
                period_s: float | None = None) -> TrackEstimate:
    """Solve a log as a GTSAM factor graph (batch LM or ISAM2); positions at each cycle's centre.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    incremental : bool
        ISAM2 fed cycle by cycle (live) instead of one batch solve (smoothed).
    origin : int, optional
        Robot id whose first position is held (default: the smallest id).
    range_noise_m : float
        Range noise standard deviation, metres.
    compass_noise_deg : float
        Compass noise, degrees.
    warmup : int
        Cycles gathered at least before the first estimate (solved in one batch, then incremental).
    extra_iterations : int
        ISAM2: relinearising iterations after each cycle's update.
    period_s : float, optional
        Cycle (s): estimates at the centres of cycles of this length, and the
        odometry floor's interval (default: the log's TDMA cycle, or its
        median heartbeat interval, :func:`shoal.solve.epochs.build_epochs`).

    Raises
    ------
    ValueError
        No cycle by which every robot has been ranged with three others (no starting shape).
    """
    import gtsam

    from shoal.io.pyfg import pose_graph
    from shoal.solve.epochs import build_epochs

    hbs = list(heartbeats)
    ep = build_epochs(hbs, period_s=period_s)
    g = pose_graph(hbs, range_noise_m=range_noise_m, compass_noise_deg=compass_noise_deg, period_s=ep.period_s)
    n, n_poses = len(g.ids), g.n_poses
    o = 0 if origin is None else ep.index_of(origin)
    dr = g.pose_xy                                   # dead reckoning from (0, 0) per robot
    heading = np.nan_to_num(g.pose_heading)
    compass_known = np.isfinite(g.pose_heading)
    robot_of = g.pose_robot                          # a robot's poses: consecutive rows, in time order

    Huber = gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K)
    range_noise = gtsam.noiseModel.Robust.Create(Huber, gtsam.noiseModel.Isotropic.Sigma(1, range_noise_m))
    compass_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([FREE_M, FREE_M, math.radians(compass_noise_deg)]))
    gauge_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, FREE_M]))
    gauge_pose = int(np.flatnonzero(robot_of == o)[0]) if (robot_of == o).any() else -1

    def values(rows: np.ndarray, xy: np.ndarray) -> "gtsam.Values":
        v = gtsam.Values()
        for q in rows:
            v.insert(int(q), gtsam.Pose2(float(xy[q, 0]), float(xy[q, 1]), float(heading[q])))
        return v

    def factors(pose_sel: np.ndarray, odo_sel: np.ndarray, range_sel: np.ndarray) -> "gtsam.NonlinearFactorGraph":
        fg = gtsam.NonlinearFactorGraph()
        for q in np.flatnonzero(pose_sel):
            if compass_known[q]:
                fg.add(gtsam.PriorFactorPose2(int(q), gtsam.Pose2(0.0, 0.0, float(heading[q])), compass_noise))
            if q == gauge_pose:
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

    def warm_start(pose_sel: np.ndarray, odo_sel: np.ndarray, rng_sel: np.ndarray, shape):
        """The warm-up graph solved from the best starts: (factor graph, solution)."""
        X0, t0 = shape
        rows = np.flatnonzero(pose_sel)
        dr_t0 = _interp_poses(g, dr, np.array([t0]), ep)[0]
        rel = dr[rows] - dr_t0[robot_of[rows]]                  # each pose's dead reckoning from its robot's t0
        Qs = np.array(_rotations())
        pts = np.full((len(Qs), n_poses, 2), np.nan)
        pts[:, rows] = np.einsum("rij,nj->rni", Qs, X0)[:, robot_of[rows]] + rel[None]
        k = np.flatnonzero(rng_sel)
        d = np.linalg.norm(pts[:, g.range_rx[k]] - pts[:, g.range_tx[k]], axis=-1)
        cost = _huber((d - g.range_horizontal[k][None]) / range_noise_m).sum(axis=1)
        half = len(Qs) // 2
        best = [s * half + int(j) for s in (0, 1) for j in np.argsort(cost[s * half:(s + 1) * half])
                [:STARTS_PER_REFLECTION]]
        fg = factors(pose_sel, odo_sel, rng_sel)
        sols = [gtsam.LevenbergMarquardtOptimizer(fg, values(rows, pts[b]), gtsam.LevenbergMarquardtParams())
                .optimize() for b in best]
        return fg, min(sols, key=fg.error)

    centres = 0.5 * (ep.boundaries[:-1] + ep.boundaries[1:])
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    whole = gtsam.NonlinearFactorGraph()
    in_pose = np.zeros(n_poses, bool)
    in_odo = np.zeros(len(g.odo_from), bool)
    in_rng = np.zeros(len(g.range_rx), bool)
    last_xy = np.full((n_poses, 2), np.nan)     # estimate of each robot's latest pose in the graph (its row)
    last_of = np.full(n, -1)                    # each robot's latest pose in the graph
    cyc_out, t_out, pos_out = [], [], []
    steps: list = list(enumerate(centres))
    if not incremental:
        steps.append((None, math.inf))          # the batch: every pose and factor, after the last cycle
    started = False
    for k, t_end in steps:
        pose_now = g.pose_t < t_end
        odo_now = pose_now[g.odo_from] & pose_now[g.odo_to]
        rng_now = pose_now[g.range_rx] & pose_now[g.range_tx] & (g.range_sent_t < t_end)
        if not started:
            if k is not None and k + 1 < warmup and k + 1 < len(centres):
                continue
            shape = _start_shape(g, rng_now)
            if shape is None:
                continue
            fg, sol = warm_start(pose_now, odo_now, rng_now, shape)
            isam.update(fg, sol)
            new_pose, new_odo, new_rng = pose_now, odo_now, rng_now
            started = True
        else:
            new_pose, new_odo, new_rng = pose_now & ~in_pose, odo_now & ~in_odo, rng_now & ~in_rng
            fg = factors(new_pose, new_odo, new_rng)
            rows = np.flatnonzero(new_pose)
            # a new pose continues its robot's latest estimate by the dead reckoning in between
            anchor = last_of[robot_of[rows]]
            xy = np.zeros((n_poses, 2))
            has = anchor >= 0
            xy[rows[has]] = last_xy[anchor[has]] + dr[rows[has]] - dr[anchor[has]]
            if (~has).any():   # a robot new to the graph: at the origin robot's latest estimate
                xy[rows[~has]] = last_xy[last_of[o]] if last_of[o] >= 0 else 0.0
            isam.update(fg, values(rows, xy))
        for _ in range(extra_iterations):
            isam.update()
        whole.push_back(fg)
        in_pose |= new_pose
        in_odo |= new_odo
        in_rng |= new_rng
        added = np.flatnonzero(new_pose)
        np.maximum.at(last_of, robot_of[added], added)     # rows grow in time within a robot: the latest is the largest
        for i in range(n):
            if last_of[i] >= 0:
                p = isam.calculateEstimatePose2(int(last_of[i]))
                last_xy[last_of[i]] = (p.x(), p.y())
        if incremental:
            ts = np.array([centres[k]])
            xy_last = np.full((n_poses, 2), np.nan)
            xy_last[last_of[last_of >= 0]] = last_xy[last_of[last_of >= 0]]
            pos_out.append(_interp_poses(g, xy_last, ts, ep)[0])
            cyc_out.append(k)
            t_out.append(centres[k])
    if not started:
        raise ValueError("no cycle by which every robot has been ranged with three others (all the others in a swarm of three): no starting shape")
    if not incremental:
        start = isam.calculateEstimate()
        res = gtsam.LevenbergMarquardtOptimizer(whole, start, gtsam.LevenbergMarquardtParams()).optimize()
        xy = np.full((n_poses, 2), np.nan)
        xy[np.flatnonzero(in_pose)] = gtsam.utilities.extractPose2(res)[:, :2]   # in key order: the pose rows
        pos_out = list(_interp_poses(g, xy, centres, ep))
        cyc_out, t_out = list(range(len(centres))), list(centres)
    depth = ep.depth(np.arange(ep.n_robots)[None, :].repeat(len(t_out), 0),
                     np.asarray(t_out)[:, None].repeat(ep.n_robots, 1)) if t_out else np.zeros((0, ep.n_robots))
    return TrackEstimate(np.asarray(ep.ids), np.asarray(cyc_out, np.int64), np.asarray(t_out, float),
                         np.asarray(pos_out, float).reshape(len(t_out), ep.n_robots, 2), depth)
