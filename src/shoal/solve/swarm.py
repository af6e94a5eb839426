"""Whole swarm (paper sections 8 and 10): several constellations, merged into one.

When the swarm is wider than the acoustic range, no single origin hears
everyone.  Then, like GPS receivers that see different satellites, the swarm
is solved in pieces:

1. **Clusters** (:func:`cluster_range_graph`): constellations with different
   origins, each the origin's range-graph neighbourhood, chosen greedily so
   that every robot is in one and neighbouring clusters share robots.
2. **Per cluster**: Method 1 (:func:`shoal.solve._speed.solve_speed`) runs
   on the cluster's robots only (:func:`restrict_epochs`); a committed
   cluster solution is already in the compass (north) frame.
3. **Merge** (:func:`merge_clusters`, :func:`check_merge`): each committed
   cluster is mapped onto the configuration built so far by a rigid
   alignment on the shared robots.  Handedness-safe: the best proper fit is
   compared explicitly with the best mirror-image fit, and a merge is
   refused when the mirror fits better, when it needs more than a small
   rotation (both pieces are north-referenced, so a large rotation is a red
   flag), when the shared robots are too few or too collinear to tell a
   mirror from a rotation, or when they do not agree (RMS / largest residual).
4. **Joint refinement**: one window fit of the whole merged swarm (all ranges
   between every pair, odometry, the fixed-lag prior while tracking), tested
   by chi-square like any candidate, with its own common-heading prior
   (``SwarmOptions.joint_common_heading_deg``) so that the whole swarm, not
   the origin's cluster, fixes the rotation; once committed it is tracked, warm
   started, cycle by cycle, and the clusters only serve to bring in robots
   not yet placed or to start again when the track is lost.
5. **Uniqueness per robot** (:func:`shoal.geometry.rigidity.flip_risk`): a
   robot not braced by a robust quadrilateral of ranges is not ``unique``
   (``ambiguous``, with the reason in the cycle message and in
   ``CycleEstimate.robot_reason``).

Positions are relative to the chosen origin robot, as everywhere in shoal.
"""

from __future__ import annotations

import numbers
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from shoal.geometry import reflect, rigid_align
from shoal.geometry.rigidity import flip_risk
from shoal.solve._fit import fit_window, relative_covariance, rotation_std, _normal_matrix
from shoal.solve._result import CycleEstimate, Solution, with_move_report
from shoal.solve._speed import (SpeedStepper, _placeable, _shift, _Track, _track_of, _trackable,
                                online_scale_update, place_remaining)
from shoal.solve._speed_options import SpeedOptions
from shoal.solve.sound_speed import OnlineScale, scale_window
from shoal.noise import is_real
from shoal.solve._window import make_window, marginal_prior, prior_for
from shoal.solve.epochs import Epochs
from shoal.solve.stepper import Stepper

__all__ = ["Cluster", "MergeCheck", "SwarmOptions", "check_merge", "cluster_range_graph", "merge_clusters",
           "needs_clusters", "restrict_epochs", "solve_swarm", "swarm_options"]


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
    names = {f.name for f in fields(SwarmOptions)}
    bad = sorted(set(swarm) - names)
    if bad:
        raise TypeError(f"unknown swarm option(s) {', '.join(map(repr, bad))}; "
                        f"SwarmOptions has {', '.join(sorted(names))}")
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


# ---------------------------------------------------------------------------------------
# driver


def _cluster_log(ep: Epochs, cl: Cluster, k0: int) -> Epochs:
    """The log of a cluster's Method 1 run started at cycle ``k0``: its robots, cycles ``k0`` on."""
    return restrict_epochs(_window_epochs(ep, k0, ep.n_cycles - 1) if k0 > 0 else ep, cl.robots)


class _LiveClusterStepper(SpeedStepper):
    """A cluster's causal Method 1 run (``opts.causal``): it solves every cycle it is asked for.

    Its log holds the cluster's heartbeats only, the last of which may come
    early in the swarm log's last cycle; which cycles there are is the
    swarm's decision (its own end-of-log rule), not the cluster's, or a
    cluster whose robots emit early in the cycle would drop the last cycle of
    a log cut there and not of the whole log.
    """

    @property
    def done(self) -> bool:
        return self.next_cycle >= self.ep.n_cycles


def _clusters(ep: Epochs, origin: int, swarm: "SwarmOptions", allowed: np.ndarray,
              counts: np.ndarray | None = None) -> list[Cluster]:
    """The constellations of ``ep``: its range graph over its first ``graph_cycles`` cycles (or ``counts``)."""
    ncyc = min(ep.n_cycles, swarm.graph_cycles)
    if counts is None:
        counts = pair_counts(ep, 0, ncyc - 1)
    return cluster_range_graph(counts, origin, min_count=max(1, int(np.ceil(swarm.min_pair_frac * ncyc))),
                               max_cluster=swarm.max_cluster, min_overlap=swarm.min_overlap, allowed=allowed)


class SwarmStepper(Stepper):
    """Method 1 over the whole swarm by merged constellations, resumable cycle by cycle.

    Each :meth:`step` solves the next cycle of ``ep`` (see the module
    docstring): it holds what the merged swarm carries from one cycle to the
    next (the constellations, each constellation's Method 1 run, the joint
    track, the last covariance, the running range scale).  :func:`solve_swarm`
    is this stepper run to the end; :class:`~shoal.solve.tracker.Tracker`
    steps it as heartbeats arrive (``method="swarm"``), giving each step the
    log as known then.

    Parameters
    ----------
    ep : Epochs
    origin : int
        Index of the swarm's origin robot (positions are relative to it).
    opts : SpeedOptions
        Method 1's options, for each cluster and the joint refinement.
    swarm : SwarmOptions
    keep_history : bool
        Keep every cycle's estimate (:meth:`solution`); False keeps the last only.
    cluster_hook : callable, optional
        ``hook(cluster_index, cycle, positions) -> positions``: a test seam to
        tamper with a cluster's committed solution before it is merged.

    Notes
    -----
    With ``opts.causal`` every cycle ``k`` reads only ``ep.until(ep.boundaries[k + 1])``,
    so that its estimate equals the last cycle's of the log cut there
    (``tests/test_causal.py``): the clusters come from the range graph of the
    cycles up to ``k`` (the first ``graph_cycles`` of them, read until cycle
    ``graph_cycles + 1`` and then kept; re-clustered when it or who moves
    changes, a changed cluster starting a run of its own), each cluster's
    Method 1 run is causal too, and so is the joint window.  Otherwise the
    clusters come from the whole log's first ``graph_cycles`` cycles and every
    cycle reads the heartbeats up to the first one after its end.
    """

    method = "speed"

    def __init__(self, ep: Epochs, origin: int, opts: SpeedOptions = SpeedOptions(),
                 swarm: SwarmOptions = SwarmOptions(), *, keep_history: bool = True, cluster_hook=None):
        super().__init__(ep, origin, opts, keep_history=keep_history)
        self.swarm = swarm
        self._hook = cluster_hook
        self._jnoise = opts.noise if swarm.joint_common_heading_deg is None else \
            replace(opts.noise, sigma_common_heading_deg=float(swarm.joint_common_heading_deg))
        self._has_motion = ep.has_speed()
        self._clusters: list[Cluster] = [] if opts.causal else _clusters(ep, self.origin, swarm, self._has_motion)
        self._graph_key = None       # with opts.causal: what the clusters were last made from
        self._graph = None           # with opts.causal: (ids, pair counts, ranges, cycles) once the graph is read
        self._batch: dict[int, int] = {}   # cycle -> start cycle of the clusters' Method 1 run that serves it
        self._runs: dict = {}        # (cluster origin id, robot ids) -> {start cycle: (stepper, {cycle: positions})}
        self._track: _Track | None = None
        n = ep.n_robots
        self._cov_last = np.full((n, 2, 2), np.nan)   # the last per-robot covariance computed, and its cycle
        self._cov_cycle = -10 ** 9
        self._scale = OnlineScale()   # the joint window's range scale (opts.online_scale); clusters keep their own
        self._applied_prev = 1.0

    def reads_from(self, k: int) -> int:
        """The earliest cycle whose heartbeats cycle ``k`` and later still read (a tracker keeps them)."""
        first = max(0, k - self.opts.window + 1)
        if self.opts.causal and self._graph is None:
            return 0                  # the range graph is read from the first cycles
        starts = [k0 for runs in self._runs.values() for k0 in runs] + list(self._batch.values())
        return max(0, min([first] + [k0 - 1 for k0 in starts]))   # a run's log: one period before its start

    def reindex(self, index: np.ndarray) -> None:
        """Renumber the robots the carried state refers to: old index ``i`` becomes ``index[i]``."""
        index = np.asarray(index, np.int64)
        self.origin = int(index[self.origin])
        self._clusters = [Cluster(int(index[c.origin]), index[c.robots]) for c in self._clusters]
        if self._track is not None:
            tr = self._track
            self._track = _Track(replace(tr.win, robots=index[tr.win.robots]), tr.fit, tr.rejected)
        cov = np.full((int(index.max()) + 1, 2, 2), np.nan)
        cov[index] = self._cov_last
        self._cov_last = cov

    def _solution_options(self) -> dict:
        return {**asdict(self.opts), "swarm": asdict(self.swarm),
                "clusters": [int(self.ep.ids[c.origin]) for c in self._clusters]}

    # ------------------------------------------------------------------ the constellations
    def _cluster_solution(self, cl: Cluster, k0: int, k1: int) -> dict[int, np.ndarray]:
        """Method 1 on one cluster from cycle k0 to k1: {cycle: positions (n, 2)} of its committed cycles.

        Resumable: the cluster's :class:`~shoal.solve._speed.SpeedStepper`
        (kept per cluster and start cycle) is advanced from the cycle it
        stopped at to ``k1`` only, so asking for ``k1 + 1`` next costs one
        cycle of Method 1, as an on-board solver would spend it, instead of a
        batch of cycles solved ahead of the data.  Cycle ``c`` of the run reads
        the ranges of its window and the heartbeats up to each robot's next one
        after the cycle (the dead reckoning interpolates towards it), nothing
        later (``tests/test_swarm.py`` cuts the log after cycle ``c + 1``: same
        estimate).  A cluster's runs from earlier start cycles are dropped
        when a later one starts.
        """
        log, opts = self.ep, self.opts
        key = (int(log.ids[cl.origin]), log.ids[cl.robots].tobytes())
        runs = self._runs.setdefault(key, {})
        if k0 not in runs:
            for old in [q for q in runs if q < k0]:
                del runs[old]
            sub = _cluster_log(log, cl, k0)
            stepper = _LiveClusterStepper if opts.causal else SpeedStepper
            runs[k0] = (stepper(sub, int(np.searchsorted(sub.ids, log.ids[cl.origin])), opts), {})
        st, per = runs[k0]
        while k0 + st.next_cycle <= k1:
            c = k0 + st.next_cycle
            est = st.step(_cluster_log(log, cl, k0) if self._given else None)
            if est is None:
                break
            if est.status == "unique":
                ok = est.robot_status == "unique"
                per[c] = (st.ep.ids[ok], est.positions[ok])
        out = {}
        for c, (ids, X) in per.items():
            if c <= k1:
                Y = np.full((log.n_robots, 2), np.nan)
                Y[np.searchsorted(log.ids, ids)] = X
                out[c] = Y
        return out

    def _pieces(self, k: int, which) -> list[np.ndarray]:
        """Committed cluster configurations at cycle k (all-NaN where not committed or not asked for)."""
        swarm, n = self.swarm, self.ep.n_robots
        if k not in self._batch:
            k0 = max(0, k - self.opts.window + 1) if k >= swarm.init_cycles else 0
            for kk in range(k, max(k, k0 + swarm.init_cycles - 1) + 1):
                self._batch.setdefault(kk, k0)
        k0 = self._batch[k]
        out = []
        for ci, cl in enumerate(self._clusters):
            X = None
            if ci in which:   # advanced to cycle k on the data up to cycle k (one cycle if asked for at k - 1)
                X = self._cluster_solution(cl, k0, k).get(k)
            if X is None:
                X = np.full((n, 2), np.nan)
            elif self._hook is not None:
                X = np.asarray(self._hook(ci, k, X.copy()), float)
            out.append(X)
        return out

    def _merge_all(self, ep: Epochs, k: int, notes: list[str]):
        clusters, origin = self._clusters, self.origin
        pcs = self._pieces(k, range(len(clusters)))
        n_comm = sum(bool(np.any(np.isfinite(p))) for p in pcs)
        if not np.any(np.isfinite(pcs[0])):     # the origin's cluster comes first
            notes.append(f"{len(clusters)} constellations, {n_comm} committed; the origin's is not yet")
            return None
        merged, _, checks = merge_clusters(pcs, 0, self.swarm)
        n_ok = 1 + sum(1 for ch in checks if ch is not None and ch.accepted)
        notes.append(f"{len(clusters)} constellations, {n_comm} committed, {n_ok} merged")
        for ci, ch in enumerate(checks):
            if ch is not None and not ch.accepted and np.any(np.isfinite(pcs[ci])):
                notes.append(f"constellation of robot {int(ep.ids[clusters[ci].origin])} not merged: {ch.reason}")
        return merged - merged[origin]

    def _regraph(self, ep: Epochs, k: int, has_motion: np.ndarray) -> None:
        """With ``opts.causal``: the clusters of the range graph known at cycle ``k`` (made again if it changed)."""
        swarm = self.swarm
        ncyc = min(ep.n_cycles, swarm.graph_cycles)
        if self._graph is None:
            counts, n_r = pair_counts(ep, 0, ncyc - 1), int(np.count_nonzero(ep.ranges.cycle < ncyc))
            if k >= swarm.graph_cycles + 1:   # every heartbeat carrying a range of the graph's cycles is in
                self._graph = (ep.ids.copy(), counts, n_r, ncyc)
        else:
            gids, C, n_r, ncyc = self._graph
            loc = np.searchsorted(ep.ids, gids)
            counts = np.zeros((ep.n_robots, ep.n_robots), np.int64)
            counts[np.ix_(loc, loc)] = C
        # the graph's cycles, its ranges (a prefix of the log's: their number says which) and who moves
        key = (ncyc, n_r, ep.ids.tobytes(), has_motion.tobytes())
        if key != self._graph_key:
            self._clusters, self._graph_key = _clusters(ep, self.origin, swarm, has_motion, counts), key

    # ------------------------------------------------------------------ one cycle
    def _solve(self, k: int) -> CycleEstimate:
        log, opts, swarm, origin = self.ep, self.opts, self.swarm, self.origin
        n = log.n_robots
        ep, has_motion = log, self._has_motion
        if opts.causal:      # every read of this cycle from its causal view
            ep = log.until(log.boundaries[k + 1])
            has_motion = ep.has_speed()
            self._regraph(ep, k, has_motion)
        clusters, track = self._clusters, self._track
        if self._cov_last.shape[0] < n:   # the roster grew
            cov = np.full((n, 2, 2), np.nan)
            cov[:self._cov_last.shape[0]] = self._cov_last
            self._cov_last = cov
        applied = self._scale.applied if opts.online_scale else 1.0
        ratio = applied / self._applied_prev   # the track (prior, warm start) is at the previous cycle's scale
        self._applied_prev = applied
        jnoise = self._jnoise

        def mkwin(robots, k0, k):        # the joint window: ranges at the running scale
            return scale_window(make_window(ep, robots, origin, k0, k, noise=jnoise), applied)
        t_start = time.perf_counter()
        k0 = max(0, k - opts.window + 1)
        t_end = ep.boundaries[k + 1]
        depth = ep.depth(np.arange(n), np.full(n, t_end))
        notes: list[str] = []
        nfev = 0
        fit = fwin = None
        merged = None
        status = "unresolved"
        rot_std = float("inf")
        # 1. tracking the merged swarm: warm start; robots not in it join from their clusters
        if track is not None:
            stay = _trackable(ep, track.win.robots, origin, k0, k)
            P_old = _shift(ep, track, mkwin(stay, k0, k))
            oi_s = int(np.flatnonzero(stay == origin)[0])
            if ratio != 1.0:
                P_old = P_old[oi_s, 0] + (P_old - P_old[oi_s, 0]) * ratio
            end = np.full((n, 2), np.nan)
            end[stay] = P_old[:, -1] - P_old[oi_s, -1]
            wanted = has_motion & ~np.isin(np.arange(n), stay) & _recently_ranged(ep, k)
            join: dict[int, np.ndarray] = {}
            if wanted.any():
                which = [ci for ci, cl in enumerate(clusters) if wanted[cl.robots].any()]
                for ci, Y in zip(range(len(clusters)), self._pieces(k, which)):
                    if ci not in which or not np.any(np.isfinite(Y)):
                        continue
                    chk = check_merge(Y, end, swarm)
                    if not chk.accepted:
                        notes.append(f"constellation of robot {int(ep.ids[clusters[ci].origin])} not merged "
                                     f"into the track: {chk.reason}")
                        continue
                    Z = chk.apply(Y)
                    for j in np.flatnonzero(wanted & np.all(np.isfinite(Z), axis=1)):
                        join.setdefault(int(j), Z[j])
            base = np.concatenate([stay, np.array(sorted(join), np.int64)])
            # the rest that can be: multilaterated against the track like GPS receivers (>= 3 ranges)
            gps = _placeable(ep, base, np.flatnonzero(wanted & ~np.isin(np.arange(n), base)), k0, k, recent=2)
            robots = np.concatenate([base, np.array(gps, np.int64)])

            carried: list = []   # the track's marginal prior, computed once per cycle

            def start(robots):
                fw = mkwin(robots, k0, k)
                if opts.carry_prior and k0 == track.win.cycles[0] + 1:
                    if not carried:
                        rb, lam, mu = marginal_prior(track.win, track.fit.x, track.fit.keep)
                        carried.append((rb, lam / ratio ** 2, mu * ratio))
                    fw = prior_for(fw, *carried[0])
                P = np.full((fw.n, fw.n_nodes, 2), np.nan)
                P[:len(stay)] = P_old
                for q, j in enumerate(sorted(join)):
                    li = len(stay) + q
                    P[li] = join[j] + P_old[oi_s, -1] + fw.drn[li] - fw.drn[li, -1]
                return fw, P

            fwin, P0 = start(robots)
            if gps:
                P0 = place_remaining(fwin, P0)
                ok = np.all(np.isfinite(P0), axis=(1, 2))
                if not ok.all():
                    fwin, P0 = start(robots[ok])
                    P0 = place_remaining(fwin, P0)
                gps = [int(g) for g in fwin.robots[len(base):]]
            join.update({g: None for g in gps})
            P0 = P0 - P0[fwin.origin, 0]
            f = fit_window(fwin, fwin.pack(P0), opts.fit)
            nfev += f.nfev
            if f.passed:
                fit = f
                notes.append(f"tracking the merged swarm ({fwin.n} robots, chi-square {f.chi2:.1f}, dof {f.dof}, "
                             f"{f.n_rejected} ranges rejected" + (f", {len(join)} joined" if join else "") + ")")
            else:
                notes.append(f"merged swarm no longer fits ({f.message}); merging again")
                track = None
        # 2. merge the committed constellations and refine the whole swarm jointly
        if fit is None:
            merged = self._merge_all(ep, k, notes)
        if fit is None and merged is not None:
            placed = np.flatnonzero(np.all(np.isfinite(merged), axis=1))
            robots = np.array([origin] + [int(j) for j in placed if j != origin], np.int64)
            if len(robots) >= 3:
                fwin = mkwin(robots, k0, k)
                X = merged[robots]
                P0 = X[:, None, :] + fwin.drn - fwin.drn[:, -1:, :]
                P0 = P0 - P0[0, 0]
                f = fit_window(fwin, fwin.pack(P0), opts.fit)
                nfev += f.nfev
                status = "ambiguous"
                if f.passed:
                    rs = rotation_std(fwin, f, _normal_matrix(fwin, f))
                    end = f.P[:, -1] - f.P[fwin.origin, -1]
                    # how far the refinement moved the merged configuration: its shape (after the best
                    # rotation and translation) and, apart, its rotation.  The merge keeps the origin's
                    # cluster's rotation, which the whole swarm's ranges and dead reckoning correct: over
                    # 250 m, 1 deg is 2 m RMS, a better estimate of the same configuration, not another one.
                    mv = rigid_align(X, end, allow_reflection=False)
                    moved, turned = mv.rms_m, float(np.rad2deg(mv.angle))
                    if rs > np.deg2rad(opts.max_rotation_std_deg):
                        notes.append(f"joint refinement: rotation std {np.rad2deg(rs):.1f} deg > "
                                     f"{opts.max_rotation_std_deg} deg; waiting")
                    elif moved > 2 * opts.consistency_tol_m:
                        notes.append(f"joint refinement moved the merged configuration's shape by {moved:.2f} m "
                                     "RMS; not committed")
                    elif abs(turned) > swarm.max_merge_rotation_deg:
                        notes.append(f"joint refinement turned the merged configuration by {turned:.1f} deg "
                                     f"(> {swarm.max_merge_rotation_deg:g} deg); not committed")
                    else:
                        fit = f
                        rot_std = rs
                        notes.append(f"joint refinement of {fwin.n} robots fits (chi-square {f.chi2:.1f}, "
                                     f"dof {f.dof}, {f.n_rejected} ranges rejected, rotation std "
                                     f"{np.rad2deg(rs):.2f} deg, turned the merge by {turned:+.2f} deg)")
                else:
                    notes.append(f"joint refinement does not fit ({f.message})")
        positions = np.full((n, 2), np.nan)
        sigma = np.full((n, 2), np.nan)
        cov = np.full((n, 2, 2), np.nan)
        robot_status = np.full(n, "unresolved", dtype=object)
        reason = [""] * n
        risk = np.zeros(n, bool)
        cands: tuple[np.ndarray, ...] = ()
        if fit is not None:
            status = "unique"
            track = _track_of(ep, fwin, fit)
            if opts.online_scale:
                self._scale = online_scale_update(ep, origin, fwin, fit, self._scale, replace(opts, noise=jnoise))
            H = _normal_matrix(fwin, fit)
            if not np.isfinite(rot_std):
                rot_std = rotation_std(fwin, fit, H)
            q = fit.P[:, -1] - fit.P[fwin.origin, -1]
            positions[fwin.robots] = q
            every = swarm.covariance_every or (1 if fwin.n_x < swarm.covariance_full_unknowns else 5)
            have = np.all(np.isfinite(self._cov_last[fwin.robots].reshape(fwin.n, 4)), axis=1)
            have[fwin.origin] = True
            if k - self._cov_cycle < every and have.all():
                cv = self._cov_last[fwin.robots]
                cv[fwin.origin] = 0.0
                notes.append(f"covariance from cycle {self._cov_cycle}")
            else:
                cv = relative_covariance(fwin, fit, H)
                self._cov_last[:] = np.nan
                self._cov_last[fwin.robots] = cv
                self._cov_cycle = k
            cov[fwin.robots] = cv
            sigma[fwin.robots] = np.sqrt(np.stack([cv[:, 0, 0], cv[:, 1, 1]], axis=1))
            fr = flip_risk(q, np.stack([fwin.a[fit.keep], fwin.b[fit.keep]], axis=1), d_min_m=swarm.flip_d_min_m)
            robot_status[fwin.robots] = np.where(fr.at_risk, "ambiguous", "unique")
            for li, g in enumerate(fwin.robots):
                reason[g] = fr.reason[li]
                risk[g] = fr.at_risk[li]
            risk[origin] = False
            robot_status[origin] = "unique"
            reason[origin] = ""
            if risk.any():
                ids_r = [int(ep.ids[g]) for g in np.flatnonzero(risk)]
                notes.append(f"{len(ids_r)} robot(s) not placed uniquely (flip risk): "
                             + ", ".join(f"{i}: {reason[g]}" for i, g in zip(ids_r[:5], np.flatnonzero(risk)[:5]))
                             + (" ..." if len(ids_r) > 5 else ""))
            cands = (positions.copy(),)
        elif merged is not None and status == "ambiguous":
            positions = merged.copy()
            robot_status[np.all(np.isfinite(positions), axis=1)] = "ambiguous"
            cands = (positions.copy(),)
        for g in np.flatnonzero(robot_status == "unresolved"):
            if not reason[g]:
                reason[g] = "not placed: no committed constellation places it" if has_motion[g] else \
                    "no speed log"
        est = CycleEstimate(
            cycle=k, t=float(t_end), status=status, message="; ".join(notes), positions=positions,
            robot_status=robot_status, depth=depth, sigma=sigma, covariance=cov, candidates=cands,
            n_candidates=len(cands), cost=float(fit.chi2) if fit is not None else float("nan"),
            dof=int(fit.dof) if fit is not None else 0, nfev=int(nfev),
            n_rejected=int(fit.n_rejected) if fit is not None else 0,
            rotation_std_deg=float(np.rad2deg(rot_std)), solve_time_s=time.perf_counter() - t_start,
            robot_flip_risk=risk, robot_reason=tuple(reason),
            range_scale=self._scale.report(applied) if opts.online_scale else ())
        est = with_move_report(est, ep)
        self._track = track
        for c in [c for c in self._batch if c <= k]:
            del self._batch[c]
        serving = set(self._batch.values())   # the runs no later cycle is served by are dropped
        for key in list(self._runs):
            runs = self._runs[key]
            for k0 in [q for q in runs if q not in serving]:
                del runs[k0]
            if not runs:
                del self._runs[key]
        return est


def solve_swarm(ep: Epochs, origin: int, opts: SpeedOptions = SpeedOptions(),
                swarm: SwarmOptions = SwarmOptions(), *, cluster_hook=None) -> Solution:
    """Method 1 over the whole swarm by merged constellations (see the module docstring and :class:`SwarmStepper`).

    Parameters
    ----------
    ep : Epochs
    origin : int
        Index of the swarm's origin robot (positions are relative to it).
    opts : SpeedOptions
        Method 1's options, for each cluster and the joint refinement.
    swarm : SwarmOptions
    cluster_hook : callable, optional
        ``hook(cluster_index, cycle, positions) -> positions``: a test seam to
        tamper with a cluster's committed solution before it is merged.

    Returns
    -------
    Solution
        ``method`` ``"speed"``, ``options["clusters"]`` the clusters' origin ids
        (with ``opts.causal``, those of the last cycle).
        Per cycle, ``robot_flip_risk`` and ``robot_reason`` say which robots
        are not placed uniquely and why.
    """
    st = SwarmStepper(ep, origin, opts, swarm, cluster_hook=cluster_hook)
    while st.step() is not None:
        pass
    return st.solution()


def _recently_ranged(ep: Epochs, k: int) -> np.ndarray:
    R = ep.ranges
    sel = (R.cycle >= max(0, k - 1)) & (R.cycle <= k)
    out = np.zeros(ep.n_robots, bool)
    out[R.rx[sel]] = True
    out[R.tx[sel]] = True
    return out
