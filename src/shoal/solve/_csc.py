"""The sparse normal matrix's pattern and its scatter-adds: a window's ``J^T W J`` assembled in CSC slots.

A Jacobian row block's products ``[i, j]`` land at keys ``col * nx + row``;
:func:`_csc_pattern` and :func:`_csc_pattern_rows` give the CSC structure of
the distinct keys and each key's slot, and the scatter functions add values
into those slots.  Each is written twice: the numpy reference first, then the
numba kernel that replaces it when numba is installed (same results; the
kernel-equivalence tests in ``tests/test_scale.py`` compare them).
"""

from __future__ import annotations

import numpy as np

from shoal.solve._kernels import HAVE_NUMBA

__all__: list[str] = []


def _csc_pattern(keys: np.ndarray, nx: int):
    """CSC structure of the entries ``keys = col * nx + row`` (repeats allowed) and each key's slot.

    Returns ``(indptr, indices, nnz, slots)``: the distinct keys in ascending order (columns, then
    rows within a column, sorted) and, per key, its position among them -- the same as
    ``np.unique(keys, return_inverse=True)`` (the numpy reference; the compiled kernel below sorts
    column by column instead of the whole array).
    """
    uk, inv = np.unique(keys, return_inverse=True)
    col, row = np.divmod(uk, nx)
    indptr = np.searchsorted(col, np.arange(nx + 1)).astype(np.int64)
    return indptr, row.astype(np.int64), len(uk), inv.astype(np.int64).ravel()


def _row_keys(row_ptr: np.ndarray, cols: np.ndarray, nx: int) -> np.ndarray:
    """The keys ``col * nx + row`` of every row's products ``[r, i, j]`` (row ``c_i``, column ``c_j``), in order."""
    out = []
    for r in range(len(row_ptr) - 1):
        c = cols[row_ptr[r]:row_ptr[r + 1]]
        out.append((c[None, :] * nx + c[:, None]).ravel())
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def _csc_pattern_rows(row_ptr: np.ndarray, cols: np.ndarray, nx: int):
    """:func:`_csc_pattern` of the products of Jacobian rows: row ``r`` has the columns
    ``cols[row_ptr[r]:row_ptr[r + 1]]`` and its products ``[i, j]`` (row ``c_i``, column ``c_j``)
    are the keys, row after row (numpy reference: the keys spelled out)."""
    return _csc_pattern(_row_keys(row_ptr, cols, nx), nx)


def _scatter_add(data: np.ndarray, slots: np.ndarray, vals: np.ndarray) -> None:
    """``data[slots] += vals`` with repeated slots summed (numpy reference of the kernel)."""
    data += np.bincount(slots, weights=vals, minlength=len(data))


def _scatter_outer(data: np.ndarray, slots: np.ndarray, vw: np.ndarray, v: np.ndarray) -> None:
    """``data[slots] += (vw[:, :, None] * v[:, None, :]).ravel()`` (row-block products into CSC slots)."""
    data += np.bincount(slots, weights=(vw[:, :, None] * v[:, None, :]).ravel(), minlength=len(data))


def _rows_matvec(y: np.ndarray, c: np.ndarray, vw: np.ndarray, v: np.ndarray, p: np.ndarray) -> None:
    """``y += sum_r vw_r (v_r . p[c_r])`` scattered at ``c_r``: a row block's ``J^T W J p`` (numpy reference)."""
    s = np.sum(v * p[c], axis=1)
    y += np.bincount(c.ravel(), weights=(vw * s[:, None]).ravel(), minlength=len(y))


# compiled versions (numba; the numpy functions above are the reference and the fallback)

if HAVE_NUMBA:  # pragma: no branch
    import numba

    @numba.njit(cache=True, nogil=True)
    def _scatter_add(data, slots, vals):  # noqa: F811  (compiled version of the reference above)
        for q in range(len(slots)):
            data[slots[q]] += vals[q]

    @numba.njit(cache=True, nogil=True)
    def _csc_pattern_kernel(keys, nx):
        K = len(keys)
        start = np.zeros(nx + 1, np.int64)
        for q in range(K):
            start[keys[q] // nx + 1] += 1
        for c in range(nx):
            start[c + 1] += start[c]
        pos = start[:-1].copy()
        order = np.empty(K, np.int64)          # the keys grouped by column (counting sort)
        for q in range(K):
            c = keys[q] // nx
            order[pos[c]] = q
            pos[c] += 1
        indptr = np.zeros(nx + 1, np.int64)
        indices = np.empty(K, np.int64)
        slots = np.empty(K, np.int64)
        mark = np.full(nx, -1, np.int64)       # column in which a row was last seen
        loc = np.empty(nx, np.int64)
        nnz = 0
        for c in range(nx):
            m = 0
            for p in range(start[c], start[c + 1]):
                r = keys[order[p]] - c * nx
                if mark[r] != c:
                    mark[r] = c
                    indices[nnz + m] = r
                    m += 1
            rows = np.sort(indices[nnz:nnz + m])   # the column's distinct rows, ascending
            for t in range(m):
                indices[nnz + t] = rows[t]
                loc[rows[t]] = nnz + t
            for p in range(start[c], start[c + 1]):
                q = order[p]
                slots[q] = loc[keys[q] - c * nx]
            nnz += m
            indptr[c + 1] = nnz
        return indptr, indices[:nnz].copy(), nnz, slots

    def _csc_pattern(keys, nx):  # noqa: F811
        return _csc_pattern_kernel(np.ascontiguousarray(keys, np.int64), int(nx))

    @numba.njit(cache=True, nogil=True)
    def _csc_pattern_rows_kernel(row_ptr, cols, nx):
        nrow = len(row_ptr) - 1
        kptr = np.zeros(nrow + 1, np.int64)      # row r's keys start at kptr[r] (w^2 products per row)
        for r in range(nrow):
            w = row_ptr[r + 1] - row_ptr[r]
            kptr[r + 1] = kptr[r] + w * w
        K = kptr[nrow]
        istart = np.zeros(nx + 1, np.int64)      # each column's incidences (row, position in the row)
        for p in range(len(cols)):
            istart[cols[p] + 1] += 1
        for c in range(nx):
            istart[c + 1] += istart[c]
        pos = istart[:-1].copy()
        inc_row = np.empty(len(cols), np.int64)
        inc_pos = np.empty(len(cols), np.int64)
        for r in range(nrow):
            for p in range(row_ptr[r], row_ptr[r + 1]):
                c = cols[p]
                inc_row[pos[c]] = r
                inc_pos[pos[c]] = p - row_ptr[r]
                pos[c] += 1
        indptr = np.zeros(nx + 1, np.int64)
        indices = np.empty(K, np.int64)
        slots = np.empty(K, np.int64)
        mark = np.full(nx, -1, np.int64)
        loc = np.empty(nx, np.int64)
        tmp = np.empty(nx, np.int64)
        # the widest row (a dense prior block): its distinct columns, sorted once, are merged into
        # every column it touches instead of being sorted again there
        wide = 0
        for r in range(nrow):
            if row_ptr[r + 1] - row_ptr[r] > row_ptr[wide + 1] - row_ptr[wide]:
                wide = r
        u0 = np.unique(cols[row_ptr[wide]:row_ptr[wide + 1]]) if nrow else np.zeros(0, np.int64)
        nnz = 0
        for c in range(nx):
            dense = False
            for t in range(istart[c], istart[c + 1]):
                if inc_row[t] == wide:
                    dense = True
            if dense:
                for q in range(len(u0)):
                    mark[u0[q]] = c
            m = 0
            for t in range(istart[c], istart[c + 1]):   # the column's rows: every column of its incident rows
                r = inc_row[t]
                if dense and r == wide:
                    continue
                for p in range(row_ptr[r], row_ptr[r + 1]):
                    rr = cols[p]
                    if mark[rr] != c:
                        mark[rr] = c
                        tmp[m] = rr
                        m += 1
            rws = np.sort(tmp[:m])
            if dense:                                    # merge the two sorted lists
                a = 0
                b = 0
                t = 0
                while a < len(u0) or b < m:
                    if b >= m or (a < len(u0) and u0[a] < rws[b]):
                        indices[nnz + t] = u0[a]
                        a += 1
                    else:
                        indices[nnz + t] = rws[b]
                        b += 1
                    t += 1
                m = t
            else:
                for t in range(m):
                    indices[nnz + t] = rws[t]
            for t in range(m):
                loc[indices[nnz + t]] = nnz + t
            for t in range(istart[c], istart[c + 1]):   # the slots of products [r, i, j] with c_j = c
                r = inc_row[t]
                j = inc_pos[t]
                w = row_ptr[r + 1] - row_ptr[r]
                base = kptr[r] + j
                for i in range(w):
                    slots[base + i * w] = loc[cols[row_ptr[r] + i]]
            nnz += m
            indptr[c + 1] = nnz
        return indptr, indices[:nnz].copy(), nnz, slots

    def _csc_pattern_rows(row_ptr, cols, nx):  # noqa: F811
        return _csc_pattern_rows_kernel(np.ascontiguousarray(row_ptr, np.int64), np.ascontiguousarray(cols, np.int64),
                                        int(nx))

    @numba.njit(cache=True, nogil=True)
    def _scatter_outer(data, slots, vw, v):  # noqa: F811
        m, k = v.shape
        p = 0
        for r in range(m):
            for i in range(k):
                a = vw[r, i]
                for j in range(k):
                    data[slots[p]] += a * v[r, j]
                    p += 1

    @numba.njit(cache=True, nogil=True)
    def _rows_matvec(y, c, vw, v, p):  # noqa: F811
        m, k = v.shape
        for r in range(m):
            s = 0.0
            for i in range(k):
                s += v[r, i] * p[c[r, i]]
            for i in range(k):
                y[c[r, i]] += vw[r, i] * s
