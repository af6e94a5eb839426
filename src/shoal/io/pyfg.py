"""PyFactorGraph text files (``.pyfg``): the format of the range-aided SLAM benchmarks (CORA, GTSAM users).

A ``.pyfg`` file is a factor graph, one item a line, fields separated by
single spaces (as ``py_factor_graph.io.pyfg_text`` reads and writes them)::

    VERTEX_SE2 t A0 x y theta                    pose of robot A, its pose 0, at time t
    VERTEX_SE3:QUAT t A0 x y z qx qy qz qw       the same in 3-D
    VERTEX_XY L0 x y / VERTEX_XYZ L0 x y z       a landmark (static beacon)
    EDGE_SE2 t A0 A1 dx dy dtheta c11 c12 c13 c22 c23 c33          odometry: A1 in A0's frame, covariance
    EDGE_SE3:QUAT t A0 A1 dx dy dz qx qy qz qw c11 ... c66 (21)    the same in 3-D
    EDGE_RANGE t A3 B5 r variance                range between two poses (or a pose and a landmark)
    VERTEX_SE2:PRIOR, VERTEX_XY:PRIOR, ...       priors

Pose names are one capital letter per robot (``A`` to ``Z`` without ``L``, which
names landmarks) and the pose's index; covariances are upper triangles, row by
row, translation before rotation.  ``docs/formats.md`` says what maps to what
between a heartbeat log and a factor graph, and what each way loses.

* :func:`pose_graph` -- the factor graph of a heartbeat log (one pose per
  heartbeat and per range end, odometry between a robot's consecutive poses,
  a range factor per range), also what the GTSAM peer of ``shoal compare`` solves;
* :func:`write_pyfg` -- that graph as a ``.pyfg`` file;
* :func:`read_pyfg` -- a ``.pyfg`` file as heartbeats (and the truth its vertices hold).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from shoal.errors import LogFormatError
from shoal.io._assemble import NavSample, RangeSample, nearest_index, assemble_heartbeats, decimate
from shoal.io._text import read_utf8
from shoal.model import Heartbeat, Move

__all__ = ["PoseGraph", "PyfgRead", "ROBOT_LETTERS", "pose_graph", "read_pyfg", "write_pyfg"]

#: PyFactorGraph's robot letters, in order (``L`` names landmarks)
ROBOT_LETTERS = tuple(chr(c) for c in range(ord("A"), ord("Z") + 1) if chr(c) != "L")
#: id of landmark ``L<k>`` in a log read from a ``.pyfg`` file: ``LANDMARK_ID0 + k``
LANDMARK_ID0 = len(ROBOT_LETTERS)


# --------------------------------------------------------------------------------------------- the graph


@dataclass(frozen=True)
class PoseGraph:
    """The factor graph of a heartbeat log: poses, odometry between them, ranges between them.

    Attributes
    ----------
    ids : ndarray of int, shape (n_robots,)
        Robot ids, sorted; ``robot`` arrays below index into it.
    pose_robot, pose_t : ndarray, shape (n_poses,)
        Each pose's robot and time (s); a robot's poses are consecutive rows, in time order.
    pose_index : ndarray of int, shape (n_poses,)
        The pose's index along its robot's chain (``A<index>``).
    pose_xy : ndarray, shape (n_poses, 2)
        (north, east) of the pose, metres: the truth where given, else the
        robot's dead reckoning from (0, 0) (a starting guess, not a truth).
    pose_heading : ndarray, shape (n_poses,)
        Heading at the pose, radians clockwise from north (NaN: not known).
    pose_depth : ndarray, shape (n_poses,)
        Depth at the pose, metres (0 where not known).
    odo_from, odo_to : ndarray of int, shape (n_odo,)
        Pose rows joined by an odometry factor (consecutive poses of one robot).
    odo_delta : ndarray, shape (n_odo, 3)
        ``(dx, dy, dtheta)``: the motion from ``odo_from`` to ``odo_to`` in the
        first pose's frame (x along its heading, y to its right), metres and radians.
    odo_sigma : ndarray, shape (n_odo, 3)
        Standard deviations of the three, metres and radians.
    range_rx, range_tx : ndarray of int, shape (n_ranges,)
        Pose rows of the receiver (at the arrival time) and the transmitter (at the ping's emission).
    range_t : ndarray, shape (n_ranges,)
        Arrival time (s).
    range_sent_t : ndarray, shape (n_ranges,)
        Emission time of the heartbeat that carried the range (s): when the swarm could know it.
    range_r, range_horizontal : ndarray, shape (n_ranges,)
        The slant range and its horizontal part ``sqrt(r^2 - dz^2)``, metres.
    range_noise_m : float
    """

    ids: np.ndarray
    pose_robot: np.ndarray
    pose_t: np.ndarray
    pose_index: np.ndarray
    pose_xy: np.ndarray
    pose_heading: np.ndarray
    pose_depth: np.ndarray
    odo_from: np.ndarray
    odo_to: np.ndarray
    odo_delta: np.ndarray
    odo_sigma: np.ndarray
    range_rx: np.ndarray
    range_tx: np.ndarray
    range_t: np.ndarray
    range_sent_t: np.ndarray
    range_r: np.ndarray
    range_horizontal: np.ndarray
    range_noise_m: float

    @property
    def n_poses(self) -> int:
        return len(self.pose_t)


def _heading_at(ts: np.ndarray, hs_deg: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Heading (rad) at times ``t``, interpolated on the circle between samples; NaN without samples."""
    if ts.size == 0:
        return np.full(len(t), np.nan)
    un = np.unwrap(np.deg2rad(hs_deg))
    return np.mod(np.interp(t, ts, un), 2 * np.pi)


def _truth_at(truth, ids: np.ndarray, robot: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Absolute (north, east) of robots at times from a truth table, linear in time (held beyond its ends)."""
    tt, tid = np.asarray(truth["t"], float), np.asarray(truth["id"])
    out = np.zeros((len(t), 2))
    for i in np.unique(robot):
        sel = tid == ids[i]
        if not sel.any():
            raise ValueError(f"robot {int(ids[i])} has no rows in the truth table")
        o = np.argsort(tt[sel], kind="stable")
        m = robot == i
        for c, col in enumerate(("north", "east")):
            out[m, c] = np.interp(t[m], tt[sel][o], np.asarray(truth[col], float)[sel][o])
    return out


def pose_graph(heartbeats: Sequence[Heartbeat], *, truth=None, range_noise_m: float = 0.1,
               compass_noise_deg: float = 2.0, odo_floor_m: float = 0.15, odo_frac: float = 0.05,
               max_speed_mps: float = 1.2, merge_s: float = 1e-3, sound_speed_mps: float = 1500.0,
               period_s: float | None = None) -> PoseGraph:
    """The factor graph of a heartbeat log, every range at its own time.

    Each robot has a pose at each of its heartbeats, at each arrival of a ping
    it ranged, and at each emission of a ping it was ranged by (``t - r / c``);
    poses closer than ``merge_s`` are one.  Between consecutive poses of a
    robot, odometry from its speed along its heading (dead reckoning,
    :meth:`shoal.solve.epochs.Epochs.dead_reckon`); for a robot without speed,
    no displacement with a standard deviation of ``max_speed_mps`` times the interval.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    truth : Table, optional
        Truth table (``t,id,north,east,down``): the poses' positions, interpolated in time.
    range_noise_m : float
        Range noise standard deviation, metres.
    compass_noise_deg : float
        Compass noise, degrees (the heading change has ``sqrt(2)`` times it).
    odo_floor_m, odo_frac : float
        Odometry translation standard deviation (m): ``odo_floor_m`` per cycle
        of the log (growing with the square root of the interval) and
        ``odo_frac`` of the distance, added in quadrature.
    max_speed_mps : float
        Bounds the unknown displacement of a robot without speed (m/s).
    merge_s : float
        Poses of one robot closer than this are one (s).
    sound_speed_mps : float
        For the ping's emission time ``t - r / c``.
    period_s : float, optional
        The cycle of ``odo_floor_m`` (s); default the log's
        (:func:`shoal.solve.epochs.build_epochs`).
    """
    from shoal.solve.epochs import build_epochs

    ep = build_epochs(heartbeats, sound_speed_mps=sound_speed_mps, period_s=period_s)
    R = ep.ranges
    n = ep.n_robots
    rows_robot, rows_t = [], []
    for i in range(n):
        ts = np.unique(ep.hb_t[ep.hb_robot == i])          # the heartbeats' own times are kept as they are
        more = np.sort(np.concatenate([R.t_rx[R.rx == i], R.t_tx[R.tx == i]]))
        if more.size:
            if ts.size:
                k = np.clip(np.searchsorted(ts, more), 1, ts.size) - 1
                near = np.minimum(np.abs(more - ts[k]), np.abs(more - ts[np.minimum(k + 1, ts.size - 1)]))
                more = more[near >= merge_s]
            keep = np.r_[True, np.diff(more) >= merge_s] if more.size else np.zeros(0, bool)
            ts = np.sort(np.concatenate([ts, more[keep]]))
        rows_robot.append(np.full(ts.size, i))
        rows_t.append(ts)
    pose_robot = np.concatenate(rows_robot).astype(np.int64)
    pose_t = np.concatenate(rows_t)
    starts = np.r_[0, np.cumsum([len(t) for t in rows_t])]
    pose_index = np.concatenate([np.arange(len(t)) for t in rows_t]).astype(np.int64)

    def row_of(robot: np.ndarray, t: np.ndarray) -> np.ndarray:
        out = np.empty(len(robot), np.int64)
        for i in range(n):
            m = robot == i
            if m.any():
                out[m] = starts[i] + nearest_index(rows_t[i], t[m])
        return out

    heading = np.full(pose_t.size, np.nan)
    dr = ep.dead_reckon(pose_robot, pose_t)
    for i in range(n):
        sel = slice(starts[i], starts[i + 1])
        m = (ep.hb_robot == i) & np.isfinite(ep.heading_deg)
        heading[sel] = _heading_at(ep.hb_t[m], ep.heading_deg[m], pose_t[sel])
    depth = ep.depth(pose_robot, pose_t)
    if truth is not None:
        xy = _truth_at(truth, ep.ids, pose_robot, pose_t)
    else:
        xy = np.where(np.isfinite(dr), dr, 0.0)
        for i in range(n):   # each robot's dead reckoning starts at (0, 0)
            sel = slice(starts[i], starts[i + 1])
            if starts[i + 1] > starts[i]:
                xy[sel] = xy[sel] - xy[starts[i]]
    # odometry between consecutive poses of a robot
    same = pose_robot[1:] == pose_robot[:-1]
    a = np.flatnonzero(same)
    b = a + 1
    d_ne = dr[b] - dr[a]
    known = np.all(np.isfinite(d_ne), axis=1)
    d_ne = np.where(known[:, None], d_ne, 0.0)
    psi = np.where(np.isfinite(heading[a]), heading[a], 0.0)
    c, s = np.cos(psi), np.sin(psi)
    dx = c * d_ne[:, 0] + s * d_ne[:, 1]
    dy = -s * d_ne[:, 0] + c * d_ne[:, 1]
    dth = np.angle(np.exp(1j * (np.nan_to_num(heading[b]) - np.nan_to_num(heading[a]))))
    dist = np.hypot(dx, dy)
    gap = pose_t[b] - pose_t[a]
    floor = odo_floor_m * np.sqrt(gap / ep.period_s)          # odo_floor_m per cycle, a random walk in time
    sig_t = np.where(known, np.hypot(floor, odo_frac * dist), max_speed_mps * gap + floor)
    h_known = np.isfinite(heading[a]) & np.isfinite(heading[b])
    sig_th = np.where(h_known, math.sqrt(2.0) * math.radians(compass_noise_deg), math.pi)
    # ranges: receiver's pose at the arrival, transmitter's at the emission
    rx = row_of(R.rx, R.t_rx)
    tx = row_of(R.tx, R.t_tx)
    dz = ep.depth(R.rx, R.t_rx) - ep.depth(R.tx, R.t_tx)
    horiz = np.sqrt(np.maximum(R.r ** 2 - dz ** 2, 0.0))
    return PoseGraph(ep.ids, pose_robot, pose_t, pose_index, np.asarray(xy, float), heading, depth,
                     a, b, np.c_[dx, dy, dth], np.c_[sig_t, sig_t, sig_th], rx, tx, R.t_rx.copy(),
                     ep.hb_t[R.carrier] if len(R) else np.zeros(0), R.r.copy(),
                     horiz, float(range_noise_m))


# --------------------------------------------------------------------------------------------- writing


def _letter(k: int, n_robots: int) -> str:
    if n_robots > len(ROBOT_LETTERS):
        raise ValueError(f"a .pyfg file names robots with one letter: at most {len(ROBOT_LETTERS)} robots; "
                         f"the log has {n_robots}")
    return ROBOT_LETTERS[k]


def _upper(cov_diag: Sequence[float]) -> list[float]:
    """Upper triangle, row by row, of the diagonal matrix with ``cov_diag`` on its diagonal."""
    m = len(cov_diag)
    return [float(cov_diag[i]) if i == j else 0.0 for i in range(m) for j in range(i, m)]


def _f(x: float, p: int = 9) -> str:
    s = f"{x:.{p}f}"
    return "0." + "0" * p if s == "-0." + "0" * p else s


def write_pyfg(path: str | os.PathLike, heartbeats: Sequence[Heartbeat], *, truth=None,
               dim: int | None = None, **graph_options) -> PoseGraph:
    """Write a heartbeat log as a PyFactorGraph text file; returns the graph written.

    Parameters
    ----------
    path : path-like
    heartbeats : sequence of Heartbeat
    truth : Table, optional
        Truth table: the vertices' positions (default: each robot's dead
        reckoning from (0, 0), a starting guess).
    dim : {2, 3}, optional
        2: ``VERTEX_SE2`` poses and horizontal ranges (depth is lost, the
        ranges made horizontal with it); 3: ``VERTEX_SE3:QUAT`` with ``z`` the
        depth (down) and slant ranges.  Default: 3 when the log has depths, else 2.
    **graph_options
        Passed to :func:`pose_graph` (``range_noise_m``, ``odo_floor_m``, ...).

    Raises
    ------
    ValueError
        More than 25 robots (the format names each with one letter), or ``dim`` not 2 or 3.
    """
    hbs = list(heartbeats)
    if dim is None:
        dim = 3 if any(h.depth is not None for h in hbs) else 2
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3; got {dim!r}")
    g = pose_graph(hbs, truth=truth, **graph_options)
    n = len(g.ids)
    names = [f"{_letter(int(r), n)}{int(k)}" for r, k in zip(g.pose_robot, g.pose_index)]
    theta = np.nan_to_num(g.pose_heading)
    lines = []
    for q in range(g.n_poses):
        x, y = g.pose_xy[q]
        if dim == 2:
            lines.append(f"VERTEX_SE2 {_f(g.pose_t[q])} {names[q]} {_f(x)} {_f(y)} {_f(theta[q], 7)}")
        else:
            qz, qw = math.sin(theta[q] / 2), math.cos(theta[q] / 2)
            lines.append(f"VERTEX_SE3:QUAT {_f(g.pose_t[q])} {names[q]} {_f(x)} {_f(y)} {_f(g.pose_depth[q])} "
                         f"{_f(0.0, 7)} {_f(0.0, 7)} {_f(qz, 7)} {_f(qw, 7)}")
    for a, b, (dx, dy, dth), (sx, sy, sth) in zip(g.odo_from, g.odo_to, g.odo_delta, g.odo_sigma):
        if dim == 2:
            cov = " ".join(_f(v) for v in _upper([sx ** 2, sy ** 2, sth ** 2]))
            lines.append(f"EDGE_SE2 {_f(g.pose_t[b])} {names[a]} {names[b]} {_f(dx)} {_f(dy)} {_f(dth, 7)} {cov}")
        else:
            dz = g.pose_depth[b] - g.pose_depth[a]
            cov = " ".join(_f(v) for v in _upper([sx ** 2, sy ** 2, 0.01 ** 2, 1e-6, 1e-6, sth ** 2]))
            lines.append(f"EDGE_SE3:QUAT {_f(g.pose_t[b])} {names[a]} {names[b]} {_f(dx)} {_f(dy)} {_f(dz)} "
                         f"{_f(0.0, 7)} {_f(0.0, 7)} {_f(math.sin(dth / 2), 7)} {_f(math.cos(dth / 2), 7)} {cov}")
    var = _f(g.range_noise_m ** 2)
    r = g.range_horizontal if dim == 2 else g.range_r
    for a, b, t, rr in zip(g.range_rx, g.range_tx, g.range_t, r):
        lines.append(f"EDGE_RANGE {_f(t)} {names[a]} {names[b]} {_f(rr)} {var}")
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")
    return g


# --------------------------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class PyfgRead:
    """What :func:`read_pyfg` made of a ``.pyfg`` file.

    Attributes
    ----------
    heartbeats : tuple of Heartbeat
        One per pose, in emission order.
    truth : dict of str to ndarray
        ``t,id,north,east,down`` of every pose (the vertices' values), for :func:`shoal.write_truth`.
    dim : int
        2 or 3.
    robots : dict of str to int
        Robot letter (and landmark name) to the id it has in the log.
    n_loop_closures : int
        Relative-pose measurements that are not odometry (not between
        consecutive poses of one robot), or pose-to-landmark ones: not kept.
    n_priors : int
        Prior lines: not kept.
    """

    heartbeats: tuple[Heartbeat, ...]
    truth: dict
    dim: int
    robots: dict
    n_loop_closures: int = 0
    n_priors: int = 0


_FIELDS = {  # line type -> (dimension, number of fields after the type)
    "VERTEX_SE2": (2, 5), "VERTEX_SE3:QUAT": (3, 9), "VERTEX_XY": (2, 3), "VERTEX_XYZ": (3, 4),
    "EDGE_SE2": (2, 3 + 3 + 6), "EDGE_SE3:QUAT": (3, 3 + 7 + 21), "EDGE_RANGE": (None, 5),
    "VERTEX_SE2:PRIOR": (2, 2 + 3 + 6), "VERTEX_SE3:QUAT:PRIOR": (3, 2 + 7 + 21),
    "VERTEX_XY:PRIOR": (2, 2 + 2 + 3), "VERTEX_XYZ:PRIOR": (3, 2 + 3 + 6),
    "EDGE_SE2_XY": (2, 3 + 2 + 3), "EDGE_SE3_XYZ": (3, 3 + 3 + 6),
}


def _yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw (rad) of a unit quaternion: the rotation about z."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def read_pyfg(path: str | os.PathLike, *, period_s: float | None = None) -> PyfgRead:
    """Read a PyFactorGraph text file as heartbeats.

    Each pose of robot ``X`` becomes a heartbeat of robot ``ROBOT_LETTERS.index(X)``
    at the pose's time, carrying: ``heading`` -- the heading of the robot's
    first pose (its vertex; PyFG keeps no compass) plus the odometry's
    rotations since; ``move`` -- the odometry's translation since the previous
    pose, turned to north and east, with ``speed`` its length over the
    interval (at a chain's first pose, the speed of the odometry that follows); ``depth`` -- the vertex's ``z`` (3-D files, z down); every range
    measured at the pose (``EDGE_RANGE`` names the receiver first; a landmark
    end is always the transmitter).  Landmark ``L<k>`` becomes robot
    ``LANDMARK_ID0 + k``, sending a heartbeat with speed 0 (and heading 0,
    meaningless at rest) whenever it is ranged.

    Parameters
    ----------
    path : path-like
    period_s : float, optional
        At most one heartbeat per robot every ``period_s`` seconds (a graph
        with a pose at every odometry step, or at every range, would make tiny
        cycles): a robot's heartbeats are its poses nearest to a grid of step
        ``period_s`` through its first pose that another robot ranged (the
        ping it sent; its first pose if none); the ranges of the poses in
        between travel in the next heartbeat, each at its own time, and their
        odometry adds to its ``move`` (its ``speed`` is its own pose's).
        Default: every pose is a heartbeat.

    Raises
    ------
    LogFormatError
        An unknown line type, a wrong number of fields, a value that is not a
        number, an unknown or badly formed pose name, a mix of 2-D and 3-D
        lines, a negative range or variance: file, line and field.
    """
    fname = os.fspath(path)
    text = read_utf8(fname)
    dim: int | None = None
    poses: dict[str, tuple[float, int, int, float, float, float, float]] = {}   # name -> t, robot, k, x, y, z, yaw
    landmarks: dict[str, tuple[float, float, float]] = {}
    odo: dict[tuple[int, int], tuple[float, float, float, float]] = {}           # (robot, k to) -> dx, dy, dz, dyaw
    ranges: list[tuple[int, str, str, float, float]] = []                        # line, a, b, r, t
    n_loop = n_prior = 0

    def bad(lineno, msg, field=None):
        raise LogFormatError(msg, file=fname, line=lineno, field=field)

    def pose_name(lineno, s, field):
        if len(s) < 2 or s[0] not in ROBOT_LETTERS or not s[1:].isdigit():
            bad(lineno, f"{s!r} is not a pose name (a robot letter A-Z but L, then the pose's index)", field)
        return ROBOT_LETTERS.index(s[0]), int(s[1:])

    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        parts = line.split()
        kind = parts[0]
        if kind not in _FIELDS:
            bad(lineno, f"unknown line type {kind!r}; expected one of {', '.join(sorted(_FIELDS))}", "type")
        kdim, nf = _FIELDS[kind]
        if len(parts) - 1 != nf:
            bad(lineno, f"{kind} has {len(parts) - 1} fields; expected {nf}")
        if kdim is not None:
            if dim is None:
                dim = kdim
            elif kdim != dim:
                bad(lineno, f"{kind} is a {kdim}-D line in a {dim}-D file", "type")
        names_at = {"VERTEX_XY": (1,), "VERTEX_XYZ": (1,)}.get(kind, (2, 3) if kind.startswith("EDGE") else (2,))
        if kind.endswith("PRIOR"):
            names_at = (2,)
        num = []
        for k, s in enumerate(parts[1:], start=1):
            if k in names_at:
                continue
            try:
                v = float(s)
            except ValueError:
                bad(lineno, f"is {s!r}; must be a number", f"field {k}")
            if not math.isfinite(v):
                bad(lineno, f"is {s!r}; must be finite", f"field {k}")
            num.append(v)
        if kind.endswith("PRIOR"):
            n_prior += 1
        elif kind in ("VERTEX_SE2", "VERTEX_SE3:QUAT"):
            name = parts[2]
            robot, k = pose_name(lineno, name, "field 2")
            if name in poses:
                bad(lineno, f"pose {name} is defined twice", "field 2")
            if kind == "VERTEX_SE2":
                t, x, y, th = num
                z = 0.0
            else:
                t, x, y, z, qx, qy, qz, qw = num
                th = _yaw(qx, qy, qz, qw)
                if z < 0:
                    bad(lineno, f"z is {z:g} m; shoal reads z as depth, positive down", "field 5")
            poses[name] = (t, robot, k, x, y, z, th)
        elif kind in ("VERTEX_XY", "VERTEX_XYZ"):
            name = parts[1]
            if len(name) < 2 or name[0] != "L" or not name[1:].isdigit():
                bad(lineno, f"{name!r} is not a landmark name (L, then its index)", "field 1")
            z = num[2] if kind == "VERTEX_XYZ" else 0.0
            landmarks[name] = (num[0], num[1], z)
        elif kind in ("EDGE_SE2", "EDGE_SE3:QUAT"):
            (ra, ka), (rb, kb) = pose_name(lineno, parts[2], "field 2"), pose_name(lineno, parts[3], "field 3")
            if ra != rb or kb != ka + 1:
                n_loop += 1
                continue
            if kind == "EDGE_SE2":
                dx, dy, dth = num[1:4]
                dz = 0.0
            else:
                dx, dy, dz, qx, qy, qz, qw = num[1:8]
                dth = _yaw(qx, qy, qz, qw)
            odo[(ra, kb)] = (dx, dy, dz, dth)
        elif kind in ("EDGE_SE2_XY", "EDGE_SE3_XYZ"):
            n_loop += 1
        else:   # EDGE_RANGE t a b r variance
            t, r, var = num
            if r < 0:
                bad(lineno, f"range is {r:g} m; ranges must be >= 0", "field 4")
            if var <= 0:
                bad(lineno, f"variance is {var:g} m^2; must be > 0", "field 5")
            ranges.append((lineno, parts[2], parts[3], r, t))
    if not poses:
        raise LogFormatError("no pose (VERTEX_SE2 or VERTEX_SE3:QUAT line) in the file", file=fname)

    chains: dict[int, list[tuple[int, str]]] = {}
    for name, (t, robot, k, *_rest) in poses.items():
        chains.setdefault(robot, []).append((k, name))
    nav: list[NavSample] = []
    truth = {c: [] for c in ("t", "id", "north", "east", "down")}
    for robot, chain in sorted(chains.items()):
        chain.sort()
        prev = None
        heading = None
        for q, (k, name) in enumerate(chain):
            t, _, _, x, y, z, th = poses[name]
            move = speed = None
            if prev is not None and (robot, k) in odo and heading is not None:
                dx, dy, _dz, dth = odo[(robot, k)]
                dt = t - poses[prev][0]
                c, s = math.cos(heading), math.sin(heading)
                north, east = c * dx - s * dy, s * dx + c * dy
                if dt > 0:
                    move = Move(dt=dt, north=north, east=east)
                    speed = math.hypot(dx, dy) / dt
                heading = heading + dth
            else:   # the first pose, or after a gap in the odometry: the vertex's own heading
                heading = th
            if speed is None and q + 1 < len(chain) and chain[q + 1][0] == k + 1 and (robot, k + 1) in odo:
                dt_next = poses[chain[q + 1][1]][0] - t   # a chain's first pose: the speed of the odometry after it
                if dt_next > 0:
                    speed = math.hypot(*odo[(robot, k + 1)][:2]) / dt_next
            nav.append(NavSample(robot, t, float(np.mod(math.degrees(heading), 360.0)) % 360.0,
                                 z if dim == 3 else None, speed, None, move))
            truth["t"].append(t); truth["id"].append(robot)
            truth["north"].append(x); truth["east"].append(y); truth["down"].append(z)
            prev = name
    robots = {ROBOT_LETTERS[r]: r for r in chains}
    rsamples: list[RangeSample] = []
    beacon_at: set[tuple[int, float]] = set()
    pinged: dict[int, float] = {}     # robot -> its first pose that another robot ranged (a ping it sent)
    for lineno, a, b, r, _t in ranges:
        ends = []
        for s, fld in ((a, "field 2"), (b, "field 3")):
            if s in poses:
                ends.append(("pose", s))
            elif s in landmarks:
                ends.append(("landmark", s))
            else:
                bad(lineno, f"{s!r} is neither a pose nor a landmark of the file", fld)
        if ends[0][0] == "landmark":
            ends.reverse()
        if ends[0][0] == "landmark":
            bad(lineno, "a range between two landmarks: no robot measured it", "field 2")
        t_rx, robot = poses[ends[0][1]][0], poses[ends[0][1]][1]
        if ends[1][0] == "pose":
            nb = poses[ends[1][1]][1]
            t_ping = poses[ends[1][1]][0]
            pinged[nb] = min(pinged.get(nb, t_ping), t_ping)
        else:
            nb = LANDMARK_ID0 + int(ends[1][1][1:])
            robots[ends[1][1]] = nb
            if (nb, t_rx) not in beacon_at:
                beacon_at.add((nb, t_rx))
                x, y, z = landmarks[ends[1][1]]
                nav.append(NavSample(nb, t_rx, 0.0, z if dim == 3 else None, 0.0))
                truth["t"].append(t_rx); truth["id"].append(nb)
                truth["north"].append(x); truth["east"].append(y); truth["down"].append(z)
        if nb == robot:
            bad(lineno, f"a range from robot {ends[0][1][0]} to itself", "field 3")
        rsamples.append(RangeSample(t_rx, robot, nb, r))
    if period_s is not None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0; got {period_s!r}")
        nav = decimate(nav, float(period_s), pinged)
    hbs = assemble_heartbeats(nav, rsamples)
    order = np.lexsort((np.asarray(truth["id"]), np.asarray(truth["t"])))
    tab = {"t": np.asarray(truth["t"], float)[order], "id": np.asarray(truth["id"], np.int64)[order],
           "north": np.asarray(truth["north"], float)[order], "east": np.asarray(truth["east"], float)[order],
           "down": np.asarray(truth["down"], float)[order]}
    return PyfgRead(tuple(hbs), tab, int(dim), robots, n_loop, n_prior)
