"""Small compute kernels: JIT-compiled with numba when it is installed (extra ``fast``), numpy otherwise.

``accumulate_normal(H, g, cols, vals, w, e)`` adds ``sum_r w_r v_r v_r^T`` into
``H`` at ``(cols_r, cols_r)`` and ``sum_r w_r e_r v_r`` into ``g``: the normal
equations of a Jacobian stored as row blocks (``cols``, ``vals`` of shape
(m, k)).  The numpy fallback uses ``np.bincount``; both give the same sums
(``tests/test_solve_speed.py`` checks them against ``J^T W J``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["HAVE_NUMBA", "accumulate_normal"]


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


def accumulate_normal(H: np.ndarray, g: np.ndarray, cols: np.ndarray, vals: np.ndarray,
                      w: np.ndarray, e: np.ndarray) -> None:
    """In place: ``H += V^T W V`` and ``g += V^T W e`` for row blocks (see module docstring)."""
    if HAVE_NUMBA:
        _accumulate_numba(H, g, np.ascontiguousarray(cols, dtype=np.int64),
                          np.ascontiguousarray(vals, dtype=np.float64),
                          np.ascontiguousarray(w, dtype=np.float64), np.ascontiguousarray(e, dtype=np.float64))
    else:
        _accumulate_numpy(H, g, cols, vals, w, e)
