"""The discretised global search (paper section 9, the "pruned brute force").

The paper notes that with a 50 m working radius and a 0.1 m precision the
unknowns can be put on a grid and searched exhaustively, pruned by the
constraints (Mathematica examined 1e7 possibilities per second).  This module
does that for the Method-2 window problem (:class:`~shoal.solve._heading.HeadingWindow`,
model ``"along"``: each robot moves along its compass heading with unknown
speed ``0 <= s <= v_max``), and is the reference that proves the multi-start
route (:func:`shoal.solve._heading.multistart`) found every candidate.

What is enumerated, exactly
---------------------------
1. **First node.**  The shape at the first node is fixed by the ranges
   measured at that node (classical MDS of the horizontal distances; exact for
   exact ranges).  Its rotation ``theta`` is enumerated on a grid of
   ``rotation_step_deg`` (default: the angle that moves the farthest robot
   by ``grid_m``, about 0.2 deg at 30 m), both reflections: ``2 * 360 /
   step`` initial states.
2. **Each interval.**  For every state, every robot's displacement along its
   heading is enumerated on a ``grid_m`` grid from 0 to ``v_max * dt``
   (about ``v_max dt / grid_m`` values per robot, extended by three
   bound tolerances either side with the multi-start's hinge penalty added
   to the chi-square), robot by robot
   (origin first): as soon as both ends of a range are known the range is
   evaluated and the partial assignment pruned when the range misses by
   more than ``k_sigma`` sigmas (the paper's range bounds) or when its
   cumulative chi-square exceeds the acceptance limit (the same chi-square
   test as the multi-start; the window's range sigma must cover the grid
   quantisation, about ``grid_m``).
   The speed bounds are the grid's limits plus the tolerant hinge (the
   paper's maximum-speed constraint); the heading sign holds by construction.
3. **Merging.**  Surviving states whose relative configurations fall in the
   same cell of a ``merge_m`` lattice are merged (the lowest cumulative
   chi-square is kept), so the state count is bounded by the volume of the
   feasible set, not by the number of paths (``merge_m`` default 3 grid
   cells: a finer lattice multiplies the states by up to ``3^(2 n - 2)``).
4. **Candidates.**  The final states (every grid point within tolerance) are
   clustered by single linkage at ``link_m``
   (:func:`~shoal.solve._heading.cluster_configurations`).

Exhaustive up to the grid: every path of the true motion has a grid path
within ``grid_m / 2`` per robot per step, which the tolerance accepts.  The
kernel is JIT-compiled with numba (``cache=True``; the first call compiles,
about a second) and falls back to a vectorised numpy breadth-first expansion
of the same enumeration (same evaluation count) without it.

Limitations: ranges must be at the first node for the initial shape (the
synchronous reference problems of :func:`sync_case`); a range whose two ends
lie more than one interval apart is skipped (never the case in TDMA logs,
where the ends are milliseconds apart); no cross-track freedom.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from scipy.stats import chi2 as _chi2

from shoal.geometry import classical_mds, reflect, rotation_matrix
from shoal.solve._heading import HeadingOptions, HeadingWindow, cluster_configurations, window_from_arrays

__all__ = ["GlobalSearchResult", "HAVE_NUMBA", "global_search", "sync_case"]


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
        Grid points (partial speed assignments) whose ranges were evaluated.
    elapsed_s : float
        Wall-clock time of the enumeration (excluding clustering).
    truncated : bool
        The state cap ``max_states`` was hit (the search is then not exhaustive).
    kernel_s : float
        Of ``elapsed_s``, the time inside the enumeration kernel (the rest is
        merging and bookkeeping).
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

    @property
    def evaluations_per_s(self) -> float:
        """Grid points evaluated per second of the whole search."""
        return self.n_evaluations / max(self.elapsed_s, 1e-12)

    @property
    def kernel_evaluations_per_s(self) -> float:
        """Grid points evaluated per second inside the kernel."""
        return self.n_evaluations / max(self.kernel_s, 1e-12)


# ---------------------------------------------------------------------------------------
# kernels


def _expand_numpy(P, sp, c2s, order, lev_start, ra, rb, cura, curb, Ba, Bb, r, dz, sig, k_sigma, lim, Bf, ds, K0,
                  K, vmax, sig_b, cap):
    """Breadth-first expansion (numpy): every state x speed grid, level by level."""
    S, n = sp.shape
    evals = 0
    # frontier: state index, speeds so far (n), chi2
    st = np.arange(S)
    spd = np.zeros((S, n))
    c2 = c2s.copy()
    for L in range(n):
        i = order[L]
        kk = np.arange(K0[i], K[i] + 1)
        st = np.repeat(st, len(kk))
        spd = np.repeat(spd, len(kk), axis=0)
        c2 = np.repeat(c2, len(kk))
        spd[:, i] = np.tile(kk * ds[i], len(st) // len(kk)) if len(kk) else spd[:, i]
        evals += len(st)
        hv = np.maximum(0.0, -spd[:, i]) + np.maximum(0.0, spd[:, i] - vmax)
        c2 = c2 + (hv / sig_b) ** 2
        ok = np.ones(len(st), bool)
        for q in range(lev_start[L], lev_start[L + 1]):
            a, b = ra[q], rb[q]
            pa = P[st, a] + np.where(cura[q], spd[:, a], sp[st, a])[:, None] * Ba[q]
            pb = P[st, b] + np.where(curb[q], spd[:, b], sp[st, b])[:, None] * Bb[q]
            d = pa - pb
            e = (np.sqrt(np.sum(d * d, axis=1) + dz[q] ** 2) - r[q]) / sig[q]
            ok &= np.abs(e) <= k_sigma
            c2 = c2 + e * e
        ok &= c2 <= lim
        st, spd, c2 = st[ok], spd[ok], c2[ok]
    if len(st) > cap:
        return None, None, None, None, evals
    Pn = P[st] + spd[:, :, None] * Bf[None]
    return Pn, spd, c2, st, evals


try:  # pragma: no cover - exercised when numba is installed
    import numba

    @numba.njit(cache=True, nogil=True)
    def _expand_numba(P, sp, c2s, order, lev_start, ra, rb, cura, curb, Ba, Bb, r, dz, sig, k_sigma, lim, Bf, ds,
                      K0, K, vmax, sig_b, outP, outS, outC, outI, s_lo, s_hi):
        n = sp.shape[1]
        cap = outP.shape[0]
        cnt = 0
        evals = 0
        kk = np.zeros(n, np.int64)
        spd = np.zeros(n)
        chi = np.zeros(n + 1)
        for s in range(s_lo, s_hi):
            L = 0
            kk[0] = K0[order[0]]
            chi[0] = c2s[s]
            while L >= 0:
                i = order[L]
                if kk[L] > K[i]:
                    L -= 1
                    if L >= 0:
                        kk[L] += 1
                    continue
                spd[i] = kk[L] * ds[i]
                evals += 1
                c2 = chi[L]
                if spd[i] < 0.0:
                    c2 += (spd[i] / sig_b) ** 2
                elif spd[i] > vmax:
                    c2 += ((spd[i] - vmax) / sig_b) ** 2
                ok = True
                for q in range(lev_start[L], lev_start[L + 1]):
                    a = ra[q]
                    b = rb[q]
                    sa = spd[a] if cura[q] else sp[s, a]
                    sb = spd[b] if curb[q] else sp[s, b]
                    dx = P[s, a, 0] + sa * Ba[q, 0] - P[s, b, 0] - sb * Bb[q, 0]
                    dy = P[s, a, 1] + sa * Ba[q, 1] - P[s, b, 1] - sb * Bb[q, 1]
                    e = (np.sqrt(dx * dx + dy * dy + dz[q] * dz[q]) - r[q]) / sig[q]
                    if e > k_sigma or e < -k_sigma:
                        ok = False
                        break
                    c2 += e * e
                if c2 > lim:
                    ok = False
                if not ok:
                    kk[L] += 1
                    continue
                chi[L + 1] = c2
                if L == n - 1:
                    if cnt < cap:
                        for j in range(n):
                            outP[cnt, j, 0] = P[s, j, 0] + spd[j] * Bf[j, 0]
                            outP[cnt, j, 1] = P[s, j, 1] + spd[j] * Bf[j, 1]
                            outS[cnt, j] = spd[j]
                        outC[cnt] = c2
                        outI[cnt] = s
                    cnt += 1
                    kk[L] += 1
                else:
                    L += 1
                    kk[L] = K0[order[L]]
        return cnt, evals

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


def _expand(args, use_numba: bool, cap: int, threads: int = 2):
    sp = args[1]
    S, n = sp.shape
    if not use_numba:
        Pn, spn, c2, st, ev = _expand_numpy(*args, cap)
        return Pn, spn, c2, st, ev, Pn is None
    bounds = np.linspace(0, S, threads + 1).astype(np.int64) if S >= 64 else np.array([0, S])

    def run(lo, hi, cap_):
        outP = np.empty((cap_, n, 2))
        outS = np.empty((cap_, n))
        outC = np.empty(cap_)
        outI = np.empty(cap_, np.int64)
        cnt, ev = _expand_numba(*args, outP, outS, outC, outI, lo, hi)
        return outP, outS, outC, outI, cnt, ev

    parts = []
    chunks = list(zip(bounds[:-1], bounds[1:]))
    if len(chunks) > 1:
        with ThreadPoolExecutor(len(chunks)) as ex:
            parts = list(ex.map(lambda c: run(c[0], c[1], max(cap // len(chunks), 1024)), chunks))
    else:
        parts = [run(0, S, cap)]
    ev = sum(p[5] for p in parts)
    if any(p[4] > len(p[2]) for p in parts):
        return None, None, None, None, ev, True
    Pn = np.concatenate([p[0][:p[4]] for p in parts])
    spn = np.concatenate([p[1][:p[4]] for p in parts])
    c2 = np.concatenate([p[2][:p[4]] for p in parts])
    st = np.concatenate([p[3][:p[4]] for p in parts])
    return Pn, spn, c2, st, ev, False


# ---------------------------------------------------------------------------------------
# driver


def _merge(P, sp, c2, origin, cell):
    """Keep the lowest-chi-square state per lattice cell of the relative configuration."""
    if len(P) == 0:
        return P, sp, c2
    rel = P - P[:, origin:origin + 1]
    key = np.floor(rel.reshape(len(P), -1) / cell).astype(np.int64)
    # one int64 hash per cell (odd multipliers, wrap-around); a collision merges two cells (harmless)
    mult = (np.arange(key.shape[1], dtype=np.int64) * 2 + 1) * np.int64(0x9E3779B97F4A7C15 & 0x7FFFFFFFFFFFFFFF)
    h = np.sum(key * mult, axis=1)
    o = np.argsort(c2, kind="stable")
    _, first = np.unique(h[o], return_index=True)
    keep = o[first]
    return P[keep], sp[keep], c2[keep]


def global_search(win: HeadingWindow, *, grid_m: float = 0.1, rotation_step_deg: float | None = None,
                  k_sigma: float | None = None, chi2_alpha: float = 1e-3, chi2_limit: float | None = None,
                  merge_m: float | None = None, link_m: float = 1.0,
                  shape: np.ndarray | None = None, max_states: int = 2_000_000, use_numba: bool | None = None,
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
    merge_m : float, optional
        Lattice cell for merging states (m); default ``3 * grid_m``.
    link_m : float
        Single-linkage distance (RMS over robots, m) of the candidate clusters.
    shape : ndarray, shape (n, 2), optional
        The first node's shape (any rotation); default from the node-0 ranges.
    max_states : int
        Cap on states per step (``truncated`` is set when hit).
    use_numba : bool, optional
        Default: numba when installed.
    threads : int
        Threads of the numba kernel (states split in equal chunks).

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
    step = np.deg2rad(rotation_step_deg) if rotation_step_deg else grid_m / max(radius, 1e-6)
    thetas = np.arange(0.0, 2 * np.pi - 1e-12, step)
    P = np.array([(reflect(X) if f else X) @ rotation_matrix(t).T for f in (False, True) for t in thetas])
    sp = np.zeros((len(P), n))
    c2 = np.zeros(len(P))
    sig_eff = win.sig_r
    dof = max(win.n_obs - win.n_x, 1)
    lim = float(_chi2.ppf(1 - chi2_alpha, dof)) if chi2_limit is None else float(chi2_limit)
    k_sigma = min(k_sigma, np.sqrt(lim)) if k_sigma is not None else np.sqrt(lim)
    t0 = time.perf_counter()
    # static rows prune the initial states (exact data: none is pruned)
    if static.any():
        d = P[:, win.a[static]] - P[:, win.b[static]]
        e = (np.sqrt(np.sum(d * d, axis=2) + win.dz[static] ** 2) - win.r[static]) / sig_eff[static]
        c2 = np.sum(e ** 2, axis=1)
        ok = np.all(np.abs(e) <= k_sigma, axis=1) & (c2 <= lim)
        P, sp, c2 = P[ok], sp[ok], c2[ok]
    states = [len(P)]
    evals = 0
    kernel_s = 0.0
    truncated = False
    # rows per step: a row is evaluated in the interval of its later end; an end exactly at a node
    # m >= 1 belongs to the end of interval m - 1
    ma, mb = win.ma.copy(), win.mb.copy()
    Ba, Bb = win.Ba[:, 0].copy(), win.Bb[:, 0].copy()
    for m_, B_, Bn in ((ma, Ba, B0a), (mb, Bb, B0b)):
        move = (Bn < 1e-9) & (m_ >= 1)
        m_[move] -= 1
        B_[move] = win.Bf[(win.a if m_ is ma else win.b)[move], m_[move], 0]
    level_of = np.empty(n, np.int64)
    order = np.r_[o, np.delete(np.arange(n), o)].astype(np.int64)
    level_of[order] = np.arange(n)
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
        lev = np.maximum(np.where(cura, level_of[win.a[rows]], -1), np.where(curb, level_of[win.b[rows]], -1))
        srt = np.argsort(lev, kind="stable")
        rows, cura, curb, Bra, Brb, lev = rows[srt], cura[srt], curb[srt], Bra[srt], Brb[srt], lev[srt]
        lev_start = np.searchsorted(lev, np.arange(n + 1)).astype(np.int64)
        Bf = win.Bf[:, m, 0].copy()
        ln = np.maximum(np.linalg.norm(Bf, axis=1), 1e-9)
        dt = win.nodes_t[m + 1] - win.nodes_t[m]
        ds = grid_m / ln
        # speeds from -3 to v_max + 3 bound tolerances, the hinge penalty of the multi-start added
        slack = 3.0 * win.hin_sig
        K0 = -np.floor(slack / ds + 1e-9).astype(np.int64)
        K = np.floor((win.v_max + slack) / ds + 1e-9).astype(np.int64)
        args = (np.ascontiguousarray(P), np.ascontiguousarray(sp), np.ascontiguousarray(c2), order, lev_start,
                win.a[rows].astype(np.int64), win.b[rows].astype(np.int64), cura, curb,
                np.ascontiguousarray(Bra), np.ascontiguousarray(Brb), win.r[rows], win.dz[rows], sig_eff[rows],
                float(k_sigma), float(lim), np.ascontiguousarray(Bf), ds, K0, K, float(win.v_max), float(win.hin_sig))
        # states in blocks, merged after each block, so memory stays bounded by the merged set
        accP, accS, accC = np.zeros((0, n, 2)), np.zeros((0, n)), np.zeros(0)
        block = 512
        for lo in range(0, len(P), block):
            hi = min(lo + block, len(P))
            bargs = (args[0][lo:hi], args[1][lo:hi], args[2][lo:hi]) + args[3:]
            cap = 1 << 18
            while True:
                tk = time.perf_counter()
                Pn, spn, cn, st, ev, over = _expand(bargs, use_numba, cap, threads)
                kernel_s += time.perf_counter() - tk
                if not over:
                    evals += ev
                    break
                if cap >= 1 << 24:
                    truncated = True
                    Pn, spn, cn, st = np.zeros((0, n, 2)), np.zeros((0, n)), np.zeros(0), np.zeros(0, np.int64)
                    break
                cap *= 4
            accP, accS, accC = _merge(np.concatenate([accP, Pn]), np.concatenate([accS, spn]),
                                      np.concatenate([accC, cn]), o, merge_m)
        P, sp, c2 = accP, accS, accC
        if len(P) > max_states:
            keep = np.argsort(c2)[:max_states]
            P, sp, c2 = P[keep], sp[keep], c2[keep]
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
                              elapsed, truncated, kernel_s)


# ---------------------------------------------------------------------------------------
# synchronous reference problems


def sync_case(positions_m, headings_deg, speeds_mps, depths_m, *, period_s: float = 4.0,
              sigma_range_m: float = 0.1, range_noise_m: float = 0.0, rng=None,
              opts: HeadingOptions | None = None) -> HeadingWindow:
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
    sigma_range_m : float
        The range std the window assumes.
    range_noise_m : float
        Gaussian noise added to the ranges.
    opts : HeadingOptions, optional
        Default: model ``"along"`` with no cross-track freedom and no
        speed-change prior (what :func:`global_search` models).

    Returns
    -------
    HeadingWindow
        Origin robot 0; every pair ranged once at every node.
    """
    p0 = np.asarray(positions_m, float)
    hd = np.deg2rad(np.asarray(headings_deg, float))
    v = np.asarray(speeds_mps, float)
    z = np.asarray(depths_m, float)
    M, n = hd.shape
    opts = HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0,
                          sigma_range_m=sigma_range_m) if opts is None else opts
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    nodes = period_s * np.arange(M + 1)
    P = np.zeros((M + 1, n, 2))
    P[0] = p0
    for m in range(M):
        P[m + 1] = P[m] + period_s * v[m][:, None] * np.column_stack([np.cos(hd[m]), np.sin(hd[m])])
    a, b, t, r, dz = [], [], [], [], []
    for m in range(M + 1):
        for i in range(n):
            for j in range(i + 1, n):
                d = np.sqrt(np.sum((P[m, i] - P[m, j]) ** 2) + (z[i] - z[j]) ** 2)
                a.append(i)
                b.append(j)
                t.append(nodes[m])
                r.append(d + range_noise_m * gen.standard_normal())
                dz.append(z[i] - z[j])

    def psi_fn(i, tt):
        m = np.clip(np.floor(np.asarray(tt) / period_s + 1e-9).astype(int), 0, M - 1)
        return hd[m, i]

    t = np.asarray(t)
    return window_from_arrays(nodes_t=nodes, a=a, b=b, t_a=t, t_b=t, r=r, dz=dz,
                              sig_r=np.full(len(r), sigma_range_m), psi_fn=psi_fn, origin=0, n=n, opts=opts)
