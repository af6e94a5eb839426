"""Many starts of one window problem fitted at once (vectorised Levenberg-Marquardt).

Method 1's candidate search refines the same window from dozens of starts
({as is, mirrored} x a rotation grid), and then the whole swarm from every
constellation candidate that passes.  One :func:`~shoal.solve._fit.fit_window`
per start spends most of its time in Python overhead on these small problems
(a 5-robot window has ~50 unknowns): here all starts advance together, each
with its own damping, outlier mask and convergence state, so one numpy call
serves every start.

The arithmetic is that of :func:`~shoal.solve._fit.fit_window` and
:func:`~shoal.solve._lsq.levenberg_marquardt` (same residuals, Huber IRLS
weights, Marquardt damping schedule, stopping rules, outlier-rejection rounds
and chi-square test), only batched: ``tests/test_solve_speed.py`` checks that
both reach the same solutions and verdicts from the same starts.

The structure of :class:`~shoal.solve._window.Window` is used directly (read
from its public arrays, nothing of it is changed):

* every range residual depends on the unknowns only through the horizontal
  separation ``d = p_a(t_rx) - p_b(t_tx)``, which is *linear* in the
  parameter vector (``d = A x + c``), so ``J^T W J`` is a fixed sparse
  combination of three numbers per range (``w g_n^2, w g_n g_e, w g_e^2``
  with ``g = d / (rho sigma)``): one sparse-times-dense product per iteration
  assembles the normal matrices of every start;
* the odometry residuals are linear in the node positions and depend on the
  common heading offsets only through ``R(delta_m) D``.

Array layout: a batch of ``K`` parameter vectors is stored as columns,
``X`` of shape ``(n_x, K)``; residuals ``E`` are ``(n_res, K)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.stats import chi2 as _chi2

from shoal.solve._acceptance import Fit, FitOptions, chi2_limit, degrees_of_freedom, verdict
from shoal.solve._kernels import HAVE_NUMBA
from shoal.solve._lsq import huber_weights
from shoal.solve._window import Window

__all__ = ["BatchWindow", "fit_batch"]


def _coo(rows, cols, vals, shape) -> sp.csr_matrix:
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    vals = np.concatenate(vals) if vals else np.zeros(0)
    ok = (rows >= 0) & (cols >= 0) & (vals != 0)
    return sp.csr_matrix((vals[ok], (rows[ok], cols[ok])), shape=shape)


class BatchWindow:
    """Residuals and normal equations of one :class:`Window` for a batch of parameter vectors."""

    def __init__(self, win: Window):
        self.win = win
        n, M = win.n, win.n_nodes - 1
        nx, n_p, R = win.n_x, win.n_p, win.n_ranges
        self.nx, self.n_p, self.R, self.M, self.n = nx, n_p, R, M, n
        self.n_delta = win.n_delta
        self.n_res = win.n_res
        cm = win.colmap()                                             # (n, M+1, 2), -1 fixed
        # -- range separations: d (2R,) = A x + c -------------------------------------
        slots = [(win.a, win.ma, 1 - win.wa), (win.a, win.ma + 1, win.wa),
                 (win.b, win.mb, -(1 - win.wb)), (win.b, win.mb + 1, -win.wb)]
        self._slot_cols = np.stack([np.stack([cm[r, m, 0], cm[r, m, 1]], axis=1) for r, m, _ in slots],
                                   axis=1)                            # (R, 4, 2)
        self._slot_coef = np.stack([c for _, _, c in slots], axis=1)  # (R, 4)
        rr = np.broadcast_to(2 * np.arange(R)[:, None, None] + np.arange(2)[None, None, :], (R, 4, 2))
        vv = np.broadcast_to(self._slot_coef[:, :, None], (R, 4, 2))
        self.A = _coo([rr.ravel()], [self._slot_cols.ravel()], [vv.ravel()], (2 * R, nx))
        self.c = (win.dlt_a - win.dlt_b).ravel()                      # (2R,)
        self.dz2 = win.dz ** 2
        self.r = win.r
        self.sig_r = win.sig_r
        # -- odometry: P[i, m+1] - P[i, m] = B x ----------------------------------------
        ii, mm, ax = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(M), np.arange(2), indexing="ij"))
        c1, c2 = cm[ii, mm + 1, ax], cm[ii, mm, ax]
        no = len(ii)
        self.B = _coo([np.arange(no), np.arange(no)], [c1, c2], [np.ones(no), -np.ones(no)], (no, nx))
        self.D = np.diff(win.drn, axis=1)                             # (n, M, 2)
        self.s_odo = win.sig_odo[ii, mm]                              # (no,)
        self._odo_idx = (ii, mm, ax)
        self.no = no
        # -- prior on the first node --------------------------------------------------
        self.n_prior = win.n_prior
        if self.n_prior:
            c0 = cm[:, 0, :].ravel()
            self.Cp = _coo([np.arange(2 * n)], [c0], [np.ones(2 * n)], (2 * n, nx))
            self.L = np.asarray(win.prior_L, float)
            self.mu = np.asarray(win.prior_mu, float).ravel()
            self._LC = (sp.csr_matrix(self.L) @ self.Cp).toarray()    # (k, nx): prior rows of J
        # -- normal equations as fixed sparse combinations of per-row terms: built on first
        #    use (the dead-reckoned scan reads only A and c)
        self._cm = cm
        self.TH = None

    def _build_terms(self, cm):
        nx, R, n_p = self.nx, self.R, self.n_p
        sc, co = self._slot_cols, self._slot_coef
        Hr, Hc, Hv, Gr, Gc, Gv = [], [], [], [], [], []
        # ranges: terms t = 3 r + {0: g0 g0, 1: g0 g1, 2: g1 g1}; gradient terms 2 r + axis.
        # H[c(p, al), c(q, be)] += coef_p coef_q w g_al g_be for slots p, q and axes al, be.
        ci = np.broadcast_to(sc[:, :, None, :, None], (R, 4, 4, 2, 2))
        cj = np.broadcast_to(sc[:, None, :, None, :], (R, 4, 4, 2, 2))
        ok = (ci >= 0) & (cj >= 0)
        Hr.append(np.where(ok, ci * nx + cj, -1).ravel())
        t = np.arange(2)[:, None] + np.arange(2)[None, :]                    # al + be
        Hc.append(np.broadcast_to(3 * np.arange(R)[:, None, None, None, None] + t, (R, 4, 4, 2, 2)).ravel())
        Hv.append(np.broadcast_to((co[:, :, None] * co[:, None, :])[:, :, :, None, None], (R, 4, 4, 2, 2)).ravel())
        Gr.append(sc.ravel())
        Gc.append(np.broadcast_to(2 * np.arange(R)[:, None, None] + np.arange(2), (R, 4, 2)).ravel())
        Gv.append(np.broadcast_to(co[:, :, None], (R, 4, 2)).ravel())
        # odometry rows: terms (w, w dRD, w dRD^2) at offset 3R; gradient (w e, w e dRD) at 2R
        ii, mm, ax = self._odo_idx
        no = self.no
        c1, c2 = cm[ii, mm + 1, ax], cm[ii, mm, ax]
        s2 = 1.0 / self.s_odo ** 2
        o = 3 * R
        t0, t1, t2 = o + 3 * np.arange(no), o + 3 * np.arange(no) + 1, o + 3 * np.arange(no) + 2

        def hp(ci, cj, t, v):
            Hr.append(np.where((ci >= 0) & (cj >= 0), ci * nx + cj, -1))
            Hc.append(t)
            Hv.append(v)

        hp(c1, c1, t0, s2)
        hp(c2, c2, t0, s2)
        hp(c1, c2, t0, -s2)
        hp(c2, c1, t0, -s2)
        go = 2 * R
        Gr += [c1, c2]
        Gc += [go + 2 * np.arange(no), go + 2 * np.arange(no)]
        Gv += [1.0 / self.s_odo, -1.0 / self.s_odo]
        if self.n_delta:
            cd = n_p + mm
            hp(c1, cd, t1, -s2)
            hp(cd, c1, t1, -s2)
            hp(c2, cd, t1, s2)
            hp(cd, c2, t1, s2)
            hp(cd, cd, t2, s2)
            Gr.append(cd)
            Gc.append(go + 2 * np.arange(no) + 1)
            Gv.append(-1.0 / self.s_odo)
            # heading-offset priors: one term each
            od = o + 3 * no
            gd = go + 2 * no
            m = np.arange(self.n_delta)
            hp(n_p + m, n_p + m, od + m, np.full(self.n_delta, 1.0 / self.win.sigma_delta ** 2))
            Gr.append(n_p + m)
            Gc.append(gd + m)
            Gv.append(np.full(self.n_delta, 1.0 / self.win.sigma_delta))
        self.n_hterms = 3 * R + 3 * no + self.n_delta
        self.n_gterms = 2 * R + 2 * no + self.n_delta
        self.TH = _coo(Hr, Hc, Hv, (nx * nx, self.n_hterms))
        self.TG = _coo(Gr, Gc, Gv, (nx, self.n_gterms))

    def retract(self, X: np.ndarray, step: np.ndarray) -> np.ndarray:
        """``X + step.T`` with the step's rotation of the configuration applied exactly.

        Node positions rotate about the origin's first node (fixed at 0): the
        rotational part ``omega = sum P x dP / sum |P|^2`` of a Gauss-Newton
        step is a linearised rotation that stretches the configuration, which
        the ranges resist, so a poorly determined rotation (a flat, curved
        valley) is otherwise followed in many small damped steps.  Heading
        offsets are stepped as usual.
        """
        n_p = self.n_p
        P = X[:n_p].reshape(-1, 2, X.shape[1])
        dP = step[:, :n_p].T.reshape(P.shape)
        om = np.sum(P[:, 0] * dP[:, 1] - P[:, 1] * dP[:, 0], axis=0) / np.maximum(np.sum(P * P, axis=(0, 1)), 1e-12)
        Y0 = P[:, 0] + dP[:, 0] + om * P[:, 1]
        Y1 = P[:, 1] + dP[:, 1] - om * P[:, 0]
        c, s = np.cos(om), np.sin(om)
        out = np.empty_like(X)
        out[:n_p] = np.stack([c * Y0 - s * Y1, s * Y0 + c * Y1], axis=1).reshape(n_p, -1)
        out[n_p:] = X[n_p:] + step[:, n_p:].T
        return out

    # -- evaluation ---------------------------------------------------------------------
    def _rot(self, X):
        """R(delta) D and its derivative, each (n, M, 2, K) (plain D and None without offsets)."""
        D = self.D[..., None]
        if not self.n_delta:
            return np.broadcast_to(D, D.shape[:3] + (X.shape[1],)), None
        dl = X[self.n_p:self.n_p + self.n_delta]                       # (M, K)
        c, s = np.cos(dl)[None], np.sin(dl)[None]                      # (1, M, K)
        D0, D1 = D[:, :, 0], D[:, :, 1]                                # (n, M, 1)
        RD = np.stack([c * D0 - s * D1, s * D0 + c * D1], axis=2)
        dRD = np.stack([-s * D0 - c * D1, c * D0 - s * D1], axis=2)
        return RD, dRD

    def _sep(self, X):
        d = (self.A @ X).reshape(self.R, 2, -1) + self.c.reshape(self.R, 2)[:, :, None]
        rho = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + self.dz2[:, None])
        return d, rho

    def residuals(self, X: np.ndarray) -> np.ndarray:
        """Normalised residuals (n_res, K) of the parameter vectors ``X`` (n_x, K)."""
        X = np.asarray(X, float)
        _, rho = self._sep(X)
        er = (rho - self.r[:, None]) / self.sig_r[:, None]
        RD, _ = self._rot(X)
        eo = ((self.B @ X) - RD.reshape(self.no, -1)) / self.s_odo[:, None]
        out = [er, eo]
        if self.n_delta:
            out.append(X[self.n_p:self.n_p + self.n_delta] / self.win.sigma_delta)
        if self.n_prior:
            out.append(self.L @ ((self.Cp @ X) - self.mu[:, None]))
        return np.concatenate(out, axis=0)

    def normal_equations(self, X: np.ndarray, E: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``H = J^T W J`` (K, n_x, n_x) and ``g = J^T W e`` (n_x, K) for every column."""
        if self.TH is None:
            self._build_terms(self._cm)
        K = X.shape[1]
        R, no = self.R, self.no
        d, rho = self._sep(X)
        gg = d / (np.maximum(rho, 1e-9) * self.sig_r[:, None])[:, None, :]   # (R, 2, K)
        wr, er = W[:R], E[:R]
        UH = [wr[:, None, :] * np.stack([gg[:, 0] ** 2, gg[:, 0] * gg[:, 1], gg[:, 1] ** 2], axis=1)]
        UG = [(wr * er)[:, None, :] * gg]
        wo, eo = W[R:R + no], E[R:R + no]
        if self.n_delta:
            _, dRD = self._rot(X)
            q = dRD.reshape(no, K)
            UH.append(wo[:, None, :] * np.stack([np.ones_like(q), q, q * q], axis=1))
            UG.append((wo * eo)[:, None, :] * np.stack([np.ones_like(q), q], axis=1))
            nd = self.n_delta
            UH.append(W[R + no:R + no + nd][:, None, :])
            UG.append((W[R + no:R + no + nd] * E[R + no:R + no + nd])[:, None, :])
        else:
            z = np.zeros_like(wo)
            UH.append(np.stack([wo, z, z], axis=1))
            UG.append(np.stack([wo * eo, z], axis=1))
        UH = np.concatenate([u.reshape(-1, K) for u in UH], axis=0)
        UG = np.concatenate([u.reshape(-1, K) for u in UG], axis=0)
        H = np.ascontiguousarray((self.TH @ UH).T).reshape(K, self.nx, self.nx)
        g = self.TG @ UG
        if self.n_prior:
            k = len(self.L)
            s0 = self.n_res - k
            wp, ep = W[s0:], E[s0:]
            for j in range(K):
                LCw = self._LC * wp[:, j:j + 1]
                H[j] += self._LC.T @ LCw
            g = g + self._LC.T @ (wp * ep)
        return H, g


def _rho(E, k, mask, n_plain=0):
    """Huber cost per column; the last ``n_plain`` rows (a prior's) plain least squares."""
    if k is None:
        return 0.5 * np.sum(np.where(mask, E * E, 0.0), axis=0)
    if n_plain:
        s0 = len(E) - n_plain
        return _rho(E[:s0], k, mask[:s0]) + 0.5 * np.sum(np.where(mask[s0:], E[s0:] ** 2, 0.0), axis=0)
    a = np.abs(E)
    return np.sum(np.where(mask, np.where(a <= k, 0.5 * E * E, k * a - 0.5 * k * k), 0.0), axis=0)


@dataclass(frozen=True)
class _LMBatch:
    X: np.ndarray          # (n_x, K)
    E: np.ndarray          # (n_res, K)
    nfev: np.ndarray       # (K,)
    converged: np.ndarray  # (K,)


def _solve_batch(A: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steps ``-A^-1 g`` for a stack; second output: which systems could be solved."""
    ok = np.ones(len(A), bool)
    try:
        step = -np.linalg.solve(A, g[..., None])[..., 0]
    except np.linalg.LinAlgError:
        step = np.zeros_like(g)
        for j in range(len(A)):
            try:
                step[j] = -np.linalg.solve(A[j], g[j])
            except np.linalg.LinAlgError:
                ok[j] = False
    ok &= np.all(np.isfinite(step), axis=1)
    return step, ok


def _marquardt_scale(H: np.ndarray) -> np.ndarray:
    """Marquardt's damping scale of a stack of normal matrices ``H`` (K, n, n): each diagonal, 1 where
    it is not positive (as :func:`shoal.solve._lsq.levenberg_marquardt`)."""
    d = np.diagonal(H, axis1=1, axis2=2).copy()
    d[d <= 0] = 1.0
    return d


def _damped_steps(H: np.ndarray, g: np.ndarray, lam: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Damped Gauss-Newton steps ``-(H_j + lam_j diag(d_j))^-1 g_j`` for a stack (``H`` (K, n, n), ``g``
    (K, n), ``lam`` (K,), ``d`` (K, n) from :func:`_marquardt_scale`); second output as :func:`_solve_batch`."""
    A = H + lam[:, None, None] * (d[:, :, None] * np.eye(H.shape[1]))
    return _solve_batch(A, g)


def _lm_stopped(step: np.ndarray, dcost: np.ndarray, cost: np.ndarray, xtol: float, ftol: float) -> np.ndarray:
    """After accepted steps (rows of ``step``): the step is below ``xtol`` or the cost fell by less than
    ``ftol`` relative (``cost``: the new cost) -- :func:`shoal.solve._lsq.levenberg_marquardt`'s rule."""
    return (np.max(np.abs(step), axis=1) <= xtol) | (dcost <= ftol * np.maximum(cost, 1e-12))


def lm_batch(bw: BatchWindow, X0: np.ndarray, mask: np.ndarray, *, huber_k: float | None,
             max_iter: int = 50, xtol: float = 1e-4, ftol: float = 1e-4, rotate: bool = False) -> _LMBatch:
    """:func:`shoal.solve._lsq.levenberg_marquardt` for every column of ``X0`` at once.

    ``mask`` (n_res, K) excludes residuals per column.  Each column keeps its
    own damping ``lambda`` and stops on its own (step below ``xtol``, relative
    cost decrease below ``ftol``, no descent in 12 damping increases, or
    ``max_iter``), exactly as the sequential solver does.  ``rotate``: apply
    each step's rotation of the whole configuration exactly
    (:meth:`BatchWindow.retract`) -- a different path to the same minima.
    """
    X = np.array(X0, float)
    K = X.shape[1]
    E = bw.residuals(X)
    npl = bw.n_prior            # prior rows: weight 1, as in fit_window
    cost = _rho(E, huber_k, mask, npl)
    lam = np.full(K, 1e-4)
    nfev = np.ones(K, np.int64)
    done = np.zeros(K, bool)
    conv = np.zeros(K, bool)
    for _ in range(max_iter):
        act = np.flatnonzero(~done)
        if not act.size:
            break
        W = huber_weights(E[:, act], huber_k) * mask[:, act]
        if npl:
            W[len(W) - npl:] = mask[len(W) - npl:, act]
        H, g = bw.normal_equations(X[:, act], E[:, act], W)
        d = _marquardt_scale(H)
        gT = g.T
        pend = np.arange(len(act))
        for _try in range(12):
            if not pend.size:
                break
            cols = act[pend]
            step, ok = _damped_steps(H[pend], gT[pend], lam[cols], d[pend])
            lam[cols[~ok]] *= 10.0                   # factorisation failed: damp harder
            pend_ok = pend[ok]
            if pend_ok.size:
                c_ok = act[pend_ok]
                Xn = bw.retract(X[:, c_ok], step[ok]) if rotate else X[:, c_ok] + step[ok].T
                En = bw.residuals(Xn)
                nfev[c_ok] += 1
                cn = _rho(En, huber_k, mask[:, c_ok], npl)
                good = np.isfinite(cn) & (cn <= cost[c_ok])
                if good.any():
                    gi = c_ok[good]
                    dcost = cost[gi] - cn[good]
                    X[:, gi] = Xn[:, good]
                    E[:, gi] = En[:, good]
                    cost[gi] = cn[good]
                    lam[gi] = np.maximum(lam[gi] / 5.0, 1e-12)
                    stop = _lm_stopped(step[ok][good], dcost, cost[gi], xtol, ftol)
                    conv[gi[stop]] = True
                    done[gi[stop]] = True
                lam[c_ok[~good]] *= 5.0
                keep_pend = np.ones(len(pend), bool)
                keep_pend[np.flatnonzero(ok)[good]] = False
                pend = pend[keep_pend]
            # columns whose factorisation failed stay pending
        if pend.size:   # no descent possible: at a (numerical) minimum
            conv[act[pend]] = True
            done[act[pend]] = True
    return _LMBatch(X, E, nfev, conv)


def fit_batch(win: Window, X0: np.ndarray, opts: FitOptions = FitOptions(), *, max_iter: int | None = None,
              max_rounds: int = 4, bw: BatchWindow | None = None, rotate: bool = False) -> list[Fit]:
    """:func:`shoal.solve._fit.fit_window` from every column of ``X0`` (n_x, K) at once.

    Returns one :class:`Fit` per column, as ``fit_window`` would from that
    start (``rotate=False``: the same iterates; ``rotate=True``: rotations of
    the configuration taken exactly, see :func:`lm_batch`).
    """
    bw = BatchWindow(win) if bw is None else bw
    X = np.array(X0, float).reshape(win.n_x, -1)
    K = X.shape[1]
    R = win.n_ranges
    keep = np.ones((R, K), bool)
    nfev = np.zeros(K, np.int64)
    conv = np.zeros(K, bool)
    E = np.zeros((win.n_res, K))
    tail = np.ones((win.n_res - R, 1), bool)
    active = np.arange(K)
    for _ in range(max_rounds):
        m = np.concatenate([keep[:, active], np.broadcast_to(tail, (len(tail), len(active)))], axis=0)
        res = lm_batch(bw, X[:, active], m, huber_k=opts.huber_k, max_iter=max_iter or opts.max_iter,
                       rotate=rotate)
        nfev[active] += res.nfev
        X[:, active] = res.X
        E[:, active] = res.E
        conv[active] = res.converged
        new = np.abs(res.E[:R]) <= opts.reject_sigma
        same = np.all(new == keep[:, active], axis=0)
        keep[:, active] = new
        active = active[~same]
        if not active.size:
            break
    mfull = np.concatenate([keep, np.broadcast_to(tail, (len(tail), K))], axis=0)
    c2 = np.sum(np.where(mfull, E * E, 0.0), axis=0)
    dof = degrees_of_freedom(win, mfull.sum(axis=0))
    lim = _chi2.ppf(1 - opts.chi2_alpha, np.maximum(dof, 1))
    return [verdict(win, X[:, j].copy(), float(c2[j]), int(dof[j]), float(lim[j]), keep[:, j].copy(), int(nfev[j]),
                    bool(conv[j]), opts, e=E[:, j]) for j in range(K)]


class RigidWindow:
    """The window's range residuals with every robot on its dead-reckoned track.

    Unknowns: each robot's position relative to the origin at the first node,
    ``X`` (n, 2) (the origin's fixed at 0); robot ``i`` at time ``t`` is at
    ``X_i + DR_i(t) - DR_i(T_0)`` (exactly the start
    :meth:`Window.initial_from_shape` builds, heading offsets 0).  The range
    separations are linear in ``X``: ``d = A X + c``.  With ``2 (n - 1)``
    unknowns this is cheap enough to run from a dense grid of starts; its
    minima are the starts of the full window fit (:func:`search_candidates`).
    """

    def __init__(self, win: Window, bw: BatchWindow | None = None):
        bw = BatchWindow(win) if bw is None else bw
        n = win.n
        self.win, self.n = win, n
        free = np.ones(n, bool)
        free[win.origin] = False
        self.free = free
        # x = pack(X[:, None] + drn - drn[:, :1]) is affine in X: columns of each free X entry
        base = win.pack(win.initial_from_shape(np.zeros((n, 2))))
        cols = []
        for i in np.flatnonzero(free):
            for ax in (0, 1):
                X = np.zeros((n, 2))
                X[i, ax] = 1.0
                cols.append(win.pack(win.initial_from_shape(X)) - base)
        G = np.stack(cols, axis=1)                                     # (n_x, 2(n-1))
        self.Ad = np.asarray(bw.A @ G).reshape(win.n_ranges, 2, -1)    # (R, 2, q)
        self.Ad2 = self.Ad.reshape(2 * win.n_ranges, -1)
        self.cd = (bw.A @ base + bw.c).reshape(win.n_ranges, 2)        # (R, 2)
        self.dz2, self.r, self.sig_r = bw.dz2, bw.r, bw.sig_r
        self.q = G.shape[1]

    def to_x(self, X: np.ndarray) -> np.ndarray:
        """Full parameter vector (n_x,) of the window from a first-node shape ``X`` (n, 2)."""
        return self.win.pack(self.win.initial_from_shape(X))

    def residuals(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Normalised range residuals (K, R), separations (K, R, 2), ranges (K, R) for ``Z`` (K, q)."""
        d = (Z @ self.Ad2.T).reshape(len(Z), -1, 2) + self.cd[None]
        rho = np.sqrt(np.sum(d * d, axis=2) + self.dz2[None])
        return (rho - self.r[None]) / self.sig_r[None], d, rho

    @staticmethod
    def _retract(Z: np.ndarray, step: np.ndarray) -> np.ndarray:
        """``Z + step`` with the step's rotation about the origin applied exactly.

        The rotational part of a Gauss-Newton step, ``omega = sum X x dX / sum |X|^2``,
        is a *linearised* rotation that stretches the shape; applied as a true
        rotation, a start far from its basin swings there in a few steps
        instead of creeping along the curved valley.  The minima are unchanged.
        """
        X = Z.reshape(len(Z), -1, 2)
        dX = step.reshape(X.shape)
        om = np.sum(X[..., 0] * dX[..., 1] - X[..., 1] * dX[..., 0], axis=1) / \
            np.maximum(np.sum(X * X, axis=(1, 2)), 1e-12)
        perp = np.stack([-X[..., 1], X[..., 0]], axis=2)
        Y = X + dX - om[:, None, None] * perp
        c, s = np.cos(om)[:, None], np.sin(om)[:, None]
        out = np.stack([c * Y[..., 0] - s * Y[..., 1], s * Y[..., 0] + c * Y[..., 1]], axis=2)
        return out.reshape(Z.shape)

    def fit(self, Z0: np.ndarray, huber_k: float | None = 2.5, max_iter: int = 50,
            xtol: float = 1e-3, ftol: float = 1e-4, rotate: bool = True,
            compiled: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Robust (Huber) Levenberg-Marquardt from every row of ``Z0`` (K, q).

        ``rotate``: apply each step's rotation exactly (:meth:`_retract`).
        ``compiled``: use the numba kernel (default: when numba is installed);
        both follow the same iterations.
        Returns the converged ``Z`` (K, q) and each one's robust cost.
        """
        if compiled is None:
            compiled = HAVE_NUMBA
        if compiled and HAVE_NUMBA:
            Z = np.ascontiguousarray(Z0, dtype=np.float64)
            k = -1.0 if huber_k is None else float(huber_k)
            return _rigid_lm_numba(np.ascontiguousarray(self.Ad), np.ascontiguousarray(self.cd), self.dz2,
                                   self.r, self.sig_r, Z, k, int(max_iter), float(xtol), float(ftol), bool(rotate))
        return self._fit_numpy(Z0, huber_k, max_iter, xtol, ftol, rotate)

    def _fit_numpy(self, Z0, huber_k, max_iter, xtol, ftol, rotate):
        Z = np.array(Z0, float)
        K = len(Z)
        e, d, rho = self.residuals(Z)
        mask = np.ones_like(e, bool).T
        cost = _rho(e.T, huber_k, mask)
        lam = np.full(K, 1e-4)
        act = np.ones(K, bool)
        for _ in range(max_iter):
            ia = np.flatnonzero(act)
            if not ia.size:
                break
            ea, da, ra = e[ia], d[ia], rho[ia]
            w = huber_weights(ea, huber_k)
            gg = da / (np.maximum(ra, 1e-9) * self.sig_r[None])[:, :, None]      # (k, R, 2)
            J = gg[:, :, 0, None] * self.Ad[None, :, 0, :] + gg[:, :, 1, None] * self.Ad[None, :, 1, :]
            Jw = J * w[:, :, None]                                                # (k, R, q)
            JwT = Jw.transpose(0, 2, 1)
            H = JwT @ J
            g = (JwT @ ea[:, :, None])[:, :, 0]
            dg = _marquardt_scale(H)
            pend = np.arange(len(ia))
            for _try in range(8):
                if not pend.size:
                    break
                cols = ia[pend]
                step, ok = _damped_steps(H[pend], g[pend], lam[cols], dg[pend])
                Zn = self._retract(Z[cols], step) if rotate else Z[cols] + step
                en, dn, rn = self.residuals(Zn)
                cn = _rho(en.T, huber_k, np.ones_like(en, bool).T)
                good = ok & np.isfinite(cn) & (cn <= cost[cols])
                gi = cols[good]
                dcost = cost[gi] - cn[good]
                Z[gi], e[gi], d[gi], rho[gi], cost[gi] = Zn[good], en[good], dn[good], rn[good], cn[good]
                lam[gi] = np.maximum(lam[gi] / 5.0, 1e-12)
                stop = _lm_stopped(step[good], dcost, cost[gi], xtol, ftol)
                act[gi[stop]] = False
                lam[cols[~good]] *= 5.0
                pend = pend[~good]
            act[ia[pend]] = False                   # no descent: at a minimum
        return Z, cost

    def shapes(self, Z: np.ndarray) -> np.ndarray:
        """First-node shapes (K, n, 2) from rows of ``Z``."""
        X = np.zeros((len(Z), self.n, 2))
        X[:, self.free] = Z.reshape(len(Z), -1, 2)
        return X

    def pack(self, X: np.ndarray) -> np.ndarray:
        """Rows of ``Z`` (K, q) from shapes (K, n, 2) (translated so the origin is at 0)."""
        X = np.asarray(X, float)
        X = X - X[:, self.win.origin:self.win.origin + 1]
        return X[:, self.free].reshape(len(X), -1)


def multilaterate_batch(anchors: np.ndarray, r: np.ndarray, dz: np.ndarray, valid: np.ndarray, *,
                        sigma_m: float = 0.1, f_scale: float = 2.5, max_iter: int = 30,
                        xtol: float = 1e-5) -> np.ndarray:
    """Place many points at once from slant ranges to known anchors (Huber loss).

    The batched counterpart of :func:`shoal.geometry.multilaterate` with
    ``loss="huber"``: the same linearised start
    (:func:`~shoal.geometry.trilaterate_linear` on the horizontal ranges), then
    damped Gauss-Newton with Huber IRLS weights (threshold ``f_scale`` sigmas).

    Parameters
    ----------
    anchors : ndarray, shape (J, m, 2)
        Anchor (north, east) per range, metres; rows padded where ``valid`` is False.
    r, dz : ndarray, shape (J, m)
        Slant ranges and depth differences (point minus anchor), metres.
    valid : ndarray of bool, shape (J, m)
    sigma_m : float
        Range noise std, metres.
    xtol : float
        A point stops when its step is below this (m).

    Returns
    -------
    ndarray, shape (J, 2)
        Positions; NaN where a point cannot be placed (fewer than 3 ranges or a
        singular geometry).
    """
    a = np.where(valid[..., None], anchors, 0.0)
    v = valid.astype(float)
    J = len(a)
    hr = np.sqrt(np.maximum(r * r - dz * dz, 0.0)) * v
    # linear start: range k minus the first valid range of each point
    first = np.argmax(valid, axis=1)
    a0 = a[np.arange(J), first]
    r0 = hr[np.arange(J), first]
    Mx = 2.0 * (a - a0[:, None])
    b = np.sum(a * a, axis=2) - np.sum(a0 * a0, axis=1)[:, None] - hr * hr + (r0 * r0)[:, None]
    wl = v.copy()
    wl[np.arange(J), first] = 0.0
    N = np.einsum("jk,jka,jkb->jab", wl, Mx, Mx)
    y = np.einsum("jk,jka,jk->ja", wl, Mx, b)
    det = N[:, 0, 0] * N[:, 1, 1] - N[:, 0, 1] ** 2
    scale = np.maximum(np.einsum("jaa->j", N) ** 2, 1e-300)
    ok = (valid.sum(axis=1) >= 3) & (det > 1e-12 * scale)
    x = np.zeros((J, 2))
    dd = np.where(ok, det, 1.0)
    x[:, 0] = (N[:, 1, 1] * y[:, 0] - N[:, 0, 1] * y[:, 1]) / dd
    x[:, 1] = (N[:, 0, 0] * y[:, 1] - N[:, 0, 1] * y[:, 0]) / dd
    dz2 = np.where(valid, dz * dz, 0.0)
    rr = np.where(valid, r, 0.0)

    def res(x):
        d = x[:, None, :] - a
        rho = np.sqrt(np.sum(d * d, axis=2) + dz2)
        return d, rho, (rho - rr) / sigma_m * v

    def cost(e):
        ae = np.abs(e)
        return np.sum(np.where(ae <= f_scale, 0.5 * e * e, f_scale * ae - 0.5 * f_scale ** 2), axis=1)

    d, rho, e = res(x)
    c = cost(e)
    lam = np.full(J, 1e-3)
    act = ok.copy()
    for _ in range(max_iter):
        if not act.any():
            break
        w = np.where(np.abs(e) <= f_scale, 1.0, f_scale / np.maximum(np.abs(e), 1e-300)) * v
        s_ = 1.0 / (np.maximum(rho, 1e-12) * sigma_m)
        g0, g1 = d[..., 0] * s_, d[..., 1] * s_
        h00, h01, h11 = np.sum(w * g0 * g0, axis=1), np.sum(w * g0 * g1, axis=1), np.sum(w * g1 * g1, axis=1)
        r0, r1 = np.sum(w * g0 * e, axis=1), np.sum(w * g1 * e, axis=1)
        h00, h11 = h00 + lam * np.maximum(h00, 1e-12), h11 + lam * np.maximum(h11, 1e-12)
        dt = h00 * h11 - h01 ** 2
        dt = np.where(np.abs(dt) > 0, dt, 1.0)
        step = -np.stack([h11 * r0 - h01 * r1, h00 * r1 - h01 * r0], axis=1) / dt[:, None]
        step[~act] = 0.0
        xn = x + step
        dn, rn, en = res(xn)
        cn = cost(en)
        better = act & np.isfinite(cn) & (cn <= c)
        x[better], d[better], rho[better], e[better] = xn[better], dn[better], rn[better], en[better]
        small = np.max(np.abs(step), axis=1) <= xtol
        dc = c - cn
        c[better] = cn[better]
        lam = np.where(better, np.maximum(lam / 5, 1e-12), lam * 5)
        act &= ~(better & (small | (dc <= 1e-8 * np.maximum(c, 1e-12)))) & (lam < 1e8)
    x[~ok] = np.nan
    return x


if HAVE_NUMBA:  # pragma: no cover - exercised when numba is installed
    import numba

    @numba.njit(cache=True, nogil=True)
    def _huber_w1(e, k):
        """Huber IRLS weight of one normalised residual at threshold ``k`` (``k < 0``: no Huber, 1)."""
        a = abs(e)
        return 1.0 if (k < 0 or a <= k) else k / max(a, 1e-300)

    @numba.njit(cache=True, nogil=True)
    def _huber_rho1(e, k):
        """Huber cost of one normalised residual at threshold ``k`` (``k < 0``: ``e^2 / 2``)."""
        a = abs(e)
        return 0.5 * e * e if (k < 0 or a <= k) else k * a - 0.5 * k * k

    @numba.njit(cache=True, nogil=True)
    def _rigid_cost(Ad, cd, dz2, r, sig, z, k, e, d, rho):
        R = len(r)
        q = len(z)
        c = 0.0
        for i in range(R):
            d0 = cd[i, 0]
            d1 = cd[i, 1]
            for p in range(q):
                d0 += Ad[i, 0, p] * z[p]
                d1 += Ad[i, 1, p] * z[p]
            d[i, 0] = d0
            d[i, 1] = d1
            rh = np.sqrt(d0 * d0 + d1 * d1 + dz2[i])
            rho[i] = rh
            ei = (rh - r[i]) / sig[i]
            e[i] = ei
            c += _huber_rho1(ei, k)
        return c

    @numba.njit(cache=True, nogil=True)
    def _cho_substitute(L, b, out):
        """``out = (L L^T)^-1 b`` by forward then back substitution (``L`` lower triangular)."""
        n = len(b)
        y = np.zeros(n)
        for i in range(n):
            s = b[i]
            for m in range(i):
                s -= L[i, m] * y[m]
            y[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for m in range(i + 1, n):
                s -= L[m, i] * out[m]
            out[i] = s / L[i, i]

    @numba.njit(cache=True, nogil=True)
    def _chol_solve(A, b, out):
        n = len(b)
        L = np.zeros((n, n))
        for i in range(n):
            for j in range(i + 1):
                s = A[i, j]
                for m in range(j):
                    s -= L[i, m] * L[j, m]
                if i == j:
                    if s <= 0.0:
                        return False
                    L[i, i] = np.sqrt(s)
                else:
                    L[i, j] = s / L[j, j]
        _cho_substitute(L, b, out)
        return True

    @numba.njit(cache=True, nogil=True)
    def _retract_into(x, step, n_p, rotate, out):
        """``out = x + step``, the rotation of the first ``n_p`` entries ((north, east) pairs, about 0)
        applied exactly when ``rotate`` (:meth:`RigidWindow._retract`, :meth:`BatchWindow.retract`)."""
        if not rotate:
            for q in range(len(x)):
                out[q] = x[q] + step[q]
            return
        num = 0.0
        den = 0.0
        for p in range(n_p // 2):
            p0, p1 = x[2 * p], x[2 * p + 1]
            num += p0 * step[2 * p + 1] - p1 * step[2 * p]
            den += p0 * p0 + p1 * p1
        om = num / max(den, 1e-12)
        cs, sn = np.cos(om), np.sin(om)
        for p in range(n_p // 2):
            p0, p1 = x[2 * p], x[2 * p + 1]
            y0 = p0 + step[2 * p] + om * p1
            y1 = p1 + step[2 * p + 1] - om * p0
            out[2 * p] = cs * y0 - sn * y1
            out[2 * p + 1] = sn * y0 + cs * y1
        for q in range(n_p, len(x)):
            out[q] = x[q] + step[q]

    @numba.njit(cache=True, nogil=True)
    def _damped_into(H, lam, A):
        """``A = H + lam diag(H)``, a diagonal entry that is not positive counting as 1 (Marquardt)."""
        n = len(H)
        for u in range(n):
            for v in range(n):
                A[u, v] = H[u, v]
            du = H[u, u]
            A[u, u] += lam * (du if du > 0 else 1.0)

    @numba.njit(cache=True, nogil=True)
    def _rigid_lm_numba(Ad, cd, dz2, r, sig, Z0, k, max_iter, xtol, ftol, rotate):
        K, q = Z0.shape
        R = len(r)
        Z = Z0.copy()
        costs = np.zeros(K)
        e = np.zeros(R)
        d = np.zeros((R, 2))
        rho = np.zeros(R)
        en = np.zeros(R)
        dn = np.zeros((R, 2))
        rn = np.zeros(R)
        H = np.zeros((q, q))
        g = np.zeros(q)
        A = np.zeros((q, q))
        step = np.zeros(q)
        zn = np.zeros(q)
        J = np.zeros(q)
        for j in range(K):
            z = Z[j]
            cost = _rigid_cost(Ad, cd, dz2, r, sig, z, k, e, d, rho)
            lam = 1e-4
            for _it in range(max_iter):
                H[:, :] = 0.0
                g[:] = 0.0
                for i in range(R):
                    w = _huber_w1(e[i], k)
                    s_ = 1.0 / (max(rho[i], 1e-9) * sig[i])
                    g0 = d[i, 0] * s_
                    g1 = d[i, 1] * s_
                    for p in range(q):
                        J[p] = g0 * Ad[i, 0, p] + g1 * Ad[i, 1, p]
                    for p in range(q):
                        wp = w * J[p]
                        g[p] += wp * e[i]
                        for m in range(q):
                            H[p, m] += wp * J[m]
                improved = False
                cn = cost
                for _try in range(8):
                    _damped_into(H, lam, A)
                    for p in range(q):
                        g[p] = -g[p]
                    ok = _chol_solve(A, g, step)
                    for p in range(q):
                        g[p] = -g[p]
                    if not ok:
                        lam *= 10.0
                        continue
                    _retract_into(z, step, q, rotate, zn)
                    cn = _rigid_cost(Ad, cd, dz2, r, sig, zn, k, en, dn, rn)
                    if np.isfinite(cn) and cn <= cost:
                        improved = True
                        break
                    lam *= 5.0
                if not improved:
                    break
                dcost = cost - cn
                for p in range(q):
                    z[p] = zn[p]
                e[:] = en
                d[:, :] = dn
                rho[:] = rn
                cost = cn
                lam = max(lam / 5.0, 1e-12)
                smax = 0.0
                for p in range(q):
                    smax = max(smax, abs(step[p]))
                if smax <= xtol or dcost <= ftol * max(cost, 1e-12):
                    break
            costs[j] = cost
        return Z, costs


# ---------------------------------------------------------------------------------------
# one window problem, compiled end to end (the constellation fits of the candidate search)


def fit_compiled(win: Window, X0: np.ndarray, opts: FitOptions = FitOptions(), *, max_iter: int | None = None,
                 max_rounds: int = 4, rotate: bool = False, keep: np.ndarray | None = None) -> list[Fit]:
    """:func:`fit_batch` for every column of ``X0`` (n_x, K), each start run by one numba kernel.

    The same arithmetic, column by column: residuals, Huber IRLS weights,
    Marquardt damping schedule (``lambda`` from 1e-4, x10 on a failed
    factorisation, x5 on a rejected step, /5 on an accepted one, 12 tries per
    iteration), stopping rules (step below 1e-4, relative cost decrease below
    1e-4, no descent), ``rotate`` retraction, outlier-rejection rounds and the
    chi-square test.  The normal matrix is factorised by Cholesky instead of
    LU (it is positive definite once damped).  For the candidate search's
    constellation windows (a few robots, tens of unknowns) the batched numpy
    solver spends nearly all its time in call overhead; here a whole fit
    costs about what one batched iteration did; for whole-swarm windows it
    is :func:`~shoal.solve._fit.fit_window`'s compiled path (``rotate=False``:
    the same iterates).  ``keep``: start verdicts on the ranges, as in
    ``fit_window``.  Dense windows only (no sparse factorisation here).
    """
    if not HAVE_NUMBA:
        if keep is not None:
            raise ValueError("fit_compiled: keep= needs numba")
        return fit_batch(win, X0, opts, max_iter=max_iter, max_rounds=max_rounds, rotate=rotate)
    X = np.array(X0, float).reshape(win.n_x, -1)
    K = X.shape[1]
    R = win.n_ranges
    f = np.ascontiguousarray
    D = f(np.diff(win.drn, axis=1))
    rargs = win._range_args()
    cm = f(win.colmap())
    sd = float(win.sigma_delta) if win.n_delta else 0.0
    if win.n_prior:
        Lp, mu, cm0 = f(win.prior_L, float), f(np.asarray(win.prior_mu, float).ravel()), f(cm[:, 0, :].ravel())
    else:
        Lp, mu, cm0 = np.zeros((0, 2 * win.n)), np.zeros(2 * win.n), f(cm[:, 0, :].ravel())
    keep = np.ones((K, R), np.bool_) if keep is None else np.array(np.broadcast_to(keep, (K, R)), np.bool_)
    E = np.zeros((K, win.n_res))
    nfev = np.zeros(K, np.int64)
    conv = np.zeros(K, np.bool_)
    Xt = f(X.T)
    _window_fit_numba(Xt, keep, E, nfev, conv, cm, *rargs, D, f(win.sig_odo, float), sd, int(win.n_delta),
                      int(win.n_p), Lp, mu, cm0, -1.0 if opts.huber_k is None else float(opts.huber_k),
                      float(opts.reject_sigma), int(max_iter or opts.max_iter), int(max_rounds), bool(rotate))
    out = []
    n_other = win.n_res - R
    for j in range(K):
        c = float(np.sum(E[j, :R][keep[j]] ** 2) + np.sum(E[j, R:] ** 2))
        dj = int(degrees_of_freedom(win, int(keep[j].sum()) + n_other))
        lj = chi2_limit(float(opts.chi2_alpha), max(dj, 1))
        out.append(verdict(win, Xt[j].copy(), c, dj, lj, keep[j].copy(), int(nfev[j]), bool(conv[j]), opts, e=E[j]))
    return out


if HAVE_NUMBA:  # pragma: no cover - exercised when numba is installed
    from shoal.solve._window import _add_row, _range_residuals, _range_row

    @numba.njit(cache=True, nogil=True)
    def _wf_nodes(x, cm):
        """Node positions ``P`` (n, M+1, 2) from ``x`` (:meth:`Window.unpack`; ``cm``: :meth:`Window.colmap`)."""
        n, N = cm.shape[0], cm.shape[1]
        P = np.zeros((n, N, 2))
        for i in range(n):
            for m in range(N):
                for c in range(2):
                    q = cm[i, m, c]
                    if q >= 0:
                        P[i, m, c] = x[q]
        return P

    @numba.njit(cache=True, nogil=True)
    def _wf_residuals(x, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, D, so, sd, nd, n_p, Lp, mu, cm0, e):
        n, N = cm.shape[0], cm.shape[1]
        P = _wf_nodes(x, cm)
        _range_residuals(P, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, e)   # the first len(r) rows of e
        o = len(r)
        M = N - 1
        for i in range(n):
            for m in range(M):
                cs, sn = 1.0, 0.0
                if nd > 0:
                    cs, sn = np.cos(x[n_p + m]), np.sin(x[n_p + m])
                rd0 = cs * D[i, m, 0] - sn * D[i, m, 1]
                rd1 = sn * D[i, m, 0] + cs * D[i, m, 1]
                e[o] = (P[i, m + 1, 0] - P[i, m, 0] - rd0) / so[i, m]
                e[o + 1] = (P[i, m + 1, 1] - P[i, m, 1] - rd1) / so[i, m]
                o += 2
        for m in range(nd):
            e[o + m] = x[n_p + m] / sd
        o += nd
        npr = Lp.shape[0]
        if npr:
            p0 = np.empty(len(mu))
            for c in range(len(mu)):
                p0[c] = (x[cm0[c]] if cm0[c] >= 0 else 0.0) - mu[c]
            for q in range(npr):
                v = 0.0
                for c in range(len(mu)):
                    v += Lp[q, c] * p0[c]
                e[o + q] = v

    @numba.njit(cache=True, nogil=True)
    def _wf_cost(e, R, keep, k, npr):
        c = 0.0
        p0 = len(e) - npr   # the prior's rows (the last npr): plain least squares
        for q in range(len(e)):
            if q < R and not keep[q]:
                continue
            c += 0.5 * e[q] * e[q] if q >= p0 else _huber_rho1(e[q], k)
        return c

    @numba.njit(cache=True, nogil=True)
    def _wf_normal(x, e, keep, k, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, D, so, sd, nd, n_p, Lp, mu, cm0,
                   H, g):
        n, N = cm.shape[0], cm.shape[1]
        H[:, :] = 0.0
        g[:] = 0.0
        P = _wf_nodes(x, cm)
        cols = np.empty(8, np.int64)
        vals = np.empty(8)
        R = len(r)
        for q in range(R):
            if not keep[q]:
                continue
            wq = _huber_w1(e[q], k)
            _range_row(P, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, sig, q, cols, vals)
            _add_row(H, g, cols, vals, 8, wq, e[q])
        o = R
        M = N - 1
        for i in range(n):
            for m in range(M):
                cs, sn = 1.0, 0.0
                if nd > 0:
                    cs, sn = np.cos(x[n_p + m]), np.sin(x[n_p + m])
                for c in range(2):
                    eq = e[o]
                    wq = _huber_w1(eq, k)
                    o += 1
                    cols[0], cols[1] = cm[i, m + 1, c], cm[i, m, c]
                    vals[0], vals[1] = 1.0 / so[i, m], -1.0 / so[i, m]
                    nv = 2
                    if nd > 0:
                        drd = (-sn * D[i, m, 0] - cs * D[i, m, 1]) if c == 0 else (cs * D[i, m, 0] - sn * D[i, m, 1])
                        cols[2] = n_p + m
                        vals[2] = -drd / so[i, m]
                        nv = 3
                    _add_row(H, g, cols, vals, nv, wq, eq)
        for m in range(nd):
            eq = e[o + m]
            wq = _huber_w1(eq, k)
            cu = n_p + m
            H[cu, cu] += wq / (sd * sd)
            g[cu] += wq * eq / sd
        o += nd
        for q in range(Lp.shape[0]):   # prior rows: weight 1 (past information, not an outlier candidate)
            _add_row(H, g, cm0, Lp[q], len(mu), 1.0, e[o + q])

    @numba.njit(cache=True, nogil=True)
    def _chol_solve_lapack(A, b, out):
        """``A out = b`` by LAPACK Cholesky; False when ``A`` is not positive definite."""
        try:
            L = np.linalg.cholesky(A)
        except Exception:  # noqa: BLE001 - numba raises LinAlgError for a non-PD matrix
            return False
        _cho_substitute(L, b, out)
        return True

    @numba.njit(cache=True, nogil=True)
    def _window_fit_numba(Xt, keep, E, nfev, conv, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, D, so, sd,
                          nd, n_p, Lp, mu, cm0, k, reject, max_iter, max_rounds, rotate):
        K, nx = Xt.shape
        R = len(r)
        nres = E.shape[1]
        H = np.zeros((nx, nx))
        A = np.zeros((nx, nx))
        g = np.zeros(nx)
        step = np.zeros(nx)
        xn = np.zeros(nx)
        en = np.zeros(nres)
        e = np.zeros(nres)
        for col in range(K):
            x = Xt[col].copy()
            kp = keep[col]
            for _round in range(max_rounds):
                # one levenberg_marquardt run from x with the range mask kp
                _wf_residuals(x, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, D, so, sd, nd, n_p, Lp, mu, cm0, e)
                cost = _wf_cost(e, R, kp, k, Lp.shape[0])
                lam = 1e-4
                nfev[col] += 1
                cv = False
                for _it in range(max_iter):
                    _wf_normal(x, e, kp, k, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, D, so, sd, nd, n_p,
                               Lp, mu, cm0, H, g)
                    improved = False
                    stop = False
                    for _try in range(12):
                        _damped_into(H, lam, A)
                        ok = _chol_solve_lapack(A, -g, step)
                        if ok:
                            for u in range(nx):
                                if not np.isfinite(step[u]):
                                    ok = False
                                    break
                        if not ok:
                            lam *= 10.0
                            continue
                        _retract_into(x, step, n_p, rotate, xn)
                        _wf_residuals(xn, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, D, so, sd, nd, n_p,
                                      Lp, mu, cm0, en)
                        nfev[col] += 1
                        cn = _wf_cost(en, R, kp, k, Lp.shape[0])
                        if np.isfinite(cn) and cn <= cost:
                            dcost = cost - cn
                            x[:] = xn
                            e[:] = en
                            cost = cn
                            lam = max(lam / 5.0, 1e-12)
                            smax = 0.0
                            for u in range(nx):
                                smax = max(smax, abs(step[u]))
                            if smax <= 1e-4 or dcost <= 1e-4 * max(cost, 1e-12):
                                stop = True
                            improved = True
                            break
                        lam *= 5.0
                    if not improved:
                        cv = True
                        break
                    if stop:
                        cv = True
                        break
                conv[col] = cv
                same = True
                for q in range(R):
                    nk = abs(e[q]) <= reject
                    if nk != kp[q]:
                        same = False
                    kp[q] = nk
                if same:
                    break
            Xt[col] = x
            E[col] = e
