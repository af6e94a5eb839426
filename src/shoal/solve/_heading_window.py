"""Method 2's window problem (:class:`HeadingWindow`) and the priors that carry it on.

Unknowns, per window: each robot's horizontal position at the first node
``X_i`` (the origin's is fixed at 0; depths are measured) and per robot and
interval two motion unknowns ``U[i, m]`` (``model="along"``: speed along the
compass heading and a cross-track speed; ``model="sign"``: free velocity
components), see :mod:`shoal.solve._heading`.  The class gives residuals,
normal equations and the Jacobian; :func:`marginal_prior`, :func:`prior_for`
and :func:`carry` keep the information of the cycle that leaves a fixed-lag
window as a Gaussian prior on the next one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from shoal.solve._fit import Fit
from shoal.solve._kernels import accumulate_normal
from shoal.solve._window import _prior_root_eigh

__all__ = ["HeadingWindow"]


@dataclass(frozen=True)
class HeadingWindow:
    """Arrays of one Method-2 window (local robot indices ``0..n-1``).

    Full parameter vector ``theta``: ``X`` (n, 2) then ``U`` (n, M, 2); the
    free entries (``free``) form ``x``.  Residual rows: ranges, then priors
    (cross-track, speed change), then hinge rows (inequality constraints,
    zero when satisfied).  ``Bf[i, m, c]`` is the displacement of unit ``U[i,
    m, c]`` over interval ``m``; ``Ba[r, c]`` / ``Bb[r, c]`` the same from the
    interval start to range ``r``'s time at its receiver / transmitter.
    """

    robots: np.ndarray
    origin: int
    nodes_t: np.ndarray
    cycles: tuple
    model: str
    gid: np.ndarray
    a: np.ndarray
    b: np.ndarray
    ma: np.ndarray
    mb: np.ndarray
    Ba: np.ndarray          # (R, 2, 2)
    Bb: np.ndarray          # (R, 2, 2)
    r: np.ndarray
    dz: np.ndarray
    sig_r: np.ndarray
    rcycle: np.ndarray
    Bf: np.ndarray          # (n, M, 2, 2)
    heading_rad: np.ndarray  # (n, M) interval-mean heading
    free: np.ndarray        # (n_theta,) bool
    prior_col: np.ndarray   # (Np,) full column of a Gaussian prior row on U (cross-track)
    prior_sig: np.ndarray
    sc_cols: np.ndarray     # (Ns, 2) full columns (a, b): prior on theta[b] - theta[a] (speed change)
    sc_sig: float
    hin_col: np.ndarray     # (Nh,) full columns of hinge rows
    hin_bound: np.ndarray
    hin_sign: np.ndarray    # +1: theta <= bound (upper), -1: theta >= bound (lower)
    hin_sig: float
    v_max: float
    xt_cols: np.ndarray = None      # (n M, M) cross-track prior rows, correlated within a robot: columns
    xt_vals: np.ndarray = None      # (n M, M) and values (rows of C_i^-1/2)
    xt_var0: np.ndarray = None      # (n,) prior variance of each robot's first cross-track speed (m^2/s^2)
    pr_cols: np.ndarray = None      # (Kp,) full columns of the fixed-lag prior (first-node X, first speed)
    pr_L: np.ndarray = None         # (Kr, Kp) square root of its information
    pr_mu: np.ndarray = None        # (Kp,) its mean

    # -- sizes -----------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.robots)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_t)

    @property
    def M(self) -> int:
        return len(self.nodes_t) - 1

    @property
    def n_ranges(self) -> int:
        return len(self.r)

    @property
    def n_theta(self) -> int:
        return 2 * self.n + 2 * self.n * self.M

    @property
    def n_x(self) -> int:
        return int(self.free.sum())

    @property
    def n_obs(self) -> int:
        """Rows that are observations (ranges, priors); hinge rows are inequalities."""
        return self.n_ranges + len(self.prior_col) + self.n_xt + len(self.sc_cols) + self.n_pr

    @property
    def n_xt(self) -> int:
        """Rows of the correlated cross-track prior (0 when none)."""
        return 0 if self.xt_cols is None else len(self.xt_cols)

    @property
    def n_pr(self) -> int:
        """Rows of the fixed-lag prior (0 when none)."""
        return 0 if self.pr_L is None else len(self.pr_L)

    def with_prior(self, cols: np.ndarray, L: np.ndarray, mu: np.ndarray) -> "HeadingWindow":
        """This window with the prior ``|L (theta[cols] - mu)|^2`` (see :func:`carry_prior`)."""
        return replace(self, pr_cols=np.asarray(cols, np.int64), pr_L=np.asarray(L, float),
                       pr_mu=np.asarray(mu, float))

    @property
    def n_inequality(self) -> int:
        """Hinge rows: inequality constraints, zero when satisfied (not degrees of freedom)."""
        return len(self.hin_col)

    @property
    def n_res(self) -> int:
        return self.n_obs + self.n_inequality

    # -- parameters --------------------------------------------------------------------
    def colmap(self) -> np.ndarray:
        cm = np.full(self.n_theta, -1, np.int64)
        cm[self.free] = np.arange(self.n_x)
        return cm

    def theta(self, x: np.ndarray) -> np.ndarray:
        th = np.zeros(self.n_theta)
        th[self.free] = x
        return th

    def split(self, th: np.ndarray):
        n, M = self.n, self.M
        return th[:2 * n].reshape(n, 2), th[2 * n:].reshape(n, M, 2)

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float) - np.asarray(X, float)[self.origin]
        return np.concatenate([X.ravel(), np.asarray(U, float).ravel()])[self.free]

    def unpack(self, x: np.ndarray):
        """Node positions (n, n_nodes, 2) and motion unknowns U (n, M, 2) from ``x``."""
        X, U = self.split(self.theta(x))
        return self.node_positions(X, U), U

    def node_positions(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        step = np.einsum("imc,imcd->imd", U, self.Bf)                    # (n, M, 2)
        P = np.empty((self.n, self.n_nodes, 2))
        P[:, 0] = X
        P[:, 1:] = X[:, None, :] + np.cumsum(step, axis=1)
        return P

    def _ends(self, X, U):
        P = self.node_positions(X, U)
        pa = P[self.a, self.ma] + np.einsum("rc,rcd->rd", U[self.a, self.ma], self.Ba)
        pb = P[self.b, self.mb] + np.einsum("rc,rcd->rd", U[self.b, self.mb], self.Bb)
        return pa, pb

    def residuals(self, x: np.ndarray) -> np.ndarray:
        th = self.theta(x)
        X, U = self.split(th)
        pa, pb = self._ends(X, U)
        d = pa - pb
        rho = np.sqrt(np.sum(d * d, axis=1) + self.dz * self.dz)
        out = [(rho - self.r) / self.sig_r, th[self.prior_col] / self.prior_sig]
        if self.n_xt:
            out.append(np.sum(th[self.xt_cols] * self.xt_vals, axis=1))
        if len(self.sc_cols):
            out.append((th[self.sc_cols[:, 1]] - th[self.sc_cols[:, 0]]) / self.sc_sig)
        if self.n_pr:
            out.append(self.pr_L @ (th[self.pr_cols] - self.pr_mu))
        v = th[self.hin_col]
        out.append(np.maximum(0.0, self.hin_sign * (v - self.hin_bound)) / self.hin_sig)
        return np.concatenate(out)

    def _range_block(self, th: np.ndarray):
        X, U = self.split(th)
        pa, pb = self._ends(X, U)
        d = pa - pb
        rho = np.sqrt(np.sum(d * d, axis=1) + self.dz * self.dz)
        g = d / (np.maximum(rho, 1e-9) * self.sig_r)[:, None]          # (R, 2)
        R, M, n = self.n_ranges, self.M, self.n
        cols, vals = [], []
        mm = np.arange(M)
        for end, mend, Bend, sgn in ((self.a, self.ma, self.Ba, 1.0), (self.b, self.mb, self.Bb, -1.0)):
            cols.append(np.stack([2 * end, 2 * end + 1], axis=1))
            vals.append(sgn * g)
            # U[end, m', c]: full basis before the end's interval, partial in it, 0 after
            Bsel = self.Bf[end]                                              # (R, M, 2, 2)
            before = (mm[None, :] < mend[:, None])[:, :, None, None]
            at = (mm[None, :] == mend[:, None])[:, :, None, None]
            B = np.where(before, Bsel, 0.0) + np.where(at, Bend[:, None], 0.0)
            v = sgn * np.einsum("rmcd,rd->rmc", B, g)                        # (R, M, 2)
            c = 2 * n + (end[:, None, None] * M + mm[None, :, None]) * 2 + np.arange(2)[None, None, :]
            cols.append(c.reshape(R, -1))
            vals.append(v.reshape(R, -1))
        return np.concatenate(cols, axis=1), np.concatenate(vals, axis=1)

    def normal_equations(self, x: np.ndarray, e: np.ndarray, w: np.ndarray):
        """``(J^T W J, J^T W e)`` (dense, size n_x) from row blocks (numba kernel)."""
        th = self.theta(x)
        cm = self.colmap()
        H = np.zeros((self.n_x, self.n_x))
        g = np.zeros(self.n_x)
        R = self.n_ranges
        c, v = self._range_block(th)
        cc = cm[c]
        accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, v, 0.0), w[:R], e[:R])
        o = R
        npr = len(self.prior_col)
        if npr:
            cc = cm[self.prior_col][:, None]
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, 1.0 / self.prior_sig[:, None], 0.0),
                              w[o:o + npr], e[o:o + npr])
            o += npr
        if self.n_xt:
            cc = cm[self.xt_cols]
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, self.xt_vals, 0.0),
                              w[o:o + self.n_xt], e[o:o + self.n_xt])
            o += self.n_xt
        ns = len(self.sc_cols)
        if ns:
            cc = cm[self.sc_cols]
            vv = np.tile([-1.0 / self.sc_sig, 1.0 / self.sc_sig], (ns, 1))
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, vv, 0.0), w[o:o + ns], e[o:o + ns])
            o += ns
        if self.n_pr:
            cc = cm[self.pr_cols]
            f = cc >= 0
            L = self.pr_L[:, f]
            wr = w[o:o + self.n_pr]
            H[np.ix_(cc[f], cc[f])] += (L * wr[:, None]).T @ L
            g[cc[f]] += L.T @ (wr * e[o:o + self.n_pr])
            o += self.n_pr
        nh = len(self.hin_col)
        if nh:
            active = e[o:o + nh] > 0
            cc = cm[self.hin_col][:, None]
            vv = np.where(active, self.hin_sign / self.hin_sig, 0.0)[:, None]
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, vv, 0.0), w[o:o + nh], e[o:o + nh])
        return H, g

    def jacobian_dense(self, x: np.ndarray) -> np.ndarray:
        """Dense Jacobian of :meth:`residuals` (tests: checked against finite differences)."""
        th = self.theta(x)
        cm = self.colmap()
        e = self.residuals(x)
        J = np.zeros((self.n_res, self.n_x))
        c, v = self._range_block(th)
        for r in range(self.n_ranges):
            for cj, vj in zip(c[r], v[r]):
                if cm[cj] >= 0:
                    J[r, cm[cj]] += vj
        o = self.n_ranges
        for k, cj in enumerate(self.prior_col):
            if cm[cj] >= 0:
                J[o + k, cm[cj]] = 1.0 / self.prior_sig[k]
        o += len(self.prior_col)
        for k in range(self.n_xt):
            for cj, vj in zip(self.xt_cols[k], self.xt_vals[k]):
                if cm[cj] >= 0:
                    J[o + k, cm[cj]] += vj
        o += self.n_xt
        for k, (ca, cb) in enumerate(self.sc_cols):
            if cm[ca] >= 0:
                J[o + k, cm[ca]] -= 1.0 / self.sc_sig
            if cm[cb] >= 0:
                J[o + k, cm[cb]] += 1.0 / self.sc_sig
        o += len(self.sc_cols)
        for k in range(self.n_pr):
            for cj, vj in zip(self.pr_cols, self.pr_L[k]):
                if cm[cj] >= 0:
                    J[o + k, cm[cj]] += vj
        o += self.n_pr
        for k, cj in enumerate(self.hin_col):
            if e[o + k] > 0 and cm[cj] >= 0:
                J[o + k, cm[cj]] = self.hin_sign[k] / self.hin_sig
        return J

    def range_mask(self, keep_ranges: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(keep_ranges, bool), np.ones(self.n_res - self.n_ranges, bool)])

    # -- linear maps -------------------------------------------------------------------
    def last_node_map(self) -> np.ndarray:
        """A (2n, n_x): last-node positions ``P[:, -1].ravel() = A x`` (positions are linear in x)."""
        A = np.zeros((2 * self.n, self.n_theta))
        for i in range(self.n):
            for d in range(2):
                A[2 * i + d, 2 * i + d] = 1.0
                base = 2 * self.n + i * self.M * 2
                A[2 * i + d, base:base + 2 * self.M] = self.Bf[i, :, :, d].ravel()
        return A[:, self.free]

    def speeds(self, U: np.ndarray) -> np.ndarray:
        """Speed through water per robot and interval (m/s), shape (n, M)."""
        if self.model == "along":
            return np.sqrt(U[..., 0] ** 2 + U[..., 1] ** 2)
        return np.linalg.norm(U, axis=-1)


def _ucol(n: int, M: int) -> np.ndarray:
    """Full column of ``U[i, m, c]``, shape (n, M, 2)."""
    return 2 * n + (np.arange(n)[:, None, None] * M + np.arange(M)[None, :, None]) * 2 + np.arange(2)[None, None, :]


def marginal_prior(win: HeadingWindow, x: np.ndarray, keep: np.ndarray):
    """Information left on the second node (and the next speed) by dropping the window's first cycle.

    Fixed-lag smoothing, as Method 1's :func:`shoal.solve._window.marginal_prior`:
    the rows that touch only the first interval -- its cycle's ranges, its
    cross-track priors and active speed bounds, the speed-change prior
    between intervals 0 and 1, and this window's own prior -- are
    linearised at ``x`` and kept as a Gaussian prior on the second node's
    positions ``X'`` and (``along`` model) the second interval's speed ``s_1``,
    after the first interval's motion ``U[:, 0]`` is marginalised out (Schur
    complement).  So the rotation information and the speed continuity
    survive the window.  Computed without a gauge (invariant to a common
    translation).

    Returns
    -------
    robots : ndarray of int, shape (n,)
        Global robot indices.
    Lam : ndarray, shape (3n, 3n) or (2n, 2n)
        Information on ``(X'_i north, X'_i east)`` per robot, then ``s_1`` per
        robot when the model has a speed (1/m^2, s^2/m^2).
    mu : ndarray, same length
        The mean: ``X'`` relative to the origin (m), ``s_1`` (m/s).
    """
    n, M = win.n, win.M
    th = win.theta(x)
    X, U = win.split(th)
    full = replace(win, free=np.ones(win.n_theta, bool))
    uc = _ucol(n, M)
    u0 = uc[:, 0, :].ravel()
    rows = np.zeros(win.n_res, bool)
    R = win.n_ranges
    rows[:R] = (win.rcycle == win.cycles[0]) & (win.ma == 0) & (win.mb == 0) & np.asarray(keep, bool)
    o = R
    rows[o:o + len(win.prior_col)] = np.isin(win.prior_col, u0)
    o += len(win.prior_col) + win.n_xt        # correlated cross-track rows: e_0's marginal, below
    if len(win.sc_cols):
        rows[o:o + len(win.sc_cols)] = np.isin(win.sc_cols[:, 0], u0)
    o += len(win.sc_cols)
    rows[o:o + win.n_pr] = True
    o += win.n_pr
    rows[o:] = np.isin(win.hin_col, u0)
    H, _ = full.normal_equations(th, full.residuals(th), rows.astype(float))
    if win.n_xt:
        c0 = uc[:, 0, 1]
        H[c0, c0] += 1.0 / win.xt_var0
    speed = win.model == "along" and M > 1
    kx = np.arange(2 * n)
    ks = uc[:, 1, 0] if speed else np.zeros(0, np.int64)
    keepc = np.concatenate([kx, ks])
    sel = np.concatenate([keepc, u0])
    Hs = H[np.ix_(sel, sel)]
    # X = X' - sum_c U0[i, c] Bf[i, 0, c, :]: change of variables to (X', s_1, U0)
    T = np.eye(len(sel))
    nk = len(keepc)
    for i in range(n):
        for c in range(2):
            T[2 * i:2 * i + 2, nk + 2 * i + c] = -win.Bf[i, 0, c, :]
    Hs = T.T @ Hs @ T
    Hkk, Hku, Huu = Hs[:nk, :nk], Hs[:nk, nk:], Hs[nk:, nk:]
    reg = 1e-9 * max(float(np.trace(Huu)) / max(len(Huu), 1), 1e-12)
    Lam = Hkk - Hku @ np.linalg.solve(Huu + reg * np.eye(len(Huu)), Hku.T)
    P = win.node_positions(X, U)
    mu = np.concatenate([(P[:, 1] - P[win.origin, 1]).ravel(), U[:, 1, 0] if speed else np.zeros(0)])
    return win.robots.copy(), 0.5 * (Lam + Lam.T), mu


def prior_for(new: HeadingWindow, robots: np.ndarray, Lam: np.ndarray, mu: np.ndarray) -> HeadingWindow:
    """``new`` with a prior from :func:`marginal_prior` mapped onto its robots.

    Robots of the prior missing from ``new`` are marginalised out; robots of
    ``new`` without one get none.  The speed part is used only when both
    carry it.  The translation null space is dropped (the origin is fixed).
    """
    n_old = len(robots)
    has_s = len(mu) == 3 * n_old
    gl = {int(g): i for i, g in enumerate(new.robots)}
    common = [(j, gl[int(g)]) for j, g in enumerate(robots) if int(g) in gl]
    if len(common) < 2:
        return new
    old_i = np.array([j for j, _ in common])
    new_i = np.array([i for _, i in common])
    keep = [np.stack([2 * old_i, 2 * old_i + 1], axis=1).ravel()]
    cols = [np.stack([2 * new_i, 2 * new_i + 1], axis=1).ravel()]
    use_s = has_s and new.model == "along" and new.M >= 1
    if use_s:
        keep.append(2 * n_old + old_i)
        cols.append(_ucol(new.n, new.M)[new_i, 0, 0])
    keep = np.concatenate(keep)
    drop = np.setdiff1d(np.arange(len(mu)), keep)     # robots not in ``new`` (and unused speeds)
    A = Lam[np.ix_(keep, keep)]
    if drop.size:
        Ld = Lam[np.ix_(drop, drop)]
        reg = 1e-9 * max(float(np.trace(Ld)) / len(Ld), 1e-12)
        A = A - Lam[np.ix_(keep, drop)] @ np.linalg.solve(Ld + reg * np.eye(len(Ld)), Lam[np.ix_(drop, keep)])
    m = mu[keep].copy()
    o_old = {int(g): j for j, g in enumerate(robots)}.get(int(new.robots[new.origin]))
    if o_old is None:
        return new
    nx = 2 * len(old_i)
    m[:nx] = (mu[:2 * n_old].reshape(n_old, 2)[old_i] - mu[:2 * n_old].reshape(n_old, 2)[o_old]).ravel()
    L, _ = _prior_root_eigh(0.5 * (A + A.T))   # Method 1's general square root (eigenvalues above 1e-9 of the largest)
    return new.with_prior(np.concatenate(cols), L, m)


def carry(old: HeadingWindow, fit: "Fit", new: HeadingWindow) -> HeadingWindow:
    """``new`` with the information of ``old`` that it does not hold itself (fixed-lag smoothing).

    Same first cycle: ``old``'s own prior, if any, carries over unchanged;
    first cycle moved on by one: :func:`marginal_prior` of ``old``; else none.
    """
    if new.cycles[0] == old.cycles[0]:
        if old.n_pr and np.array_equal(old.robots, new.robots) and old.model == new.model:
            cols = old.pr_cols.copy()
            if old.M != new.M:   # speed columns move with the number of intervals
                nx = 2 * old.n
                isx = cols < nx
                i, r = np.divmod(cols[~isx] - nx, 2 * old.M)
                m, c = np.divmod(r, 2)
                cols[~isx] = _ucol(new.n, new.M)[i, m, c]
            return new.with_prior(cols, old.pr_L, old.pr_mu)
        return new
    if new.cycles[0] == old.cycles[0] + 1 and old.M >= 1:
        return prior_for(new, *marginal_prior(old, fit.x, fit.keep))
    return new
