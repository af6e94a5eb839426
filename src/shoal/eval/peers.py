"""Peers side by side: other ways to get a shape from ranges, on the same log.

Each cycle of the log (its TDMA cycle, or ``period_s``; cut by
:func:`shoal.solve.epochs.build_epochs`) gives one matrix of horizontal
ranges: every range reported in the cycle, the median of a pair's reports
(both directions), made horizontal with the known depths,
``h = sqrt(r^2 - dz^2)``.  On it run

``classical_mds``
    Torgerson's classical MDS, own numpy code, eigenvector signs fixed so the
    output is deterministic; missing pairs filled with graph shortest paths.
``smacof``
    scikit-learn's metric MDS (stress majorisation) started from classical MDS.
``sdp``
    A semidefinite relaxation (cvxpy + Clarabel): the Gram matrix ``G >= 0``
    of the centred positions minimising ``sum |G_ii + G_jj - 2 G_ij - h_ij^2|``
    over the measured pairs, then its best rank-2 factor.
``factor_graph``
    Least squares on a GTSAM factor graph: a ``RangeFactor2`` (Point2 to
    Point2) per measured pair with a Huber-robust noise model, a prior holding
    the origin at zero, started from classical MDS, Levenberg-Marquardt.

Two more peers take the whole log at once, as a GTSAM user with odometry
builds it (:mod:`shoal.eval._gtsam`): a ``Pose2`` per robot at each heartbeat
and range end, odometry between-factors from speed and compass, a range factor
per range at its own time, compass priors:

``gtsam_batch``
    Levenberg-Marquardt on the whole graph, started from the ISAM2 pass's
    last estimate (smoothed: every cycle from the whole log);
``gtsam_isam2``
    ISAM2 fed cycle by cycle (live: every cycle from the data up to its centre).

None of them can know the rotation or the reflection of the swarm (ranges do
not carry it), so each is given its best chance: its configuration, relative
to the origin robot, is rotated -- and reflected where that fits better -- onto
the truth by orthogonal Procrustes about the origin, which minimises exactly
the error :func:`shoal.eval.evaluate` measures.  The table says so.  The
shoal solver, when installed, is scored as it is: not aligned.

The peers' packages (scikit-learn, cvxpy + clarabel, gtsam) are optional
extras imported inside the functions; a peer whose package is missing gets
the status ``"not installed"`` instead of an exception.

The snapshot peers use every range of a cycle as if taken at the cycle's
centre, which is what a snapshot method has to do; the robots move during a
cycle, so this is part of their error (the shoal solver and the two GTSAM
track peers use each range at its own time).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from shoal.eval.metrics import Evaluation, evaluate
from shoal.geometry import complete_distances
from shoal.geometry import classical_mds as _classical_mds
from shoal.io.tables import Table

__all__ = [
    "CycleRanges",
    "PEERS",
    "PeerResult",
    "TRACK_PEERS",
    "bound_ratios",
    "classical_mds",
    "compare",
    "cycle_ranges",
    "factor_graph",
    "format_table",
    "procrustes_align",
    "sdp_relaxation",
    "smacof",
]

#: Huber threshold of the factor graph, in standard deviations (95 % efficiency).
HUBER_K = 1.345


# --------------------------------------------------------------------------- #
# Range matrices per cycle


@dataclass(frozen=True)
class CycleRanges:
    """The horizontal ranges of one TDMA cycle.

    Attributes
    ----------
    t_s : float
        Cycle centre, seconds.
    ids : ndarray of int, shape (n,)
        Robots present (each with at least two measured pairs).
    horizontal_m : ndarray, shape (n, n)
        Symmetric horizontal ranges, metres; NaN where the pair was not measured;
        zero diagonal.
    depth_m : ndarray, shape (n,)
        Depth of each robot at the centre, metres.
    cycle : int
        Index of the cycle in the log's epochs (0-based; the shoal solver's
        ``Cycle.cycle``), so rows of different methods can be matched.
    """

    t_s: float
    ids: np.ndarray
    horizontal_m: np.ndarray
    depth_m: np.ndarray
    cycle: int = 0

    @property
    def mask(self) -> np.ndarray:
        """Measured pairs (off-diagonal, finite)."""
        m = np.isfinite(self.horizontal_m)
        np.fill_diagonal(m, False)
        return m


def cycle_ranges(heartbeats, *, min_pairs: int = 2, period_s: float | None = None) -> list[CycleRanges]:
    """Cut a log into cycles and build each cycle's horizontal range matrix.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    min_pairs : int
        A robot with fewer measured pairs in a cycle is left out of it.
    period_s : float, optional
        Cycle (s); default the log's (:func:`shoal.solve.epochs.build_epochs`).

    Returns
    -------
    list of CycleRanges
        One per cycle that has at least three robots.
    """
    from shoal.solve.epochs import build_epochs

    ep = build_epochs(heartbeats, period_s=period_s)
    n = ep.n_robots
    rg = ep.ranges
    out = []
    for k in range(ep.n_cycles):
        t = 0.5 * (ep.boundaries[k] + ep.boundaries[k + 1])
        sel = (rg.cycle == k) & (rg.rx != rg.tx)
        if not sel.any():
            continue
        reports: dict[tuple[int, int], list[float]] = {}
        for a, b, r in zip(rg.rx[sel], rg.tx[sel], rg.r[sel]):
            reports.setdefault((min(a, b), max(a, b)), []).append(float(r))
        R = np.full((n, n), np.nan)
        for (a, b), rs in reports.items():
            R[a, b] = R[b, a] = float(np.median(rs))
        depth = ep.depth(np.arange(n), np.full(n, t))
        dz = depth[:, None] - depth[None, :]
        H = np.sqrt(np.clip(R ** 2 - dz ** 2, 0.0, None))
        # drop robots with too few pairs, repeatedly (dropping one can starve another)
        keep = np.ones(n, bool)
        while True:
            cnt = (np.isfinite(H) & keep[None, :]).sum(axis=1)
            bad = keep & (cnt < min_pairs)
            if not bad.any():
                break
            keep &= ~bad
        if keep.sum() < 3:
            continue
        Hk = H[np.ix_(keep, keep)]
        np.fill_diagonal(Hk, 0.0)
        out.append(CycleRanges(float(t), np.asarray(ep.ids)[keep], Hk, depth[keep], k))
    return out


# --------------------------------------------------------------------------- #
# The peers: distances (n, n) -> positions (n, 2), arbitrary rotation


def classical_mds(distances_m: np.ndarray) -> np.ndarray:
    """Classical (Torgerson) MDS in two dimensions.

    Parameters
    ----------
    distances_m : ndarray, shape (n, n)
        Symmetric distances, metres; NaN entries are filled with graph
        shortest paths first.

    Returns
    -------
    ndarray, shape (n, 2)
        Centred positions, metres, in an arbitrary rotation/reflection; each
        axis's sign chosen so that its largest-magnitude coordinate is positive
        (deterministic, as scikit-learn's ``svd_flip``).

    Examples
    --------
    >>> import numpy as np
    >>> P = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    >>> D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    >>> X = classical_mds(D)
    >>> bool(np.allclose(np.linalg.norm(X[:, None] - X[None], axis=-1), D))
    True
    """
    D = complete_distances(distances_m)
    if not np.all(np.isfinite(D)):
        raise ValueError("classical_mds needs a connected set of distances")
    return _classical_mds(D)


def smacof(distances_m: np.ndarray, *, rng: int = 0) -> np.ndarray:
    """Metric MDS by stress majorisation (scikit-learn), from classical MDS.

    Parameters
    ----------
    distances_m : ndarray, shape (n, n)
        Symmetric distances, metres (missing ones filled by shortest paths).
    rng : int
        ``random_state`` for scikit-learn (unused with the classical start,
        given for determinism).

    Returns
    -------
    ndarray, shape (n, 2)
    """
    from sklearn.manifold import MDS

    D = complete_distances(distances_m)
    mds = MDS(n_components=2, metric_mds=True, metric="precomputed", init="classical_mds",
              random_state=rng, normalized_stress="auto")
    return np.asarray(mds.fit_transform(D), float)


def sdp_relaxation(distances_m: np.ndarray) -> np.ndarray:
    """Semidefinite relaxation of localisation from ranges (cvxpy, Clarabel).

    Minimise ``sum |G_ii + G_jj - 2 G_ij - d_ij^2|`` over the measured pairs
    subject to ``G`` positive semidefinite and centred (``1^T G 1 = 0``); the
    L1 fit keeps an outlier from spreading over every pair.  Positions are the
    best rank-2 factor of ``G``.

    Parameters
    ----------
    distances_m : ndarray, shape (n, n)
        Symmetric distances, metres; NaN where not measured.

    Returns
    -------
    ndarray, shape (n, 2)
    """
    import cvxpy as cp
    import scipy.sparse as sp

    D = np.asarray(distances_m, float)
    n = len(D)
    iu, ju = np.triu_indices(n, 1)
    m = np.isfinite(D[iu, ju])
    # solve in units of the median range: keeps the conic solver well scaled
    unit = float(np.median(D[iu[m], ju[m]])) if m.any() else 1.0
    unit = unit if unit > 0 else 1.0
    D = D / unit
    iu, ju = iu[m], ju[m]
    rows = np.repeat(np.arange(len(iu)), 3)
    cols = np.column_stack([iu * n + iu, ju * n + ju, iu * n + ju]).ravel()
    vals = np.tile([1.0, 1.0, -2.0], len(iu))
    A = sp.csr_matrix((vals, (rows, cols)), shape=(len(iu), n * n))
    G = cp.Variable((n, n), PSD=True)
    resid = A @ cp.vec(G, order="C") - D[iu, ju] ** 2
    prob = cp.Problem(cp.Minimize(cp.norm1(resid)), [cp.sum(G) == 0])
    prob.solve(solver=cp.CLARABEL)
    if G.value is None:
        raise RuntimeError(f"the SDP solver returned {prob.status}")
    w, V = np.linalg.eigh(0.5 * (G.value + G.value.T))
    top = np.argsort(w)[::-1][:2]
    return unit * V[:, top] * np.sqrt(np.clip(w[top], 0.0, None))


def factor_graph(distances_m: np.ndarray, *, origin_index: int = 0, range_noise_m: float = 0.1,
                 init: np.ndarray | None = None) -> np.ndarray:
    """Robust least squares on a GTSAM factor graph of point-to-point ranges.

    Parameters
    ----------
    distances_m : ndarray, shape (n, n)
        Symmetric distances, metres; NaN where not measured.
    origin_index : int
        Robot held at zero by a tight prior.
    range_noise_m : float
        Range noise standard deviation, metres (Huber threshold
        ``HUBER_K * range_noise_m``).
    init : ndarray, shape (n, 2), optional
        Starting positions (default: classical MDS).

    Returns
    -------
    ndarray, shape (n, 2)
    """
    import gtsam

    D = np.asarray(distances_m, float)
    n = len(D)
    x0 = classical_mds(D) if init is None else np.asarray(init, float)
    x0 = x0 - x0[origin_index]
    graph = gtsam.NonlinearFactorGraph()
    base = gtsam.noiseModel.Isotropic.Sigma(1, range_noise_m)
    robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), base)
    for i, j in zip(*np.triu_indices(n, 1)):
        if np.isfinite(D[i, j]):
            graph.add(gtsam.RangeFactor2(int(i), int(j), float(D[i, j]), robust))
    graph.add(gtsam.PriorFactorPoint2(int(origin_index), np.zeros(2),
                                      gtsam.noiseModel.Isotropic.Sigma(2, 1e-3)))
    values = gtsam.Values()
    for i in range(n):
        values.insert(int(i), np.asarray(x0[i], float))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    return np.array([result.atPoint2(int(i)) for i in range(n)], float)


def procrustes_align(positions_m: np.ndarray, truth_rel_m: np.ndarray, origin_index: int, *,
                     allow_reflection: bool = True) -> np.ndarray:
    """Rotate (and reflect) a configuration about its origin onto the truth.

    Parameters
    ----------
    positions_m : ndarray, shape (n, 2)
        Estimated positions in any frame, metres.
    truth_rel_m : ndarray, shape (n, 2)
        True positions relative to the origin robot, metres.
    origin_index : int
        Row of the origin robot.
    allow_reflection : bool
        Allow an improper orthogonal matrix (a mirror image).

    Returns
    -------
    ndarray, shape (n, 2)
        ``(positions - positions[origin]) @ Q`` with the orthogonal ``Q``
        minimising the squared distance to ``truth_rel_m``.

    Examples
    --------
    >>> import numpy as np
    >>> Y = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 5.0]])
    >>> X = Y * [1, -1] + 7.0          # mirrored and shifted
    >>> bool(np.allclose(procrustes_align(X, Y, 0), Y))
    True
    """
    X = np.asarray(positions_m, float)
    X = X - X[origin_index]
    Y = np.asarray(truth_rel_m, float)
    U, _, Vt = np.linalg.svd(X.T @ Y)
    if not allow_reflection and np.linalg.det(U @ Vt) < 0:
        U[:, -1] *= -1
    return X @ (U @ Vt)


#: The peers by name: (function taking (distances, origin_index, range_noise_m), package to import).
PEERS: dict[str, tuple[Callable[..., np.ndarray], str | None]] = {
    "classical_mds": (lambda D, o, s: classical_mds(D), None),
    "smacof": (lambda D, o, s: smacof(D), "sklearn"),
    "sdp": (lambda D, o, s: sdp_relaxation(D), "cvxpy"),
    "factor_graph": (lambda D, o, s: factor_graph(D, origin_index=o, range_noise_m=s), "gtsam"),
}


def _gtsam_track(incremental: bool):
    def run(heartbeats, origin, range_noise_m, period_s=None):
        from shoal.eval._gtsam import gtsam_track

        return gtsam_track(heartbeats, incremental=incremental, origin=origin, range_noise_m=range_noise_m,
                           period_s=period_s)

    return run


#: Peers that take the whole log (heartbeats, origin id, range_noise_m, period_s) -> TrackEstimate, and their package.
TRACK_PEERS: dict[str, tuple[Callable, str | None]] = {
    "gtsam_batch": (_gtsam_track(False), "gtsam"),
    "gtsam_isam2": (_gtsam_track(True), "gtsam"),
}
SOLVER = "shoal"


# --------------------------------------------------------------------------- #
# Side by side


@dataclass(frozen=True)
class PeerResult:
    """One row of the comparison.

    Attributes
    ----------
    method : str
    aligned : bool
        Rotated/reflected onto the truth by Procrustes before scoring.
    status : str
        ``"ok"``, ``"not installed"`` or ``"failed: <why>"``.
    evaluation : Evaluation or None
    time_s : float
        Wall time of the method itself (alignment and scoring excluded), seconds.
    n_cycles : int
        Cycles it produced a configuration for.
    estimate : Table or None
        Its estimate table (relative to the origin, after alignment if any),
        with a ``cycle`` column (the cycle's index in the log).
    placed_fraction : float
        Robot-cycles (origin excluded) it committed a position for, over
        every robot-cycle any compared method has a row for: the peers place
        a cycle or not, the shoal solver commits robot by robot.
    shared_rmse_m : float
        RMSE over the rows every scored method placed (``n_shared_rows``
        of them), metres: the methods compared on the same rows; NaN when
        they share none.
    n_shared_rows : int
    as_is : Evaluation or None
        The configurations scored as they came, not aligned: for the track
        peers, whose frame the compass fixes (north up, a mirror image or a
        wrong rotation counts as the error it is), and the solver (its own
        evaluation); None for the snapshot peers, whose frame is arbitrary.
    """

    method: str
    aligned: bool
    status: str
    evaluation: Evaluation | None = None
    time_s: float = math.nan
    n_cycles: int = 0
    estimate: Table | None = field(default=None, repr=False)
    placed_fraction: float = math.nan
    shared_rmse_m: float = math.nan
    n_shared_rows: int = 0
    as_is: Evaluation | None = field(default=None, repr=False)


def _installed(module: str | None) -> bool:
    if module is None:
        return True
    import importlib.util

    return importlib.util.find_spec(module) is not None


def _truth_at(truth: Table, t: float, ids: np.ndarray, origin: int) -> np.ndarray:
    from shoal.eval.metrics import truth_relative

    return truth_relative(truth, np.full(len(ids), t), ids, origin)


def _run_peer(name, fn, cycles, truth, origin, range_noise_m, wrong_threshold_m) -> PeerResult:
    configs = []
    spent = 0.0
    for cyc in cycles:
        if origin not in cyc.ids:
            continue
        o = int(np.flatnonzero(cyc.ids == origin)[0])
        t0 = time.perf_counter()
        X = fn(cyc.horizontal_m, o, range_noise_m)
        spent += time.perf_counter() - t0
        configs.append((cyc.t_s, cyc.ids, X, cyc.depth_m, cyc.cycle))
    return _aligned_result(name, configs, truth, origin, wrong_threshold_m, spent)


def _run_track_peer(name, fn, heartbeats, truth, origin, range_noise_m, wrong_threshold_m, period_s) -> PeerResult:
    t0 = time.perf_counter()
    est = fn(heartbeats, origin, range_noise_m, period_s)
    spent = time.perf_counter() - t0
    configs = [(t, est.ids, X, d, int(k)) for t, X, d, k in zip(est.t_s, est.positions, est.depth_m, est.cycle)]
    return _aligned_result(name, configs, truth, origin, wrong_threshold_m, spent, as_is=True)


def _aligned_result(name, configs, truth, origin, wrong_threshold_m, spent, as_is: bool = False) -> PeerResult:
    """Score configurations ``(t, ids, positions (n, 2), depths, cycle)``, each aligned to the truth (Procrustes).

    ``as_is``: also score them unaligned (relative to the origin), as :attr:`PeerResult.as_is`.
    """
    rows = {k: [] for k in ("t", "id", "north", "east", "down", "status", "candidates", "cycle")}
    unaligned: list[np.ndarray] = []
    n_ok = 0
    for t_s, ids, X, depth_m, cycle in configs:
        if origin not in ids or not np.all(np.isfinite(X)):
            continue
        o = int(np.flatnonzero(ids == origin)[0])
        try:
            ref = _truth_at(truth, t_s, ids, origin)
        except ValueError:  # the cycle lies outside the truth: nothing to align it to
            continue
        Xa = procrustes_align(X, ref, o)
        unaligned.append(np.asarray(X, float) - np.asarray(X, float)[o])
        n_ok += 1
        rows["t"] += [t_s] * len(ids)
        rows["id"] += [int(i) for i in ids]
        rows["north"] += Xa[:, 0].tolist()
        rows["east"] += Xa[:, 1].tolist()
        rows["down"] += np.asarray(depth_m).tolist()
        rows["status"] += ["unique"] * len(ids)
        rows["candidates"] += [1] * len(ids)
        rows["cycle"] += [cycle] * len(ids)
    if not n_ok:
        return PeerResult(name, True, "failed: no cycle with the origin", time_s=spent)
    est = Table({k: np.array(v, dtype=object) if k == "status" else np.asarray(v) for k, v in rows.items()})
    ev = evaluate(est, truth, origin=origin, wrong_threshold_m=wrong_threshold_m, outside="drop")
    ev_as_is = None
    if as_is:
        U = np.concatenate(unaligned)
        raw = Table({**{k: est[k] for k in est.columns}, "north": U[:, 0], "east": U[:, 1]})
        ev_as_is = evaluate(raw, truth, origin=origin, wrong_threshold_m=wrong_threshold_m, outside="drop")
    return PeerResult(name, True, "ok", ev, spent, n_ok, est, as_is=ev_as_is)


def _run_solver(heartbeats, truth, origin, wrong_threshold_m, solver_method, period_s, estimate) -> PeerResult:
    try:
        from shoal.pipeline import run as run_log
    except ImportError:
        return PeerResult(SOLVER, False, "not installed")
    t0 = time.perf_counter()
    try:   # the same screening and solve as shoal solve
        sol = run_log(list(heartbeats), method=solver_method, origin=origin, sound_speed="off", estimate=estimate,
                      georef=False, **({} if period_s is None else {"period_s": period_s})).solution
    except Exception as exc:  # a peer row reports failure; the table still prints
        return PeerResult(SOLVER, False, f"failed: {type(exc).__name__}: {exc}")
    spent = time.perf_counter() - t0
    est = dict(sol.to_estimate_table().items())
    times = np.array([c.t for c in sol.cycles], float)        # each row's cycle: the one at its time
    est["cycle"] = np.array([c.cycle for c in sol.cycles])[
        np.abs(np.asarray(est["t"], float)[:, None] - times[None, :]).argmin(axis=1)]
    est = Table({k: np.asarray(v) for k, v in est.items()})
    ev = evaluate(est, truth, origin=origin, wrong_threshold_m=wrong_threshold_m, outside="drop")
    return PeerResult(SOLVER, False, "ok", ev, spent, len(ev.cycle_times_s), est, as_is=ev)


def compare(heartbeats, truth: Table, *, origin: int | None = None,
            methods: Sequence[str] | None = None, range_noise_m: float = 0.1,
            wrong_threshold_m: float = 1.0, solver_method: str = "speed", period_s: float | None = None,
            solver_estimate: str = "smoothed", progress: Callable[[int, int, str], None] | None = None) -> list[PeerResult]:
    """Run the peers (and the shoal solver) on one log and score each against the truth.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    truth : Table
        Truth table, absolute NED metres.
    origin : int, optional
        Origin robot id (default: the smallest id in the log).
    methods : sequence of str, optional
        Any of :data:`PEERS` and ``"shoal"``; default all.
    range_noise_m : float
        Range noise the factor graph is told, metres.
    wrong_threshold_m : float
        Wrong-commit threshold, metres.
    solver_method : str
        ``method=`` for :func:`shoal.solve.solve`.
    solver_estimate : {"smoothed", "live", "window"}
        Which estimate of the shoal solver is scored (``estimate=`` of
        :func:`shoal.run`): the smoothed one beside ``gtsam_batch``, the live
        one beside ``gtsam_isam2``.
    period_s : float, optional
        Cycle (s) of every method: the snapshot peers' range matrices, the
        track peers' and the solver's output times (default: the log's TDMA
        cycle, or its median heartbeat interval).  A log of 1 Hz heartbeats
        from a slow swarm wants 4, as ``shoal solve --period``.
    progress : callable, optional
        Called as ``progress(k, n, name)`` before method ``k`` of ``n``
        (1-based) runs, e.g. to say on a terminal which one is working.

    Returns
    -------
    list of PeerResult
        In the order of ``methods``.

    Raises
    ------
    ValueError
        An unknown method name.
    """
    every = list(PEERS) + list(TRACK_PEERS) + [SOLVER]
    names = every if methods is None else list(methods)
    unknown = [m for m in names if m not in every]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(map(repr, unknown))}; choose from {', '.join(every)}")
    heartbeats = list(heartbeats)
    cycles = cycle_ranges(heartbeats, period_s=period_s)
    if origin is None:
        origin = int(min(hb.id for hb in heartbeats))
    out = []
    for k, name in enumerate(names, 1):
        if progress is not None:
            progress(k, len(names), name)
        if name == SOLVER:
            out.append(_run_solver(heartbeats, truth, origin, wrong_threshold_m, solver_method, period_s,
                                   solver_estimate))
            continue
        fn, module = PEERS[name] if name in PEERS else TRACK_PEERS[name]
        if not _installed(module):
            out.append(PeerResult(name, True, "not installed"))
            continue
        try:
            if name in PEERS:
                out.append(_run_peer(name, fn, cycles, truth, origin, range_noise_m, wrong_threshold_m))
            else:
                out.append(_run_track_peer(name, fn, heartbeats, truth, origin, range_noise_m, wrong_threshold_m,
                                           period_s))
        except ImportError:
            out.append(PeerResult(name, True, "not installed"))
        except Exception as exc:  # one peer failing must not hide the others
            out.append(PeerResult(name, True, f"failed: {type(exc).__name__}: {exc}"))
    return _on_shared_rows(out, truth, origin, wrong_threshold_m)


def _rows(est: Table, origin: int, placed: bool) -> set[tuple[int, int]]:
    """``(cycle, robot id)`` of the table's rows other than the origin's; ``placed``: committed with a position."""
    ids = np.asarray(est["id"]).astype(int)
    m = ids != origin
    if placed:
        m &= ((np.asarray(est["status"]) == "unique") & np.isfinite(np.asarray(est["north"], float))
              & np.isfinite(np.asarray(est["east"], float)))
    return set(zip(np.asarray(est["cycle"]).astype(int)[m].tolist(), ids[m].tolist()))


def _on_shared_rows(results: list[PeerResult], truth: Table, origin: int,
                    wrong_threshold_m: float) -> list[PeerResult]:
    """Each scored result with its placed fraction and its RMSE over the rows every scored method placed."""
    import dataclasses

    scored = [r for r in results if r.estimate is not None and r.evaluation is not None]
    if not scored:
        return results
    seen = set().union(*(_rows(r.estimate, origin, False) for r in scored))
    placed = {r.method: _rows(r.estimate, origin, True) for r in scored}
    shared = set.intersection(*placed.values())
    out = []
    for r in results:
        if r.estimate is None or r.evaluation is None:
            out.append(r)
            continue
        rmse = math.nan
        if shared:
            est = r.estimate
            key = zip(np.asarray(est["cycle"]).astype(int).tolist(), np.asarray(est["id"]).astype(int).tolist())
            m = np.array([k in shared for k in key])
            sub = Table({k: np.asarray(v)[m] for k, v in est.columns.items()})
            rmse = evaluate(sub, truth, origin=origin, wrong_threshold_m=wrong_threshold_m, outside="drop").rmse_m
        out.append(dataclasses.replace(r, placed_fraction=len(placed[r.method]) / len(seen) if seen else math.nan,
                                       shared_rmse_m=rmse, n_shared_rows=len(shared)))
    return out


def format_table(results: Sequence[PeerResult], *, ratios: dict[str, float | None] | None = None) -> str:
    """The comparison as a plain-text table.

    ``RMSE m``, ``p95 m`` and ``wrong %`` are over each method's own
    committed rows; ``placed %`` is :attr:`PeerResult.placed_fraction` and
    ``RMSE shared m`` :attr:`PeerResult.shared_rmse_m` (the same rows for
    every method).  ``ratios`` maps a method to its RMSE / Cramer-Rao bound (see
    :func:`bound_ratios`); when given, an ``RMSE/CRLB`` column is added.  Where
    an aligned method is also scored as it came (:attr:`PeerResult.as_is`),
    ``as is RMSE m`` and ``as is wrong %`` give that score.
    """
    head = ["method", "aligned to truth", "RMSE m", "p95 m", "wrong %", "placed %", "RMSE shared m", "time s"]
    with_as_is = any(r.aligned and r.as_is is not None for r in results)
    if with_as_is:
        head += ["as is RMSE m", "as is wrong %"]
    if ratios is not None:
        head.append("RMSE/CRLB")

    def f(v, p=3):
        return "-" if v is None or not math.isfinite(v) else f"{v:.{p}f}"

    rows = []
    for r in results:
        if r.evaluation is None:
            row = [r.method, "yes (Procrustes)" if r.aligned else "no", r.status] + [""] * (len(head) - 3)
        else:
            e = r.evaluation
            row = [r.method, "yes (Procrustes)" if r.aligned else "no", f(e.rmse_m), f(e.p95_m),
                   f(100 * e.wrong_commit_rate, 1), f(100 * r.placed_fraction, 1), f(r.shared_rmse_m),
                   f(r.time_s, 2)]
            if with_as_is:
                a = r.as_is
                row += ["-", "-"] if a is None else [f(a.rmse_m), f(100 * a.wrong_commit_rate, 1)]
            if ratios is not None:
                row.append(f(ratios.get(r.method), 2))
        rows.append(row)
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(r) for r in rows])


def bound_ratios(results: Sequence[PeerResult], truth: Table, *, aligned_bound, unaligned_bound,
                 wrong_threshold_m: float = 1.0) -> dict[str, float | None]:
    """RMSE / Cramer-Rao bound of each scored method, over its own committed rows.

    Parameters
    ----------
    results : sequence of PeerResult
    truth : Table
    aligned_bound, unaligned_bound : LogBound or None
        :func:`shoal.eval.crlb.crlb_for_log` results: the one-cycle bound
        (rotation aligned, ``window=1``) for the Procrustes-aligned peers, and
        the bound over the solver's window (with odometry) for the others.

    Returns
    -------
    dict
        Method name to ratio (None where there is no bound or nothing committed).
    """
    out: dict[str, float | None] = {}
    for r in results:
        lb = aligned_bound if r.aligned else unaligned_bound
        if r.estimate is None or r.evaluation is None or lb is None:
            out[r.method] = None
            continue
        per_row = lb.at(r.estimate["t"], r.estimate["id"])
        ev = evaluate(r.estimate, truth, origin=r.evaluation.origin, wrong_threshold_m=wrong_threshold_m,
                      crlb_m=per_row, outside="drop")
        out[r.method] = ev.rmse_to_crlb
    return out
