"""Cramer-Rao bound on the swarm configuration.

Measurement model (the one the solver uses, paper sections 8 and 9):

* unknowns: the horizontal NED position ``p[k, i] = (north, east)`` of robot
  ``i`` at time node ``k`` (metres);
* depths are known (depth meter), so a 3-D acoustic range ``r`` between robots
  ``i`` and ``j`` at node ``k`` informs the horizontal positions through
  ``r = sqrt(|p[k,i] - p[k,j]|^2 + (d[k,i] - d[k,j])^2) + e``, ``e ~ N(0, sigma_r^2)``;
  its gradient is the horizontal separation divided by the 3-D range, so a
  pair far apart in depth and close horizontally carries little information;
* optional compass + speed odometry between consecutive nodes (method 1): the
  displacement ``p[k+1,i] - p[k,i]`` is measured with covariance
  ``s_a^2 u u^T + s_c^2 w w^T``, ``u`` the unit displacement, ``w`` its normal,
  ``s_a = speed_sigma_frac * L`` along track and ``s_c = L * heading_sigma`` across
  (``L`` the distance run), each at least ``min_sigma_m``;
* or compass only (method 2, ``speed_sigma_frac=None``): the direction
  ``atan2(de, dn)`` of each displacement is measured with ``heading_sigma``.

The bound is computed from the Fisher information ``F`` at the true positions
and returned for the *configuration*, each robot relative to the origin robot
at the same node, ``q[k,i] = p[k,i] - p[k,origin]`` (what an estimate table holds).

Gauge
-----
Ranges do not see a translation of all robots at a node, nor a rotation of
them; NED odometry (displacement or heading) pins rotation and links the nodes,
leaving one common translation.  ``q`` does not depend on the translation, so
that part of the gauge is harmless.  The rotation, where unobservable, is fixed
by one of two documented choices:

``gauge="pinv"`` (default)
    ``cov(q) = A F^+ A^T`` with the Moore-Penrose inverse: the estimate is held
    to the truth by the smallest rigid motion, so this bounds the error *after
    aligning the rotation to the truth* -- the right bound for peers aligned by
    Procrustes.
``gauge="origin"``
    Constrained bound (Stoica and Ng 1998): the origin robot is held at its
    true position at the first node of each group of linked nodes and, where
    rotation is unobservable, the bearing from the origin to a ``reference``
    robot is held too (the "origin + north" frame).  ``cov = U (U^T F U)^+ U^T``,
    ``U`` a basis of the constraints' null space.

When odometry makes rotation observable the two choices give the same
``cov(q)`` (tested).

The simulator's own sensor model
--------------------------------
:func:`crlb_sensors` (and :func:`crlb_for_sim` for a ``SimResult``) bound the
configuration with the heartbeat samples themselves as measurements: one
compass heading (and speed) per heartbeat, entering the dead reckoning of both
intervals it touches, ranges at their own times, optional compass bias, the
motion between samples known (or, indicatively, a random walk).  See the
comment block above :class:`SensorNoise` and ``docs/benchmarks/bounds.md``.
``crlb_for_sim(..., mode="filtering")`` is the bound on the live estimate:
at each cycle's end from the heartbeats emitted before it, the motion since
each robot's last heartbeat unknown beyond what the dead reckoning predicts
(:attr:`SensorNoise.extrapolation_sigma_m`, fitted by
:func:`calibrate_extrapolation`).  A robot that the data cannot place (no range to it, or a single one) gets an
infinite bound rather than the pseudo-inverse's misleading number; with
``gauge="pinv"`` such robots are marginalised out before the inverse, so they
do not move the alignment of the others.

References
----------
P. Stoica and B. C. Ng, "On the Cramer-Rao bound under parametric
constraints", IEEE Signal Processing Letters 5(7), 1998.
N. Patwari et al., "Locating the nodes", IEEE Signal Processing Magazine 22(4), 2005.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.linalg

__all__ = ["Crlb", "LogBound", "MotionNoise", "SensorBound", "SensorNoise", "SimBound", "calibrate_extrapolation",
           "crlb", "crlb_for_log", "crlb_for_sim", "crlb_sensors", "dead_reckon_track",
           "extrapolation_errors_m", "extrapolation_residual_sigma_m", "motion_residual_sigma_m"]

#: Eigenvalues below this fraction of the largest count as zero information.
EIG_RTOL = 1e-9
#: A gauge direction is "in the null space of F" below this relative residual.
NULL_RTOL = 1e-8
#: An estimate time this close to a cycle boundary belongs to the cycle ending there (s).
BOUNDARY_ATOL_S = 1e-3


@dataclass(frozen=True)
class MotionNoise:
    """Noise of the heading/speed odometry between time nodes.

    Parameters
    ----------
    heading_sigma_deg : float
        Compass standard deviation, degrees.
    speed_sigma_frac : float or None
        Speed standard deviation as a fraction of the speed (0.05: 5 %).
        ``None``: no speed log, only the heading is known (method 2).
    min_sigma_m : float
        Floor on each odometry standard deviation, metres (a robot that did
        not move is not known to within zero).
    """

    heading_sigma_deg: float = 2.0
    speed_sigma_frac: float | None = 0.05
    min_sigma_m: float = 0.01

    def __post_init__(self):
        if not (self.heading_sigma_deg > 0 and math.isfinite(self.heading_sigma_deg)):
            raise ValueError(f"heading_sigma_deg must be > 0; got {self.heading_sigma_deg!r}")
        if self.speed_sigma_frac is not None and not (self.speed_sigma_frac > 0
                                                      and math.isfinite(self.speed_sigma_frac)):
            raise ValueError(f"speed_sigma_frac must be > 0 or None; got {self.speed_sigma_frac!r}")
        if not (self.min_sigma_m > 0):
            raise ValueError(f"min_sigma_m must be > 0; got {self.min_sigma_m!r}")


@dataclass(frozen=True)
class Crlb:
    """A Cramer-Rao bound on the configuration.

    Attributes
    ----------
    per_robot_m : ndarray, shape (n_nodes, n_robots)
        ``sqrt(trace)`` of each robot's 2x2 position covariance bound relative
        to the origin, metres: the smallest RMS horizontal error any unbiased
        estimator can reach.  Zero for the origin itself; ``inf`` for a robot
        the data cannot place.
    rms_m : float
        RMS of ``per_robot_m`` over all nodes and all robots but the origin.
    covariance : ndarray, shape (n_nodes, n_robots, 2, 2)
        The 2x2 (north, east) covariance bounds, m^2.
    gauge : str
        ``"pinv"`` or ``"origin"`` (module docstring).
    rotation_observable : bool
        Whether the data fix the rotation (true with NED odometry that moved).
    n_ranges : int
        Range measurements used.
    origin : int
        Index of the origin robot.
    fisher : ndarray, shape (2 * n_nodes * n_robots,) * 2
        Fisher information of the absolute positions, ordered
        ``(node, robot, north/east)``, 1/m^2.
    """

    per_robot_m: np.ndarray
    rms_m: float
    covariance: np.ndarray = field(repr=False)
    gauge: str
    rotation_observable: bool
    n_ranges: int
    origin: int
    fisher: np.ndarray = field(repr=False)


def _as_nodes(positions_m, depths_m):
    p = np.asarray(positions_m, dtype=float)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[2] != 2:
        raise ValueError(f"positions_m must have shape (n_robots, 2) or (n_nodes, n_robots, 2); got {np.shape(positions_m)}")
    if not np.all(np.isfinite(p)):
        raise ValueError("positions_m must be finite")
    n_nodes, n = p.shape[:2]
    d = np.asarray(0.0 if depths_m is None else depths_m, dtype=float)
    try:
        d = np.broadcast_to(d, (n_nodes, n)).astype(float)
    except ValueError:
        raise ValueError(f"depths_m of shape {np.shape(depths_m)} does not fit {n_nodes} nodes x {n} robots") from None
    return p, d


def _as_pairs(pairs, n_nodes, n):
    if pairs is None:
        iu, ju = np.triu_indices(n, 1)
        return np.array([(k, i, j) for k in range(n_nodes) for i, j in zip(iu, ju)], dtype=np.int64).reshape(-1, 3)
    a = np.asarray(pairs, dtype=np.int64)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"pairs must have shape (m, 2) or (m, 3); got {np.shape(pairs)}")
    if a.shape[1] == 2:
        if n_nodes != 1:
            raise ValueError("pairs of shape (m, 2) need a single node; give (node, i, j) triples")
        a = np.column_stack([np.zeros(len(a), np.int64), a])
    if len(a) and (a[:, 0].min() < 0 or a[:, 0].max() >= n_nodes or a[:, 1:].min() < 0
                   or a[:, 1:].max() >= n or np.any(a[:, 1] == a[:, 2])):
        raise ValueError(f"pairs must hold (node, i, j) with 0 <= node < {n_nodes}, 0 <= i != j < {n}")
    return a


def range_jacobian(p: np.ndarray, d: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Jacobian of the 3-D ranges with respect to the horizontal positions.

    Parameters
    ----------
    p : ndarray, shape (n_nodes, n_robots, 2)
        Horizontal positions, metres.
    d : ndarray, shape (n_nodes, n_robots)
        Depths, metres.
    pairs : ndarray of int, shape (m, 3)
        ``(node, i, j)`` of each range.

    Returns
    -------
    ndarray, shape (m, 2 * n_nodes * n_robots)
        Dimensionless; columns ordered ``(node, robot, north/east)``.
    """
    n_nodes, n = p.shape[:2]
    J = np.zeros((len(pairs), 2 * n_nodes * n))
    for row, (k, i, j) in enumerate(pairs):
        dh = p[k, i] - p[k, j]
        r = math.sqrt(dh @ dh + (d[k, i] - d[k, j]) ** 2)
        if r == 0:
            continue  # two robots at the same point: the range's gradient is undefined; no information
        g = dh / r
        J[row, 2 * (k * n + i): 2 * (k * n + i) + 2] = g
        J[row, 2 * (k * n + j): 2 * (k * n + j) + 2] = -g
    return J


def _odometry_information(p: np.ndarray, motion: MotionNoise) -> np.ndarray:
    n_nodes, n = p.shape[:2]
    F = np.zeros((2 * n_nodes * n,) * 2)
    sig_psi = math.radians(motion.heading_sigma_deg)
    for k in range(n_nodes - 1):
        for i in range(n):
            a, b = 2 * (k * n + i), 2 * ((k + 1) * n + i)
            delta = p[k + 1, i] - p[k, i]
            L = float(np.hypot(*delta))
            if motion.speed_sigma_frac is not None:
                u = delta / L if L > 0 else np.array([1.0, 0.0])
                w = np.array([-u[1], u[0]])
                s_a = max(motion.speed_sigma_frac * L, motion.min_sigma_m)
                s_c = max(L * sig_psi, motion.min_sigma_m)
                info = np.outer(u, u) / s_a ** 2 + np.outer(w, w) / s_c ** 2
            else:
                if L < motion.min_sigma_m:
                    continue  # direction of a displacement that small is no information
                g = np.array([-delta[1], delta[0]]) / L ** 2
                info = np.outer(g, g) / sig_psi ** 2
            _add_pair_block(F, a, b, info)
    return F


def _add_pair_block(F: np.ndarray, a: int, b: int, info: np.ndarray) -> None:
    """``F += H^T info H`` for ``H = [.. -I (at a) .. +I (at b) ..]``, by blocks."""
    F[a:a + 2, a:a + 2] += info
    F[b:b + 2, b:b + 2] += info
    F[a:a + 2, b:b + 2] -= info
    F[b:b + 2, a:a + 2] -= info


def _range_information(p: np.ndarray, d: np.ndarray, pairs: np.ndarray, sig: np.ndarray) -> np.ndarray:
    """Fisher information ``J^T diag(1/sigma^2) J`` of the ranges, assembled by 2x2 blocks."""
    n_nodes, n = p.shape[:2]
    dim = 2 * n_nodes * n
    F = np.zeros((dim, dim))
    if not len(pairs):
        return F
    k, i, j = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    dh = p[k, i] - p[k, j]
    r = np.sqrt((dh ** 2).sum(axis=1) + (d[k, i] - d[k, j]) ** 2)
    ok = r > 0  # coincident robots: undefined gradient, no information
    g = np.zeros_like(dh)
    g[ok] = dh[ok] / r[ok, None]
    blocks = g[:, :, None] * g[:, None, :] / (sig ** 2)[:, None, None]
    a = 2 * (k * n + i)
    b = 2 * (k * n + j)
    for r0 in (0, 1):
        for c0 in (0, 1):
            v = blocks[:, r0, c0]
            np.add.at(F, (a + r0, a + c0), v)
            np.add.at(F, (b + r0, b + c0), v)
            np.add.at(F, (a + r0, b + c0), -v)
            np.add.at(F, (b + r0, a + c0), -v)
    return F


def _relative_map(n_nodes: int, n: int, origin: int) -> np.ndarray:
    dim = 2 * n_nodes * n
    A = np.eye(dim)
    for k in range(n_nodes):
        o = 2 * (k * n + origin)
        for i in range(n):
            a = 2 * (k * n + i)
            A[a:a + 2, o:o + 2] -= np.eye(2)
    return A


def _bearing_row(p, k0, origin, reference, dim):
    """Gradient of the bearing from the origin to the reference robot at node k0."""
    n = p.shape[1]
    ref = reference
    if ref is None:
        far = [i for i in range(n) if i != origin and np.hypot(*(p[k0, i] - p[k0, origin])) > 0]
        if not far:
            raise ValueError("the rotation gauge needs a robot away from the origin")
        ref = far[0]
    if not (0 <= ref < n) or ref == origin:
        raise ValueError(f"reference must be a robot index other than the origin; got {ref}")
    dlt = p[k0, ref] - p[k0, origin]
    D2 = float(dlt @ dlt)
    if D2 == 0:
        raise ValueError(f"reference robot {ref} is at the origin's position; it cannot fix the rotation")
    gb = np.array([-dlt[1], dlt[0]]) / D2
    r = np.zeros(dim)
    r[2 * (k0 * n + ref): 2 * (k0 * n + ref) + 2] = gb
    r[2 * (k0 * n + origin): 2 * (k0 * n + origin) + 2] = -gb
    return r


def _inverse_on(F, U):
    """``U (U^T F U)^+ U^T`` and the information-free directions ``U V0``."""
    Fr = U.T @ F @ U
    w, V = np.linalg.eigh(Fr)
    keep = w > EIG_RTOL * max(w.max(initial=0.0), 1e-300)
    cov = U @ (V[:, keep] / w[keep]) @ V[:, keep].T @ U.T
    return cov, U @ V[:, ~keep]


def crlb(positions_m, depths_m=None, pairs=None, *, sigma_r_m: float | np.ndarray,
         motion: MotionNoise | None = None, origin: int = 0,
         gauge: Literal["pinv", "origin"] = "pinv", reference: int | None = None) -> Crlb:
    """Cramer-Rao bound on the configuration, at the true positions.

    Parameters
    ----------
    positions_m : ndarray, shape (n_nodes, n_robots, 2) or (n_robots, 2)
        True horizontal NED positions (north, east), metres, at each time node.
    depths_m : ndarray, shape (n_nodes, n_robots) or (n_robots,), optional
        Known depths, metres, positive down (default: all at one depth).
    pairs : ndarray of int, shape (m, 3) or (m, 2), optional
        ``(node, i, j)`` of each range measurement (``(i, j)`` for one node);
        a pair listed twice counts as two independent ranges.  Default: every
        pair once at every node.
    sigma_r_m : float or ndarray, shape (m,)
        Range standard deviation, metres.
    motion : MotionNoise, optional
        Heading/speed odometry between consecutive nodes; ``None``: ranges only.
    origin : int
        Index of the origin robot (the configuration is relative to it).
    gauge : {"pinv", "origin"}
        How the unobservable rotation is fixed (module docstring).
    reference : int, optional
        For ``gauge="origin"``: the robot whose bearing from the origin is held
        (default: the first other robot at a nonzero horizontal distance).

    Returns
    -------
    Crlb

    Raises
    ------
    ValueError
        Bad shapes, indices or sigmas.

    Examples
    --------
    Three robots in an equilateral triangle of side 10 m, each range to 0.1 m:

    >>> import numpy as np
    >>> tri = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 5.0 * np.sqrt(3)]])
    >>> b = crlb(tri, sigma_r_m=0.1, gauge="origin")
    >>> b.per_robot_m.round(3)
    array([[0.   , 0.1  , 0.173]])
    """
    p, d = _as_nodes(positions_m, depths_m)
    n_nodes, n = p.shape[:2]
    if not (0 <= origin < n):
        raise ValueError(f"origin must be a robot index in [0, {n}); got {origin}")
    if gauge not in ("pinv", "origin"):
        raise ValueError(f"gauge must be 'pinv' or 'origin'; got {gauge!r}")
    pr = _as_pairs(pairs, n_nodes, n)
    sig = np.broadcast_to(np.asarray(sigma_r_m, dtype=float), (len(pr),))
    if not np.all((sig > 0) & np.isfinite(sig)):
        raise ValueError(f"sigma_r_m must be positive and finite; got {sigma_r_m!r}")

    F = _range_information(p, d, pr, sig)
    linked = motion is not None and n_nodes > 1
    if linked:
        F = F + _odometry_information(p, motion)
    dim = F.shape[0]
    scale = max(float(np.abs(F).max()), 1e-300)

    # Groups of nodes linked by odometry share one translation; each group's
    # rotation is free where F does not see it.
    groups = [list(range(n_nodes))] if linked else [[k] for k in range(n_nodes)]
    rot_free = []
    for g in groups:
        rv = np.zeros(dim)
        for k in g:
            for i in range(n):
                rv[2 * (k * n + i): 2 * (k * n + i) + 2] = (-p[k, i, 1], p[k, i, 0])
        free = np.linalg.norm(F @ rv) <= NULL_RTOL * scale * max(np.linalg.norm(rv), 1.0)
        rot_free.append(free)
    A = _relative_map(n_nodes, n, origin)

    # The origin + reference constraints fix the gauge exactly; they also tell
    # which robots the data cannot place (information-free directions left
    # once the gauge is fixed).
    rows = []
    for g, free in zip(groups, rot_free):
        k0 = g[0]
        for c in (0, 1):
            r = np.zeros(dim)
            r[2 * (k0 * n + origin) + c] = 1.0
            rows.append(r)
        if free:
            rows.append(_bearing_row(p, k0, origin, reference, dim))
    U = scipy.linalg.null_space(np.array(rows))
    cov_c, E = _inverse_on(F, U)
    unplaced = (np.abs(A @ E).reshape(n_nodes, n, 2, -1).max(axis=(2, 3)) > 1e-6
                if E.size else np.zeros((n_nodes, n), bool))

    if gauge == "origin":
        cov_x = cov_c
    else:
        # Moore-Penrose inverse over the robots that can be placed, the others
        # marginalised out (Schur complement) so that they cannot move the
        # alignment of the rest.
        bad = np.repeat(unplaced.reshape(-1), 2)
        cov_x = np.zeros((dim, dim))
        if (~bad).any():
            Fs = F[np.ix_(~bad, ~bad)]
            if bad.any():
                Fb = F[np.ix_(~bad, bad)]
                Fs = Fs - Fb @ np.linalg.pinv(F[np.ix_(bad, bad)], hermitian=True) @ Fb.T
            cov_x[np.ix_(~bad, ~bad)] = np.linalg.pinv(Fs, rcond=EIG_RTOL, hermitian=True)

    cq = (A @ cov_x @ A.T)
    cov = np.empty((n_nodes, n, 2, 2))
    for k in range(n_nodes):
        for i in range(n):
            a = 2 * (k * n + i)
            cov[k, i] = cq[a:a + 2, a:a + 2]
    per = np.sqrt(np.clip(np.trace(cov, axis1=2, axis2=3), 0.0, None))
    per[unplaced] = np.inf
    per[:, origin] = 0.0
    others = np.array([i != origin for i in range(n)])
    rms = float(np.sqrt(np.mean(per[:, others] ** 2))) if others.any() else 0.0
    return Crlb(per_robot_m=per, rms_m=rms, covariance=cov, gauge=gauge,
                rotation_observable=not any(rot_free), n_ranges=len(pr), origin=origin, fisher=F)


@dataclass(frozen=True)
class LogBound:
    """The Cramer-Rao bound at each cycle of a heartbeat log.

    Attributes
    ----------
    ids : ndarray of int, shape (n_robots,)
        Robot ids (columns of ``per_robot_m``).
    cycle_times_s : ndarray, shape (n_cycles,)
        Centre of each cycle, seconds.
    boundaries_s : ndarray, shape (n_cycles + 1,)
        Cycle ``k`` spans ``[boundaries_s[k], boundaries_s[k + 1])``.
    per_robot_m : ndarray, shape (n_cycles, n_robots)
        Bound on each robot's position relative to the origin at the cycle's
        centre, from the ranges of the ``window`` cycles ending there (and the
        odometry between them), metres; ``inf`` where unplaced.
    origin : int
        Origin robot id.
    window : int
        Cycles per bound (0: all cycles so far).
    motion : MotionNoise or None
        Odometry model used (None: ranges only).
    """

    ids: np.ndarray
    cycle_times_s: np.ndarray
    boundaries_s: np.ndarray
    per_robot_m: np.ndarray
    origin: int
    window: int
    motion: MotionNoise | None

    def at(self, t_s, ids) -> np.ndarray:
        """Bound (m) for robots ``ids`` at times ``t_s``: the cycle containing each time.

        Cycle ``k`` is taken as ``(boundaries_s[k], boundaries_s[k + 1]]`` (to
        within ``BOUNDARY_ATOL_S``), so an estimate stamped at the end of a
        cycle -- as the solver stamps them -- is bounded with that cycle's data.
        """
        t_s = np.asarray(t_s, float)
        k = np.clip(np.searchsorted(self.boundaries_s, t_s - BOUNDARY_ATOL_S, side="left") - 1,
                    0, len(self.cycle_times_s) - 1)
        col = np.searchsorted(self.ids, np.asarray(ids))
        col = np.clip(col, 0, len(self.ids) - 1)
        out = self.per_robot_m[k, col]
        return np.where(self.ids[col] == np.asarray(ids), out, np.inf)


def crlb_for_log(heartbeats, truth, *, sigma_r_m: float, origin: int | None = None, window: int = 3,
                 motion: MotionNoise | None | Literal["auto"] = "auto",
                 gauge: Literal["pinv", "origin"] = "pinv", period_s: float | None = None) -> LogBound:
    """The bound at every cycle of a log, at the true positions.

    Heartbeats are cut into cycles by :func:`shoal.solve.epochs.build_epochs`.
    Each cycle is one time node at its centre; every range reported in it
    counts once, at the node (robots move ~1 m/s, so over a 4 s cycle this is
    an approximation of the same order as the solver's own).  The bound at
    cycle ``k`` uses the ranges of cycles ``k - window + 1 .. k`` and, where the
    robots report heading (and speed), the odometry between those nodes.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    truth : Table
        Truth table (absolute NED, metres); depths are taken from it.
    sigma_r_m : float
        Range noise standard deviation, metres.
    origin : int, optional
        Origin robot id (default: the smallest id).
    window : int
        Cycles per bound (>= 1); 0: every cycle from the first to this one
        (the bound of a solver that keeps its whole track).
    motion : MotionNoise, None or "auto"
        ``"auto"``: compass 2 deg, and speed 3 % where the log has speeds
        (heading only otherwise, none without headings).
    gauge : {"pinv", "origin"}
        See :func:`crlb`.
    period_s : float, optional
        Cycle (s); default the log's (:func:`shoal.solve.epochs.build_epochs`).

    Returns
    -------
    LogBound
    """
    from shoal.solve.epochs import build_epochs

    if int(window) < 0:
        raise ValueError(f"window must be >= 0 (0: every cycle so far); got {window!r}")
    ep = build_epochs(heartbeats, period_s=period_s)
    ids = np.asarray(ep.ids)
    o_id = int(ids[0]) if origin is None else int(origin)
    o = ep.index_of(o_id)
    if motion == "auto":
        has_h = np.isfinite(ep.heading_deg).any()
        has_s = np.isfinite(ep.speed_mps).any()
        motion = None if not has_h else MotionNoise(2.0, 0.03 if has_s else None)
    centres = 0.5 * (ep.boundaries[:-1] + ep.boundaries[1:])
    # truth at every cycle centre, absolute
    tt, tid = np.asarray(truth["t"], float), np.asarray(truth["id"])
    P = np.empty((len(centres), len(ids), 2))
    D = np.empty((len(centres), len(ids)))
    for j, rid in enumerate(ids):
        sel = tid == rid
        if not sel.any():
            raise ValueError(f"robot {int(rid)} has no rows in the truth table")
        order = np.argsort(tt[sel])
        ts = tt[sel][order]
        col = {c: np.interp(centres, ts, np.asarray(truth[c], float)[sel][order]) for c in ("north", "east", "down")}
        P[:, j, 0], P[:, j, 1], D[:, j] = col["north"], col["east"], col["down"]
    rg = ep.ranges
    per = np.full((len(centres), len(ids)), np.inf)
    for k in range(len(centres)):
        k0 = 0 if int(window) == 0 else max(0, k - int(window) + 1)
        sel = (rg.cycle >= k0) & (rg.cycle <= k) & (rg.rx != rg.tx)
        if not sel.any():
            continue
        pairs = np.column_stack([rg.cycle[sel] - k0, rg.rx[sel], rg.tx[sel]])
        b = crlb(P[k0:k + 1], D[k0:k + 1], pairs, sigma_r_m=sigma_r_m, motion=motion, origin=o, gauge=gauge)
        per[k] = b.per_robot_m[-1]
    return LogBound(ids=ids, cycle_times_s=centres, boundaries_s=np.asarray(ep.boundaries, float),
                    per_robot_m=per, origin=o_id, window=int(window), motion=motion)


# ---------------------------------------------------------------------------
# The bound under the simulator's own sensor model (heading and speed samples)
# ---------------------------------------------------------------------------
#
# The odometry model above treats each cycle's displacement as one independent
# measurement.  The logs are not made that way: a robot reports one compass
# heading (and speed) per heartbeat, the dead reckoning interpolates between
# consecutive samples, so one sample's error enters *both* intervals it
# touches, and the compass has a per-robot bias.  The functions below bound
# the configuration with the samples themselves as the measurements:
#
# * unknowns, per robot ``i``: its horizontal position ``a_i`` at its first
#   sample, the true heading ``psi_ik`` and (with a speed log or without one)
#   the true speed ``s_ik`` at each of its sample times ``t_ik``, and
#   optionally its compass bias ``b_i``;
# * motion: ``p_i(t) = a_i + X_i(t; psi, s) + m_i(t)``, ``X_i`` the dead
#   reckoning of :meth:`shoal.solve.epochs.Epochs.dead_reckon` (heading and
#   speed linear between samples, held before the first and after the last),
#   ``m_i`` what the true motion does beyond it (wander between samples, a
#   current).  ``m_i`` is taken as KNOWN: a genie that can only help the
#   estimator, so the bound stays a lower bound on the real data;
# * measurements: headings ``h_ik = psi_ik + b_i + N(0, heading_sigma^2)``;
#   speeds ``s_ik (1 + N(0, f^2))`` (the simulator's multiplicative noise;
#   its Fisher information ``1 / (f s)^2 + 2 / s^2`` includes the variance
#   term); 3-D ranges between ``p_rx(t_rx)`` and ``p_tx(t_tx)`` at their own
#   times, known depths, ``N(0, sigma_r^2)``, no outliers (all in the
#   estimator's favour).
#
# Translation is the only gauge (headings are absolute): it is fixed by holding
# the origin robot's ``a``, which no configuration (relative to the origin)
# depends on.

#: Gauss-Legendre nodes and weights on [0, 1] for the dead-reckoning integrals.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X, _GL_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W
#: Speeds below this (m/s) count as this in the speed log's Fisher information.
MIN_SPEED_MPS = 1e-3


@dataclass(frozen=True)
class SensorNoise:
    """The sensors as the simulator makes them, for :func:`crlb_sensors`.

    Parameters
    ----------
    heading_sigma_deg : float
        Compass noise per heartbeat sample, degrees.
    speed : {"log", "free", "known"}
        ``"log"``: a speed log with noise ``speed_sigma_frac`` (method 1);
        ``"free"``: no speed log, every sample's speed an unknown with no
        measurement (method 2 as the data stand); ``"known"``: speeds known
        exactly (a genie, in the estimator's favour).
    speed_sigma_frac : float
        Speed log noise, std as a fraction of the speed.
    bias_sigma_deg : float or None
        Per-robot compass bias: ``None`` known (in the estimator's favour);
        a std in degrees makes it an unknown with a Gaussian prior (the
        hybrid bound, valid for the MSE averaged over the bias).
    range_sigma_m : float
        Range noise std, metres.
    speed_change_sigma_mps : float or None
        A prior on each robot's speed change between consecutive samples
        (zero mean, this std, m/s): what a solver's speed-smoothness prior can
        bring at best if it were exactly right (hybrid bound).  ``None``: no
        prior.  Ignored with ``speed="known"``.
    process_sigma_m : float or None
        ``None`` (default): the motion beyond the dead reckoning is known
        (genie).  A std in metres: it is unknown, a random walk in position
        with independent zero-mean Gaussian steps of this std per axis per
        interval between samples (linear within it) -- an indicative bound,
        not a strict one (the real steps are neither Gaussian nor independent).
    range_scale_sigma : float or None
        ``None`` (default): the range scale is known (the sound speed exact).
        A std (a fraction, e.g. ``0.01``): every range is ``(1 + kappa)`` times
        the true one, with ``kappa`` one unknown common to the whole log and a
        zero-mean Gaussian prior of this std (hybrid bound) -- a wrong assumed
        sound speed, which the dead reckoning alone can measure against the ranges.
    extrapolation_sigma_m : float or None
        ``None`` (default): the motion after a robot's last sample is known
        (the genie, as between samples).  A std in metres: what the dead
        reckoning does not predict of it is unknown, independent of every
        measurement, zero-mean with per-axis std
        ``extrapolation_sigma_m * (gap / extrapolation_horizon_s) ** extrapolation_exponent``
        at ``gap`` seconds past the last sample (0 at or before it); it is
        added to the bound at query times past the last sample (a filtering
        bound; see ``docs/benchmarks/bounds.md``).  Exact for that model; indicative as a
        model of the real motion (:func:`calibrate_extrapolation`).
    extrapolation_horizon_s : float
        Gap (s) at which the extrapolation std is ``extrapolation_sigma_m``.
    extrapolation_exponent : float
        Growth of the extrapolation std with the gap (1.5: a velocity random
        walk, i.e. white acceleration; 1: a position random walk).
    extrapolation_correlation : float
        Correlation, in [0, 1), of two robots' unpredicted motion on one axis
        (a swarm turns and speeds up together): the covariance of robots
        ``i`` and ``j`` is this times the product of their stds.  The
        configuration is relative to the origin, so a common part cancels
        where the gaps are alike.
    """

    heading_sigma_deg: float = 2.0
    speed: Literal["log", "free", "known"] = "log"
    speed_sigma_frac: float = 0.03
    bias_sigma_deg: float | None = None
    range_sigma_m: float = 0.1
    speed_change_sigma_mps: float | None = None
    process_sigma_m: float | None = None
    range_scale_sigma: float | None = None
    extrapolation_sigma_m: float | None = None
    extrapolation_horizon_s: float = 4.0
    extrapolation_exponent: float = 1.5
    extrapolation_correlation: float = 0.0

    def __post_init__(self):
        if not (self.heading_sigma_deg > 0 and math.isfinite(self.heading_sigma_deg)):
            raise ValueError(f"heading_sigma_deg must be > 0; got {self.heading_sigma_deg!r}")
        if self.speed not in ("log", "free", "known"):
            raise ValueError(f"speed must be 'log', 'free' or 'known'; got {self.speed!r}")
        if not (self.speed_sigma_frac > 0 and math.isfinite(self.speed_sigma_frac)):
            raise ValueError(f"speed_sigma_frac must be > 0; got {self.speed_sigma_frac!r}")
        if self.bias_sigma_deg is not None and not (self.bias_sigma_deg > 0):
            raise ValueError(f"bias_sigma_deg must be > 0 or None; got {self.bias_sigma_deg!r}")
        if not (self.range_sigma_m > 0 and math.isfinite(self.range_sigma_m)):
            raise ValueError(f"range_sigma_m must be > 0; got {self.range_sigma_m!r}")
        if self.process_sigma_m is not None and not (self.process_sigma_m > 0):
            raise ValueError(f"process_sigma_m must be > 0 or None; got {self.process_sigma_m!r}")
        if self.range_scale_sigma is not None and not (self.range_scale_sigma > 0):
            raise ValueError(f"range_scale_sigma must be > 0 or None; got {self.range_scale_sigma!r}")
        if self.speed_change_sigma_mps is not None and not (self.speed_change_sigma_mps > 0):
            raise ValueError(f"speed_change_sigma_mps must be > 0 or None; got {self.speed_change_sigma_mps!r}")
        if self.extrapolation_sigma_m is not None and not (self.extrapolation_sigma_m > 0
                                                           and math.isfinite(self.extrapolation_sigma_m)):
            raise ValueError(f"extrapolation_sigma_m must be > 0 or None; got {self.extrapolation_sigma_m!r}")
        if not (self.extrapolation_horizon_s > 0 and math.isfinite(self.extrapolation_horizon_s)):
            raise ValueError(f"extrapolation_horizon_s must be > 0; got {self.extrapolation_horizon_s!r}")
        if not (self.extrapolation_exponent > 0 and math.isfinite(self.extrapolation_exponent)):
            raise ValueError(f"extrapolation_exponent must be > 0; got {self.extrapolation_exponent!r}")
        if not (0.0 <= self.extrapolation_correlation < 1.0):
            raise ValueError(f"extrapolation_correlation must be in [0, 1); got {self.extrapolation_correlation!r}")

    def extrapolation_variance_m2(self, gap_s) -> np.ndarray:
        """Per-axis variance (m^2) of the unpredicted motion ``gap_s`` seconds past the last sample.

        Zero without an extrapolation model or for ``gap_s <= 0``.

        Examples
        --------
        >>> SensorNoise(extrapolation_sigma_m=0.2, extrapolation_horizon_s=4.0,
        ...             extrapolation_exponent=1.5).extrapolation_variance_m2([0.0, 1.0, 4.0]).round(6)
        array([0.      , 0.000625, 0.04    ])
        """
        g = np.clip(np.asarray(gap_s, float), 0.0, None)
        if self.extrapolation_sigma_m is None:
            return np.zeros_like(g)
        return self.extrapolation_sigma_m ** 2 * (g / self.extrapolation_horizon_s) ** (2 * self.extrapolation_exponent)

    def extrapolation_covariance_m2(self, gap_s, origin: int | None = None) -> np.ndarray:
        """Per-axis covariance (m^2) of the robots' unpredicted motion, ``gap_s`` past their last samples.

        Parameters
        ----------
        gap_s : ndarray, shape (..., n_robots)
            Each robot's time since its last sample, s.
        origin : int, optional
            With an origin index: the covariance of ``e_i - e_origin`` (the
            configuration's), zero in the origin's row and column.

        Returns
        -------
        ndarray, shape (..., n_robots, n_robots)
        """
        from shoal.solve.epochs import extrapolation_covariance_m2

        g = np.asarray(gap_s, float)
        if self.extrapolation_sigma_m is None:
            return np.zeros(g.shape + g.shape[-1:])
        return extrapolation_covariance_m2(g, sigma_m=self.extrapolation_sigma_m,
                                           horizon_s=self.extrapolation_horizon_s,
                                           exponent=self.extrapolation_exponent,
                                           correlation=self.extrapolation_correlation, origin=origin)


@dataclass(frozen=True)
class SensorBound:
    """:func:`crlb_sensors`: the bound on the north-frame configuration at query times.

    Attributes
    ----------
    per_robot_m : ndarray, shape (n_query, n_robots)
        ``sqrt(trace)`` of each robot's 2x2 covariance bound relative to the
        origin at the query time, metres (0 for the origin, ``inf`` where the
        data cannot place it).
    rms_m : ndarray, shape (n_query,)
        RMS of ``per_robot_m`` over the robots but the origin: the bound on
        the north-frame RMSE.
    rotation_std_deg : ndarray, shape (n_query,)
        Bound on the std of the best-fit rotation of the configuration (about
        its centroid, robots but the origin) to the truth, degrees.
    shape_rms_m : ndarray, shape (n_query,)
        Bound on the RMSE left after the best rigid motion (rotation and
        translation), metres: the shape alone.
    covariance : ndarray, shape (n_query, 2 * n_robots, 2 * n_robots)
        Joint covariance bound of the relative positions ``(robot, north/east)``, m^2.
    n_parameters : int
        Unknowns in the Fisher matrix (after the gauge).
    model_error_m : ndarray, shape (n_query, n_robots, 2) or None
        With the model offsets given: the (linearised) error of the efficient
        estimator that takes the dead reckoning as exact, i.e. ignores the
        motion between samples, relative to the origin, metres.  Not part of
        the bound: the price of the dead-reckoning model.
    model_rms_m, model_rotation_deg : ndarray, shape (n_query,) or None
        Its RMS over the robots but the origin, and its best-fit rotation.
    """

    per_robot_m: np.ndarray
    rms_m: np.ndarray
    rotation_std_deg: np.ndarray
    shape_rms_m: np.ndarray
    covariance: np.ndarray = field(repr=False)
    n_parameters: int = 0
    model_error_m: np.ndarray | None = field(default=None, repr=False)
    model_rms_m: np.ndarray | None = None
    model_rotation_deg: np.ndarray | None = None


def dead_reckon_track(t_s, heading_rad, speed_mps, t_query) -> tuple[np.ndarray, np.ndarray]:
    """One robot's dead reckoning from its samples, and its Jacobian.

    Heading and speed are linear between samples (the heading already
    unwrapped) and held before the first and after the last, as in
    :meth:`shoal.solve.epochs.Epochs.dead_reckon`; each interval's integral
    by 8-point Gauss-Legendre quadrature.

    Parameters
    ----------
    t_s : ndarray, shape (K,)
        Sample times, increasing, seconds.
    heading_rad : ndarray, shape (K,)
        Heading at each sample, radians clockwise from north, unwrapped.
    speed_mps : ndarray, shape (K,)
        Speed at each sample, m/s.
    t_query : ndarray, shape (m,)
        Times, seconds.

    Returns
    -------
    X : ndarray, shape (m, 2)
        (north, east) displacement from the position at ``t_s[0]``, metres.
    dX : ndarray, shape (m, 2, 2K)
        Its derivatives with respect to ``(heading_0..K-1, speed_0..K-1)``
        (m/rad, s).
    """
    t = np.asarray(t_s, float)
    psi = np.asarray(heading_rad, float)
    s = np.asarray(speed_mps, float)
    tq = np.asarray(t_query, float)
    K = len(t)
    if K == 0 or psi.shape != (K,) or s.shape != (K,):
        raise ValueError("t_s, heading_rad and speed_mps must be non-empty and of one length")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t_s must be strictly increasing")

    def interval(T, p0, p1, s0, s1, tau):
        a = tau[:, None] * _GL_X[None, :]
        ps = (1 - a) * p0[:, None] + a * p1[:, None]
        sp = (1 - a) * s0[:, None] + a * s1[:, None]
        u = np.stack([np.cos(ps), np.sin(ps)], axis=-1)
        up = np.stack([-np.sin(ps), np.cos(ps)], axis=-1)
        c = (T * tau)[:, None] * _GL_W[None, :]
        X = np.einsum("mg,mgc->mc", c * sp, u)
        d = np.stack([np.einsum("mg,mgc->mc", c * sp * (1 - a), up),
                      np.einsum("mg,mgc->mc", c * sp * a, up),
                      np.einsum("mg,mgc->mc", c * (1 - a), u),
                      np.einsum("mg,mgc->mc", c * a, u)], axis=-1)  # (m, 2, 4): psi0, psi1, s0, s1
        return X, d

    # cumulative displacement at each sample and its derivatives
    C = np.zeros((K, 2))
    dC = np.zeros((K, 2, 2 * K))
    if K > 1:
        j = np.arange(K - 1)
        Ij, Dj = interval(np.diff(t), psi[:-1], psi[1:], s[:-1], s[1:], np.ones(K - 1))
        C[1:] = np.cumsum(Ij, axis=0)
        step = np.zeros((K - 1, 2, 2 * K))
        for col, idx in enumerate((j, j + 1, K + j, K + j + 1)):
            step[j, :, idx] = Dj[:, :, col]
        dC[1:] = np.cumsum(step, axis=0)
    k = np.searchsorted(t, tq, side="right") - 1
    X = np.empty((len(tq), 2))
    dX = np.zeros((len(tq), 2, 2 * K))
    for sel, kk in ((k < 0, 0), (k >= K - 1, K - 1)):  # held heading and speed outside the samples
        if sel.any():
            dt = tq[sel] - t[kk]
            u = np.array([math.cos(psi[kk]), math.sin(psi[kk])])
            up = np.array([-u[1], u[0]])
            X[sel] = C[kk] + dt[:, None] * s[kk] * u
            dX[sel] = dC[kk]
            dX[sel, :, kk] += dt[:, None] * s[kk] * up
            dX[sel, :, K + kk] += dt[:, None] * u
    mid = (k >= 0) & (k < K - 1)
    if mid.any():
        km = k[mid]
        T = t[km + 1] - t[km]
        Im, Dm = interval(T, psi[km], psi[km + 1], s[km], s[km + 1], (tq[mid] - t[km]) / T)
        X[mid] = C[km] + Im
        dm = dC[km].copy()
        rows = np.arange(len(km))
        for col, idx in enumerate((km, km + 1, K + km, K + km + 1)):
            dm[rows, :, idx] += Dm[:, :, col]
        dX[mid] = dm
    return X, dX


class _SensorModel:
    """The parameters and whitened measurement rows of :func:`crlb_sensors`' model.

    One block of columns per robot over ALL its samples given here: ``a``
    (2), the headings (K), the speeds (K, unless known), the compass bias
    (1, if modelled), the process steps (2K, if modelled); the common range
    scale last.  A view of the first ``n`` samples of each robot (what was
    known at some time) uses a subset of these columns, so the information of
    measurements whose rows do not change as later samples arrive can be
    summed once (:func:`crlb_for_sim`).
    """

    def __init__(self, rob, ts, hd_rad, sp, n: int, noise: SensorNoise):
        self.n, self.noise = n, noise
        self.keep_speed = noise.speed != "known"
        self.has_bias = noise.bias_sigma_deg is not None
        self.has_proc = noise.process_sigma_m is not None
        self.tracks, self.base, nxt = [], np.zeros(n, np.int64), 0
        for i in range(n):
            sel = np.flatnonzero(rob == i)
            sel = sel[np.argsort(ts[sel], kind="stable")]
            K = len(sel)
            self.base[i] = nxt
            if K == 0:  # never heard from: cannot be dead-reckoned, so it is not placed (its ranges dropped)
                self.tracks.append(None)
                nxt += 2
                continue
            self.tracks.append((sel, ts[sel], np.unwrap(hd_rad[sel]), sp[sel], K))
            nxt += 2 + K + (K if self.keep_speed else 0) + (1 if self.has_bias else 0) + (2 * K if self.has_proc else 0)
        self.has_scale = noise.range_scale_sigma is not None
        self.scale_col = nxt  # the common range scale, last (one column for the whole log)
        self.dim = nxt + (1 if self.has_scale else 0)

    def n_samples(self, i: int) -> int:
        return 0 if self.tracks[i] is None else self.tracks[i][4]

    def _offsets(self, i: int):
        """Column offsets of robot i's headings, speeds, bias and process steps (from its base)."""
        K = self.n_samples(i)
        o_s = 2 + K
        o_b = o_s + (K if self.keep_speed else 0)
        o_w = o_b + (1 if self.has_bias else 0)
        return 2, o_s, o_b, o_w

    def columns(self, i: int, k: int) -> np.ndarray:
        """Columns of robot i's parameters that exist with its first ``k`` samples."""
        if self.tracks[i] is None or k == 0:
            return np.zeros(0, np.int64)
        o_h, o_s, o_b, o_w = self._offsets(i)
        c = [np.arange(2), o_h + np.arange(k)]
        if self.keep_speed:
            c.append(o_s + np.arange(k))
        if self.has_bias:
            c.append(np.array([o_b]))
        if self.has_proc:
            c.append(o_w + np.arange(2 * k))
        return self.base[i] + np.concatenate(c)

    def last_sample_t(self, i: int, k: int | None = None) -> float:
        """Time of robot i's k-th sample (its last one with ``k=None``), s; -inf without samples."""
        if self.tracks[i] is None or k == 0:
            return -math.inf
        t_i = self.tracks[i][1]
        return float(t_i[-1] if k is None else t_i[k - 1])

    def position_rows(self, i: int, t_at, k: int | None = None):
        """(m, 2, cols) Jacobian of robot i's positions at times ``t_at`` and the column indices.

        From robot i's first ``k`` samples (all with ``None``): positions past
        the k-th sample are extrapolated as :func:`dead_reckon_track` does.
        """
        t_at = np.asarray(t_at, float)
        if self.tracks[i] is None:
            return np.broadcast_to(np.eye(2), (len(t_at), 2, 2)).copy(), self.base[i] + np.arange(2)
        _, t_i, psi_i, s_i, K = self.tracks[i]
        k = K if k is None else int(k)
        t_i, psi_i, s_i = t_i[:k], psi_i[:k], s_i[:k]
        _, dX = dead_reckon_track(t_i, psi_i, s_i, t_at)
        if not self.keep_speed:
            dX = dX[:, :, :k]
        J = np.concatenate([np.broadcast_to(np.eye(2), (len(t_at), 2, 2)), dX], axis=2)
        o_h, o_s, o_b, o_w = self._offsets(i)
        cols = [np.arange(2), o_h + np.arange(k)] + ([o_s + np.arange(k)] if self.keep_speed else [])
        if self.has_proc:
            # process steps: w_j moves the robot over its interval j (linear in time), and after it
            T_last = float(np.median(np.diff(t_i))) if k > 1 else 4.0
            ends = np.r_[t_i[1:], t_i[-1] + T_last]
            frac = np.clip((t_at[:, None] - t_i[None, :]) / (ends - t_i)[None, :], 0.0, None)
            frac[:, :-1] = np.minimum(frac[:, :-1], 1.0)
            W = np.zeros((len(t_at), 2, 2 * k))
            W[:, 0, 0::2] = frac
            W[:, 1, 1::2] = frac
            J = np.concatenate([J, W], axis=2)
            cols.append(o_w + np.arange(2 * k))
        return J, self.base[i] + np.concatenate(cols)

    def range_rows(self, rx, tx, trx, ttx, sep, k=None):
        """COO ``(rows, cols, vals)`` of the whitened range rows, row ``m`` for range ``m``.

        ``k`` (n_robots,): samples of each robot to dead-reckon from (all with
        ``None``); no end may be a robot without samples.
        """
        rows_i, cols_i, vals = [], [], []
        if len(rx):
            h = sep[:, :2]
            rr = np.sqrt((sep ** 2).sum(axis=1))
            g = np.where(rr[:, None] > 0, h / np.where(rr > 0, rr, 1.0)[:, None], 0.0) / self.noise.range_sigma_m
            for end, t_end, sign in ((rx, trx, 1.0), (tx, ttx, -1.0)):
                for i in np.unique(end):
                    m = np.flatnonzero(end == i)
                    J, cols = self.position_rows(int(i), t_end[m], None if k is None else k[i])
                    v = sign * np.einsum("mc,mcp->mp", g[m], J)
                    rows_i.append(np.repeat(m, len(cols)))
                    cols_i.append(np.tile(cols, len(m)))
                    vals.append(v.ravel())
            if self.has_scale:  # r = (1 + kappa) |sep|: d r / d kappa = |sep| at kappa = 0
                rows_i.append(np.arange(len(rx))), cols_i.append(np.full(len(rx), self.scale_col))
                vals.append(rr / self.noise.range_sigma_m)
        return _coo(rows_i, cols_i, vals)

    def prior_rows(self):
        """COO ``(rows, cols, vals)`` of the sample and prior rows, and each row's ``(robot, sample)``.

        A row needs robot ``robot``'s samples up to index ``sample``
        (``(-1, -1)``: none, the range-scale prior).
        """
        noise = self.noise
        rows_i, cols_i, vals, need = [], [], [], []
        r0 = 0

        def put(r, c, v, i, j):
            nonlocal r0
            rows_i.append(r0 + r), cols_i.append(c), vals.append(v)
            need.append(np.column_stack([np.full(len(j), i), j]))
            r0 += len(j)

        if self.has_scale:
            put(np.array([0]), np.array([self.scale_col]), np.array([1.0 / noise.range_scale_sigma]), -1, np.array([-1]))
        sh = math.radians(noise.heading_sigma_deg)
        for i in range(self.n):
            if self.tracks[i] is None:
                continue
            _, t_i, psi_i, s_i, K = self.tracks[i]
            b = self.base[i]
            o_h, o_s, o_b, o_w = self._offsets(i)
            k = np.arange(K)
            if self.has_bias:  # h_k = psi_k + bias + noise: two entries per row
                put(np.r_[k, k], np.r_[b + o_h + k, np.full(K, b + o_b)], np.full(2 * K, 1.0 / sh), i, k)
                need[-1] = need[-1][:K]
            else:
                put(k, b + o_h + k, np.full(K, 1.0 / sh), i, k)
            if noise.speed == "log":
                sv = np.maximum(s_i, MIN_SPEED_MPS)
                info = 1.0 / (noise.speed_sigma_frac * sv) ** 2 + 2.0 / sv ** 2
                put(k, b + o_s + k, np.sqrt(info), i, k)
            if self.keep_speed and noise.speed_change_sigma_mps is not None and K > 1:
                k1 = np.arange(K - 1)
                w = 1.0 / noise.speed_change_sigma_mps
                put(np.r_[k1, k1], np.r_[b + o_s + k1, b + o_s + 1 + k1],
                    np.r_[np.full(K - 1, -w), np.full(K - 1, w)], i, k1 + 1)
                need[-1] = need[-1][:K - 1]
            if self.has_bias:
                put(np.array([0]), np.array([b + o_b]), np.array([1.0 / math.radians(noise.bias_sigma_deg)]),
                    i, np.array([0]))
            if self.has_proc:
                put(np.arange(2 * K), b + o_w + np.arange(2 * K), np.full(2 * K, 1.0 / noise.process_sigma_m),
                    i, np.repeat(k, 2))
        r, c, v = _coo(rows_i, cols_i, vals)
        return r, c, v, (np.concatenate(need) if need else np.zeros((0, 2), np.int64))

    def query_rows(self, tq, origin: int, k=None) -> np.ndarray:
        """(Q, 2n, dim) Jacobian of every robot's position relative to the origin at times ``tq``."""
        tq = np.asarray(tq, float)
        G = np.zeros((len(tq), 2 * self.n, self.dim))
        Jo, co = self.position_rows(origin, tq, None if k is None else k[origin])
        for i in range(self.n):
            if i == origin or (k is not None and k[i] == 0):
                continue  # a robot without samples yet has no rows (it is not placed)
            Ji, ci = self.position_rows(i, tq, None if k is None else k[i])
            G[:, 2 * i:2 * i + 2, ci] += Ji
            G[:, 2 * i:2 * i + 2, co] -= Jo
        return G


def _coo(rows_i, cols_i, vals):
    if not vals:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(rows_i).astype(np.int64), np.concatenate(cols_i).astype(np.int64), np.concatenate(vals)


def _gram(rows, cols, vals, n_rows: int, dim: int):
    """``J^T J`` of the COO rows (sparse, ``dim`` x ``dim``)."""
    import scipy.sparse

    J = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(n_rows, dim))
    return (J.T @ J).tocsr(), J


def crlb_sensors(sample_robot, sample_t_s, sample_heading_deg, sample_speed_mps,
                 range_rx, range_tx, range_t_rx_s, range_t_tx_s, range_separation_m,
                 query_t_s, query_positions_m=None, *, n_robots: int, origin: int = 0,
                 noise: SensorNoise = SensorNoise(), range_model_offset_m=None,
                 query_model_offset_m=None) -> SensorBound:
    """Cramer-Rao bound on the north-frame configuration from the raw samples.

    The model is in the comment block above this function's definition in
    ``shoal/eval/crlb.py`` and in ``docs/benchmarks/bounds.md``: one compass heading (and
    speed) per heartbeat, dead reckoning between samples, ranges at their own
    times, the true motion beyond the dead reckoning known (genie), outliers
    absent.  Evaluated at the true values.  With
    ``noise.extrapolation_sigma_m`` set, a query time past a robot's last
    sample adds the unpredicted motion since that sample
    (:meth:`SensorNoise.extrapolation_covariance_m2`, independent of the data) to
    the bound: the filtering bound.

    Parameters
    ----------
    sample_robot : ndarray of int, shape (S,)
        Robot index of each heartbeat sample.
    sample_t_s, sample_heading_deg, sample_speed_mps : ndarray, shape (S,)
        Its time (s), TRUE heading (deg clockwise from north) and TRUE speed
        (m/s) at that time.
    range_rx, range_tx : ndarray of int, shape (R,)
        Receiver and transmitter of each range.
    range_t_rx_s, range_t_tx_s : ndarray, shape (R,)
        Arrival and emission times of each ping, seconds.
    range_separation_m : ndarray, shape (R, 3)
        TRUE NED vector from the transmitter at ``t_tx`` to the receiver at
        ``t_rx``, metres (its horizontal part over its length is the range's
        gradient; depths known).
    query_t_s : ndarray, shape (Q,)
        Times at which the configuration is bounded.
    query_positions_m : ndarray, shape (Q, n_robots, 2 or 3), optional
        True positions at the query times (NED, metres), for the rotation and
        shape parts; without them those are ``inf``.
    range_model_offset_m : ndarray, shape (R,), optional
        What the motion beyond the dead reckoning (``m`` above) adds to each
        true range, metres; with ``query_model_offset_m`` (Q, n_robots, 2),
        ``m`` at the query times, it gives ``model_error_m``.
    n_robots, origin : int
        Robot count and the origin's index.
    noise : SensorNoise

    Returns
    -------
    SensorBound
    """
    rob = np.asarray(sample_robot, np.int64)
    ts = np.asarray(sample_t_s, float)
    hd = np.deg2rad(np.asarray(sample_heading_deg, float))
    sp = np.asarray(sample_speed_mps, float)
    rx, tx = np.asarray(range_rx, np.int64), np.asarray(range_tx, np.int64)
    trx, ttx = np.asarray(range_t_rx_s, float), np.asarray(range_t_tx_s, float)
    sep = np.asarray(range_separation_m, float).reshape(-1, 3)
    tq = np.atleast_1d(np.asarray(query_t_s, float))
    n = int(n_robots)
    if not (0 <= origin < n):
        raise ValueError(f"origin must be a robot index in [0, {n}); got {origin}")
    for nm, a in (("sample_robot", rob), ("range_rx", rx), ("range_tx", tx)):
        if len(a) and (a.min() < 0 or a.max() >= n):
            raise ValueError(f"{nm} must hold robot indices in [0, {n})")
    if not (len(rx) == len(tx) == len(trx) == len(ttx) == len(sep)):
        raise ValueError("the range arrays must have one length")

    model = _SensorModel(rob, ts, hd, sp, n, noise)
    if model.tracks[origin] is None:
        raise ValueError(f"the origin (robot {origin}) has no heartbeat sample: it cannot be dead-reckoned")
    silent = np.array([tr_ is None for tr_ in model.tracks])
    if silent.any():
        ok = ~(silent[rx] | silent[tx])
        rx, tx, trx, ttx, sep = rx[ok], tx[ok], trx[ok], ttx[ok], sep[ok]
        if range_model_offset_m is not None:
            range_model_offset_m = np.asarray(range_model_offset_m, float)[ok]
    r1, c1, v1 = model.range_rows(rx, tx, trx, ttx, sep)
    r2, c2, v2, _ = model.prior_rows()
    F, J = _gram(np.r_[r1, len(rx) + r2], np.r_[c1, c2], np.r_[v1, v2],
                 len(rx) + (int(r2.max()) + 1 if len(r2) else 0), model.dim)
    free = np.ones(model.dim, bool)
    free[model.base[origin]:model.base[origin] + 2] = False  # the gauge: the origin's first position held
    for i in np.flatnonzero(silent):
        free[model.base[i]:model.base[i] + 2] = False
    fi = np.flatnonzero(free)
    jte = None
    if range_model_offset_m is not None:
        # linearised efficient estimate with m = 0 assumed: d_theta = F^-1 J^T W (range offsets)
        ew = np.zeros(J.shape[0])
        ew[:len(rx)] = np.asarray(range_model_offset_m, float) / noise.range_sigma_m
        jte = (J.T @ ew)[fi]
    gaps = np.array([[0.0 if silent[i] else t - model.last_sample_t(i) for i in range(n)] for t in tq])
    return _sensor_bound(F[fi][:, fi].toarray(), model.query_rows(tq, origin)[:, :, fi], silent, origin,
                         noise.extrapolation_covariance_m2(gaps.reshape(len(tq), n), origin), query_positions_m, jte,
                         query_model_offset_m)


def _sensor_bound(F, G, silent, origin: int, extra_cov_m2, query_positions_m=None, jte=None,
                  query_model_offset_m=None) -> SensorBound:
    """The bound at the query times from the information ``F`` over the free parameters.

    ``G`` (Q, 2n, p): the relative positions' rows; ``extra_cov_m2`` (Q, n, n):
    per-axis covariance of the robots' unpredicted motion since their last
    samples relative to the origin (independent of the data), added to the bound; ``jte`` (p,):
    ``J^T W e`` of the range model offsets, for the model error.
    """
    nq, w2 = G.shape[0], G.shape[1]
    n = w2 // 2
    Gf = G.reshape(nq * w2, -1)
    try:
        cf = scipy.linalg.cho_factor(F, lower=True, check_finite=False)
        Y = scipy.linalg.cho_solve(cf, Gf.T, check_finite=False)
        unplaced = np.zeros(w2 * nq, bool)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(F)
        ok = w > EIG_RTOL * max(w.max(initial=0.0), 1e-300)
        Y = V[:, ok] @ ((V[:, ok].T @ Gf.T) / w[ok, None])
        unplaced = np.abs(Gf @ V[:, ~ok]).max(axis=1, initial=0.0) > 1e-9 * max(np.abs(Gf).max(), 1.0)
    cov = np.stack([Gf[q * w2:(q + 1) * w2] @ Y[:, q * w2:(q + 1) * w2] for q in range(nq)]).reshape(nq, w2, w2)
    others = np.arange(n) != origin
    # the unpredicted motion: robot i's relative position moves by e_i - e_origin
    cov = cov + np.kron(np.asarray(extra_cov_m2, float).reshape(nq, n, n), np.eye(2))
    model_err = None
    if jte is not None:
        dtheta = Y.T @ jte  # = G F^-1 J^T W e, by the symmetry of F
        mq = np.zeros((nq, n, 2)) if query_model_offset_m is None else \
            np.asarray(query_model_offset_m, float).reshape(nq, n, 2)
        model_err = dtheta.reshape(nq, n, 2) - (mq - mq[:, origin:origin + 1])
        model_err[:, origin] = 0.0
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    unplaced = unplaced.reshape(nq, n, 2).any(axis=2) | silent[None, :]
    per = np.sqrt(np.clip(np.einsum("qicic->qi", cov.reshape(nq, n, 2, n, 2)), 0.0, None))
    per[unplaced] = np.inf
    per[:, origin] = 0.0
    rms = np.sqrt(np.mean(per[:, others] ** 2, axis=1)) if others.any() else np.zeros(nq)

    # rotation about the centroid (robots but the origin) and the shape left after a rigid motion
    rot = np.full(nq, np.inf)
    shape = np.full(nq, np.inf)
    idx = np.flatnonzero(others)
    if query_positions_m is not None and len(idx) >= 2:
        Pq = np.asarray(query_positions_m, float).reshape(nq, n, -1)[:, :, :2]
        for q in range(nq):
            iq = idx[~unplaced[q, idx]]
            if len(iq) < 2:
                continue
            cq = np.ravel(np.column_stack([2 * iq, 2 * iq + 1]))
            rot[q], shape[q] = _rotation_and_shape(cov[q][np.ix_(cq, cq)], Pq[q, iq] - Pq[q, origin])
    m_rms = m_rot = None
    if model_err is not None:
        m_rms = np.sqrt(np.mean(np.sum(model_err[:, others & ~silent] ** 2, axis=2), axis=1))
        m_rot = np.full(nq, np.nan)
        if query_positions_m is not None and len(idx) >= 2:
            for q in range(nq):
                iq = idx[~silent[idx]]
                if len(iq) < 2:
                    continue
                c = Pq[q, iq] - Pq[q, iq].mean(axis=0)
                d = model_err[q, iq]
                m_rot[q] = math.degrees(float(np.sum(c[:, 0] * d[:, 1] - c[:, 1] * d[:, 0]) / np.sum(c ** 2)))
    return SensorBound(per_robot_m=per, rms_m=rms, rotation_std_deg=rot, shape_rms_m=shape,
                       covariance=cov, n_parameters=int(F.shape[0]), model_error_m=model_err,
                       model_rms_m=m_rms, model_rotation_deg=m_rot)


def _rotation_and_shape(cov: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """Bound on the best-fit rotation (deg) and on the RMS left after the best rigid motion (m).

    ``cov`` (2m, 2m): covariance bound of the relative positions ``q`` (m, 2).
    Linearised Procrustes: the rotation about the centroid is
    ``sum(c x d) / sum(|c|^2)`` for errors ``d``, ``c = q - mean(q)``; the
    residual is the error projected off the translations and that rotation.
    """
    m = len(q)
    c = q - q.mean(axis=0)
    rv = np.column_stack([-c[:, 1], c[:, 0]]).ravel()
    g = rv / float(c.ravel() @ c.ravel())
    rot = math.degrees(math.sqrt(max(float(g @ cov @ g), 0.0)))
    B = np.column_stack([np.tile([1.0, 0.0], m), np.tile([0.0, 1.0], m), rv])
    Q, _ = np.linalg.qr(B)
    Pi = np.eye(2 * m) - Q @ Q.T
    shape = math.sqrt(max(float(np.trace(Pi @ cov @ Pi)) / m, 0.0))
    return rot, shape


@dataclass(frozen=True)
class SimBound:
    """:func:`crlb_for_sim`: the sensor-model bound at the end of each cycle of a simulation.

    Attributes
    ----------
    cycle : ndarray of int, shape (n,)
        Cycle index (``shoal.solve.epochs`` numbering, 0-based).
    t_s : ndarray, shape (n,)
        Query time: the cycle's end (where the solver stamps its estimate), s.
    rms_m, rotation_std_deg, shape_rms_m : ndarray, shape (n,)
        As in :class:`SensorBound`, one value per cycle.
    per_robot_m : ndarray, shape (n, n_robots)
    ids : ndarray of int
        Robot ids (columns of ``per_robot_m``).
    origin : int
        Origin robot id.
    lookahead_cycles : int
        Cycles of data after the bounded one that were used.
    noise : SensorNoise
    model_rms_m, model_rotation_deg, model_shape_m : ndarray, shape (n,)
        :attr:`SensorBound.model_rms_m` and ``model_rotation_deg``: the error
        an efficient estimator makes by taking the dead reckoning between
        samples as exact, and its RMS left after the best rigid motion
        (NaN when not computed).
    mode : {"smoothing", "filtering"}
        ``"filtering"``: from the heartbeats emitted before each query time
        only, with the motion since each robot's last one unknown
        (:func:`crlb_for_sim`).
    covariance : ndarray, shape (n, n_robots, 2, 2)
        Each robot's (north, east) covariance bound relative to the origin at
        the query time, m^2 (``inf`` on the diagonal where the data cannot
        place it; zero for the origin).
    gap_s : ndarray, shape (n, n_robots)
        Time from each robot's last sample used to the query time, s
        (negative: the query falls before it; ``inf``: no sample yet).
    extrapolation_m : ndarray, shape (n, n_robots)
        The part of ``per_robot_m`` (in quadrature) that is the unpredicted
        motion since the last samples of the robot and of the origin
        (:meth:`SensorNoise.extrapolation_covariance_m2`); zero without that model.
    strict_rms_m : ndarray, shape (n,)
        ``rms_m`` without that part: the bound with the motion past the last
        samples known but for what the samples' own noise does to it.
    """

    cycle: np.ndarray
    t_s: np.ndarray
    rms_m: np.ndarray
    rotation_std_deg: np.ndarray
    shape_rms_m: np.ndarray
    per_robot_m: np.ndarray
    ids: np.ndarray
    origin: int
    lookahead_cycles: int
    noise: SensorNoise
    model_rms_m: np.ndarray | None = None
    model_rotation_deg: np.ndarray | None = None
    model_shape_m: np.ndarray | None = None
    mode: str = "smoothing"
    covariance: np.ndarray | None = field(default=None, repr=False)
    gap_s: np.ndarray | None = field(default=None, repr=False)
    extrapolation_m: np.ndarray | None = field(default=None, repr=False)
    strict_rms_m: np.ndarray | None = None


def _beyond_dead_reckoning(traj, s_rob, s_t, s_h, s_v, rob, t):
    """``m_i(t)``: true horizontal position minus (position at the first sample + dead reckoning), m.

    Zero for a robot without samples (it is not placed; its ranges are dropped).
    """
    out = np.zeros((len(t), 2))
    for i in np.unique(rob):
        m = np.flatnonzero(rob == i)
        sel = np.flatnonzero(s_rob == i)
        if not len(sel):
            continue
        sel = sel[np.argsort(s_t[sel], kind="stable")]
        X = dead_reckon_track(s_t[sel], np.unwrap(np.deg2rad(s_h[sel])), s_v[sel], t[m])[0]
        p0 = traj.positions_at(s_t[sel[0]], i)[:2]
        out[m] = traj.positions_at(t[m], np.full(len(m), i))[:, :2] - p0 - X
    return out


def motion_residual_sigma_m(result) -> float:
    """Per-axis RMS (m) of what each interval's true displacement adds to its dead reckoning.

    The dead reckoning is that of the TRUE heading and speed samples
    (:func:`dead_reckon_track`), so this is the motion between heartbeats that
    the samples do not show (wander, speed changes, current), the scale for
    :attr:`SensorNoise.process_sigma_m`.
    """
    em, tr = result.emissions, result.trajectory
    d = []
    for i in range(len(result.ids)):
        t = np.sort(em["t_true"][em["robot"] == i])
        if len(t) < 2:
            continue
        h, v = tr.heading_speed_at(t, np.full(len(t), i))
        X = dead_reckon_track(t, np.unwrap(np.deg2rad(h)), v, t)[0]
        P = tr.positions_at(t, np.full(len(t), i))[:, :2]
        d.append(np.diff(P - X, axis=0))
    if not d:
        raise ValueError("no robot has two heartbeats")
    d = np.concatenate(d)
    return float(np.sqrt(np.mean(d ** 2)))


def _true_sample_epochs(result):
    """The log's heartbeats at their true times with the TRUE heading and speed (no ranges), as epochs."""
    import dataclasses

    from shoal.solve.epochs import build_epochs

    em, tr = result.emissions, result.trajectory
    lg = np.asarray(result.logged)
    t_true, rob = em["t_true"][lg], em["robot"][lg]
    h, v = tr.heading_speed_at(t_true, rob)
    ep = build_epochs([dataclasses.replace(hb, t=float(t), heading=float(hh) % 360.0, speed=float(vv), ranges=())
                       for hb, t, hh, vv in zip(result.heartbeats, t_true, h, v)])
    if not np.array_equal(np.asarray(ep.ids), np.asarray(result.ids)):
        raise ValueError("the log's robots differ from the simulation's")
    return ep


def extrapolation_residual_sigma_m(result, gaps_s) -> np.ndarray:
    """Per-axis RMS (m) of what the solver's extrapolation past a heartbeat misses, at each gap.

    For every logged heartbeat of a robot with an earlier one, the solver's
    dead reckoning (:meth:`shoal.solve.epochs.Epochs.dead_reckon` of the log
    cut just after it: speed held, the heading turning on at the rate between
    the last two samples for at most one period, then held) of the TRUE
    heading and speed samples is compared with the true displacement
    ``gap`` seconds later: the motion after a robot's last sample that the
    samples do not predict (wander, speed changes, current), the scale for
    :attr:`SensorNoise.extrapolation_sigma_m`.

    Parameters
    ----------
    result : SimResult
    gaps_s : sequence of float
        Gaps past the heartbeat, s (> 0).

    Returns
    -------
    ndarray, shape (len(gaps_s),)
        Metres.
    """
    g = np.asarray(gaps_s, float).reshape(-1)
    if not (g.size and np.all(g > 0) and np.all(np.isfinite(g))):
        raise ValueError(f"gaps_s must be positive and finite; got {gaps_s!r}")
    tr = result.trajectory
    ep = _true_sample_epochs(result)
    e, seen = [], np.zeros(len(ep.ids), int)
    for i, tj in zip(ep.hb_robot, ep.hb_t):
        seen[i] += 1
        if seen[i] < 2:
            continue
        view = ep.until(tj + 1e-6)
        d = view.dead_reckon(np.full(len(g) + 1, i), np.r_[tj, tj + g])
        P = tr.positions_at(np.r_[tj, tj + g], np.full(len(g) + 1, i))
        e.append((P[1:, :2] - P[0, :2]) - (d[1:] - d[0]))
    if not e:
        raise ValueError("no robot has two heartbeats")
    return np.sqrt(np.mean(np.square(e), axis=(0, 2)))


def extrapolation_errors_m(result, t_s) -> tuple[np.ndarray, np.ndarray]:
    """What the solver's extrapolation of the TRUE samples misses at given times, robot by robot.

    At each time, each robot is extrapolated from its last logged heartbeat
    before it as the solver does (:meth:`shoal.solve.epochs.Epochs.dead_reckon`
    of the log cut there, with the true heading and speed samples): the
    realised unpredicted motion that :attr:`SensorNoise.extrapolation_sigma_m`
    models.

    Parameters
    ----------
    result : SimResult
    t_s : sequence of float
        Times, s (e.g. the cycle ends).

    Returns
    -------
    error_m : ndarray, shape (Q, n_robots, 2)
        True position minus the extrapolation (north, east), metres; NaN for a
        robot with fewer than two heartbeats before the time.
    gap_s : ndarray, shape (Q, n_robots)
        Time since that last heartbeat, s (``inf`` without one).
    """
    tr = result.trajectory
    ep = _true_sample_epochs(result)
    tq = np.asarray(t_s, float).reshape(-1)
    n = len(ep.ids)
    err = np.full((len(tq), n, 2), np.nan)
    gap = np.full((len(tq), n), np.inf)
    for q, cut in enumerate(tq):
        view = ep.until(cut)
        cnt = np.bincount(view.hb_robot, minlength=n)
        for i in np.flatnonzero(cnt >= 1):
            gap[q, i] = cut - view.hb_t[view.hb_robot == i].max()
        rob = np.flatnonzero(cnt >= 2)
        if not len(rob):
            continue
        m = len(rob)
        last = cut - gap[q, rob]
        d = view.dead_reckon(np.r_[rob, rob], np.r_[last, np.full(m, cut)])
        P = tr.positions_at(np.r_[last, np.full(m, cut)], np.r_[rob, rob])[:, :2]
        err[q, rob] = (P[m:] - P[:m]) - (d[m:] - d[:m])
    return err, gap


def _extrapolation_correlation(result, noise: SensorNoise) -> float:
    """:attr:`SensorNoise.extrapolation_correlation` matched to the pairs' relative errors at the cycle ends.

    At every cycle end, :func:`extrapolation_errors_m` ``e_i`` at gap
    ``tau_i`` of each robot heard twice before it; the configuration sees the
    differences ``e_i - e_j``, so ``rho`` is chosen to give their summed
    square over all pairs, cycle ends and axes its model value
    ``sum (s_i^2 + s_j^2 - 2 rho s_i s_j)``, ``s = sigma(tau)`` (clipped to
    [0, 0.95]).
    """
    from shoal.solve.epochs import build_epochs

    err, gap = extrapolation_errors_m(result, np.asarray(build_epochs(result.heartbeats).boundaries, float)[1:])
    se = ss = sc = 0.0
    for e, g in zip(err, gap):
        ok = np.isfinite(e[:, 0])
        m = int(ok.sum())
        if m < 2:
            continue
        e = e[ok]
        s = np.sqrt(noise.extrapolation_variance_m2(g[ok]))
        se += float(np.sum(m * (e ** 2).sum(axis=0) - e.sum(axis=0) ** 2))  # sum over pairs of (e_i - e_j)^2
        ss += 2.0 * (m - 1) * float(np.sum(s ** 2))  # both axes
        sc += 2.0 * float(s.sum() ** 2 - np.sum(s ** 2))  # 2 * sum over pairs of s_i s_j, both axes
    return float(np.clip((ss - se) / sc, 0.0, 0.95)) if sc > 0 else 0.0


def _scenario_noise(sc) -> SensorNoise:
    """The scenario's compass, speed log and range noise, bias known."""
    return SensorNoise(heading_sigma_deg=sc.sensors.compass_noise_deg,
                       speed="log" if sc.sensors.speed_log else "free",
                       speed_sigma_frac=max(sc.sensors.speed_noise_frac, 1e-6),
                       range_sigma_m=max(sc.acoustics.range_noise_m, 1e-6))


def calibrate_extrapolation(result, noise: SensorNoise | None = None) -> SensorNoise:
    """``noise`` with its extrapolation model fitted to a simulation.

    :func:`extrapolation_residual_sigma_m` at a quarter, half, three
    quarters and one cycle period; the power law
    ``sigma(gap) = sigma_T (gap / T) ** gamma`` fitted to them in log-log
    (least squares): ``extrapolation_sigma_m = sigma_T``,
    ``extrapolation_horizon_s = T`` (the period),
    ``extrapolation_exponent = gamma``; ``extrapolation_correlation`` such
    that the model gives the summed square of the differences of two robots'
    extrapolation errors at the cycle ends (what the configuration sees:
    the swarm turns and speeds up together).

    Parameters
    ----------
    result : SimResult
    noise : SensorNoise, optional
        Default: the scenario's sensors (as :func:`crlb_for_sim`).

    Returns
    -------
    SensorNoise
    """
    import dataclasses

    from shoal.solve.epochs import build_epochs

    noise = _scenario_noise(result.scenario) if noise is None else noise
    T = float(build_epochs(result.heartbeats).period_s)
    x = np.array([0.25, 0.5, 0.75, 1.0])
    s = extrapolation_residual_sigma_m(result, x * T)
    if not np.all(s > 0):
        raise ValueError("the motion past the heartbeats is predicted exactly; no extrapolation model to fit")
    gamma, log_s = np.polyfit(np.log(x), np.log(s), 1)
    fitted = dataclasses.replace(noise, extrapolation_sigma_m=float(np.exp(log_s)), extrapolation_horizon_s=T,
                                 extrapolation_exponent=float(gamma), extrapolation_correlation=0.0)
    return dataclasses.replace(fitted, extrapolation_correlation=_extrapolation_correlation(result, fitted))


def crlb_for_sim(result, *, noise: SensorNoise | None = None, origin: int | None = None,
                 mode: Literal["smoothing", "filtering"] = "smoothing", lookahead_cycles: int | None = None,
                 cycles=None, query_t_s=None, model_error: bool = False, window: int = 0,
                 sound_speed_error: bool = False) -> SimBound:
    """:func:`crlb_sensors` at every cycle of a simulation, with all the data so far.

    ``mode="smoothing"`` (default): the bound at cycle ``k`` uses every
    heartbeat sample and every range carried by a heartbeat of cycles
    ``0 .. k + lookahead_cycles`` (the solver's dead reckoning interpolates to
    the next heartbeat, so one cycle of look-ahead gives the bound at least the
    solver's data), at the true times, headings, speeds and positions of
    ``result`` (a :class:`shoal.sim.SimResult`).  Cycles as
    :func:`shoal.solve.epochs.build_epochs` cuts the log.

    ``mode="filtering"``: the bound on what the live estimate reports
    (``shoal.solve(..., causal=True)``): at the end of cycle ``k`` from the
    heartbeats emitted before it (cycles ``0 .. k``, no look-ahead), with the
    motion since each robot's last heartbeat unknown beyond what the dead
    reckoning predicts (``noise.extrapolation_sigma_m``; by default fitted to
    ``result`` with :func:`calibrate_extrapolation`).  The part of the bound
    the data give (``strict_rms_m``) is a lower bound under the same genie as
    the smoothing bound; the added extrapolation is exact for its model and
    indicative as a model of the real motion (``docs/benchmarks/bounds.md``).

    With ``window=0`` the information of cycle ``k`` is that of cycle
    ``k - 1`` plus the rows of the data that arrived in it: a measurement
    whose dead reckoning no later sample changes (a time at or before its
    robots' samples so far) is added once; one past its robot's last sample
    (a ping whose own heartbeat was not logged) is re-linearised at every
    cycle until a later sample fixes it.  Equal to :func:`crlb_sensors` on
    the data of each cycle.

    Parameters
    ----------
    result : SimResult
    noise : SensorNoise, optional
        Default: the scenario's compass noise and speed log (``"log"`` with its
        ``speed_noise_frac``, ``"free"`` without a log), range noise, bias
        known; with ``mode="filtering"``, the extrapolation model fitted.
    origin : int, optional
        Origin robot id (default: the smallest).
    mode : {"smoothing", "filtering"}
    lookahead_cycles : int, optional
        >= 0; default 1 (smoothing) or 0 (filtering, which takes no other).
    cycles : sequence of int, optional
        Cycles to bound (default: all).
    query_t_s : sequence of float, optional
        One query time per bounded cycle (default: each cycle's end).
    model_error : bool
        Also compute the error of taking the dead reckoning as exact
        (``SimBound.model_rms_m``).
    window : int
        0 (default): all the data so far.  ``w >= 1``: only the heartbeats of
        cycles ``k - w + 1 .. k + lookahead_cycles`` -- a solver that forgets
        everything older (no prior carried over), for comparison.
    sound_speed_error : bool
        Add to the model error (``model_rms_m``) what the simulated sound
        speed does to the ranges: each is ``path * (c_assumed / c_true - 1)``
        off (about -0.25 % for Mackenzie water at 1503-1505 m/s heard at an
        assumed 1500 m/s), i.e. the error of the efficient estimator that
        takes the range scale as exact.  With ``model_error=False`` it is
        that error alone.  With ``noise.range_scale_sigma`` set, the bound's
        estimator has the scale as an unknown and absorbs most of it.

    Returns
    -------
    SimBound
    """
    from shoal.solve.epochs import build_epochs

    if mode not in ("smoothing", "filtering"):
        raise ValueError(f"mode must be 'smoothing' or 'filtering'; got {mode!r}")
    if lookahead_cycles is None:
        lookahead_cycles = 1 if mode == "smoothing" else 0
    if int(lookahead_cycles) < 0:
        raise ValueError(f"lookahead_cycles must be >= 0; got {lookahead_cycles!r}")
    if mode == "filtering" and int(lookahead_cycles) != 0:
        raise ValueError(f"a filtering bound has no look-ahead; got lookahead_cycles={lookahead_cycles!r}")
    if int(window) < 0:
        raise ValueError(f"window must be >= 0 (0: all the data so far); got {window!r}")
    sc = result.scenario
    if noise is None:
        noise = calibrate_extrapolation(result) if mode == "filtering" else _scenario_noise(sc)
    ids = np.asarray(result.ids)
    ep = build_epochs(result.heartbeats)
    if not np.array_equal(np.asarray(ep.ids), ids):
        raise ValueError("the log's robots differ from the simulation's")
    o = 0 if origin is None else int(np.searchsorted(ids, origin))
    if origin is not None and (o >= len(ids) or ids[o] != origin):
        raise ValueError(f"origin {origin} is not a robot of the simulation")
    em, rc, tr = result.emissions, result.receptions, result.trajectory
    logged = np.asarray(result.logged)
    hb_of_em = np.full(len(em["robot"]), -1)
    hb_of_em[logged] = np.arange(len(logged))
    s_rob = em["robot"][logged]
    s_t = em["t_true"][logged]
    s_h, s_v = tr.heading_speed_at(s_t, s_rob)
    s_cyc = ep.hb_cycle
    rep = np.flatnonzero(rc["reported"] & (hb_of_em[np.maximum(rc["carried_by"], 0)] >= 0))
    r_cyc = s_cyc[hb_of_em[rc["carried_by"][rep]]]
    r_rx, r_tx = rc["rx"][rep], rc["tx"][rep]
    r_trx = rc["t_arrival"][rep]
    r_ttx = em["t_true"][rc["emission"][rep]]
    r_sep = tr.positions_at(r_trx, r_rx) - tr.positions_at(r_ttx, r_tx)
    # what the sound speed does to each range (without noise or outliers): r_meas - path
    r_c = (np.sqrt((r_sep ** 2).sum(axis=1)) * (sc.acoustics.assumed_sound_speed_mps / rc["c_true"][rep] - 1.0)
           if sound_speed_error else None)
    ks = np.arange(ep.n_cycles) if cycles is None else np.asarray(cycles, int)
    tqs = np.asarray(ep.boundaries, float)[ks + 1] if query_t_s is None else np.asarray(query_t_s, float)
    n = len(ids)
    samples = (s_rob, s_t, s_h, s_v, s_cyc)
    ranges = (r_rx, r_tx, r_trx, r_ttx, r_sep, r_cyc, r_c)
    if int(window) == 0:
        bounds = _cumulative_bounds(tr, samples, ranges, ks, tqs, n, o, noise, int(lookahead_cycles), model_error)
    else:
        bounds = []
        for k, tq in zip(ks, tqs):
            last = k + int(lookahead_cycles)
            first = k - int(window) + 1
            ss = (s_cyc <= last) & (s_cyc >= first)
            rs = (r_cyc <= last) & (r_cyc >= first)
            a = (s_rob[ss], s_t[ss], s_h[ss], s_v[ss])
            last_t = np.array([s_t[ss][s_rob[ss] == i].max(initial=-np.inf) for i in range(n)])
            if not np.isfinite(last_t[o]):  # the origin not heard in the window: nothing is placed
                bounds.append((_nothing_placed(n, o), np.full(n, np.inf), False))
                continue
            kw = {}
            if model_error:
                m_rx = _beyond_dead_reckoning(tr, *a, r_rx[rs], r_trx[rs])
                m_tx = _beyond_dead_reckoning(tr, *a, r_tx[rs], r_ttx[rs])
                kw = dict(range_model_offset_m=_range_offsets(r_sep[rs], m_rx, m_tx),
                          query_model_offset_m=_query_offsets(tr, a, n, tq))
            if r_c is not None:
                kw["range_model_offset_m"] = kw.get("range_model_offset_m", 0.0) + r_c[rs]
            b = crlb_sensors(*a, r_rx[rs], r_tx[rs], r_trx[rs], r_ttx[rs], r_sep[rs], [tq],
                             tr.positions_at(np.full(n, tq), np.arange(n))[None], n_robots=n, origin=o,
                             noise=noise, **kw)
            bounds.append((b, tq - last_t, bool(kw)))
    out = {f: [] for f in ("rms", "rot", "shape", "per", "mrms", "mrot", "mshape", "cov", "gap", "ext", "strict")}
    for (b, gap, with_model), tq in zip(bounds, tqs):
        out["rms"].append(b.rms_m[0]), out["rot"].append(b.rotation_std_deg[0])
        out["shape"].append(b.shape_rms_m[0]), out["per"].append(b.per_robot_m[0])
        out["mrms"].append(b.model_rms_m[0] if with_model else np.nan)
        out["mrot"].append(b.model_rotation_deg[0] if with_model else np.nan)
        if with_model:
            Pq = tr.positions_at(np.full(n, tq), np.arange(n))[:, :2]
            keep = np.arange(n) != o
            out["mshape"].append(_rigid_residual_rms(Pq[keep], b.model_error_m[0][keep]))
        else:
            out["mshape"].append(np.nan)
        c4 = b.covariance[0].reshape(n, 2, n, 2)
        cov = np.stack([c4[i, :, i, :] for i in range(n)])
        cov[~np.isfinite(b.per_robot_m[0])] = np.diag([np.inf, np.inf])
        ext = np.sqrt(2.0 * np.diagonal(noise.extrapolation_covariance_m2(np.where(np.isfinite(gap), gap, 0.0), o)))
        keep = (np.arange(n) != o)
        strict = np.sqrt(np.mean(np.clip(b.per_robot_m[0][keep] ** 2 - ext[keep] ** 2, 0.0, None))) \
            if keep.any() else 0.0
        out["cov"].append(cov), out["gap"].append(gap), out["ext"].append(ext), out["strict"].append(strict)
    nk = len(ks)
    return SimBound(cycle=ks, t_s=tqs, rms_m=np.array(out["rms"]), rotation_std_deg=np.array(out["rot"]),
                    shape_rms_m=np.array(out["shape"]), per_robot_m=np.array(out["per"]).reshape(nk, n),
                    ids=ids, origin=int(ids[o]), lookahead_cycles=int(lookahead_cycles), noise=noise,
                    model_rms_m=np.array(out["mrms"]), model_rotation_deg=np.array(out["mrot"]),
                    model_shape_m=np.array(out["mshape"]), mode=mode,
                    covariance=np.array(out["cov"]).reshape(nk, n, 2, 2),
                    gap_s=np.array(out["gap"]).reshape(nk, n), extrapolation_m=np.array(out["ext"]).reshape(nk, n),
                    strict_rms_m=np.array(out["strict"]))


def _range_offsets(sep, m_rx, m_tx) -> np.ndarray:
    """What the motion beyond the dead reckoning at both ends adds to each range, m."""
    ghat = sep[:, :2] / np.sqrt((sep ** 2).sum(axis=1))[:, None]
    return np.einsum("mc,mc->m", ghat, m_rx - m_tx)


def _query_offsets(tr, a, n: int, tq: float) -> np.ndarray:
    """(1, n, 2): the motion beyond the dead reckoning of samples ``a`` at ``tq`` (0 for robots without one)."""
    out = np.zeros((1, n, 2))
    have = np.unique(a[0])
    if len(have):
        out[0, have] = _beyond_dead_reckoning(tr, *a, have, np.full(len(have), tq))
    return out


def _cumulative_bounds(tr, samples, ranges, ks, tqs, n: int, o: int, noise: SensorNoise, lookahead: int,
                       model_error: bool):
    """``crlb_for_sim(window=0)``: the bound of each cycle from the information summed cycle by cycle.

    Returns ``[(SensorBound, gap_s (n,), with_model)]`` in the order of ``ks``.
    """
    s_rob, s_t, s_h, s_v, s_cyc = samples
    r_rx, r_tx, r_trx, r_ttx, r_sep, r_cyc, r_c = ranges
    model = _SensorModel(s_rob, s_t, np.deg2rad(s_h), s_v, n, noise)
    # per robot, in time order: the cycle by which its first j + 1 samples are all known
    known = [None if tk is None else np.maximum.accumulate(s_cyc[tk[0]]) for tk in model.tracks]

    def n_known(c):
        return np.array([0 if kn is None else int(np.searchsorted(kn, c, side="right")) for kn in known])

    def fixed_from(rob, t):
        """The cycle from which a sample at or after ``t`` is known for each range end (inf: never)."""
        out = np.full(len(rob), np.inf)
        for i in np.unique(rob):
            if known[i] is None:
                continue
            m = np.flatnonzero(rob == i)
            j = np.searchsorted(model.tracks[i][1], t[m], side="left")
            ok = j < len(known[i])
            out[m[ok]] = known[i][j[ok]]
        return out

    fin = np.maximum(r_cyc, np.maximum(fixed_from(r_rx, r_trx), fixed_from(r_tx, r_ttx)))
    fixed = np.isfinite(fin)
    with_model = model_error or r_c is not None
    off = np.zeros(len(r_rx))
    if model_error:
        a = (s_rob, s_t, s_h, s_v)
        off = _range_offsets(r_sep, _beyond_dead_reckoning(tr, *a, r_rx, r_trx),
                             _beyond_dead_reckoning(tr, *a, r_tx, r_ttx))
    if r_c is not None:
        off = off + r_c
    # every row that no later sample changes, with the cycle it arrives in
    rr, rc_, rv = model.range_rows(r_rx[fixed], r_tx[fixed], r_trx[fixed], r_ttx[fixed], r_sep[fixed])
    pr, pc, pv, need = model.prior_rows()
    row_cyc = np.r_[fin[fixed], [-np.inf if i < 0 else known[i][j] for i, j in need]]
    n_fixed = int(fixed.sum())
    rows = np.r_[rr, n_fixed + pr]
    ew = np.r_[off[fixed] / noise.range_sigma_m, np.zeros(len(need))]
    targets = sorted(set(int(k) + lookahead for k in ks))
    first = min(targets) if targets else 0
    row_cyc = np.maximum(row_cyc, first)  # everything before the first bounded cycle arrives at once
    F = np.zeros((model.dim, model.dim))
    jte = np.zeros(model.dim)
    per_target = {}
    # the rows by arrival cycle; each cycle adds those that arrived since the previous one
    order = np.argsort(row_cyc, kind="stable")
    rcs = row_cyc[order]
    done_upto = -np.inf
    n_rows_all = len(row_cyc)
    for c in targets:
        lo = np.searchsorted(rcs, done_upto, side="right")
        hi = np.searchsorted(rcs, c, side="right")
        take = np.zeros(n_rows_all, bool)
        take[order[lo:hi]] = True
        sel = take[rows]
        if sel.any():
            S, J = _gram(rows[sel], np.r_[rc_, pc][sel], np.r_[rv, pv][sel], n_rows_all, model.dim)
            F += S.toarray()
            if with_model:
                jte += J.T @ np.where(take, ew, 0.0)
        done_upto = c
        per_target[c] = _bound_at(model, F, jte if with_model else None, tr, samples, ranges, c, fin,
                                  n_known(c), ks, tqs, lookahead, n, o, noise, model_error)
    return [per_target[int(k) + lookahead][int(q)] for q, k in enumerate(ks)]


def _nothing_placed(n: int, o: int) -> SensorBound:
    """The bound at one query time before the origin's first sample: no robot placed."""
    per = np.full((1, n), np.inf)
    per[0, o] = 0.0
    return SensorBound(per_robot_m=per, rms_m=np.full(1, np.inf), rotation_std_deg=np.full(1, np.inf),
                       shape_rms_m=np.full(1, np.inf), covariance=np.zeros((1, 2 * n, 2 * n)),
                       model_rms_m=np.full(1, np.nan), model_rotation_deg=np.full(1, np.nan))


def _bound_at(model, F, jte, tr, samples, ranges, c, fin, kv, ks, tqs, lookahead, n, o, noise, model_error):
    """The bounds of the cycles ``k`` with ``k + lookahead == c``, from the summed information ``F``.

    ``fin``: the cycle from which each range's rows are final (summed in
    ``F``); ``kv`` (n,): the samples of each robot known at ``c``.  Returns
    ``{query index: (SensorBound, gap_s (n,), with_model)}``.
    """
    s_rob, s_t, s_h, s_v, s_cyc = samples
    r_rx, r_tx, r_trx, r_ttx, r_sep, r_cyc, r_c = ranges
    with_model = jte is not None
    res = {}
    mine = [q for q, k in enumerate(ks) if int(k) + lookahead == c]
    silent = kv == 0
    last_t = np.array([model.last_sample_t(i, kv[i]) for i in range(n)])
    if silent[o]:  # the origin not heard yet: nothing is placed
        return {q: (_nothing_placed(n, o), np.full(n, np.inf), False) for q in mine}
    fi = np.sort(np.concatenate([model.columns(i, kv[i]) for i in range(n)]
                                + ([np.array([model.scale_col])] if model.has_scale else [])))
    fi = fi[(fi < model.base[o]) | (fi >= model.base[o] + 2)]  # the gauge: the origin's first position held
    Ff = F[np.ix_(fi, fi)]
    jf = None if jte is None else jte[fi].copy()
    # the ranges still past their robot's last sample: linearised on the samples known now
    pend = np.flatnonzero((r_cyc <= c) & (fin > c) & ~silent[r_rx] & ~silent[r_tx])
    a = None
    if len(pend) or model_error:
        ss = np.zeros(len(s_rob), bool)
        for i in range(n):
            if model.tracks[i] is not None and kv[i]:
                ss[model.tracks[i][0][:kv[i]]] = True
        a = (s_rob[ss], s_t[ss], s_h[ss], s_v[ss])
    if len(pend):
        r, cc, v = model.range_rows(r_rx[pend], r_tx[pend], r_trx[pend], r_ttx[pend], r_sep[pend], k=kv)
        S, J = _gram(r, cc, v, len(pend), model.dim)
        Ff = Ff + S[fi][:, fi].toarray()
        if with_model:
            e = np.zeros(len(pend))
            if model_error:
                e = _range_offsets(r_sep[pend], _beyond_dead_reckoning(tr, *a, r_rx[pend], r_trx[pend]),
                                   _beyond_dead_reckoning(tr, *a, r_tx[pend], r_ttx[pend]))
            if r_c is not None:
                e = e + r_c[pend]
            jf += (J.T @ (e / noise.range_sigma_m))[fi]
    for q in mine:
        tq = float(tqs[q])
        G = model.query_rows([tq], o, kv)[:, :, fi]
        gaps = np.where(silent, 0.0, tq - last_t)
        mq = _query_offsets(tr, a, n, tq) if model_error else None
        b = _sensor_bound(Ff, G, silent, o, noise.extrapolation_covariance_m2(gaps, o)[None],
                          tr.positions_at(np.full(n, tq), np.arange(n))[None], jf, mq)
        res[q] = (b, np.where(silent, np.inf, tq - last_t), with_model)
    return res


def _rigid_residual_rms(q: np.ndarray, d: np.ndarray) -> float:
    """RMS of small errors ``d`` (m, 2) at points ``q`` left after the best (linearised) rigid motion, m."""
    m = len(q)
    c = q - q.mean(axis=0)
    rv = np.column_stack([-c[:, 1], c[:, 0]]).ravel()
    B = np.column_stack([np.tile([1.0, 0.0], m), np.tile([0.0, 1.0], m), rv])
    Q, _ = np.linalg.qr(B)
    x = d.ravel()
    r = x - Q @ (Q.T @ x)
    return float(np.sqrt(r @ r / m))
