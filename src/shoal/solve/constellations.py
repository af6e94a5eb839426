"""The merged swarm's constellations: how the robots are cut into clusters and how their solutions merge.

A swarm wider than the acoustic range is solved as several constellations,
each round an origin of its own (:mod:`shoal.solve.swarm` runs them).  This
module holds the parts that do not run a solver: the options
(:class:`SwarmOptions`), the range graph and the clusters read from it
(:func:`cluster_range_graph`, :func:`needs_clusters`), a cluster's own log
(:func:`restrict_epochs`), and the merge of committed cluster solutions
on their shared robots, with its refusal test (:func:`check_merge`,
:func:`merge_clusters`).  Positions are north-frame metres relative to the
origin robot.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from shoal.geometry import reflect, rigid_align
from shoal._checks import field_names, is_real, unknown_fields
from shoal.solve.epochs import Epochs

__all__ = ["Cluster", "MergeCheck", "SwarmOptions", "check_merge", "cluster_range_graph", "merge_clusters",
           "needs_clusters", "pair_counts", "restrict_epochs", "swarm_options"]


@dataclass(frozen=True)
class SwarmOptions:
    """How the swarm is cut into constellations and merged back.

    Attributes
    ----------
    min_pair_frac : float
        Two robots are neighbours in the range graph when ranged in at least
        this fraction of the first ``graph_cycles`` cycles.
    graph_cycles : int
        Cycles the range graph is read from (the start of the log).
    max_cluster : int
        At most this many robots per cluster (origin's best-ranged neighbours).
    min_overlap : int
        A new cluster must share at least this many robots with those chosen.
    init_cycles : int
        A cluster's Method 1 run serves at most this many cycles from its start
        (the joint track carries on afterwards); it is advanced cycle by cycle,
        only while its pieces are asked for (:func:`_cluster_solution`).
    max_merge_rotation_deg : float
        Committed cluster solutions are north-referenced; a merge needing a
        larger rotation is refused.
    merge_tol_m : float
        RMS residual on the shared robots above which a merge is refused.
    merge_max_m : float
        Largest residual of a shared robot above which a merge is refused.
    min_shared_spread_m : float
        Smallest singular value (RMS spread, m) of the centred shared robots:
        below it they are too collinear to tell a mirror image from a rotation.
    flip_d_min_m : float
        Robust-quadrilateral threshold of the flip-risk diagnostic (m); 5 sigma of 0.1 m ranges.
    covariance_every : int
        While tracking, the per-robot covariance (``sigma``, ``covariance``:
        2 solves per robot with the factor of the whole swarm's normal
        matrix) is recomputed every this many cycles, and in between carried
        from the last computation (the cycle message says from which cycle);
        it is always recomputed when a tracked robot has none yet.  0: every
        cycle for joint windows below ``covariance_full_unknowns`` unknowns,
        every 5th cycle above.
    covariance_full_unknowns : int
        See ``covariance_every``.
    joint_common_heading_deg : float or None
        Prior std (deg) of the common heading offset per interval
        (``SensorNoise.sigma_common_heading_deg``) in the joint window of the
        whole merged swarm and its track; None: the clusters' own
        (``opts.noise``, 2 deg by default).  Each cluster's Method 1 run keeps
        the clusters' value.  With 2 deg the joint window hardly knows its
        rotation beyond that prior (reported 0.8 deg at the 4th cycle of 200
        robots): its cost is so flat in the rotation that the fit ends where
        the merge started it, i.e. at the origin's cluster's rotation (seed 15
        of ``examples/sparse200.toml``: 1.7 deg off at the first commit, started
        1.7 deg further off it ends 3.1 deg off at the same chi-square).  The
        simulator's flocks of the sparse scenarios have a common heading error
        of 0.18 deg RMS per 4 s interval at 200 robots, 0.40 deg at 60
        (dead-reckoned against true displacements, ``benchmarks/accept_swarm.py
        --common-heading``); 0.5 deg covers both.  It is a property of the
        motion, not of the swarm's size: the 20-robot default scenario's flock
        turns together (2.55 deg), and a swarm moving like that needs None (or
        a larger value), or its joint rotation std is overconfident (``docs/benchmarks/swarm.md``).
    """

    min_pair_frac: float = 0.3
    graph_cycles: int = 6
    max_cluster: int = 40
    min_overlap: int = 6
    init_cycles: int = 6
    max_merge_rotation_deg: float = 5.0
    merge_tol_m: float = 1.0
    merge_max_m: float = 2.5
    min_shared_spread_m: float = 3.0
    flip_d_min_m: float = 0.5
    covariance_every: int = 0
    covariance_full_unknowns: int = 5000
    joint_common_heading_deg: float | None = 0.5

    def __post_init__(self):
        for name, lo in (("graph_cycles", 1), ("max_cluster", 3), ("min_overlap", 2), ("init_cycles", 1),
                         ("covariance_every", 0), ("covariance_full_unknowns", 1)):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_)) and v >= lo):
                raise ValueError(f"The {name!r} parameter of solve must be an int >= {lo}. Got {v!r} instead.")
        rules = [(n, "> 0", lambda v: v > 0) for n in ("max_merge_rotation_deg", "merge_tol_m", "merge_max_m")]
        rules += [(n, ">= 0", lambda v: v >= 0) for n in ("min_shared_spread_m", "flip_d_min_m")]
        rules += [("min_pair_frac", "in (0, 1]", lambda v: 0 < v <= 1)]
        if self.joint_common_heading_deg is not None:
            rules += [("joint_common_heading_deg", ">= 0 (None: the clusters' own)", lambda v: v >= 0)]
        for name, need, ok in rules:
            v = getattr(self, name)
            if not (is_real(v) and np.isfinite(v) and ok(v)):
                raise ValueError(f"The {name!r} parameter of solve must be a finite number {need}. "
                                 f"Got {v!r} instead.")


def swarm_options(swarm: SwarmOptions | Mapping[str, Any] | None) -> SwarmOptions:
    """``swarm`` as :class:`SwarmOptions`: itself, the defaults (None), or built from a mapping of its fields.

    Raises
    ------
    TypeError
        A mapping with a key that is not a field of :class:`SwarmOptions`, or
        anything else than the three.

    Examples
    --------
    >>> swarm_options({"max_cluster": 8}).max_cluster, swarm_options(None) == SwarmOptions()
    (8, True)
    """
    if swarm is None:
        return SwarmOptions()
    if isinstance(swarm, SwarmOptions):
        return swarm
    if not isinstance(swarm, Mapping):
        raise TypeError(f"The 'swarm' parameter must be a SwarmOptions or a mapping of its fields. "
                        f"Got {type(swarm).__name__} instead.")
    bad = unknown_fields(SwarmOptions, swarm)
    if bad:
        raise TypeError(f"unknown swarm option(s) {', '.join(map(repr, bad))}; "
                        f"SwarmOptions has {', '.join(field_names(SwarmOptions))}")
    return SwarmOptions(**swarm)


# ---------------------------------------------------------------------------------------
# range graph and clusters


def pair_counts(ep: Epochs, k0: int = 0, k1: int | None = None) -> np.ndarray:
    """Number of cycles in ``k0..k1`` in which each pair of robots was ranged, (n, n), symmetric."""
    R = ep.ranges
    k1 = ep.n_cycles - 1 if k1 is None else k1
    sel = (R.cycle >= k0) & (R.cycle <= k1) & (R.rx != R.tx)
    a, b, c = R.rx[sel], R.tx[sel], R.cycle[sel]
    n = ep.n_robots
    key = np.unique(np.stack([np.minimum(a, b), np.maximum(a, b), c], axis=1), axis=0)
    out = np.zeros((n, n), np.int64)
    np.add.at(out, (key[:, 0], key[:, 1]), 1)
    return out + out.T


def needs_clusters(ep: Epochs, origin: int) -> bool:
    """Whether some robot with ranges in the log was never ranged with the origin (index)."""
    R = ep.ranges
    active = np.zeros(ep.n_robots, bool)
    active[R.rx] = True
    active[R.tx] = True
    heard = np.zeros(ep.n_robots, bool)
    heard[R.tx[R.rx == origin]] = True
    heard[R.rx[R.tx == origin]] = True
    heard[origin] = True
    return bool(np.any(active & ~heard))


@dataclass(frozen=True)
class Cluster:
    """One constellation of the swarm.

    Attributes
    ----------
    origin : int
        Global robot index of the cluster's origin.
    robots : ndarray of int
        Global robot indices, origin first.
    """

    origin: int
    robots: np.ndarray


def cluster_range_graph(counts: np.ndarray, origin: int, *, min_count: int = 1, max_cluster: int = 40,
                        min_overlap: int = 6, allowed: np.ndarray | None = None) -> list[Cluster]:
    """Cover the range graph with overlapping neighbourhoods (greedy set cover).

    Parameters
    ----------
    counts : ndarray, shape (n, n)
        Symmetric pair counts (e.g. cycles ranged, :func:`pair_counts`).
    origin : int
        The swarm's origin: the first cluster is its neighbourhood.
    min_count : int
        Pairs with ``counts >= min_count`` are edges.
    max_cluster : int
        Cluster size cap (the origin's neighbours with the most counts kept).
    min_overlap : int
        Each new cluster shares at least this many robots with the covered
        ones when any candidate can (so it can be merged), else as many as
        possible (at least 3); a component that cannot be reached so gets its
        own cluster anyway, reported as not mergeable by the merge.
    allowed : ndarray of bool, optional
        Robots that may be in clusters (e.g. those with speed logs).

    Returns
    -------
    list of Cluster
        The origin's first; every allowed robot with an edge is in at least one.

    Examples
    --------
    >>> import numpy as np
    >>> n = 12   # robots on a line 10 m apart, heard to 25 m: neighbourhoods of 5
    >>> x = 10.0 * np.arange(n)
    >>> C = (np.abs(x[:, None] - x[None]) <= 25).astype(int); np.fill_diagonal(C, 0)
    >>> [c.origin for c in cluster_range_graph(C, 0, min_overlap=2)]
    [0, 2, 4, 6, 8, 9]
    """
    n = len(counts)
    A = np.asarray(counts) >= min_count
    np.fill_diagonal(A, False)
    ok = np.ones(n, bool) if allowed is None else np.asarray(allowed, bool).copy()
    A &= ok[:, None] & ok[None, :]

    def hood(c):
        nb = np.flatnonzero(A[c])
        if nb.size > max_cluster - 1:
            nb = nb[np.argsort(-counts[c, nb], kind="stable")[:max_cluster - 1]]
        return np.concatenate([[c], np.sort(nb)]).astype(np.int64)

    need = ok & A.any(axis=1)
    need[origin] = True
    clusters = [Cluster(int(origin), hood(origin))]
    covered = np.zeros(n, bool)
    covered[clusters[0].robots] = True
    while np.any(need & ~covered):
        best, best_key = None, None
        for c in np.flatnonzero(covered & ok):
            h = hood(c)
            gain = int(np.sum(need[h] & ~covered[h]))
            over = int(np.sum(covered[h]))
            if gain == 0 or over < 3:
                continue
            key = (1, gain, over) if over >= min_overlap else (0, over, gain)  # enough overlap first
            if best_key is None or key > best_key:
                best, best_key = int(c), key
        if best is None:  # nothing reachable with 3 shared robots: start a new piece
            left = np.flatnonzero(need & ~covered)
            best = int(left[np.argmax(A[left].sum(axis=1))])
        h = hood(best)
        clusters.append(Cluster(best, h))
        covered[h] = True
    return clusters


def restrict_epochs(ep: Epochs, robots: np.ndarray) -> Epochs:
    """The log seen by ``robots`` only: their heartbeats and the ranges among them.

    Robot indices are renumbered to ``0..len(robots)-1`` in sorted-id order
    (``robots`` may be in any order); cycles and their boundaries are kept.
    """
    robots = np.sort(np.asarray(robots, np.int64))
    loc = np.full(ep.n_robots, -1, np.int64)
    loc[robots] = np.arange(len(robots))
    h = loc[ep.hb_robot] >= 0
    R = ep.ranges
    r = (loc[R.rx] >= 0) & (loc[R.tx] >= 0)
    Rs = R.select(r)
    Rs = replace(Rs, rx=loc[Rs.rx], tx=loc[Rs.tx], carrier=_kept_index(h, Rs.carrier))
    return Epochs(ep.ids[robots], ep.period_s, ep.boundaries, loc[ep.hb_robot[h]], ep.hb_t[h], ep.hb_cycle[h],
                  ep.depth_m[h], ep.heading_deg[h], ep.speed_mps[h], Rs, ep.sound_speed_mps, **ep.move_rows(h))


def _kept_index(kept: np.ndarray, carrier: np.ndarray) -> np.ndarray:
    """Positions of heartbeats ``carrier`` among the ``kept`` ones (the next kept one where not kept)."""
    return np.searchsorted(np.flatnonzero(kept), carrier, side="left").astype(np.int64)


def _window_epochs(ep: Epochs, k0: int, k1: int) -> Epochs:
    """Cycles ``k0..k1`` of ``ep`` (renumbered from 0), with one period of heartbeats either side."""
    t0, t1 = ep.boundaries[k0], ep.boundaries[k1 + 1]
    p = ep.period_s
    h = (ep.hb_t >= t0 - p) & (ep.hb_t < t1 + 0.5 * p)
    # keep the motion samples around the window, but only heartbeats of k0..k1 decide its cycles
    R = ep.ranges
    r = (R.cycle >= k0) & (R.cycle <= k1)
    Rs = R.select(r)
    Rs = replace(Rs, cycle=Rs.cycle - k0, carrier=_kept_index(h, Rs.carrier))
    return Epochs(ep.ids, p, ep.boundaries[k0:k1 + 2], ep.hb_robot[h], ep.hb_t[h],
                  np.clip(ep.hb_cycle[h] - k0, 0, k1 - k0), ep.depth_m[h], ep.heading_deg[h], ep.speed_mps[h],
                  Rs, ep.sound_speed_mps, **ep.move_rows(h))


# ---------------------------------------------------------------------------------------
# merge


@dataclass(frozen=True)
class MergeCheck:
    """The verdict on mapping one cluster's configuration onto the merged one.

    Attributes
    ----------
    accepted : bool
    reason : str
        Why it was refused ("" when accepted).
    n_shared : int
        Robots placed in both.
    rms_m, max_m : float
        Residuals of the best proper (rotation + translation) fit on them, metres.
    mirror_rms_m : float
        RMS of the best mirror-image fit (the explicit handedness check).
    rotation_deg : float
        Rotation of the proper fit, degrees.
    mirrored : bool
        Whether the cluster is (or would have to be) a mirror image of the merged one.
    translation : ndarray, shape (2,)
        The fit's translation (metres), ``merged = R cluster + t``.
    rotation : ndarray, shape (2, 2)
    """

    accepted: bool
    reason: str
    n_shared: int
    rms_m: float = float("nan")
    max_m: float = float("nan")
    mirror_rms_m: float = float("nan")
    rotation_deg: float = float("nan")
    mirrored: bool = False
    translation: np.ndarray = field(default_factory=lambda: np.zeros(2))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(2))

    def apply(self, Y: np.ndarray) -> np.ndarray:
        """Map cluster positions (n, 2) into the merged frame."""
        return np.asarray(Y, float) @ self.rotation.T + self.translation


def check_merge(cluster_pos: np.ndarray, merged_pos: np.ndarray, opts: SwarmOptions = SwarmOptions()) -> MergeCheck:
    """Can a cluster's configuration be merged onto the merged one?  (handedness-safe)

    Parameters
    ----------
    cluster_pos, merged_pos : ndarray, shape (n, 2)
        The same robots (rows), in the cluster's frame and in the merged frame
        (north, east; m); NaN rows are not placed in that one.  Both are
        north-referenced (Method 1's committed solutions are).

    Returns
    -------
    MergeCheck
        Refused when fewer than 3 robots are shared, when they are too
        collinear (spread below ``min_shared_spread_m``) to tell a mirror from
        a rotation, when the mirror-image fit is better than the proper one,
        when the proper fit needs more than ``max_merge_rotation_deg``, or when
        its residuals exceed ``merge_tol_m`` (RMS) / ``merge_max_m`` (largest).
    """
    Y = np.asarray(cluster_pos, float)
    X = np.asarray(merged_pos, float)
    sh = np.all(np.isfinite(Y), axis=1) & np.all(np.isfinite(X), axis=1)
    ns = int(sh.sum())
    if ns < 3:
        return MergeCheck(False, f"only {ns} shared robot(s); at least 3 are needed", ns)
    Ys, Xs = Y[sh], X[sh]
    spread = float(np.linalg.svd(Xs - Xs.mean(axis=0), compute_uv=False)[-1] / np.sqrt(ns))
    proper = rigid_align(Ys, Xs, allow_reflection=False)
    mirror = rigid_align(reflect(Ys), Xs, allow_reflection=False)
    res = np.linalg.norm(proper.apply(Ys) - Xs, axis=1)
    rot = float(np.rad2deg(proper.angle))
    mirrored = bool(mirror.rms_m < proper.rms_m)
    out = dict(n_shared=ns, rms_m=proper.rms_m, max_m=float(res.max()), mirror_rms_m=mirror.rms_m,
               rotation_deg=rot, mirrored=mirrored, translation=proper.translation, rotation=proper.rotation)
    if spread < opts.min_shared_spread_m:
        return MergeCheck(False, f"the {ns} shared robots are nearly collinear (spread {spread:.1f} m < "
                                 f"{opts.min_shared_spread_m:g} m): a mirror image cannot be told apart", **out)
    if mirrored:
        return MergeCheck(False, f"mirror image: the reflected fit (RMS {mirror.rms_m:.2f} m) beats the proper "
                                 f"one (RMS {proper.rms_m:.2f} m) on {ns} shared robots", **out)
    if abs(rot) > opts.max_merge_rotation_deg:
        return MergeCheck(False, f"needs a rotation of {rot:.1f} deg (> {opts.max_merge_rotation_deg:g} deg): "
                                 "both pieces should be in the compass frame", **out)
    if proper.rms_m > opts.merge_tol_m or res.max() > opts.merge_max_m:
        return MergeCheck(False, f"shared robots disagree: RMS {proper.rms_m:.2f} m, largest {res.max():.2f} m "
                                 f"(limits {opts.merge_tol_m:g} / {opts.merge_max_m:g} m)", **out)
    return MergeCheck(True, "", **out)


def merge_clusters(pieces: list[np.ndarray], reference: int = 0,
                   opts: SwarmOptions = SwarmOptions()) -> tuple[np.ndarray, np.ndarray, list[MergeCheck | None]]:
    """Merge cluster configurations into the frame of ``pieces[reference]``.

    Parameters
    ----------
    pieces : list of ndarray, shape (n, 2) each
        Each cluster's positions of every robot of the swarm (NaN: not in
        that cluster or not placed), in its own north-referenced frame.
    reference : int
        The piece whose frame is kept (the one of the swarm's origin).

    Returns
    -------
    merged : ndarray, shape (n, 2)
        Positions in the reference frame (NaN: no merged piece places them);
        a robot in several pieces gets the mean of their mapped positions.
    source : ndarray of int, shape (n,)
        First piece that placed each robot (-1 none).
    checks : list of MergeCheck or None
        Per piece: the last check made (None for the reference, or a piece never tried).

    Pieces are tried in rounds, each against everything merged so far, until
    no more can be added; a refused piece contributes nothing.
    """
    n = len(pieces[reference])
    acc = np.zeros((n, 2))
    cnt = np.zeros(n)
    source = np.full(n, -1, np.int64)
    ref = np.asarray(pieces[reference], float)
    ok = np.all(np.isfinite(ref), axis=1)
    acc[ok] += ref[ok]
    cnt[ok] += 1
    source[ok] = reference
    checks: list[MergeCheck | None] = [None] * len(pieces)
    left = [i for i in range(len(pieces)) if i != reference]
    progress = True
    while left and progress:
        progress = False
        merged = np.where(cnt[:, None] > 0, acc / np.maximum(cnt, 1)[:, None], np.nan)
        # the piece sharing most robots first
        order = sorted(left, key=lambda i: -int(np.sum(np.all(np.isfinite(pieces[i]), axis=1) & (cnt > 0))))
        for i in order:
            Y = np.asarray(pieces[i], float)
            chk = check_merge(Y, merged, opts)
            checks[i] = chk
            if not chk.accepted:
                continue
            Z = chk.apply(Y)
            okz = np.all(np.isfinite(Z), axis=1)
            acc[okz] += Z[okz]
            cnt[okz] += 1
            source[okz & (source < 0)] = i
            left.remove(i)
            progress = True
            break
    merged = np.where(cnt[:, None] > 0, acc / np.maximum(cnt, 1)[:, None], np.nan)
    return merged, source, checks
