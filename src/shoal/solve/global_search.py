"""The discretised global search (paper section 9, the "pruned brute force").

The paper notes that with a 50 m working radius and a 0.1 m precision the
unknowns can be put on a grid and searched exhaustively, pruned by the
constraints (Mathematica examined 1e7 possibilities per second).  This module
does that for the Method-2 window problem (:class:`~shoal.solve._heading_window.HeadingWindow`,
model ``"along"``: each robot moves along its compass heading with unknown
speed ``0 <= s <= v_max``), and is the reference the multi-start route
(:func:`shoal.solve._heading_search.multistart`) is checked against
(:func:`compare_routes`, ``benchmarks/equivalence_global_search.py``).

What is enumerated, exactly
---------------------------
1. **First node.**  The first node's positions are on the grid too (the
   paper's full brute force): the origin at 0, robot ``order[1]`` on the +x
   axis, the others on a ``shape_grid_m`` lattice (default ``2 grid_m``),
   robot by robot, each kept while every range to the robots already placed
   is within the range bounds and the cumulative chi-square within the limit
   (:func:`_first_node_shapes`).  Every such shape is rotated on a grid of
   ``shape_grid_m`` at the farthest robot, both reflections, and the results
   are merged on a ``shape_merge_m`` lattice (default ``shape_grid_m``).
   ``rigid_shape=True`` searches instead the MDS shape of the node-0
   ranges, rigid, on a rotation grid of ``grid_m`` at the farthest robot
   (about 0.2 deg at 30 m).  It misses basins that need the first node's
   shape flexed within the range tolerance.
2. **Each interval.**  For every state, every robot's displacement along its
   heading is enumerated on a ``grid_m`` grid from 0 to ``v_max * dt``
   (extended by three bound tolerances either side with the multi-start's
   hinge penalty added to the chi-square), robot by robot (origin first): as
   soon as both ends of a range are known the range is evaluated and the
   partial assignment pruned when the range misses by more than ``k_sigma``
   sigmas (the paper's range bounds) or when its cumulative chi-square
   exceeds the acceptance limit (the same chi-square test as the multi-start,
   times ``prune_factor``).  ``slack_m`` (default 0) is subtracted from every
   range miss before it is tested and squared: with it the test bounds the
   chi-square of any configuration within ``slack_m / 2`` per robot of the
   grid point from below.
3. **Merging.**  Surviving states whose relative configurations fall in the
   same cell of a ``merge_m`` lattice are merged (the lowest cumulative
   chi-square is kept; in the kernel as the survivors come, then across
   chunks), so the state count is bounded by the volume of the feasible set,
   not by the number of paths.  Merging is lossy: the state kept may fail
   later where a merged one would not.  ``merge_slack=True`` adds the
   distance a merge can move a representative (``2 sqrt(2) merge_m`` per
   range and merge) to the slack of the later intervals, which makes the
   search keep a representative of every grid path within tolerance, at the
   cost of many more states.
4. **Grid candidates.**  The final states (every grid point within
   tolerance) are clustered by single linkage at ``link_m``
   (:func:`~shoal.solve._heading_fit.cluster_configurations`).  These are
   regions of the grid, not solutions: one basin of the objective often
   leaves several separate regions on its slopes.
5. **Candidates** (:func:`refine`): grid states (a greedy cover at
   ``pick_m`` at both the first and the last node) are polished with the multi-start's fit, settled to a local
   minimum as the multi-start settles its own
   (:func:`~shoal.solve._heading_fit.settle_fit`) and accepted by its chi-square
   test at the limit itself (the search may prune at ``prune_factor`` times
   it; :func:`compare_routes` uses :data:`PRUNE_FACTOR`), and the passing
   fits grouped as the multi-start groups its own
   (:func:`~shoal.solve._heading_fit.group_fits`).  Both routes then count
   candidates by the same definition.

The kernel (:func:`shoal.solve._kernels.grid_expand`) is JIT-compiled with numba
(``cache=True``; the first call compiles, a few seconds) and falls back to a
vectorised numpy breadth-first expansion of the same enumeration (same
evaluation count, same states) without it.

Limitations: it is slow (tens of seconds to minutes per 4-robot case at
0.2 m, ``docs/method2.md``); ranges must be at the first node for the initial
shape (the synchronous reference problems of :func:`sync_case`); a range whose two ends lie more than
one interval apart is skipped (never the case in TDMA logs, where the ends are
milliseconds apart); no cross-track freedom.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from scipy.stats import chi2 as _chi2

from shoal.geometry import classical_mds, reflect, rotation_matrix
from shoal.noise import SensorNoise
from shoal.solve._heading_build import window_from_arrays
from shoal.solve._heading_fit import cluster_configurations
from shoal.solve._heading_options import HeadingOptions
from shoal.solve._heading_window import HeadingWindow
from shoal.solve._kernels import HAVE_NUMBA, grid_expand, merge_hash

__all__ = ["GlobalSearchResult", "HAVE_NUMBA", "PRUNE_FACTOR", "RouteComparison", "compare_routes", "global_search",
           "random_sync_case", "refine", "sync_case"]


@dataclass(frozen=True)
class GlobalSearchResult:
    """Every grid point within tolerance, and its candidates.

    Attributes
    ----------
    configurations : ndarray, shape (N, n, 2)
        Last-node positions relative to the origin (m) of every surviving
        (merged) grid state.
    chi2 : ndarray, shape (N,)
        Cumulative sum of squared normalised range residuals of each.
    labels : ndarray of int, shape (N,)
        Candidate of each state.
    n_candidates : int
    candidates : tuple of ndarray, shape (n, 2) each
        Best state of each candidate, best first.
    states_per_step : tuple of int
        States kept after each interval (after merging); the first entry is
        the initial rotation x reflection states.
    n_evaluations : int
        Grid points examined: one value of one robot's speed grid for one
        surviving partial assignment, its range rows to the robots already
        placed tested (points below a pruned partial assignment are not
        examined and not counted).
    elapsed_s : float
        Wall-clock time of the enumeration (excluding clustering).
    truncated : bool
        The state cap ``max_states`` was hit (the search is then not exhaustive).
    kernel_s : float
        Of ``elapsed_s``, the time inside the enumeration kernel (the rest is
        merging and bookkeeping).
    initial : ndarray, shape (N, n, 2)
        First-node positions (m, origin at 0) of each state.
    speeds_mps : ndarray, shape (N, M, n)
        Speed along the heading of each state, per interval and robot (m/s).
    kernel_cpu_s : float
        CPU time of the process (all threads) during the kernel calls: on a
        shared machine, evaluations per CPU-second is the per-core rate.
    """

    configurations: np.ndarray
    chi2: np.ndarray
    labels: np.ndarray
    n_candidates: int
    candidates: tuple
    states_per_step: tuple
    n_evaluations: int
    elapsed_s: float
    truncated: bool
    kernel_s: float = 0.0
    initial: np.ndarray = None
    speeds_mps: np.ndarray = None
    kernel_cpu_s: float = 0.0

    @property
    def evaluations_per_s(self) -> float:
        """Grid points evaluated per second of the whole search."""
        return self.n_evaluations / max(self.elapsed_s, 1e-12)

    @property
    def kernel_evaluations_per_s(self) -> float:
        """Grid points evaluated per second inside the kernel."""
        return self.n_evaluations / max(self.kernel_s, 1e-12)


# ---------------------------------------------------------------------------------------
# driver


def _merge(P, sp, c2, origin, cell):
    """Keep the lowest-chi-square state per lattice cell of the relative configuration (indices kept)."""
    if len(P) == 0:
        return np.zeros(0, np.int64)
    h = merge_hash(P, origin, cell)
    o = np.argsort(c2, kind="stable")
    _, first = np.unique(h[o], return_index=True)
    return o[first]


def _first_node_shapes(n, order, a, b, r, dz, sig, step, k_sigma, lim, slack_m, block=4_000_000):
    """Every first-node shape on a ``step`` lattice within the range bounds (robot ``order[1]`` on the
    +x axis, robot ``order[2]`` at y >= 0: rotation and reflection are enumerated by the caller).

    Robots are placed one by one (``order``); as soon as both ends of a first-node row are placed it is
    tested: each range within ``k_sigma`` sigmas (after ``slack_m``) and the cumulative chi-square at most
    ``lim``.  Returns ``(shapes (N, n, 2), chi2 (N,), evaluations)``; positions relative to ``order[0]``.
    """
    placed = [int(order[0])]
    S = np.zeros((1, n, 2))
    c2 = np.zeros(1)
    evals = 0
    hmax = np.sqrt(np.maximum((r + slack_m + k_sigma * sig) ** 2 - dz ** 2, 0.0))
    hmin = np.sqrt(np.maximum((np.maximum(r - slack_m - k_sigma * sig, 0.0)) ** 2 - dz ** 2, 0.0))
    o = int(order[0])
    for L in range(1, n):
        j = int(order[L])
        rows = np.flatnonzero(((a == j) & np.isin(b, placed)) | ((b == j) & np.isin(a, placed)))
        oth = np.where(a[rows] == j, b[rows], a[rows])
        to_o = rows[oth == o]
        lo_h = float(np.max(hmin[to_o])) if len(to_o) else 0.0
        hi_h = float(np.min(hmax[to_o])) if len(to_o) else float(np.max(hmax))
        kmax = int(np.ceil(hi_h / step))
        if L == 1:
            kk = np.arange(int(np.floor(lo_h / step)), kmax + 1)
            C = np.column_stack([kk * step, np.zeros(len(kk))])
        else:
            g = np.arange(-kmax, kmax + 1) * step
            gx, gy = np.meshgrid(g, g[g >= (-0.5 * step if L == 2 else -np.inf)], indexing="ij")
            C = np.column_stack([gx.ravel(), gy.ravel()])
            h = np.hypot(C[:, 0], C[:, 1])
            C = C[(h >= lo_h - step) & (h <= hi_h + step)]
        outS, outC = [], []
        per = max(1, block // max(len(C), 1))
        for lo in range(0, len(S), per):
            Sb, cb = S[lo:lo + per], c2[lo:lo + per]
            nb = len(Sb) * len(C)
            evals += nb
            cc = np.repeat(cb, len(C))
            ok = np.ones(nb, bool)
            pj = np.tile(C, (len(Sb), 1))
            for q, k in zip(rows, oth):
                d = pj - np.repeat(Sb[:, k], len(C), axis=0)
                rho = np.sqrt(np.sum(d * d, axis=1) + dz[q] ** 2)
                e = np.maximum(np.abs(rho - r[q]) - slack_m, 0.0) / sig[q]
                ok &= e <= k_sigma
                cc = cc + e * e
            ok &= cc <= lim
            idx = np.flatnonzero(ok)
            Sn = Sb[idx // len(C)].copy()
            Sn[:, j] = C[idx % len(C)]
            outS.append(Sn)
            outC.append(cc[idx])
        S = np.concatenate(outS) if outS else np.zeros((0, n, 2))
        c2 = np.concatenate(outC) if outC else np.zeros(0)
        placed.append(j)
    return S, c2, evals


def global_search(win: HeadingWindow, *, grid_m: float = 0.1, rotation_step_deg: float | None = None,
                  k_sigma: float | None = None, chi2_alpha: float = 1e-3, chi2_limit: float | None = None,
                  prune_factor: float = 1.0, slack_m: float = 0.0, merge_slack: bool = False,
                  merge_m: float | None = None, link_m: float = 1.0,
                  shape: np.ndarray | None = None, rigid_shape: bool = False, shape_grid_m: float | None = None,
                  shape_merge_m: float | None = None,
                  max_states: int = 2_000_000, use_numba: bool | None = None,
                  threads: int = 2) -> GlobalSearchResult:
    """Exhaustive pruned grid search over a Method-2 window (see the module docstring).

    Parameters
    ----------
    win : HeadingWindow
        Model ``"along"``; ranges at the first node fix the initial shape
        (or pass ``shape``).
    grid_m : float
        Displacement grid per robot and interval (m); the paper's 0.1 m.
    rotation_step_deg : float, optional
        Rotation grid of the first node's shape (deg); default
        ``grid_m / max radius`` in degrees.
    k_sigma : float, optional
        Per-range pruning bound in sigmas (default and at most
        ``sqrt(chi2 limit)``: a single range beyond it fails the total test).
    chi2_alpha : float
        The acceptance test of the multi-start (:class:`FitOptions`): a grid
        point is kept while its cumulative chi-square (window sigmas, which
        must cover the grid quantisation) is at most the ``1 - chi2_alpha``
        quantile with the window's degrees of freedom.
    chi2_limit : float, optional
        That limit given directly.
    prune_factor : float
        Prune at this multiple of the acceptance limit (the polished
        candidates of :func:`refine` are accepted by the limit itself).
    slack_m : float
        Subtracted from every range miss before it is tested (m).
    merge_slack : bool
        Add what merging can move a representative to the slack of later
        intervals (lossless over the grid paths; many more states).
    merge_m : float, optional
        Lattice cell for merging states (m); default ``3 * grid_m``.
    link_m : float
        Single-linkage distance (RMS over robots, m) of the candidate clusters.
    shape : ndarray, shape (n, 2), optional
        The first node's shape (any rotation) when ``rigid_shape``; default
        from the node-0 ranges.
    rigid_shape : bool
        Keep the first node's shape rigid (the MDS shape; fast, not
        exhaustive).  Default: the first node's positions on the grid.
    shape_grid_m : float, optional
        Lattice of the first node's positions and its rotation grid at the
        farthest robot (m); default ``2 * grid_m``.
    shape_merge_m : float, optional
        Merge lattice of the first node's states (m); default ``shape_grid_m``.
    max_states : int
        Cap on states per step (``truncated`` is set when hit).
    use_numba : bool, optional
        Default: numba when installed.
    threads : int
        Threads of the numba kernel (``prange`` over equal chunks of states).

    Returns
    -------
    GlobalSearchResult

    Raises
    ------
    ValueError
        If the window is not of model ``"along"`` or has no first-node ranges.
    """
    if win.model != "along":
        raise ValueError(f"global_search needs model 'along'; got {win.model!r}")
    if len(win.sc_cols) or len(win.prior_col):
        raise ValueError("global_search models neither the cross-track freedom nor the speed-change prior; "
                         "build the window with cross_sigma_mps=0 and speed_change_sigma_mps=0")
    use_numba = HAVE_NUMBA if use_numba is None else bool(use_numba and HAVE_NUMBA)
    n, M, o = win.n, win.M, win.origin
    merge_m = 3 * grid_m if merge_m is None else merge_m
    B0a = np.linalg.norm(win.Ba[:, 0], axis=1)
    B0b = np.linalg.norm(win.Bb[:, 0], axis=1)
    static = (win.ma == 0) & (win.mb == 0) & (B0a < 1e-9) & (B0b < 1e-9)
    if shape is None:
        if not static.any():
            raise ValueError("global_search needs ranges at the first node (or shape=) for the initial shape")
        D = np.full((n, n), np.nan)
        h = np.sqrt(np.maximum(win.r[static] ** 2 - win.dz[static] ** 2, 0.0))
        for a, b, v in zip(win.a[static], win.b[static], h):
            D[a, b] = D[b, a] = v if np.isnan(D[a, b]) else 0.5 * (D[a, b] + v)
        np.fill_diagonal(D, 0.0)
        if np.isnan(D).any():
            raise ValueError("global_search needs every pair ranged at the first node (or shape=)")
        shape = classical_mds(D)
    X = np.asarray(shape, float) - np.asarray(shape, float)[o]
    radius = float(np.max(np.linalg.norm(X, axis=1)))
    sig_eff = win.sig_r
    dof = max(win.n_obs - win.n_x, 1)
    lim = float(_chi2.ppf(1 - chi2_alpha, dof)) if chi2_limit is None else float(chi2_limit)
    lim *= float(prune_factor)
    k_sigma = min(k_sigma, np.sqrt(lim)) if k_sigma is not None else np.sqrt(lim)
    level_of = np.empty(n, np.int64)
    order = np.r_[o, np.delete(np.arange(n), o)].astype(np.int64)
    level_of[order] = np.arange(n)
    t0 = time.perf_counter()
    flex = not rigid_shape and n >= 2
    if flex:
        if not static.any():
            raise ValueError("the first-node shape grid needs ranges at the first node (or rigid_shape=True)")
        # the first node's positions on a lattice within the range bounds, then every rotation of
        # each (at the lattice precision at the farthest robot) and both reflections, merged on the
        # merge lattice (lowest chi-square per cell)
        gs = 2 * grid_m if shape_grid_m is None else float(shape_grid_m)
        S0, c0, ev0 = _first_node_shapes(n, order, win.a[static], win.b[static], win.r[static], win.dz[static],
                                         sig_eff[static], gs, k_sigma, lim, slack_m)
        radius = float(np.max(np.linalg.norm(S0, axis=2))) if len(S0) else radius
        step = np.deg2rad(rotation_step_deg) if rotation_step_deg else gs / max(radius, 1e-6)
        thetas = np.arange(0.0, 2 * np.pi - 1e-12, step)
        Rs = np.array([rotation_matrix(t).T for t in thetas])
        accP, accC = np.zeros((0, n, 2)), np.zeros(0)
        per = max(1, 400_000 // max(2 * len(thetas), 1))
        for lo in range(0, len(S0), per):
            Sb, cb = S0[lo:lo + per], c0[lo:lo + per]
            Pb = np.concatenate([np.einsum("snd,tde->stne", Y, Rs).reshape(-1, n, 2)
                                 for Y in (Sb, Sb * [1.0, -1.0])])
            cbb = np.tile(np.repeat(cb, len(thetas)), 2)
            allP, allC = np.concatenate([accP, Pb]), np.concatenate([accC, cbb])
            keep = _merge(allP, None, allC, o, gs if shape_merge_m is None else shape_merge_m)
            accP, accC = allP[keep], allC[keep]
        P, c2 = accP, accC
        sp = np.zeros((len(P), n))
        evals0 = int(ev0)
    else:
        step = np.deg2rad(rotation_step_deg) if rotation_step_deg else grid_m / max(radius, 1e-6)
        thetas = np.arange(0.0, 2 * np.pi - 1e-12, step)
        P = np.array([(reflect(X) if f else X) @ rotation_matrix(t).T for f in (False, True) for t in thetas])
        sp = np.zeros((len(P), n))
        c2 = np.zeros(len(P))
        evals0 = 0
    # static rows prune the initial states (exact data: none is pruned)
    if static.any():
        d = P[:, win.a[static]] - P[:, win.b[static]]
        e = np.maximum(np.abs(np.sqrt(np.sum(d * d, axis=2) + win.dz[static] ** 2) - win.r[static]) - slack_m,
                       0.0) / sig_eff[static]
        c2 = np.sum(e ** 2, axis=1)
        ok = np.all(np.abs(e) <= k_sigma, axis=1) & (c2 <= lim)
        P, sp, c2 = P[ok], sp[ok], c2[ok]
    states = [len(P)]
    P_init = P.copy()
    init = np.arange(len(P))
    hist = np.zeros((len(P), 0, n))
    evals = evals0
    kernel_s = 0.0
    kernel_cpu_s = 0.0
    truncated = False
    # rows per step: a row is evaluated in the interval of its later end; an end exactly at a node
    # m >= 1 belongs to the end of interval m - 1
    ma, mb = win.ma.copy(), win.mb.copy()
    Ba, Bb = win.Ba[:, 0].copy(), win.Bb[:, 0].copy()
    for m_, B_, Bn in ((ma, Ba, B0a), (mb, Bb, B0b)):
        move = (Bn < 1e-9) & (m_ >= 1)
        m_[move] -= 1
        B_[move] = win.Bf[(win.a if m_ is ma else win.b)[move], m_[move], 0]
    for m in range(M):
        rows = np.flatnonzero(~static & (np.maximum(ma, mb) == m) & (np.minimum(ma, mb) >= m - 1))
        cura, curb = ma[rows] == m, mb[rows] == m
        # an end in the previous interval: position = P_node - s_prev * (Bf_prev - B_end)
        Bra, Brb = Ba[rows].copy(), Bb[rows].copy()
        pa_prev, pb_prev = ~cura, ~curb
        if pa_prev.any():
            Bra[pa_prev] = -(win.Bf[win.a[rows][pa_prev], m - 1, 0] - Bra[pa_prev])
        if pb_prev.any():
            Brb[pb_prev] = -(win.Bf[win.b[rows][pb_prev], m - 1, 0] - Brb[pb_prev])
        la = np.where(cura, level_of[win.a[rows]], -1)
        lb = np.where(curb, level_of[win.b[rows]], -1)
        lev = np.maximum(la, lb)
        srt = np.argsort(lev, kind="stable")
        rows, cura, curb, Bra, Brb, la, lb, lev = (v[srt] for v in (rows, cura, curb, Bra, Brb, la, lb, lev))
        lev_start = np.searchsorted(lev, np.arange(n + 1)).astype(np.int64)
        # each row joins the level's robot (own end, this interval) to an end known before it
        own_a = la >= lb
        own = np.where(own_a, win.a[rows], win.b[rows]).astype(np.int64)
        oth = np.where(own_a, win.b[rows], win.a[rows]).astype(np.int64)
        oth_cur = np.where(own_a, curb, cura)
        Bown = np.where(own_a[:, None], Bra, Brb)
        Both = np.where(own_a[:, None], Brb, Bra)
        Bf = win.Bf[:, m, 0].copy()
        ln = np.maximum(np.linalg.norm(Bf, axis=1), 1e-9)
        ds = grid_m / ln
        # speeds from -3 to v_max + 3 bound tolerances, the hinge penalty of the multi-start added
        tol = 3.0 * win.hin_sig
        K0 = -np.floor(tol / ds + 1e-9).astype(np.int64)
        K = np.floor((win.v_max + tol) / ds + 1e-9).astype(np.int64)
        kmat = K0[:, None] + np.arange(int(np.max(K - K0)) + 1)[None, :]
        sv = kmat * ds[:, None]
        hinge = ((np.maximum(0.0, -sv) + np.maximum(0.0, sv - win.v_max)) / win.hin_sig) ** 2
        # slack: the caller's, plus what merging has moved a representative since the start (each
        # merge moves every robot's relative position by < merge_m per coordinate)
        sl_m = slack_m + (m * 2.0 * np.sqrt(2.0) * merge_m if merge_slack else 0.0)
        rr, sl, sg = win.r[rows], np.full(len(rows), sl_m), sig_eff[rows]
        lo2 = np.maximum(rr - sl - k_sigma * sg, 0.0) ** 2
        hi2 = (rr + sl + k_sigma * sg) ** 2
        args = (np.ascontiguousarray(P), np.ascontiguousarray(sp), np.ascontiguousarray(c2), order, lev_start,
                own, oth, oth_cur, np.ascontiguousarray(Bown), np.ascontiguousarray(Both), rr,
                win.dz[rows] ** 2, sg, lo2, hi2, sl, float(lim), np.ascontiguousarray(Bf), ds, K0, K,
                np.ascontiguousarray(hinge))
        # states in blocks, merged after each block, so memory stays bounded by the merged set
        accP, accS, accC = np.zeros((0, n, 2)), np.zeros((0, n)), np.zeros(0)
        accH, accI = np.zeros((0, m + 1, n)), np.zeros(0, np.int64)
        blocks = [(lo, min(lo + 4096, len(P))) for lo in range(0, len(P), 4096)]
        while blocks:
            lo, hi = blocks.pop(0)
            bargs = (args[0][lo:hi], args[1][lo:hi], args[2][lo:hi]) + args[3:]
            tk, ck = time.perf_counter(), time.process_time()
            Pn, spn, cn, st, ev, over = grid_expand(bargs, 1 << 21, use_numba, threads, merge=(merge_m, o))
            kernel_s += time.perf_counter() - tk
            kernel_cpu_s += time.process_time() - ck
            if over:      # too many survivors for the buffers: split the block (memory stays bounded)
                if hi - lo > 1:
                    mid = (lo + hi) // 2
                    blocks[:0] = [(lo, mid), (mid, hi)]
                    continue
                truncated = True
                continue
            evals += ev
            par = st + lo
            Hn = np.concatenate([hist[par], spn[:, None, :]], axis=1)
            allP, allS, allC = np.concatenate([accP, Pn]), np.concatenate([accS, spn]), np.concatenate([accC, cn])
            allH, allI = np.concatenate([accH, Hn]), np.concatenate([accI, init[par]])
            keep = _merge(allP, allS, allC, o, merge_m)
            accP, accS, accC, accH, accI = allP[keep], allS[keep], allC[keep], allH[keep], allI[keep]
        P, sp, c2, hist, init = accP, accS, accC, accH, accI
        if len(P) > max_states:
            keep = np.argsort(c2)[:max_states]
            P, sp, c2, hist, init = P[keep], sp[keep], c2[keep], hist[keep], init[keep]
            truncated = True
        states.append(len(P))
    elapsed = time.perf_counter() - t0
    Q = P - P[:, o:o + 1]
    lab = cluster_configurations(Q, link_m) if len(Q) else np.zeros(0, np.int64)
    reps = []
    for k in range(int(lab.max()) + 1 if len(lab) else 0):
        idx = np.flatnonzero(lab == k)
        reps.append((float(c2[idx].min()), Q[idx[np.argmin(c2[idx])]]))
    reps.sort(key=lambda t: t[0])
    return GlobalSearchResult(Q, c2, lab, len(reps), tuple(q for _, q in reps), tuple(states), int(evals),
                              elapsed, truncated, kernel_s, P_init[init], hist, kernel_cpu_s)


# ---------------------------------------------------------------------------------------
# synchronous reference problems


def sync_case(positions_m, headings_deg, speeds_mps, depths_m, *, period_s: float = 4.0,
              assumed_range_noise_m: float = 0.1, range_noise_m: float = 0.0, rng=None,
              opts: HeadingOptions | None = None, range_epochs: int = 1) -> HeadingWindow:
    """A window whose ranges are all measured at the node times (a hand-checkable reference).

    Parameters
    ----------
    positions_m : array, shape (n, 2)
        (north, east) at the first node, metres.
    headings_deg : array, shape (M, n)
        Compass heading of each robot during each interval (constant within it).
    speeds_mps : array, shape (M, n)
        Speed through water during each interval.
    depths_m : array, shape (n,)
    assumed_range_noise_m : float
        The range noise std the window assumes (m).
    range_noise_m : float
        Gaussian noise added to the ranges.
    opts : HeadingOptions, optional
        Default: model ``"along"`` with no cross-track freedom and no
        speed-change prior (what :func:`global_search` models).
    range_epochs : int
        Range epochs per interval: 1, at the nodes only; ``E``, also at
        ``E - 1`` equally spaced times inside each interval (more ranges, no
        more unknowns: a 3-robot window has degrees of freedom only so).

    Returns
    -------
    HeadingWindow
        Origin robot 0; every pair ranged once at every range epoch.
    """
    p0 = np.asarray(positions_m, float)
    hd = np.deg2rad(np.asarray(headings_deg, float))
    v = np.asarray(speeds_mps, float)
    z = np.asarray(depths_m, float)
    M, n = hd.shape
    opts = HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0,
                          noise=SensorNoise(range_noise_m=assumed_range_noise_m)) if opts is None else opts
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    nodes = period_s * np.arange(M + 1)
    E = int(range_epochs)
    if E < 1:
        raise ValueError(f"range_epochs must be >= 1; got {range_epochs!r}")
    # range epochs: every node, and E - 1 more equally spaced inside each interval
    tk = np.r_[period_s * (np.arange(M * E) / E), nodes[-1]]
    P = np.zeros((len(tk), n, 2))
    P[0] = p0
    for k in range(1, len(tk)):
        m = (k - 1) // E
        P[k] = P[k - 1] + (tk[k] - tk[k - 1]) * v[m][:, None] * np.column_stack([np.cos(hd[m]), np.sin(hd[m])])
    a, b, t, r, dz = [], [], [], [], []
    for k in range(len(tk)):
        for i in range(n):
            for j in range(i + 1, n):
                d = np.sqrt(np.sum((P[k, i] - P[k, j]) ** 2) + (z[i] - z[j]) ** 2)
                a.append(i)
                b.append(j)
                t.append(tk[k])
                r.append(d + range_noise_m * gen.standard_normal())
                dz.append(z[i] - z[j])

    def psi_fn(i, tt):
        m = np.clip(np.floor(np.asarray(tt) / period_s + 1e-9).astype(int), 0, M - 1)
        return hd[m, i]

    t = np.asarray(t)
    return window_from_arrays(nodes_t=nodes, a=a, b=b, t_a=t, t_b=t, r=r, dz=dz,
                              sig_r=np.full(len(r), assumed_range_noise_m), psi_fn=psi_fn, origin=0, n=n, opts=opts)


def grid_picks(win: HeadingWindow, res: GlobalSearchResult, *, pick_m: float = 1.0) -> list:
    """The grid states :func:`refine` polishes, as start vectors of the window's fit.

    Greedy cover: the lowest-chi-square state is picked, every state within ``pick_m`` (RMS over
    robots) of it at both the first and the last node (positions relative to the origin) is
    dropped, repeat.  A refinement of a cover by the last node alone (it drops a subset of what
    that drops): basins are regions of the unknowns, and two states with alike last nodes but
    differently bent first nodes can lie in different ones (measured, ``docs/method2.md``: case
    86 of the 3-robot run, where the cover by the last node alone picked a chi-square 1.29 state
    0.5 m from a minimum at 0.905, which polished into the truth's basin 3.45 m away, and dropped
    the states that lead to the minimum).  Depends on the grid search only.
    """
    from scipy.spatial import cKDTree

    if len(res.chi2) == 0:
        return []
    N = len(res.chi2)
    F0 = (res.initial - res.initial[:, win.origin:win.origin + 1]).reshape(N, -1)
    F1 = res.configurations.reshape(N, -1)
    r = pick_m * np.sqrt(win.n)
    tree = cKDTree(F1)
    alive = np.ones(N, bool)
    out = []
    for i in np.argsort(res.chi2, kind="stable"):
        if not alive[i]:
            continue
        near = np.asarray(tree.query_ball_point(F1[i], r), np.int64)
        near = near[np.sum((F0[near] - F0[i]) ** 2, axis=1) <= r * r]
        alive[near] = False
        U = np.zeros((win.n, win.M, 2))
        U[..., 0] = res.speeds_mps[i].T
        out.append(win.pack(res.initial[i], U))
    return out


PICKS_RULE = "cover at the first and the last node"   # what grid_picks covers by: stored grid states name it (the benchmark)


def polish(win: HeadingWindow, x_picks, fit, *, cluster_tol_m: float = 1.0):
    """Fit each pick with the multi-start's fit, settle it, keep those passing the test, group them.

    Exactly the multi-start's acceptance (:func:`~shoal.solve._fit.fit_window`,
    :func:`~shoal.solve._heading_fit.settle_fit`, :func:`~shoal.solve._heading_fit.group_fits`).
    Returns ``(candidates, n_polished)``.
    """
    from shoal.solve._fit import fit_window
    from shoal.solve._heading_fit import group_fits, settle_fit

    fits = [settle_fit(win, fit_window(win, x0, fit), fit) for x0 in x_picks]
    passed = [f for f in fits if f.passed]
    return group_fits(win, passed, cluster_tol_m), len(fits)


def refine(win: HeadingWindow, res: GlobalSearchResult, fit, *, cluster_tol_m: float = 1.0,
           pick_m: float = 1.0):
    """Polish grid states with the multi-start's fit, settling and acceptance test; the candidates that pass.

    :func:`grid_picks` (a greedy cover of the grid states at ``pick_m``), then :func:`polish`:
    polished fits that pass the chi-square test are clustered exactly as the multi-start's
    (:func:`~shoal.solve._heading_fit.group_fits`).
    """
    return polish(win, grid_picks(win, res, pick_m=pick_m), fit, cluster_tol_m=cluster_tol_m)


# ---------------------------------------------------------------------------------------
# the equivalence check: global search vs multi-start on the same window


def random_sync_case(rng, n: int = 4, M: int = 2, assumed_range_noise_m: float = 0.2, range_epochs: int = 1,
                     return_truth: bool = False):
    """A random synchronous case: robots 4 m apart or more within 15 m, headings within +-90 deg
    of a common course (5 deg turns), speeds 0.2-1 m/s, exact ranges (``range_epochs`` per interval,
    :func:`sync_case`).  Returns ``(window, positions)``, and the true last-node configuration
    relative to the origin, shape (n, 2), when ``return_truth``.  The random draws do not depend on
    ``range_epochs`` or ``assumed_range_noise_m``."""
    while True:
        p = rng.uniform(-15, 15, (n, 2))
        p[0] = 0
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + 99 * np.eye(n)
        if d.min() > 4:
            break
    hd = (rng.uniform(0, 360) + rng.uniform(-90, 90, (1, n)) + rng.normal(0, 5, (M, n))) % 360
    v = rng.uniform(0.2, 1.0, (M, n))
    w = sync_case(p, hd, v, rng.uniform(10, 30, n), assumed_range_noise_m=assumed_range_noise_m, range_epochs=range_epochs)
    if not return_truth:
        return w, p
    h = np.deg2rad(hd)
    q = p + 4.0 * np.sum(v[:, :, None] * np.stack([np.cos(h), np.sin(h)], axis=2), axis=0)
    return w, p, q - q[0]


@dataclass(frozen=True)
class RouteComparison:
    """Both routes' candidates on one window (last-node configurations relative to the origin, m).

    ``missed``: global-search candidates the multi-start did not find;
    ``extra``: multi-start candidates the global search did not find
    (matched when within ``match_m`` RMS); ``*_unsettled``: those of them
    that are not local minima; ``truth_*``: whether that route has a
    candidate within 0.1 m RMS of the true configuration (None: no truth given).
    """

    grid_chi2: tuple
    ms_chi2: tuple
    missed: tuple
    extra: tuple
    n_polished: int
    grid_s: float
    ms_s: float
    truncated: bool
    extra_unsettled: tuple = ()
    missed_unsettled: tuple = ()
    truth_global: bool | None = None
    truth_ms: bool | None = None
    grid_picks: tuple = field(default=(), repr=False, compare=False)

    @property
    def agree_settled(self) -> bool:
        """Every disagreement is a reported candidate that is not a local minimum: refitted from its
        own solution with ``settle_iter`` iterations it moves more than ``match_m`` (the route that
        reported it stopped on a slope)."""
        return (set(self.extra) <= set(self.extra_unsettled)) and (set(self.missed) <= set(self.missed_unsettled))

    @property
    def agree(self) -> bool:
        return len(self.grid_chi2) == len(self.ms_chi2) and not self.missed and not self.extra


_grid_picks = grid_picks
# compare_routes prunes at 2x the acceptance limit L.  Why 2 (docs/method2.md, global search): the residuals
# of a grid path are the minimum's plus the range changes delta (sigmas) the grid's discretisation makes, so by the
# triangle inequality every partial sum of the path's chi-square is at most (sqrt(L) + |delta|)^2; pruning at
# f L keeps the path whenever |delta| <= (sqrt(f) - 1) sqrt(L).  At 1.5 two minima of the 100-case run
# (15.15, 11.24; L = 20.5) were pruned, at 2 none; 2 admits |delta| <= 0.41 sqrt(L) (1.9 sigmas at L = 20.5).
PRUNE_FACTOR = 2.0


def compare_routes(win: HeadingWindow, shape: np.ndarray, opts: HeadingOptions, *, grid_m: float = 0.2,
                   match_m: float = 1.0, settle_iter: int = 400, prune_factor: float = PRUNE_FACTOR,
                   truth: np.ndarray | None = None, grid_picks=None, **search_kw) -> RouteComparison:
    """Global search (:func:`global_search` + :func:`refine`) and the solver's multi-start on ``win``.

    Both end in the same acceptance: :func:`~shoal.solve._fit.fit_window` with ``opts.fit``
    (each fit settled to a local minimum, :func:`~shoal.solve._heading_fit.settle_fit`) and
    :func:`~shoal.solve._heading_fit.group_fits` at ``opts.cluster_tol_m``.  The multi-start
    starts from ``shape`` exactly as the solver does (:func:`~shoal.solve._heading_search.starts`).
    The grid is pruned at ``prune_factor`` times the acceptance limit (a grid point 0.1-0.2 m
    from a minimum near the limit is above it, so pruning at the limit drops that minimum); the
    candidates are accepted only after polishing, at the limit itself.  ``truth``: the true
    last-node configuration (n, 2) relative to the origin, to report which route found it.
    ``grid_picks``: ``(picks, truncated, seconds)`` of an earlier grid search on this very window
    with these arguments (``RouteComparison.grid_picks``: the grid states :func:`refine` polishes),
    reused instead of searching the grid again; the polishing and the multi-start always run.
    """
    from shoal.solve._heading_search import multistart, starts

    t0 = time.perf_counter()
    if grid_picks is None:
        g = global_search(win, grid_m=grid_m, chi2_alpha=opts.fit.chi2_alpha, prune_factor=prune_factor,
                          **search_kw)
        picks, truncated = _grid_picks(win, g), g.truncated
        grid_s = time.perf_counter() - t0
    else:
        picks, truncated, grid_s = grid_picks
    t0 = time.perf_counter()
    gc, npol = polish(win, picks, opts.fit, cluster_tol_m=opts.cluster_tol_m)
    t1 = time.perf_counter()
    grid_s += t1 - t0
    X0 = np.asarray(shape, float) - np.asarray(shape, float)[win.origin]
    ms, _, _ = multistart(win, starts(win, X0, opts), opts)
    t2 = time.perf_counter()

    def q(c):
        return c.fit.P[:, -1] - c.fit.P[win.origin, -1]

    def near(c, others):
        return any(np.sqrt(np.mean(np.sum((q(c) - q(o)) ** 2, axis=1))) <= match_m for o in others)

    from shoal.solve._fit import fit_window

    def unsettled(c):
        # a local minimum stays put when its own solution is refitted for longer
        f = fit_window(win, c.fit.x, opts.fit, max_iter=settle_iter)
        qq = f.P[:, -1] - f.P[win.origin, -1]
        return np.sqrt(np.mean(np.sum((qq - q(c)) ** 2, axis=1))) > match_m

    def has_truth(cs):
        if truth is None:
            return None
        T = np.asarray(truth, float)
        return any(np.sqrt(np.mean(np.sum((q(c) - T) ** 2, axis=1))) <= 0.1 for c in cs)

    mis = [c for c in gc if not near(c, ms)]
    ext = [c for c in ms if not near(c, gc)]
    r2 = lambda cs: tuple(round(c.fit.chi2, 2) for c in cs)      # noqa: E731
    return RouteComparison(r2(gc), r2(ms), r2(mis), r2(ext), npol, grid_s, t2 - t1, truncated,
                           r2([c for c in ext if unsettled(c)]), r2([c for c in mis if unsettled(c)]),
                           has_truth(gc), has_truth(ms), (tuple(picks), truncated, grid_s - (t1 - t0)))
