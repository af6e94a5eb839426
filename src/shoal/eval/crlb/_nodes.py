"""The Cramer-Rao bound on the configuration at time nodes: ranges and odometry.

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
  ``s_a = speed_noise_frac * L`` along track and ``s_c = L * heading_sigma`` across
  (``L`` the distance run), each at least ``min_sigma_m``;
* or compass only (method 2, ``speed_noise_frac=None``): the direction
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

A robot that the data cannot place (no range to it, or a single one) gets an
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

__all__ = ["Crlb", "MotionNoise", "crlb", "range_jacobian"]

#: Eigenvalues below this fraction of the largest count as zero information.
EIG_RTOL = 1e-9
#: A gauge direction is "in the null space of F" below this relative residual.
NULL_RTOL = 1e-8


@dataclass(frozen=True)
class MotionNoise:
    """Noise of the heading/speed odometry between time nodes.

    Parameters
    ----------
    compass_noise_deg : float
        Compass standard deviation, degrees.
    speed_noise_frac : float or None
        Speed standard deviation as a fraction of the speed (0.05: 5 %).
        ``None``: no speed log, only the heading is known (method 2).
    min_sigma_m : float
        Floor on each odometry standard deviation, metres (a robot that did
        not move is not known to within zero).
    """

    compass_noise_deg: float = 2.0
    speed_noise_frac: float | None = 0.05
    min_sigma_m: float = 0.01

    def __post_init__(self):
        if not (self.compass_noise_deg > 0 and math.isfinite(self.compass_noise_deg)):
            raise ValueError(f"compass_noise_deg must be > 0; got {self.compass_noise_deg!r}")
        if self.speed_noise_frac is not None and not (self.speed_noise_frac > 0
                                                      and math.isfinite(self.speed_noise_frac)):
            raise ValueError(f"speed_noise_frac must be > 0 or None; got {self.speed_noise_frac!r}")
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
    sig_psi = math.radians(motion.compass_noise_deg)
    for k in range(n_nodes - 1):
        for i in range(n):
            a, b = 2 * (k * n + i), 2 * ((k + 1) * n + i)
            delta = p[k + 1, i] - p[k, i]
            L = float(np.hypot(*delta))
            if motion.speed_noise_frac is not None:
                u = delta / L if L > 0 else np.array([1.0, 0.0])
                w = np.array([-u[1], u[0]])
                s_a = max(motion.speed_noise_frac * L, motion.min_sigma_m)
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


def crlb(positions_m, depths_m=None, pairs=None, *, range_noise_m: float | np.ndarray,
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
    range_noise_m : float or ndarray, shape (m,)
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
    >>> b = crlb(tri, range_noise_m=0.1, gauge="origin")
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
    sig = np.broadcast_to(np.asarray(range_noise_m, dtype=float), (len(pr),))
    if not np.all((sig > 0) & np.isfinite(sig)):
        raise ValueError(f"range_noise_m must be positive and finite; got {range_noise_m!r}")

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
