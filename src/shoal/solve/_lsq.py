"""A small Levenberg-Marquardt solver on the normal equations, with Huber IRLS.

Why not :func:`scipy.optimize.least_squares` for the window smoother: its
``trf`` method factorises the tall Jacobian (SVD) at every step, while the
smoother's normal matrix ``J^T J`` is small (2 x robots x nodes) and cheap to
form from the sparse Jacobian; solving it with a Cholesky factorisation is
5-10x faster here, and the same factor gives the covariance.  For large
problems (a whole swarm of hundreds of robots) ``normal`` may return a sparse
``H``; it is then factorised by :func:`sparse_factor` (CHOLMOD's supernodal
Cholesky with the optional extra ``cholmod``, else SuperLU with a
fill-reducing symmetric ordering), so the cost grows with the number of
ranges rather than with the cube of the number of unknowns.  The Huber loss
is applied by iteratively reweighted least squares (IRLS), whose weights are
also what the outlier acceptance test reads.  ``tests/test_solve_speed.py``
checks that this solver and ``least_squares`` reach the same minimum.
"""

from __future__ import annotations

import functools

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from shoal.solve._kernels import mirror_lower

__all__ = ["LMResult", "NormalOperator", "USE_CHOLMOD", "add_diagonal", "huber_weights", "levenberg_marquardt",
           "marginal_inverse", "sparse_factor"]


@dataclass(frozen=True)
class LMResult:
    x: np.ndarray
    residuals: np.ndarray
    cost: float          # robust cost sum rho(e) (0.5 e^2 inside the Huber threshold)
    nfev: int
    n_iter: int
    converged: bool
    message: str


def huber_weights(e: np.ndarray, k: float | None, robust: np.ndarray | None = None) -> np.ndarray:
    """IRLS weights of the Huber loss at threshold ``k`` (1 inside, k/|e| outside).

    ``robust`` (bool, shape of ``e``): the residuals the Huber loss applies to (default all);
    the others keep weight 1 (a quadratic loss), e.g. a fixed-lag prior's rows.
    """
    if k is None:
        return np.ones_like(e)
    a = np.abs(e)
    w = np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
    if robust is not None:
        w[~np.asarray(robust, bool)] = 1.0
    return w


def _rho(e: np.ndarray, k: float | None, mask: np.ndarray, robust: np.ndarray | None = None) -> float:
    if k is None:
        e = e[mask]
        return 0.5 * float(e @ e)
    if robust is not None:   # quadratic on the rows the Huber loss does not apply to
        plain = e[mask & ~robust]
        return _rho(e, k, mask & robust) + 0.5 * float(plain @ plain)
    e = e[mask]
    a = np.abs(e)
    return float(np.sum(np.where(a <= k, 0.5 * e * e, k * a - 0.5 * k * k)))


def sparse_factor(A: sp.spmatrix):
    """Factorise a sparse symmetric positive (semi-)definite matrix; ``.solve(b)`` solves it.

    With the optional extra ``cholmod`` (scikit-sparse) installed: CHOLMOD's
    supernodal Cholesky (fill-reducing ordering: :func:`_ordering`), whose dense
    BLAS-3 kernels factor the fixed-lag prior's dense block ~8x faster than
    SuperLU (1000 robots: 0.6 s against 5 s; ``benchmarks/bench_swarm.py
    --prior-cost``).  Otherwise, or when CHOLMOD finds the matrix not
    positive definite: SuperLU with a symmetric minimum-degree ordering and
    diagonal pivots (no pivoting is needed for a symmetric positive definite
    matrix), whose fill-in stays close to a sparse Cholesky factor.  Both
    solve to rounding, so which one runs changes the cost, not the solution.
    Raises ``RuntimeError`` when the matrix is singular.
    """
    f = _cholmod_factor(A)
    if f is not None:
        return f
    from scipy.sparse.linalg import splu
    return splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                options={"SymmetricMode": True})


class _Cholmod:
    """A CHOLMOD factor with SuperLU's ``.solve(b)`` (b of shape (n,) or (n, k)); ``nnz_L``: its non-zeros."""

    def __init__(self, factor):
        self._f = factor

    def solve(self, b):
        return self._f(np.asarray(b, float))

    @property
    def nnz_L(self) -> int:
        return int(self._f.L().nnz)


def _cholmod(fn):
    """``fn(cholmod_module)`` with CHOLMOD's warnings as errors; None when CHOLMOD is off, not installed,
    or declines (not positive definite, a tiny pivot)."""
    if not USE_CHOLMOD:
        return None
    try:
        import sksparse.cholmod as cm
    except ImportError:
        return None
    import warnings
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", cm.CholmodWarning)   # a CHOLMOD warning (e.g. a tiny pivot): decline
            warnings.simplefilter("ignore", cm.CholmodTypeConversionWarning)   # (checked first: index types)
            return fn(cm)
    except (cm.CholmodError, cm.CholmodWarning, ValueError):
        return None


def _cholmod_factor(A) -> "_Cholmod | None":
    """CHOLMOD's Cholesky factor of ``A`` (scikit-sparse), or None: not installed, or not positive definite."""
    return _cholmod(lambda cm: _Cholmod(cm.cholesky(sp.csc_matrix(A), mode="supernodal",
                                                    ordering_method=_ordering(A.shape[0]))))


def marginal_inverse(H: sp.spmatrix, cols: np.ndarray) -> np.ndarray | None:
    """``(H^-1)[cols][:, cols]`` of a sparse symmetric positive-definite ``H`` from one CHOLMOD factor.

    The unknowns are ordered with ``cols`` last (the others by CHOLMOD's
    fill-reducing ordering of their own block), so the factor's trailing
    diagonal block ``L_cc`` is the Cholesky factor of the Schur complement
    on ``cols``, and ``(H^-1)_cc = (L_cc L_cc^T)^-1`` (LAPACK ``potri``):
    one sparse factorisation instead of ``len(cols)`` solves or a dense
    elimination of every other block.  A tracking window of 1000 robots
    (the last node's 2000 columns of 10002): ~1.7 s against 4.7 s for
    :func:`shoal.solve._fit._last_node_cov_blocks`.  None when CHOLMOD is
    not available or declines (then the caller takes another route).

    ``H`` must store both triangles (the reordering moves entries across the
    diagonal, so a lower-only matrix would give wrong numbers, not an error);
    ``cols`` are indices in ``[0, n)``, without repeats.  The result is in
    the units of ``H^-1`` (m^2 for position unknowns of a window whose
    residuals are normalised by their sigmas).
    """
    cols = np.asarray(cols, np.int64)
    n, m = H.shape[0], len(cols)
    if m and (cols.min() < 0 or cols.max() >= n):
        raise ValueError(f"marginal_inverse: columns must lie in [0, {n}); got {cols.min()}..{cols.max()}")
    if m == 0 or len(np.unique(cols)) != m:
        return None

    def run(cm):
        Hc = sp.csc_matrix(H)
        rest = np.ones(n, bool)
        rest[cols] = False
        rest = np.flatnonzero(rest)
        if len(rest):
            Fr = cm.analyze(Hc[rest][:, rest], mode="supernodal", ordering_method=_ordering(len(rest)))
            perm = np.concatenate([rest[Fr.P()], cols])
        else:
            perm = cols
        Hp = Hc[perm][:, perm]
        Fp = cm.cholesky(sp.csc_matrix(Hp), mode="supernodal", ordering_method="natural")
        if not np.array_equal(Fp.P(), np.arange(n)):
            return None
        Lt = Fp.L()[:, n - m:].tocoo()          # lower triangular: these columns' entries lie in the last m rows
        Lcc = np.zeros((m, m), order="F")
        Lcc[Lt.row - (n - m), Lt.col] = Lt.data
        inv, info = sla.lapack.dpotri(Lcc, lower=1, overwrite_c=1)
        if info != 0:
            return None
        C = mirror_lower(inv)
        return C if np.all(np.isfinite(C)) else None

    return _cholmod(run)


#: Use CHOLMOD (the ``cholmod`` extra) when it is importable; False: SuperLU always (tests pin one to the other).
USE_CHOLMOD = True

#: Matrices with at least this many unknowns are ordered by CHOLMOD's nested dissection
#: (``nesdis``) instead of its default (AMD, or METIS when AMD's fill is high).  A tracking
#: window of 1000 robots (10002 unknowns, the fixed-lag prior's dense block included):
#: analysis and factorisation 0.62 s against 1.0 s, 7.2 M non-zeros in the factor against
#: 9.9 M, so every solve with it (each CG iteration) 8.8 ms against 12 ms; 500 robots 0.18 s
#: against 0.27 s.  At 200 robots (2002 unknowns) the default is faster (0.03 s against 0.05 s).
NESDIS_MIN_UNKNOWNS = 4000


def _ordering(n: int) -> str:
    """CHOLMOD's fill-reducing ordering for a matrix of ``n`` unknowns (see ``NESDIS_MIN_UNKNOWNS``).

    ``"default"`` when this CHOLMOD was built without nested dissection (METIS/CAMD), which would
    otherwise make every large factorisation fail and fall back, silently, to SuperLU.
    """
    return "nesdis" if n >= NESDIS_MIN_UNKNOWNS and _has_nesdis() else "default"


@functools.lru_cache(maxsize=1)
def _has_nesdis() -> bool:
    """Whether the installed CHOLMOD can order by nested dissection (probed once on a 2 x 2 matrix,
    whatever ``USE_CHOLMOD`` says at the time)."""
    try:
        import sksparse.cholmod as cm
    except ImportError:
        return False
    try:
        cm.analyze(sp.identity(2, format="csc"), ordering_method="nesdis")
    except (cm.CholmodError, ValueError):
        return False
    return True


def sparse_backend() -> str:
    """Which factorisation :func:`sparse_factor` tries first: ``"cholmod"`` or ``"superlu"``."""
    if USE_CHOLMOD:
        try:
            import sksparse.cholmod  # noqa: F401
            return "cholmod"
        except ImportError:
            pass
    return "superlu"


def pcg_iterate(A, b, M, *, rtol: float = 1e-10, max_iter: int = 30):
    """Conjugate gradients on ``A x = b`` (SPD) preconditioned with ``M.solve``, from ``x = M.solve(b)``.

    Returns ``(x, iterations, converged)``: converged when the residual is at
    most ``rtol`` times ``|b|`` within ``max_iter`` iterations (``x`` is then
    the solution); not converged also when ``A`` proves indefinite.
    """
    x = M.solve(b)
    r = b - A @ x
    nb = float(np.linalg.norm(b))
    if nb == 0.0:
        return np.zeros_like(b), 0, True
    z = M.solve(r)
    p = z.copy()
    rz = float(r @ z)
    for it in range(max_iter):
        if float(np.linalg.norm(r)) <= rtol * nb:
            return x, it, True
        Ap = A @ p
        pAp = float(p @ Ap)
        if not np.isfinite(pAp) or pAp <= 0:
            return x, it, False
        a = rz / pAp
        x = x + a * p
        r = r - a * Ap
        z = M.solve(r)
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, max_iter, float(np.linalg.norm(r)) <= rtol * nb


def _pcg(A, b, M, *, rtol: float = 1e-10, max_iter: int = 30):
    """Solve ``A x = b`` (SPD) by conjugate gradients preconditioned with ``M.solve``; None if not converged."""
    x, _, ok = pcg_iterate(A, b, M, rtol=rtol, max_iter=max_iter)
    return x if ok else None


def pcg_budget(A: sp.spmatrix) -> int:
    """Conjugate-gradient iterations worth trying with a reused factor before making a fresh one.

    A fresh factor of a large normal matrix with the fixed-lag prior's dense
    block costs a few hundred preconditioned iterations (1000 robots: 5.5 s
    against ~9 ms per iteration with CHOLMOD's nested-dissection factor; 200 robots: 0.13 s against ~2 ms), so the
    budget grows with the matrix's non-zeros: 30 up to ~1.2 M, at most 150.
    Only the cost changes: CG either reaches the tolerance or a fresh factor is made.
    """
    return int(np.clip(A.nnz // 40000, 30, 150))


_LAST_FACTOR: dict = {}   # the last sparse factor made, by sparsity pattern (one kept): a preconditioner only


def _pattern_key(A: sp.csc_matrix):
    return (A.shape, A.nnz, hash(A.indptr.tobytes()), hash(A.indices.tobytes()))


class NormalOperator:
    """A sparse normal matrix ``H = J^T W J`` known by its products and diagonal, assembled only on demand.

    Conjugate gradients need only ``H @ v``, which a structured problem computes
    from its Jacobian's row blocks (8 non-zeros per range) and a dense prior block
    several times faster than a product with the assembled matrix (whose ~64
    non-zeros per range and the prior's dense block are each read once per product);
    and LM's damping needs only the diagonal.  The matrix itself is assembled
    (``matrix()``, the same entries as the problem's ``normal_equations``) only when a
    factorisation is made.  ``key``: the pattern key of the assembled matrix
    (:func:`_pattern_key`), so a factor made here is found by any solve with the same pattern.
    """

    def __init__(self, shape, diag: np.ndarray, matvec: Callable[[np.ndarray], np.ndarray],
                 assemble: Callable[[], sp.csc_matrix], key, nnz: int):
        self.shape = shape
        self._diag = diag
        self._matvec = matvec
        self._assemble = assemble
        self._matrix = None
        self.key = key
        self.nnz = nnz

    def diagonal(self) -> np.ndarray:
        return self._diag.copy()

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        return self._matvec(np.asarray(v, float))

    def matrix(self) -> sp.csc_matrix:
        if self._matrix is None:
            self._matrix = self._assemble()
        return self._matrix


class _Damped:
    """``H + diag(d)`` as an operator for conjugate gradients (``@`` and ``nnz``, the budget's size)."""

    def __init__(self, H: NormalOperator, d: np.ndarray):
        self.H, self.d, self.nnz, self.shape = H, d, H.nnz, H.shape

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        return self.H @ v + self.d * v


class _Factors:
    """Sparse solves of one LM run, reusing an earlier factor as a preconditioner.

    Between LM iterations (damping changes, reweighting, the next outlier
    round of the same window) the damped normal matrix changes little, so
    conjugate gradients preconditioned with a factor of an earlier one
    converge in a few iterations (each a pair of triangular solves, ~1 % of
    a factorisation).  The step is solved to a relative residual of 1e-10, so
    the iterates are those of a fresh factor; when CG does not get there, a
    fresh factor is made.  The last factor is kept (one, by sparsity
    pattern) for the next run on the same pattern: it is only ever a
    preconditioner, so a stale one costs iterations, never accuracy.
    """

    def __init__(self):
        self.n_factor = 0
        self.n_pcg = 0

    def solve(self, A, b):
        """Solve ``A x = b``: ``A`` a sparse matrix, or ``(H, d)`` for ``H + diag(d)`` with ``H`` a
        :class:`NormalOperator` (assembled only when a factor is made)."""
        if isinstance(A, tuple):
            H, d = A
            key, op = H.key, _Damped(H, d)
        else:
            key, op = _pattern_key(A), A
        lu = _LAST_FACTOR.get(key)
        if lu is not None:
            x = _pcg(op, b, lu, max_iter=pcg_budget(op))
            if x is not None and np.all(np.isfinite(x)):
                self.n_pcg += 1
                return x
        if isinstance(A, tuple):
            A = add_diagonal(A[0].matrix(), A[1])
        lu = sparse_factor(A)
        _LAST_FACTOR.clear()
        _LAST_FACTOR[key] = lu
        self.n_factor += 1
        return lu.solve(b)


def add_diagonal(H: sp.spmatrix, d: np.ndarray) -> sp.csc_matrix:
    """``H + diag(d)`` (a new CSC matrix) with the sparsity pattern of ``H`` kept as it is.

    ``H + sp.diags(d)`` drops explicit zeros (e.g. the entries of ranges
    rejected as outliers, whose weights are 0), so the pattern -- the key of
    the factor reused by :class:`_Factors` -- would change between the
    outlier rounds of one window and force a new factorisation each round.
    When ``H`` stores every diagonal entry the diagonal is added in place of
    a copy; otherwise it falls back to the sparse sum.
    """
    pos = getattr(H, "_shoal_diag", None)   # the window's normal matrix says where its diagonal is stored
    if pos is not None and sp.isspmatrix_csc(H) and len(pos) == H.shape[0]:
        A = sp.csc_matrix((H.data + 0.0, H.indices, H.indptr), shape=H.shape)   # the pattern shared, not copied
        A.has_sorted_indices = H.has_sorted_indices
        A.data[pos] += d
        return A
    A = sp.csc_matrix(H, copy=True)
    A.sort_indices()
    n = A.shape[0]
    cnt = np.diff(A.indptr)
    cols = np.repeat(np.arange(n), cnt)
    pos = np.flatnonzero(A.indices == cols)
    if pos.size != n:
        return sp.csc_matrix(H + sp.diags(d, format="csc"))
    A.data[pos] += d
    return A


def _damped_step(H, g, damp, sparse: bool, factors: "_Factors | None" = None):
    """``-(H + diag(damp))^-1 g``, or None when the damped matrix cannot be factorised."""
    try:
        if sparse:
            if isinstance(H, NormalOperator):
                A = (H, damp) if factors is not None else add_diagonal(H.matrix(), damp)
            else:
                A = add_diagonal(H, damp)
            step = -(factors.solve(A, g) if factors is not None else sparse_factor(A).solve(g))
            return step if np.all(np.isfinite(step)) else None
        c = sla.cho_factor(H + np.diag(damp), check_finite=False)
        return -sla.cho_solve(c, g, check_finite=False)
    except (np.linalg.LinAlgError, ValueError, RuntimeError):
        return None


def levenberg_marquardt(fun: Callable[[np.ndarray], np.ndarray],
                        jac: Callable[[np.ndarray], sp.spmatrix] | None, x0: np.ndarray, *,
                        normal: Callable | None = None,
                        mask: np.ndarray | None = None, huber_k: float | None = None,
                        robust: np.ndarray | None = None, max_iter: int = 50, xtol: float = 1e-4,
                        ftol: float = 1e-4) -> LMResult:
    """Minimise ``sum rho(fun(x)[mask])`` by damped Gauss-Newton (Marquardt scaling).

    ``fun`` returns normalised residuals, shape (m,); ``jac`` their Jacobian,
    sparse or dense (m, n); or ``normal(x, e, w)`` returns ``(J^T W J, J^T W e)``
    directly (faster for structured problems; ``J^T W J`` dense, sparse, or a
    :class:`NormalOperator`).  ``mask`` (bool, shape (m,))
    excludes residuals (rejected outliers).  ``robust`` (bool, shape (m,)): the
    residuals the Huber loss (threshold ``huber_k``) applies to, default all; the
    others are plain least squares (weight 1).  Converged when a step is below
    ``xtol`` (absolute, in the units of x) or the cost decreases by less than
    ``ftol`` relative.  Not converging within ``max_iter`` is reported in the
    result, never raised.
    """
    x = np.array(x0, dtype=float)
    e = fun(x)
    m = np.ones(len(e), bool) if mask is None else np.asarray(mask, bool)
    rb = None if robust is None else np.asarray(robust, bool)
    cost = _rho(e, huber_k, m, rb)
    lam = 1e-4
    nfev = 1
    it = 0
    converged = False
    msg = "maximum number of iterations reached"
    factors = _Factors()
    for it in range(1, max_iter + 1):
        w = huber_weights(e, huber_k, rb) * m
        if normal is not None:
            H, g = normal(x, e, w)
        else:
            J = jac(x)
            Jw = sp.diags(w) @ J if sp.issparse(J) else J * w[:, None]
            H = (J.T @ Jw).toarray() if sp.issparse(J) else J.T @ Jw
            g = Jw.T @ e
        sparse = sp.issparse(H) or isinstance(H, NormalOperator)
        d = (H.diagonal() if sparse else np.diag(H)).copy()
        d[d <= 0] = 1.0
        improved = False
        for _ in range(12):
            step = _damped_step(H, g, lam * d, sparse, factors)
            if step is None:
                lam *= 10.0
                continue
            xn = x + step
            en = fun(xn)
            nfev += 1
            cn = _rho(en, huber_k, m, rb)
            if np.isfinite(cn) and cn <= cost:
                improved = True
                break
            lam *= 5.0
        if not improved:
            converged = True  # no descent possible: at a (numerical) minimum
            msg = "no further decrease"
            break
        dcost = cost - cn
        x, e, cost = xn, en, cn
        lam = max(lam / 5.0, 1e-12)
        if np.max(np.abs(step)) <= xtol or dcost <= ftol * max(cost, 1e-12):
            converged = True
            msg = "converged"
            break
    return LMResult(x, e, cost, nfev, it, converged, msg)
