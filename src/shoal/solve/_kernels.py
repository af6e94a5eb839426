"""Small compute kernels: JIT-compiled with numba when it is installed (extra ``fast``), numpy otherwise.

``accumulate_normal(H, g, cols, vals, w, e)`` adds ``sum_r w_r v_r v_r^T`` into
``H`` at ``(cols_r, cols_r)`` and ``sum_r w_r e_r v_r`` into ``g``: the normal
equations of a Jacobian stored as row blocks (``cols``, ``vals`` of shape
(m, k)).  The numpy fallback uses ``np.bincount``; both give the same sums
(``tests/test_solve_speed.py`` checks them against ``J^T W J``).

``grid_expand(args, cap, ...)`` is one interval of the global search's pruned
enumeration (:mod:`shoal.solve.global_search`; the comment above it says exactly
what is evaluated), with ``merge_hash`` its merge lattice.  The numba version
runs ``prange`` over chunks of states; the numpy version is a breadth-first
expansion of the same grid (same evaluation count, same states).

The numba kernels are compiled on their first call and kept in numba's on-disk
cache (``cache=True``); :func:`on_first_compile` lets a caller say so while the
first run compiles them.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator

import numpy as np

__all__ = ["HAVE_NUMBA", "accumulate_normal", "grid_expand", "merge_hash", "mirror_lower", "on_first_compile"]


@contextlib.contextmanager
def on_first_compile(callback: Callable[[], None]) -> Iterator[None]:
    """Within the block, call ``callback()`` once, when numba starts compiling a kernel.

    numba compiles only on a miss of its on-disk cache (a first run, a new
    numba or changed sources), so the callback fires only then; a kernel
    loaded from the cache, or no numba at all, never calls it.
    """
    if not HAVE_NUMBA:
        yield
        return
    from numba.core import event

    class _Once(event.Listener):
        fired = False

        def on_start(self, ev):
            if not self.fired:
                self.fired = True
                callback()

        def on_end(self, ev):
            pass

    with event.install_listener("numba:compile", _Once()):
        yield


def _accumulate_numpy(H, g, cols, vals, w, e):
    nx = H.shape[0]
    vw = vals * w[:, None]
    idx = (cols[:, :, None] * nx + cols[:, None, :]).ravel()
    H += np.bincount(idx, weights=(vw[:, :, None] * vals[:, None, :]).ravel(),
                     minlength=nx * nx).reshape(nx, nx)
    g += np.bincount(cols.ravel(), weights=(vw * e[:, None]).ravel(), minlength=nx)


try:  # pragma: no cover - exercised when numba is installed
    import numba

    @numba.njit(cache=True, nogil=True)
    def _accumulate_numba(H, g, cols, vals, w, e):
        m, k = cols.shape
        for r in range(m):
            wr = w[r]
            if wr == 0.0:
                continue
            er = e[r]
            for i in range(k):
                ci = cols[r, i]
                vi = vals[r, i] * wr
                if vi == 0.0:
                    continue
                g[ci] += vi * er
                for j in range(k):
                    H[ci, cols[r, j]] += vi * vals[r, j]

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


def _mirror_lower_numpy(A):
    L = np.tril(A)
    return L + np.tril(L, -1).T


if HAVE_NUMBA:  # pragma: no branch
    @numba.njit(cache=True, nogil=True)
    def _mirror_lower_numba(A):
        n = A.shape[0]
        out = np.empty((n, n))
        for i in range(n):
            for j in range(i + 1):
                out[i, j] = A[i, j]
        for i in range(n):                   # the upper triangle from the lower, in tiles (cache friendly)
            for j0 in range(0, i, 64):
                for j in range(j0, min(j0 + 64, i)):
                    out[j, i] = out[i, j]
        return out


def mirror_lower(A: np.ndarray) -> np.ndarray:
    """The symmetric matrix (a new C-ordered array) whose lower triangle and diagonal are those of square ``A``.

    The same values as ``tril(A) + tril(A, -1).T`` (copies, no arithmetic), without its
    three temporaries: ~5x faster on the 2000 x 2000 blocks of a 1000-robot prior.
    """
    A = np.asarray(A, float)
    if HAVE_NUMBA and A.ndim == 2 and A.shape[0] == A.shape[1]:
        return _mirror_lower_numba(A)
    return _mirror_lower_numpy(A)


def accumulate_normal(H: np.ndarray, g: np.ndarray, cols: np.ndarray, vals: np.ndarray,
                      w: np.ndarray, e: np.ndarray) -> None:
    """In place: ``H += V^T W V`` and ``g += V^T W e`` for row blocks (see module docstring)."""
    if HAVE_NUMBA:
        _accumulate_numba(H, g, np.ascontiguousarray(cols, dtype=np.int64),
                          np.ascontiguousarray(vals, dtype=np.float64),
                          np.ascontiguousarray(w, dtype=np.float64), np.ascontiguousarray(e, dtype=np.float64))
    else:
        _accumulate_numpy(H, g, cols, vals, w, e)


# ---------------------------------------------------------------------------------------
# the global search's enumeration (shoal.solve.global_search)
#
# One interval of the pruned grid search: for every state s (node positions P[s], previous
# interval's speeds sp[s], chi-square so far c2s[s]) every robot's speed along its heading is
# enumerated on its grid k * ds[i], k = K0[i]..K[i], robot by robot in ``order``.  Level L
# (robot i = order[L]) evaluates the range rows lev_start[L]..lev_start[L+1]-1: each joins
# robot i's end (own, at P[s, i] + k ds[i] Bown[q]) to an end already known (oth[q], at
# P[s, j] + s_j Both[q], s_j this interval's speed when oth_cur[q], else the previous one).
# A row is kept while its range is within [sqrt(lo2), sqrt(hi2)]; its chi-square term is
# (max(|rho - r| - slack, 0) / sig)^2; a grid point is kept while the cumulative chi-square
# (plus the speed hinge hinge[i, k - K0[i]]) is at most lim.  Every k tried is one
# evaluation.  Survivors of the last level are written to out*.


def _grid_expand_numpy(P, sp, c2s, order, lev_start, own, oth, oth_cur, Bown, Both, r, dz2, sig, lo2, hi2, slack,
                       lim, Bf, ds, K0, K, hinge, cap):
    """Breadth-first version of :func:`grid_expand` (same grid, same evaluation count)."""
    S, n = sp.shape
    evals = 0
    st = np.arange(S)
    spd = np.zeros((S, n))
    c2 = c2s.copy()
    for L in range(n):
        i = order[L]
        kk = np.arange(K0[i], K[i] + 1)
        nk = len(kk)
        st = np.repeat(st, nk)
        spd = np.repeat(spd, nk, axis=0)
        c2 = np.repeat(c2, nk) + np.tile(hinge[i, :nk], len(st) // max(nk, 1))
        spd[:, i] = np.tile(kk * ds[i], len(st) // max(nk, 1))
        evals += len(st)
        ok = np.ones(len(st), bool)
        for q in range(lev_start[L], lev_start[L + 1]):
            j = oth[q]
            sj = spd[:, j] if oth_cur[q] else sp[st, j]
            d = P[st, i] + spd[:, i, None] * Bown[q] - P[st, j] - sj[:, None] * Both[q]
            rho2 = np.sum(d * d, axis=1) + dz2[q]
            ok &= (rho2 >= lo2[q]) & (rho2 <= hi2[q])
            e = np.maximum(np.abs(np.sqrt(rho2) - r[q]) - slack[q], 0.0) / sig[q]
            c2 = c2 + e * e
        ok &= c2 <= lim
        st, spd, c2 = st[ok], spd[ok], c2[ok]
    if len(st) > cap:
        return None, None, None, None, evals
    Pn = P[st] + spd[:, :, None] * Bf[None]
    return Pn, spd, c2, st, evals


try:  # pragma: no cover - exercised when numba is installed
    import numba

    @numba.njit(cache=True, nogil=True, fastmath=True)
    def _level_pass(kl, k0, nk, bx, by, sx, sy, dz2, lo2, hi2, c2base, hrow, lim):
        """Branch-free first pass of a level: every k checked against its first row and the
        chi-square limit; the passing k (offsets from k0) are appended to ``kl``; returns how many."""
        c = 0
        for u in range(nk):
            kf = k0 + u
            dx = bx + kf * sx
            dy = by + kf * sy
            rho2 = dx * dx + dy * dy + dz2
            ok = (rho2 >= lo2) & (rho2 <= hi2) & (c2base + hrow[u] <= lim)
            kl[c] = u
            c += ok
        return c

    @numba.njit(cache=True, nogil=True, fastmath=True)
    def _level_pass_free(kl, nk, c2base, hrow, lim):
        c = 0
        for u in range(nk):
            kl[c] = u
            c += c2base + hrow[u] <= lim
        return c

    @numba.njit(cache=True, nogil=True, fastmath=True)
    def _level_filter(kl, c, k0, bx, by, sx, sy, dz2, lo2, hi2):
        """Branch-free: keep the k of ``kl[:c]`` whose range of one more row is within its bounds."""
        m = 0
        for v in range(c):
            u = kl[v]
            kf = k0 + u
            dx = bx + kf * sx
            dy = by + kf * sy
            rho2 = dx * dx + dy * dy + dz2
            kl[m] = u
            m += (rho2 >= lo2) & (rho2 <= hi2)
        return m

    @numba.njit(cache=True, nogil=True, parallel=True)
    def _grid_expand_numba(P, sp, c2s, order, lev_start, own, oth, oth_cur, Bown, Both, r, dz2, sig, lo2, hi2,
                           slack, lim, Bf, ds, K0, K, hinge, outP, outS, outC, outI, bounds, counts, evals,
                           cell, origin, mult):
        n = sp.shape[1]
        R = len(r)
        nchunk = len(bounds) - 1
        capc = outP.shape[0] // nchunk
        kw = hinge.shape[1]
        for t in numba.prange(nchunk):
            spd = np.zeros(n)
            chi = np.zeros(n + 1)
            klist = np.zeros((n, kw), np.int64)   # per level: the k offsets that pass it, and their chi-square
            c2l = np.zeros((n, kw))
            kcnt = np.zeros(n, np.int64)
            kpos = np.zeros(n, np.int64)
            bx = np.zeros(R)       # per row: own end minus other end at k = 0 (x, y), and its step per k
            by = np.zeros(R)
            sx = np.zeros(R)
            sy = np.zeros(R)
            base = t * capc
            cnt = 0
            ev = 0
            # merge as the survivors come: one slot per lattice cell of the relative configuration
            # (open addressing on the cell's hash), the lowest chi-square kept, the first on ties
            tsize = 1
            while tsize < 2 * capc:
                tsize *= 2
            tkey = np.zeros(tsize, np.int64)
            tuse = np.zeros(tsize, np.bool_)
            tval = np.zeros(tsize, np.int64)
            pn = np.zeros((n, 2))
            for s in range(bounds[t], bounds[t + 1]):
                if cnt > capc:
                    break
                L = 0
                chi[0] = c2s[s]
                enter = True
                while L >= 0:
                    i = order[L]
                    if enter:
                        # a new prefix: per-level constants (the known ends are fixed while k scans), then
                        # every k of the level through branch-free passes: first row + limit, each further
                        # row's bounds, then the chi-square of the survivors
                        q0 = lev_start[L]
                        q1 = lev_start[L + 1]
                        k0 = K0[i]
                        for q in range(q0, q1):
                            j = oth[q]
                            sj = spd[j] if oth_cur[q] else sp[s, j]
                            bx[q] = P[s, i, 0] - P[s, j, 0] - sj * Both[q, 0]
                            by[q] = P[s, i, 1] - P[s, j, 1] - sj * Both[q, 1]
                            sx[q] = ds[i] * Bown[q, 0]
                            sy[q] = ds[i] * Bown[q, 1]
                        nk = K[i] - k0 + 1
                        ev += nk
                        kl = klist[L]
                        hrow = hinge[i]
                        if q1 > q0:
                            c = _level_pass(kl, k0, nk, bx[q0], by[q0], sx[q0], sy[q0], dz2[q0], lo2[q0], hi2[q0],
                                            chi[L], hrow, lim)
                        else:
                            c = _level_pass_free(kl, nk, chi[L], hrow, lim)
                        for q in range(q0 + 1, q1):
                            if c == 0:
                                break
                            c = _level_filter(kl, c, k0, bx[q], by[q], sx[q], sy[q], dz2[q], lo2[q], hi2[q])
                        m = 0
                        for v in range(c):
                            u = kl[v]
                            kf = k0 + u
                            c2 = chi[L] + hrow[u]
                            for q in range(q0, q1):
                                dx = bx[q] + kf * sx[q]
                                dy = by[q] + kf * sy[q]
                                e = max(abs(np.sqrt(dx * dx + dy * dy + dz2[q]) - r[q]) - slack[q], 0.0) / sig[q]
                                c2 += e * e
                            kl[m] = u
                            c2l[L, m] = c2
                            m += c2 <= lim
                        kcnt[L] = m
                        kpos[L] = 0
                        enter = False
                    if kpos[L] >= kcnt[L]:
                        L -= 1
                        if L >= 0:
                            kpos[L] += 1
                        continue
                    v = kpos[L]
                    spd[i] = (K0[i] + klist[L, v]) * ds[i]
                    if L == n - 1:
                        c2 = c2l[L, v]
                        for j in range(n):
                            pn[j, 0] = P[s, j, 0] + spd[j] * Bf[j, 0]
                            pn[j, 1] = P[s, j, 1] + spd[j] * Bf[j, 1]
                        h = np.int64(0)
                        for j in range(n):
                            for d in range(2):
                                h += np.int64(np.floor((pn[j, d] - pn[origin, d]) / cell)) * mult[2 * j + d]
                        slot = (h ^ (h >> 29)) & (tsize - 1)
                        while tuse[slot] and tkey[slot] != h:
                            slot = (slot + 1) & (tsize - 1)
                        o = -1
                        if not tuse[slot]:
                            if cnt < capc:
                                tuse[slot] = True
                                tkey[slot] = h
                                tval[slot] = cnt
                                o = base + cnt
                            cnt += 1
                        elif c2 < outC[base + tval[slot]]:
                            o = base + tval[slot]
                        if o >= 0:
                            for j in range(n):
                                outP[o, j, 0] = pn[j, 0]
                                outP[o, j, 1] = pn[j, 1]
                                outS[o, j] = spd[j]
                            outC[o] = c2
                            outI[o] = s
                        if cnt > capc:
                            break
                        kpos[L] += 1
                    else:
                        chi[L + 1] = c2l[L, v]
                        L += 1
                        enter = True
            counts[t] = cnt
            evals[t] = ev

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


def merge_hash(P: np.ndarray, origin: int, cell: float) -> np.ndarray:
    """One int64 per state: the lattice cell (``cell`` m) of its configuration relative to ``origin``.

    Odd multipliers with wrap-around; a collision merges two cells (harmless: one state fewer).
    """
    rel = P - P[:, origin:origin + 1]
    key = np.floor(rel.reshape(len(P), -1) / cell).astype(np.int64)
    return np.sum(key * merge_multipliers(P.shape[1]), axis=1)


def merge_multipliers(n: int) -> np.ndarray:
    """Independent odd 64-bit multipliers (splitmix64 outputs), one per coordinate.

    The cell key is ``sum_k floor(x_k / cell) * mult_k`` with wrap-around.  The multipliers must
    not be small multiples of one constant: with ``(2k + 1) * C`` the key would depend only on
    ``sum_k (2k + 1) floor(x_k / cell)``, so far-apart cells would collide en masse (362,496
    rotated first-node shapes into 4,975 keys at a 0.1 m cell).
    """
    z = (np.arange(1, 2 * n + 1, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15))
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z | np.uint64(1)).view(np.int64)


def grid_expand(args, cap: int, use_numba: bool = True, threads: int = 2, merge=None):
    """One interval of the global search (see the comment above); ``args`` as the kernels take them.

    ``merge = (cell_m, origin)``: the numba kernel already keeps only the
    lowest-chi-square survivor per cell of :func:`merge_hash` within each
    chunk of states (the numpy version returns every survivor; the caller
    merges either way, with the same result).  Returns ``(P_new, speeds,
    chi2, parent, evaluations, overflow)``; on overflow (more than ``cap``
    survivors) the arrays are None.
    """
    S, n = args[1].shape
    if not (use_numba and HAVE_NUMBA):
        Pn, spn, c2, st, ev = _grid_expand_numpy(*args, cap)
        return Pn, spn, c2, st, ev, Pn is None
    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    nchunk = min(max(1, S), 8 * max(1, int(threads)))
    bounds = np.linspace(0, S, nchunk + 1).astype(np.int64)
    capc = max(cap // nchunk, 256)
    outP = np.empty((nchunk * capc, n, 2))
    outS = np.empty((nchunk * capc, n))
    outC = np.empty(nchunk * capc)
    outI = np.empty(nchunk * capc, np.int64)
    counts = np.zeros(nchunk, np.int64)
    evals = np.zeros(nchunk, np.int64)
    cell, origin = merge if merge is not None else (1e-9, 0)
    _grid_expand_numba(*args, outP, outS, outC, outI, bounds, counts, evals, float(cell), int(origin),
                       merge_multipliers(n))
    ev = int(evals.sum())
    if np.any(counts > capc):
        return None, None, None, None, ev, True
    sel = np.concatenate([t * capc + np.arange(c) for t, c in enumerate(counts)])
    return outP[sel], outS[sel], outC[sel], outI[sel], ev, False
