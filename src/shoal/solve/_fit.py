"""Fitting one window: robust refinement, outlier acceptance test, chi-square, uncertainty.

Shared by every method that uses :class:`~shoal.solve._window.Window`-like
problems (``residuals``, ``jacobian``, ``pack``/``unpack``, ``range_mask``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from shoal.solve._acceptance import Fit, FitOptions, chi2_limit, degrees_of_freedom, verdict
from shoal.solve._kernels import mirror_lower
from shoal.solve._lsq import levenberg_marquardt, marginal_inverse

__all__ = ["Fit", "FitOptions", "band_inverse", "fit_window", "node_relative_covariances", "relative_covariance",
           "rotation_std"]


def fit_window(win, x0: np.ndarray, opts: FitOptions = FitOptions(), *, max_iter: int | None = None,
               max_rounds: int = 4, keep: np.ndarray | None = None) -> Fit:
    """Refine ``x0`` on ``win`` with a Huber loss, reject outliers, refit, test chi-square.

    ``keep`` (bool, (n_ranges,)): the ranges to start with (default all), e.g. the previous
    cycle's verdicts when tracking.  Every round re-tests *every* range (rejected ones too)
    against ``opts.reject_sigma`` and refits while the verdicts change, so the start only
    saves rounds: the fit ends where the rejection test is satisfied, as from all ranges.

    The Huber loss applies to the measurements only: a window's fixed-lag prior rows
    (``win.robust_rows()`` False there) are marginalised past information, not a
    measurement that can be an outlier, and keep weight 1.
    """
    if _compiled(win):   # the same iterations, compiled end to end (shoal.solve._batch.fit_compiled)
        from shoal.solve._batch import fit_compiled
        return fit_compiled(win, np.asarray(x0, float)[:, None], opts, max_iter=max_iter, max_rounds=max_rounds,
                            keep=keep)[0]
    R = win.n_ranges
    keep = np.ones(R, bool) if keep is None else np.array(keep, bool)
    x = np.asarray(x0, float)
    robust = win.robust_rows() if hasattr(win, "robust_rows") else None   # a prior's rows: plain LSQ
    nfev = 0
    res = None
    for _ in range(max_rounds):
        res = levenberg_marquardt(win.residuals, None, x, normal=getattr(win, "normal_operator", win.normal_equations),
                                  mask=win.range_mask(keep), robust=robust,
                                  huber_k=opts.huber_k, max_iter=max_iter or opts.max_iter)
        nfev += res.nfev
        x = res.x
        er = np.abs(res.residuals[:R])
        new = er <= opts.reject_sigma
        if np.array_equal(new, keep):
            break
        keep = new
    e = res.residuals
    m = win.range_mask(keep)
    c2 = float(np.sum(e[m] ** 2))
    dof = int(degrees_of_freedom(win, int(m.sum())))
    lim = chi2_limit(opts.chi2_alpha, max(dof, 1))
    return verdict(win, x, c2, dof, lim, keep, nfev, res.converged, opts, e=e)


def _compiled(win) -> bool:
    """Whether ``fit_window`` runs ``win`` in the compiled kernel: a dense Method-1 window, numba present."""
    from shoal.solve._kernels import HAVE_NUMBA
    if not HAVE_NUMBA:
        return False
    from shoal.solve._window import Window
    return type(win) is Window and not win.is_sparse


def _normal_matrix(win, fit: Fit) -> np.ndarray:
    m = win.range_mask(fit.keep).astype(float)
    H, _ = win.normal_equations(fit.x, np.zeros(win.n_res), m)
    return H


def _solve_h(H, B: np.ndarray, rows: np.ndarray | None = None):
    """``H^-1 B`` (only ``rows`` of it when given); None when ``H`` is singular.

    ``H`` dense (Cholesky) or sparse (:func:`shoal.solve._lsq.sparse_factor`,
    right-hand sides in chunks so only the requested rows are kept).
    """
    if sp.issparse(H):
        from shoal.solve._lsq import _LAST_FACTOR, _pattern_key, _pcg, pcg_budget, sparse_factor
        lu = getattr(H, "_shoal_factor", None)   # one factorisation per H (rotation std + covariance)
        if lu is None and B.ndim == 1:
            # one right-hand side (rotation std): CG preconditioned with the last LM factor of the
            # same pattern (the damped H of the fit's last steps) avoids a new factorisation
            A = sp.csc_matrix(H)   # the pattern as assembled (explicit zeros kept, as in the LM's factors)
            A.sort_indices()
            pre = _LAST_FACTOR.get(_pattern_key(A))
            if pre is not None:
                out = _pcg(A, np.asarray(B, float), pre, max_iter=pcg_budget(A))
                if out is not None and np.all(np.isfinite(out)):
                    return out if rows is None else out[rows]
        if lu is None:
            try:
                lu = sparse_factor(H)
            except RuntimeError:
                return None
            H._shoal_factor = lu
        if B.ndim == 1:
            out = lu.solve(B)
            out = out if rows is None else out[rows]
        else:
            parts = []
            for j in range(0, B.shape[1], 256):
                Bj = B[:, j:j + 256]
                X = lu.solve(Bj.toarray() if sp.issparse(Bj) else np.asarray(Bj))
                parts.append(X if rows is None else X[rows])
            out = np.concatenate(parts, axis=1) if parts else np.zeros((len(rows) if rows is not None else
                                                                        B.shape[0], 0))
        return out if np.all(np.isfinite(out)) else None
    try:
        c = sla.cho_factor(H, check_finite=False)
        out = sla.cho_solve(c, B, check_finite=False)
        return out if rows is None else out[rows]
    except (np.linalg.LinAlgError, ValueError):
        return None


def _last_node_cols(win) -> np.ndarray:
    return win.colmap()[:, -1, :]          # (n, 2); never -1 since n_nodes >= 2


def rotation_std(win, fit: Fit, H: np.ndarray | None = None) -> float:
    """Standard deviation (rad) of the configuration's rotation at the last node.

    The rotation of the relative configuration ``q_i = P[i, -1] - P[o, -1]``
    is read by the linear functional ``sum_i q_i x dq_i / sum_i |q_i|^2``; its
    variance is ``a^T (J^T J)^-1 a``.  Infinite when ``J^T J`` is singular: the
    data then carry no information on the rotation at all.
    """
    H = _normal_matrix(win, fit) if H is None else H
    q = fit.P[:, -1] - fit.P[win.origin, -1]
    S = float(np.sum(q * q))
    if S <= 0:
        return float("inf")
    cols = _last_node_cols(win)
    a = np.zeros(win.n_x)
    # d theta / d P[i, -1] = (-q_e, q_n) / S; origin gets minus the sum.
    ga = np.column_stack([-q[:, 1], q[:, 0]]) / S
    ga[win.origin] -= ga.sum(axis=0)
    np.add.at(a, cols.ravel(), ga.ravel())
    v = _solve_h(H, a)
    if v is None:
        return float("inf")
    var = float(a @ v)
    return float(np.sqrt(var)) if var > 0 else float("inf")


def relative_covariance(win, fit: Fit, H: np.ndarray | None = None) -> np.ndarray:
    """Covariance (m^2) of each robot's last-node position relative to the origin, (n, 2, 2).

    From ``(J^T J)^-1`` of the normalised residuals (the sigmas are taken as
    known, not rescaled by the fit); NaN when singular.
    """
    H = _normal_matrix(win, fit) if H is None else H
    cols = _last_node_cols(win)
    Cl = None
    if sp.issparse(H):   # one CHOLMOD factor with the last node ordered last, else the dense block elimination
        Cl = marginal_inverse(H, cols.ravel())
        Cl = _last_node_cov_blocks(win, H) if Cl is None else Cl
    if Cl is not None:
        return _relative_from_last(win, Cl.reshape(win.n, 2, win.n, 2))
    if sp.issparse(H):   # unit right-hand sides, made dense a chunk at a time
        E = sp.csc_matrix((np.ones(2 * win.n), (cols.ravel(), np.arange(2 * win.n))), shape=(win.n_x, 2 * win.n))
    else:
        E = np.zeros((win.n_x, 2 * win.n))
        E[cols.ravel(), np.arange(2 * win.n)] = 1.0
    C = _solve_h(H, E, rows=cols.ravel())
    out = np.full((win.n, 2, 2), np.nan)
    if C is None:
        return out
    return _relative_from_last(win, C.reshape(win.n, 2, win.n, 2))


def _relative_from_last(win, Cl: np.ndarray) -> np.ndarray:
    """Per-robot covariance of ``q_i = P[i, -1] - P[o, -1]`` from the last-node covariance (n, 2, n, 2)."""
    o = win.origin
    out = np.full((win.n, 2, 2), np.nan)
    for i in range(win.n):
        out[i] = Cl[i, :, i, :] + Cl[o, :, o, :] - Cl[i, :, o, :] - Cl[o, :, i, :]
    out[o] = 0.0
    return out


def _node_groups(win) -> list[np.ndarray]:
    """Columns of ``x`` per node: node ``m``'s free positions, then the heading offset of interval ``m``."""
    cm = win.colmap()
    groups = []
    for m in range(win.n_nodes):
        c = cm[:, m, :].ravel()
        c = c[c >= 0]
        if win.n_delta and m < win.n_nodes - 1:
            c = np.concatenate([c, [win.n_p + m]])
        groups.append(c.astype(np.int64))
    return groups


def _sym_downdate_lower(C: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Lower triangle (and diagonal) of ``C - B B^T`` for symmetric ``C`` (only its lower triangle is read).

    BLAS ``syrk`` forms one triangle: half the multiplications of ``B @ B.T``.  The strict
    upper triangle of the result is meaningless (``np.linalg.cholesky`` reads only the lower
    one; :func:`_mirror_lower` makes it symmetric).
    """
    # BLAS works in Fortran order: an earlier result (Fortran, upper triangle stale) passes as it is;
    # a C-ordered block is copied (its transpose would hand BLAS the upper triangle instead)
    return sla.blas.dsyrk(-1.0, B.T, beta=1.0, c=np.asfortranarray(C), trans=1, lower=1)


def _mirror_lower(A: np.ndarray) -> np.ndarray:
    """The symmetric matrix whose lower triangle (and diagonal) is that of ``A``."""
    return mirror_lower(A)


def _spd_inverse(S: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive-definite matrix from its Cholesky factor (LAPACK ``potri``).

    Raises ``np.linalg.LinAlgError`` when ``S`` is not positive definite.
    """
    c, info = sla.lapack.dpotrf(S, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("matrix is not positive definite")
    inv, info = sla.lapack.dpotri(c, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("singular factor")
    return _mirror_lower(inv)


def _last_node_cov_blocks(win, H) -> np.ndarray | None:
    """``(H^-1)`` restricted to the last node's columns, (2n, 2n) in (robot, axis) order, by block elimination.

    The window's unknowns, grouped by node (each node's positions with the
    heading offset of the interval it starts), give ``H`` a block-banded
    structure: odometry, heading offsets and ranges couple a node only to
    its neighbours (a range whose two ends fall in adjacent intervals reaches
    one node further; the band is read from ``H``).  Eliminating the groups
    0..M-1 in order by dense block Cholesky leaves the Schur complement on
    the last node, whose inverse is the covariance wanted: the same numbers
    as ``2n`` solves with a sparse factor of ``H`` (the dense fixed-lag prior
    on node 0 included), at the cost of ``M`` dense factorisations of
    ``2n x 2n`` blocks instead of a sparse factor with the prior's fill.
    Only for the Method-1 :class:`~shoal.solve._window.Window`; None when it does not
    apply or a block is not positive definite (the caller then solves with a sparse factor).
    """
    from shoal.solve._window import Window
    if type(win) is not Window:
        return None
    groups = _node_groups(win)
    M = len(groups) - 1
    gof = np.full(win.n_x, -1, np.int64)
    for m, c in enumerate(groups):
        gof[c] = m
    if np.any(gof < 0):
        return None
    Hc = sp.csr_matrix(H)
    Hcoo = Hc.tocoo()
    band = int(np.max(np.abs(gof[Hcoo.row] - gof[Hcoo.col]))) if Hcoo.nnz else 0
    band = max(band, 1)
    A = {}
    for i in range(M + 1):
        Hi = Hc[groups[i]]
        for j in range(max(0, i - band), i + 1):
            A[i, j] = Hi[:, groups[j]].toarray()
    try:
        for k in range(M):
            Lkk = np.linalg.cholesky(A[k, k])
            below = range(k + 1, min(k + band, M) + 1)
            for i in below:
                A[i, k] = sla.solve_triangular(Lkk, A[i, k].T, lower=True, check_finite=False).T
            for i in below:
                A[i, i] = _sym_downdate_lower(A[i, i], A[i, k])   # lower triangle: all cholesky reads
                for j in range(k + 1, i):
                    A[i, j] = A[i, j] - A[i, k] @ A[j, k].T
        S = A[M, M]
        C = _spd_inverse(_mirror_lower(S) if M else 0.5 * (S + S.T))
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not np.all(np.isfinite(C)):
        return None
    # the last group is node M's positions in (robot, axis) order, all free (the gauge is at node 0)
    last = _last_node_cols(win).ravel()
    if not np.array_equal(groups[M], last):
        return None
    return C


def node_relative_covariances(win, fit: Fit, H=None) -> tuple[np.ndarray, np.ndarray]:
    """Covariance (m^2) of every robot relative to the origin at *every* node, and the rotation std per node.

    The per-node counterpart of :func:`relative_covariance` and :func:`rotation_std`
    (which read the last node only), for a smoother that reports each node.  Both need
    only the diagonal blocks of ``H^-1`` by node, which the block-banded structure of
    a Method-1 :class:`~shoal.solve._window.Window` gives without the full inverse:
    a block Cholesky factor ``H = L L^T`` over the node groups of :func:`_node_groups`
    (no fill outside the band), then the selected inverse (Takahashi recursion) inside
    the band, from the last node back::

        Z_ki = L_kk^-T (delta_ki L_kk^-1 - sum_{j = k+1}^{k+b} L_jk^T Z_ji),   i >= k

    (``b`` the band read from ``H``): ``M`` dense factorisations of ``2n x 2n`` blocks
    and a few products per block, instead of ``n_x`` solves.  The sigmas are taken as
    known (not rescaled by the fit), as in :func:`relative_covariance`.

    Returns
    -------
    cov : ndarray, shape (n_nodes, n, 2, 2)
        Per node and robot of the window, relative to the origin (0 for the origin),
        m^2; NaN where ``H`` is singular.
    rot_std : ndarray, shape (n_nodes,)
        Standard deviation (rad) of the configuration's rotation at each node (as
        :func:`rotation_std`); inf where undetermined.
    """
    H = _normal_matrix(win, fit) if H is None else H
    N, n = win.n_nodes, win.n
    cov = np.full((N, n, 2, 2), np.nan)
    rot = np.full(N, np.inf)
    band = band_inverse(win, H)
    if band is None:
        return cov, rot
    groups, Zb = band
    cm = win.colmap()
    for m, cols in enumerate(groups):
        Z = Zb[m, m]
        full = np.zeros((2 * n, 2 * n))      # (robot, axis) order; a fixed unknown (the gauge) has variance 0
        pos = cm[:, m, :].ravel()
        where = {int(c): q for q, c in enumerate(cols)}
        src = np.array([where.get(int(c), -1) for c in pos])
        ok = src >= 0
        full[np.ix_(ok, ok)] = Z[np.ix_(src[ok], src[ok])]
        C4 = full.reshape(n, 2, n, 2)
        cov[m] = _relative_from_last(win, C4)
        q = fit.P[:, m] - fit.P[win.origin, m]
        S = float(np.sum(q * q))
        if S > 0:
            ga = np.column_stack([-q[:, 1], q[:, 0]]) / S
            ga[win.origin] -= ga.sum(axis=0)
            a = ga.ravel()
            var = float(a @ full @ a)
            rot[m] = np.sqrt(var) if var > 0 else np.inf
    return cov, rot


def band_inverse(win, H) -> tuple[list[np.ndarray], dict] | None:
    """``H^-1`` inside the block band of a Method-1 window, by node group (see :func:`node_relative_covariances`).

    Returns ``(groups, Z)``: ``groups[m]`` the columns of node group ``m``
    (:func:`_node_groups`) and ``Z[i, j]`` (``i >= j``, ``i - j`` at most the band
    read from ``H``) the block of ``H^-1`` between groups ``i`` and ``j``: the
    diagonal and first sub-diagonal blocks are kept (an odometry row couples
    two adjacent nodes), the others dropped once the recursion has passed them,
    so the memory stays that of a few blocks per node.  None when a block is
    not positive definite (``H`` singular).
    """
    groups = _node_groups(win)
    M = len(groups) - 1
    gof = np.full(win.n_x, -1, np.int64)
    for m, c in enumerate(groups):
        gof[c] = m
    if np.any(gof < 0):
        return None
    perm = np.concatenate(groups)
    start = np.concatenate([[0], np.cumsum([len(c) for c in groups])])
    Hp = sp.csr_matrix(H)[perm][:, perm].tocsr()
    Hcoo = Hp.tocoo()
    gp = np.repeat(np.arange(M + 1), np.diff(start))
    band = max(int(np.max(np.abs(gp[Hcoo.row] - gp[Hcoo.col]))) if Hcoo.nnz else 0, 1)
    L = {}
    for i in range(M + 1):
        Hi = Hp[start[i]:start[i + 1]]
        for j in range(max(0, i - band), i + 1):
            L[i, j] = Hi[:, start[j]:start[j + 1]].toarray()
    try:   # block Cholesky inside the band (as _last_node_cov_blocks), factor blocks kept
        for k in range(M + 1):
            L[k, k] = np.linalg.cholesky(_mirror_lower(L[k, k]) if k else 0.5 * (L[k, k] + L[k, k].T))
            below = range(k + 1, min(k + band, M) + 1)
            for i in below:
                L[i, k] = sla.solve_triangular(L[k, k], L[i, k].T, lower=True, check_finite=False).T
            for i in below:
                L[i, i] = _sym_downdate_lower(L[i, i], L[i, k])
                for j in range(k + 1, i):
                    L[i, j] = L[i, j] - L[i, k] @ L[j, k].T
    except (np.linalg.LinAlgError, ValueError):
        return None
    Z = {}

    def z(i, j):    # Z_ij inside the band, from the lower blocks kept
        return Z[i, j] if i >= j else Z[j, i].T

    for k in range(M, -1, -1):
        Lkk = L[k, k]
        js = range(k + 1, min(k + band, M) + 1)
        for i in js:
            S = sum(L[j, k].T @ z(j, i) for j in js)
            Z[i, k] = -sla.solve_triangular(Lkk, S, trans="T", lower=True, check_finite=False).T
        Linv = sla.solve_triangular(Lkk, np.eye(len(Lkk)), lower=True, check_finite=False)
        S = Linv - sum((L[j, k].T @ Z[j, k] for j in js), np.zeros_like(Linv))
        Zkk = sla.solve_triangular(Lkk, S, trans="T", lower=True, check_finite=False)
        Z[k, k] = 0.5 * (Zkk + Zkk.T)
        for j in range(k, min(k + band, M) + 1):      # the factor's column k is read no more
            del L[j, k]
        j = k + band                                  # nor are the blocks of column k + band (beyond the
        for i in range(j + 2, min(j + band, M) + 1):  # diagonal and the first sub-diagonal, kept)
            Z.pop((i, j), None)
    if not all(np.all(np.isfinite(b)) for b in Z.values()):
        return None
    return groups, Z
