"""The Method-1 window problem: node positions of each robot over a few cycles.

Unknowns: the horizontal position ``P[i, m]`` (north, east; m) of every robot
``i`` of the problem at every node time ``T_m`` (the cycle boundaries of the
window), plus one common heading offset ``delta_m`` per interval (rad).  Between nodes a
robot follows its dead-reckoned track ``DR_i`` with a correction that is
linear in time::

    p_i(t) = (1 - w) P[i, m] + w P[i, m+1] + DR_i(t) - (1 - w) DR_i(T_m) - w DR_i(T_m+1),
    w = (t - T_m) / (T_m+1 - T_m)

so each range is used at its own times (receiver at ``t_rx``, pinger at
``t_tx``) while the unknowns stay few.  Residuals, all normalised by their
standard deviation:

* range: ``(sqrt(|p_a(t_rx) - p_b(t_tx)|^2 + dz^2) - r) / sigma_r`` -- slant
  ranges are compared directly with the measured depth difference ``dz``, so
  no ``sqrt(r^2 - dz^2)`` of a noisy ``r < |dz|`` is ever taken;
* odometry: ``(P[i, m+1] - P[i, m] - R(delta_m) (DR_i(T_m+1) - DR_i(T_m))) / sigma_odo``,
  ``sigma_odo^2 = ((speed_noise_frac^2 + sigma_heading^2 + odo_frac^2) |D|^2 + floor^2) / 2`` per axis.

* prior: ``delta_m / sigma_delta``.

Gauge: the origin robot's position at the first node is fixed at (0, 0).
Rotation is left free: only the odometry (a NED-frame displacement) fixes it.

A water current needs no unknown here: it adds the same displacement to
every robot, and the node positions' common translation per node is free in
the ranges (they see only differences), so the fit absorbs a current exactly;
only the ~1/1500 s range timing sees it (millimetres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from shoal.noise import SensorNoise
from shoal.solve._csc import _csc_pattern_rows, _rows_matvec, _scatter_add, _scatter_outer
from shoal.solve._kernels import HAVE_NUMBA, accumulate_normal, mirror_lower
from shoal.solve.epochs import Epochs

__all__ = ["Window", "make_window"]

#: Window problems with at least this many unknowns assemble and factorise the normal
#: matrix sparse (below it, dense Cholesky is faster); ``benchmarks/bench_swarm.py``
#: measures both sides.
SPARSE_MIN_UNKNOWNS = 1200


@dataclass(frozen=True)
class Window:
    """Arrays of one window problem (local robot indices ``0..n-1``).

    Parameter vector ``x``: the free node positions (every ``P[i, m]`` but the
    origin's first node), then one common heading offset ``delta[m]`` (rad) per
    interval when ``sigma_delta > 0``.  Residual vector: ranges, odometry
    (robot-major, then interval, then axis), then the ``delta`` priors.
    """

    robots: np.ndarray        # (n,) global robot indices
    origin: int               # local index of the origin
    nodes_t: np.ndarray       # (M+1,)
    cycles: tuple[int, int]   # first and last cycle of the window
    # ranges
    gid: np.ndarray           # (R,) row in epochs.ranges
    a: np.ndarray
    b: np.ndarray
    ma: np.ndarray
    wa: np.ndarray
    mb: np.ndarray
    wb: np.ndarray
    dlt_a: np.ndarray         # (R, 2) intra-interval dead-reckoning wiggle
    dlt_b: np.ndarray
    r: np.ndarray
    dz: np.ndarray
    sig_r: np.ndarray
    # odometry
    drn: np.ndarray           # (n, M+1, 2) dead reckoning at the nodes
    sig_odo: np.ndarray       # (n, M)
    sigma_delta: float        # prior std of the common heading offset per interval (rad); 0: none
    rcycle: np.ndarray = None  # (R,) cycle of each range
    prior_L: np.ndarray = None   # (k, 2n) square-root information of the first-node prior
    prior_mu: np.ndarray = None  # (n, 2) prior mean of the first node (relative to the origin)

    @property
    def n(self) -> int:
        return len(self.robots)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_t)

    @property
    def n_ranges(self) -> int:
        return len(self.r)

    @property
    def n_delta(self) -> int:
        return self.n_nodes - 1 if self.sigma_delta > 0 else 0

    @property
    def n_p(self) -> int:
        return 2 * self.n * self.n_nodes - 2

    @property
    def n_x(self) -> int:
        return self.n_p + self.n_delta

    @property
    def n_prior(self) -> int:
        return 0 if self.prior_L is None else len(self.prior_L)

    @property
    def n_inequality(self) -> int:
        """Residual rows that are inequalities (none: every row is an observation)."""
        return 0

    @property
    def n_res(self) -> int:
        return self.n_ranges + 2 * self.n * (self.n_nodes - 1) + self.n_delta + self.n_prior

    def with_prior(self, L: np.ndarray, mu: np.ndarray) -> "Window":
        """This window with a prior ``|L (P[:, 0] - mu).ravel()|^2`` on the first node."""
        from dataclasses import replace
        return replace(self, prior_L=np.asarray(L, float), prior_mu=np.asarray(mu, float))

    # -- parameter vector <-> node positions ------------------------------------------
    def _free(self) -> np.ndarray:
        f = np.ones((self.n, self.n_nodes, 2), bool)
        f[self.origin, 0] = False
        return f

    def pack(self, P: np.ndarray, delta: np.ndarray | None = None) -> np.ndarray:
        """Parameter vector from node positions (translated so the origin's first node is 0)."""
        x = (P - P[self.origin, 0])[self._free()]
        d = np.zeros(self.n_delta) if delta is None or self.n_delta == 0 else np.asarray(delta)[:self.n_delta]
        return np.concatenate([x, d])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node positions (n, n_nodes, 2) and heading offsets (n_delta,) from ``x``."""
        P = np.zeros((self.n, self.n_nodes, 2))
        P[self._free()] = x[:self.n_p]
        return P, np.asarray(x[self.n_p:self.n_p + self.n_delta])

    def colmap(self) -> np.ndarray:
        """Column of each (robot, node, axis) entry of P in x (-1 when fixed)."""
        cm = np.full((self.n, self.n_nodes, 2), -1, np.int64)
        cm[self._free()] = np.arange(self.n_p)
        return cm

    def positions(self, P: np.ndarray, robot: np.ndarray, m: np.ndarray, w: np.ndarray,
                  dlt: np.ndarray) -> np.ndarray:
        """Positions of ``robot`` at times given by interval ``m`` and weight ``w`` (see module doc)."""
        return (1 - w)[:, None] * P[robot, m] + w[:, None] * P[robot, m + 1] + dlt

    def initial_from_shape(self, X: np.ndarray) -> np.ndarray:
        """Node positions from a shape at the first node, dead-reckoned forward.

        ``X`` (n, 2): each robot's position relative to the origin at ``T_0``.
        """
        X = np.asarray(X, float) - X[self.origin]
        return X[:, None, :] + self.drn - self.drn[:, :1, :]

    # -- residuals and Jacobian ----------------------------------------------------
    def _odo_parts(self, delta):
        D = np.diff(self.drn, axis=1)                                   # (n, M, 2)
        if self.n_delta:
            c, s = np.cos(delta), np.sin(delta)
            RD = np.stack([c * D[..., 0] - s * D[..., 1], s * D[..., 0] + c * D[..., 1]], axis=-1)
            dRD = np.stack([-s * D[..., 0] - c * D[..., 1], c * D[..., 0] - s * D[..., 1]], axis=-1)
            return RD, dRD
        return D, None

    def _range_args(self):
        """Contiguous range arrays for the compiled kernels (cached per window)."""
        if not hasattr(self, "_rargs"):
            f = np.ascontiguousarray
            object.__setattr__(self, "_rargs", (
                f(self.a, np.int64), f(self.ma, np.int64), f(self.wa, float), f(self.dlt_a, float),
                f(self.b, np.int64), f(self.mb, np.int64), f(self.wb, float), f(self.dlt_b, float),
                f(self.dz, float), f(self.r, float), f(self.sig_r, float)))
        return self._rargs

    def _colmap_cached(self) -> np.ndarray:
        if not hasattr(self, "_cm"):
            object.__setattr__(self, "_cm", self.colmap())
        return self._cm

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Normalised residuals, shape (n_res,)."""
        P, delta = self.unpack(x)
        if HAVE_NUMBA:
            er = np.empty(self.n_ranges)
            _range_residuals(P, *self._range_args(), er)
        else:
            pa = self.positions(P, self.a, self.ma, self.wa, self.dlt_a)
            pb = self.positions(P, self.b, self.mb, self.wb, self.dlt_b)
            d = pa - pb
            rho = np.sqrt(np.sum(d * d, axis=1) + self.dz * self.dz)
            er = (rho - self.r) / self.sig_r
        RD, _ = self._odo_parts(delta)
        eo = (P[:, 1:] - P[:, :-1] - RD) / self.sig_odo[:, :, None]
        out = [er, eo.ravel()]
        if self.n_delta:
            out.append(delta / self.sigma_delta)
        if self.n_prior:
            out.append(self.prior_L @ (P[:, 0] - self.prior_mu).ravel())
        return np.concatenate(out)

    def _pattern(self):
        if not hasattr(self, "_pat"):
            cm = self.colmap()
            rc = np.stack([cm[self.a, self.ma, 0], cm[self.a, self.ma, 1],
                           cm[self.a, self.ma + 1, 0], cm[self.a, self.ma + 1, 1],
                           cm[self.b, self.mb, 0], cm[self.b, self.mb, 1],
                           cm[self.b, self.mb + 1, 0], cm[self.b, self.mb + 1, 1]], axis=1)
            n, M = self.n, self.n_nodes - 1
            ii, mm, cc = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(M), np.arange(2), indexing="ij"))
            oc = [cm[ii, mm + 1, cc], cm[ii, mm, cc]]
            if self.n_delta:
                oc.append(self.n_p + mm)
            object.__setattr__(self, "_pat", (rc, np.stack(oc, axis=1), ii, mm, cc))
        return self._pat

    def _blocks(self, x: np.ndarray, ranges: bool = True):
        """Jacobian as row blocks: [(cols (m, k), vals (m, k))] for ranges, odometry, priors.

        ``ranges=False`` leaves the range block out (the compiled kernel adds it directly).
        """
        P, delta = self.unpack(x)
        rc, oc, ii, mm, cc = self._pattern()
        if ranges:
            pa = self.positions(P, self.a, self.ma, self.wa, self.dlt_a)
            pb = self.positions(P, self.b, self.mb, self.wb, self.dlt_b)
            d = pa - pb
            rho = np.sqrt(np.sum(d * d, axis=1) + self.dz * self.dz)
            g = d / (np.maximum(rho, 1e-9) * self.sig_r)[:, None]
            wa, wb = self.wa[:, None], self.wb[:, None]
            rv = np.concatenate([(1 - wa) * g, wa * g, -(1 - wb) * g, -wb * g], axis=1)
        s = self.sig_odo[ii, mm]
        ov = [1.0 / s, -1.0 / s]
        if self.n_delta:
            _, dRD = self._odo_parts(delta)
            ov.append(-dRD[ii, mm, cc] / s)
        ov = np.stack(ov, axis=1)
        out = []
        for c, v in (((rc, rv), (oc, ov)) if ranges else ((oc, ov),)):
            out.append((np.maximum(c, 0), np.where(c >= 0, v, 0.0)))
        if self.n_delta:
            out.append((self.n_p + np.arange(self.n_delta)[:, None],
                        np.full((self.n_delta, 1), 1.0 / self.sigma_delta)))
        if self.n_prior:
            c0 = self.colmap()[:, 0, :].ravel()
            c = np.broadcast_to(c0, self.prior_L.shape)
            out.append((np.maximum(c, 0), np.where(c >= 0, self.prior_L, 0.0)))
        return out

    def jacobian(self, x: np.ndarray) -> sp.csr_matrix:
        """Sparse Jacobian of :meth:`residuals`, shape (n_res, n_x)."""
        rows, cols, vals = [], [], []
        start = 0
        for c, v in self._blocks(x):
            m, k = c.shape
            rows.append(np.repeat(np.arange(start, start + m), k))
            cols.append(c.ravel())
            vals.append(v.ravel())
            start += m
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(self.n_res, self.n_x))

    @property
    def is_sparse(self) -> bool:
        """Whether :meth:`normal_equations` returns a sparse ``H`` (``n_x >= SPARSE_MIN_UNKNOWNS``)."""
        return self.n_x >= SPARSE_MIN_UNKNOWNS

    def normal_equations(self, x: np.ndarray, e: np.ndarray, w: np.ndarray):
        """``H = J^T W J`` and ``g = J^T W e`` without forming J (row-block kernel).

        ``H`` is a dense ndarray for small problems, a ``scipy.sparse.csc_matrix``
        with the same entries when ``n_x >= SPARSE_MIN_UNKNOWNS`` (each range
        touches 8 unknowns, so ``H`` has about 64 non-zeros per range and the
        cost grows with the number of ranges, not with ``n_x^2``).
        """
        if self.is_sparse:
            return self._normal_sparse(x, e, w)
        nx = self.n_x
        H = np.zeros((nx, nx))
        g = np.zeros(nx)
        if HAVE_NUMBA:   # the range rows straight from x (fused: positions, Jacobian, products)
            P, _ = self.unpack(x)
            R = self.n_ranges
            _range_normal(P, self._colmap_cached(), *self._range_args(),
                          np.ascontiguousarray(w[:R], float), np.ascontiguousarray(e[:R], float), H, g)
            blocks, start = self._blocks(x, ranges=False), R
        else:
            blocks, start = self._blocks(x), 0
        for c, v, ww, ee, is_prior in self._weighted_blocks(blocks, w, e, start):
            if is_prior:   # dense prior block: add directly
                cc = c[0]
                vw = v * ww[:, None]
                H[np.ix_(cc, cc)] += self._prior_gram(v, ww)
                np.add.at(g, cc, vw.T @ ee)
                continue
            accumulate_normal(H, g, c, v, ww, ee)
        return H, g

    def _weighted_blocks(self, blocks, w: np.ndarray, e: np.ndarray, start: int = 0):
        """The row blocks ``(c, v)`` of :meth:`_blocks` (the first at row ``start``), each with its rows'
        weights ``ww`` and residuals ``ee`` and whether it is the dense first-node prior block (the last):
        ``(c, v, ww, ee, is_prior)``."""
        last = len(blocks) - 1
        for bi, (c, v) in enumerate(blocks):
            m = len(c)
            yield c, v, w[start:start + m], e[start:start + m], bool(self.n_prior) and bi == last
            start += m

    def _prior_gram(self, v: np.ndarray, ww: np.ndarray) -> np.ndarray:
        """``v^T diag(ww) v`` of the prior rows ``v`` (k, 2n): ``v^T v`` once per window (set by
        :func:`prior_for` without the product), then only the rows whose weight is not 1 are
        corrected (a rank-few update; the fit keeps the prior's weights at 1, so only a mask would).

        ``v`` is always this window's prior block of :meth:`_blocks` (it depends on the window only).
        """
        if not hasattr(self, "_pgram"):
            object.__setattr__(self, "_pgram", v.T @ v)
        G = self._pgram
        d = ww - 1.0
        nz = np.flatnonzero(d)
        if nz.size:
            G = G + (v[nz].T * d[nz]) @ v[nz]
        return G

    def _sparse_pattern(self, blocks):
        """CSC structure of ``H`` (every block's entries and the diagonal) and each entry's slot."""
        if not hasattr(self, "_spat"):
            nx = self.n_x
            rows, widths, sizes = [], [], []
            for bi, (c, v) in enumerate(blocks):
                if self.n_prior and bi == len(blocks) - 1:
                    c = c[:1]    # the prior's products are those of one row of all node-0 columns
                rows.append(c.ravel())
                widths.append(np.full(len(c), c.shape[1], np.int64))
                sizes.append(len(c) * c.shape[1] ** 2)
            rows.append(np.arange(nx))             # the diagonal: one-column rows
            widths.append(np.ones(nx, np.int64))
            row_ptr = np.concatenate([[0], np.cumsum(np.concatenate(widths))])
            indptr, row, nnz, inv = _csc_pattern_rows(row_ptr, np.concatenate(rows), nx)
            slots = np.split(inv, np.cumsum(sizes))[:len(blocks)]
            object.__setattr__(self, "_spat", (indptr, row, nnz, slots))
            object.__setattr__(self, "_sdiag", inv[-nx:].copy())   # slot of each diagonal entry (keys appended last)
        return self._spat

    def _normal_sparse(self, x, e, w):
        nx = self.n_x
        blocks = self._blocks(x)
        indptr, indices, nnz, slots = self._sparse_pattern(blocks)
        data = np.zeros(nnz)
        g = np.zeros(nx)
        for bi, (c, v, ww, ee, is_prior) in enumerate(self._weighted_blocks(blocks, w, e)):
            vw = v * ww[:, None]
            if is_prior:
                cc = c[0]
                _scatter_add(data, slots[bi], self._prior_gram(v, ww).ravel())
                np.add.at(g, cc, vw.T @ ee)
                continue
            _scatter_outer(data, slots[bi], np.ascontiguousarray(vw), np.ascontiguousarray(v))
            g += np.bincount(c.ravel(), weights=(vw * ee[:, None]).ravel(), minlength=nx)
        H = sp.csc_matrix((data, indices, indptr), shape=(nx, nx))
        H.has_sorted_indices = True      # the pattern's rows are sorted within each column
        H._shoal_diag = self._sdiag      # where the diagonal is stored (read by _lsq.add_diagonal)
        return H, g

    def normal_operator(self, x: np.ndarray, e: np.ndarray, w: np.ndarray):
        """:meth:`normal_equations` for the LM solver: the sparse ``H`` as a
        :class:`~shoal.solve._lsq.NormalOperator` (products from the Jacobian's row blocks and the
        prior's dense block, by BLAS ``symv``: half the memory of a ``gemv``; the diagonal; the
        matrix assembled only when a factor is made).

        ``g`` is the same as :meth:`normal_equations`' (the same sums in the same order); a
        product ``H @ v`` equals the assembled matrix's to rounding.  Dense problems: as
        :meth:`normal_equations`.
        """
        if not self.is_sparse:
            return self.normal_equations(x, e, w)
        from shoal.solve._lsq import NormalOperator
        nx = self.n_x
        blocks = self._blocks(x)
        self._sparse_pattern(blocks)
        g = np.zeros(nx)
        diag = np.zeros(nx)
        parts, prior = [], None
        for c, v, ww, ee, is_prior in self._weighted_blocks(blocks, w, e):
            vw = v * ww[:, None]
            if is_prior:
                cc = c[0]
                G = self._prior_gram(v, ww)
                np.add.at(g, cc, vw.T @ ee)
                diag += np.bincount(cc, weights=np.diag(G), minlength=nx)
                prior = (cc, np.asfortranarray(G.T))   # symmetric: BLAS symv reads one triangle, no copy
                continue
            g += np.bincount(c.ravel(), weights=(vw * ee[:, None]).ravel(), minlength=nx)
            diag += np.bincount(c.ravel(), weights=(vw * v).ravel(), minlength=nx)
            parts.append((np.ascontiguousarray(c, np.int64), np.ascontiguousarray(vw), np.ascontiguousarray(v)))

        def matvec(p):
            y = np.zeros(nx)
            for c, vw, v in parts:
                _rows_matvec(y, c, vw, v, p)
            if prior is not None:
                cc, Gt = prior
                y += np.bincount(cc, weights=sla.blas.dsymv(1.0, Gt, p[cc], lower=0), minlength=nx)
            return y

        return NormalOperator((nx, nx), diag, matvec, lambda: self._normal_sparse(x, e, w)[0],
                              self._sparse_key(), self._spat[2]), g

    def _sparse_key(self):
        """:func:`shoal.solve._lsq._pattern_key` of the assembled sparse ``H`` (cached per window)."""
        if not hasattr(self, "_skey"):
            from shoal.solve._lsq import _pattern_key
            indptr, indices, nnz, _ = self._spat
            A = sp.csc_matrix((np.zeros(nnz), indices, indptr), shape=(self.n_x, self.n_x))   # as _normal_sparse builds it
            object.__setattr__(self, "_skey", _pattern_key(A))
        return self._skey

    def robust_rows(self) -> np.ndarray:
        """Residuals the Huber loss applies to: all but the first-node prior's rows.

        The prior is marginalised past information (its rows' basis is arbitrary), not a
        measurement that can be an outlier, so its rows keep weight 1 and only the matrix
        ``L^T L`` matters, not the choice of ``L``.
        """
        out = np.ones(self.n_res, bool)
        out[self.n_res - self.n_prior:] = False
        return out

    def own_rows(self) -> np.ndarray:
        """The robot (local index) that alone makes each residual row, -1 for shared rows, shape (n_res,).

        A robot's odometry rows are its own; ranges (two robots), the common
        heading offsets and the prior are shared.  The acceptance test checks
        each robot's own rows (:func:`shoal.solve._acceptance.robot_consistency`).
        """
        out = np.full(self.n_res, -1, np.int64)
        M = self.n_nodes - 1
        out[self.n_ranges:self.n_ranges + 2 * M * self.n] = np.repeat(np.arange(self.n), 2 * M)
        return out

    def range_mask(self, keep_ranges: np.ndarray) -> np.ndarray:
        """Residual mask from a per-range keep mask (odometry and priors always kept)."""
        return np.concatenate([np.asarray(keep_ranges, bool), np.ones(self.n_res - self.n_ranges, bool)])


def make_window(ep: Epochs, robots: np.ndarray, origin: int, k0: int, k1: int, *,
                noise: SensorNoise = SensorNoise(), exclude: np.ndarray | None = None) -> Window:
    """Build the window problem for cycles ``k0..k1`` and the given robots.

    Parameters
    ----------
    ep : Epochs
    robots : ndarray of int
        Global robot indices in the problem (must include ``origin``).
    origin : int
        Global index of the origin robot.
    k0, k1 : int
        First and last cycle of the window (inclusive).
    noise : SensorNoise
    exclude : ndarray of bool, shape (len(ep.ranges),), optional
        Ranges never to use (e.g. rejected earlier).
    """
    robots = np.asarray(robots, np.int64)
    loc = np.full(ep.n_robots, -1, np.int64)
    loc[robots] = np.arange(len(robots))
    nodes = ep.boundaries[k0:k1 + 2]
    M = len(nodes) - 1
    R = ep.ranges
    # per-range pieces that do not depend on the window (dead reckoning at both ends, depth
    # difference), computed once per cycle and reused by every window containing it
    parts = [_cycle_rows(ep, k) for k in range(k0, k1 + 1)]
    gid, dr_rx, dr_tx, dz = (np.concatenate([p[i] for p in parts]) for i in range(4))
    if len(parts) > 1 and np.any(np.diff(gid) < 0):   # ranges not stored cycle by cycle
        o = np.argsort(gid, kind="stable")
        gid, dr_rx, dr_tx, dz = gid[o], dr_rx[o], dr_tx[o], dz[o]
    sel = (loc[R.rx[gid]] >= 0) & (loc[R.tx[gid]] >= 0)
    if exclude is not None:
        sel &= ~exclude[gid]
    gid, dr_rx, dr_tx, dz = gid[sel], dr_rx[sel], dr_tx[sel], dz[sel]
    a, b = loc[R.rx[gid]], loc[R.tx[gid]]
    ta, tb = R.t_rx[gid], R.t_tx[gid]

    def seg(t):
        m = np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, M - 1)
        w = (t - nodes[m]) / (nodes[m + 1] - nodes[m])
        return m, w

    ma, wa = seg(ta)
    mb, wb = seg(tb)
    drn = ep.dead_reckon(robots[:, None], nodes[None, :])           # (n, M+1, 2)
    if not np.all(np.isfinite(drn)):
        bad = robots[~np.all(np.isfinite(drn), axis=(1, 2))]
        raise ValueError("method 'speed' needs speed and heading from every robot; robot(s) "
                         f"{', '.join(str(int(ep.ids[i])) for i in bad)} report none")

    def wiggle(li, dr, m, w):
        return dr - (1 - w)[:, None] * drn[li, m] - w[:, None] * drn[li, m + 1]

    dlt_a = wiggle(a, dr_rx, ma, wa)
    dlt_b = wiggle(b, dr_tx, mb, wb)
    r = R.r[gid]
    frac = np.clip(np.abs(dz) / np.maximum(r, 1e-6), 0, 1)
    sig_r = np.sqrt(noise.range_noise_m ** 2 + 2 * (frac * noise.depth_noise_m) ** 2
                    + (noise.range_scale_frac * r) ** 2)
    D = np.linalg.norm(np.diff(drn, axis=1), axis=2)                # (n, M)
    var = interval_odometry_variance_m2(ep, noise, robots, nodes, D)
    if ep.move_check is not None and ep.has_moves():   # the movement vectors' share of each interval
        cov = ep.move_coverage(robots[:, None], nodes[None, :-1], nodes[None, 1:])
        cut = ep.move_split(robots[:, None], nodes[None, :])
        var = ((1.0 - cov + noise.move_split * (cut[:, :-1] + cut[:, 1:])) * var
               + cov * (noise.move_frac ** 2 * D * D + noise.move_floor_m ** 2))
    sig_odo = np.sqrt(var / 2.0)
    return Window(robots, int(loc[origin]), nodes, (k0, k1), gid, a, b, ma, wa, mb, wb, dlt_a, dlt_b,
                  r, dz, sig_r, drn, sig_odo, float(np.deg2rad(noise.sigma_common_heading_deg)),
                  rcycle=R.cycle[gid])


def interval_odometry_variance_m2(ep: Epochs, noise: SensorNoise, robots: np.ndarray, nodes: np.ndarray,
                                  distance_m: np.ndarray) -> np.ndarray:
    """Variance (m^2, both axes together) of each robot's dead reckoning over each interval between ``nodes``.

    :meth:`SensorNoise.odometry_variance_m2` of the displacement
    ``distance_m`` (m, shape ``(n, M)``: robot ``robots[i]`` over ``[nodes[m],
    nodes[m + 1])``, s), whose model error (``odo_frac``, ``odo_floor_m``) is
    that of one heading and speed sample per interval: an interval its robot
    sampled ``n`` times is ``n`` dead reckonings of a fraction of it, each
    closer to the motion, so it is divided by ``n`` (at least 1, at most
    ``odo_samples_max``).  The window's odometry rows are normalised with it
    (:func:`make_window`), and a robot carried on its track adds it up
    (:class:`~shoal.solve._speed.SpeedStepper`).
    """
    n_samples = np.clip(ep.motion_samples(robots, nodes), 1, max(1, noise.odo_samples_max))
    return noise.odometry_variance_m2(distance_m) / n_samples


def _cycle_rows(ep: Epochs, k: int):
    """Ranges of cycle ``k``: (row in ``ep.ranges``, dead reckoning of the receiver at ``t_rx``
    and of the pinger at ``t_tx`` (m), depth difference receiver - pinger (m)), cached on ``ep``."""
    key = ("window_rows", int(k))
    c = ep._cache.get(key)
    if c is None:
        R = ep.ranges
        gid = np.flatnonzero(R.cycle == k)
        rx, tx, ta, tb = R.rx[gid], R.tx[gid], R.t_rx[gid], R.t_tx[gid]
        c = (gid, ep.dead_reckon(rx, ta).reshape(-1, 2), ep.dead_reckon(tx, tb).reshape(-1, 2),
             ep.depth(rx, ta) - ep.depth(tx, tb))
        ep._cache[key] = c
    return c


def marginal_prior(win: Window, x: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Information on the second node left by dropping the window's first cycle.

    Fixed-lag smoothing: the factors that touch only the first interval (its
    cycle's ranges, its odometry, its heading offset, and this window's own
    prior) are kept as a Gaussian prior on node 1 by marginalising node 0 out
    (Schur complement), so information -- in particular on the rotation --
    accumulates over the whole track instead of being forgotten with the
    window.  Computed without a gauge (all robots' node-0 and node-1
    positions free): the result is invariant to a common translation.

    Returns
    -------
    robots : ndarray of int, shape (n,)
        Global robot indices (the window's).
    Lambda : ndarray, shape (2n, 2n)
        Information matrix on node-1 positions, (robot, axis) order, 1/m^2.
    mu : ndarray, shape (n, 2)
        Node-1 positions relative to the origin (the prior mean).
    """
    n = win.n
    P, delta = win.unpack(x)
    nv = 4 * n + 1                        # node 0, node 1, delta_0

    def col(robot, node, axis):
        return node * 2 * n + 2 * robot + axis

    rows_c, rows_v = [], []
    sel = (win.rcycle == win.cycles[0]) & keep & (win.ma == 0) & (win.mb == 0)
    if sel.any():
        a, b, wa, wb = win.a[sel], win.b[sel], win.wa[sel], win.wb[sel]
        pa = win.positions(P, a, win.ma[sel], wa, win.dlt_a[sel])
        pb = win.positions(P, b, win.mb[sel], wb, win.dlt_b[sel])
        d = pa - pb
        rho = np.sqrt(np.sum(d * d, axis=1) + win.dz[sel] ** 2)
        g = d / (np.maximum(rho, 1e-9) * win.sig_r[sel])[:, None]
        cols = np.stack([col(a, 0, 0), col(a, 0, 1), col(a, 1, 0), col(a, 1, 1),
                         col(b, 0, 0), col(b, 0, 1), col(b, 1, 0), col(b, 1, 1)], axis=1)
        vals = np.concatenate([(1 - wa)[:, None] * g, wa[:, None] * g, -(1 - wb)[:, None] * g,
                               -wb[:, None] * g], axis=1)
        rows_c.append(cols)
        rows_v.append(vals)
    # odometry of interval 0 (with the common heading offset delta_0)
    D = win.drn[:, 1] - win.drn[:, 0]
    s = win.sig_odo[:, 0]
    i = np.arange(n)
    for ax in (0, 1):
        cols = [col(i, 1, ax), col(i, 0, ax)]
        vals = [1.0 / s, -1.0 / s]
        if win.n_delta:
            c, sn = np.cos(delta[0]), np.sin(delta[0])
            dRD = (-sn * D[:, 0] - c * D[:, 1]) if ax == 0 else (c * D[:, 0] - sn * D[:, 1])
            cols.append(np.full(n, 4 * n))
            vals.append(-dRD / s)
        rows_c.append(np.stack(cols, axis=1))
        rows_v.append(np.stack(vals, axis=1))
    # J^T J of these rows, summed sparse (COO duplicates add up) and made dense once
    ii = np.concatenate([np.broadcast_to(c[:, :, None], c.shape + (c.shape[1],)).ravel() for c in rows_c])
    jj = np.concatenate([np.broadcast_to(c[:, None, :], c.shape[:1] + (c.shape[1], c.shape[1])).ravel()
                         for c in rows_c])
    vv = np.concatenate([(v[:, :, None] * v[:, None, :]).ravel() for v in rows_v])
    Hs = sp.coo_matrix((vv, (ii, jj)), shape=(nv, nv)).tocsr()   # summed sparse; only its blocks made dense
    m = np.r_[np.arange(2 * n), 4 * n]
    k = np.arange(2 * n, 4 * n)
    Hm = Hs[m]
    Hmm = Hm[:, m].toarray()
    Hmk = Hm[:, k].toarray()
    Hkk = Hs[k][:, k].toarray()
    Hmm[-1, -1] += 1.0 / win.sigma_delta ** 2 if win.n_delta else 1.0     # row 4n: delta_0
    if win.n_prior:
        Hmm[:2 * n, :2 * n] += _prior_info(win)
    try:   # Hmm is positive definite (node 0's odometry terms): Schur complement by Cholesky
        Lam = _schur_dense(Hmm, Hmk, Hkk)
    except np.linalg.LinAlgError:
        Lam = Hkk - Hmk.T @ np.linalg.solve(Hmm, Hmk)
        Lam = 0.5 * (Lam + Lam.T)
    mu = P[:, 1] - P[win.origin, 1]
    return win.robots.copy(), Lam, mu


def _schur_dense(Hmm: np.ndarray, Hmk: np.ndarray, Hkk: np.ndarray) -> np.ndarray:
    """``Hkk - Hmk^T Hmm^-1 Hmk`` by Cholesky, one triangular solve and BLAS syrk (symmetric result).

    Raises ``np.linalg.LinAlgError`` when ``Hmm`` is not positive definite.
    """
    C = np.linalg.cholesky(Hmm)
    Wk = sla.solve_triangular(C, Hmk, lower=True, check_finite=False)
    # Hkk - Wk^T Wk by BLAS syrk (one triangle: half the products of a gemm), then mirrored
    R = sla.blas.dsyrk(-1.0, Wk.T, beta=1.0, c=Hkk.T, trans=0, lower=1)
    return mirror_lower(R)


def _prior_info(win: Window) -> np.ndarray:
    """``L^T L`` of the window's first-node prior, (2n, 2n) in (robot, axis) order.

    The normal equations keep ``v^T v`` of the prior rows as the solver sees them (the
    origin's two fixed columns zeroed, :meth:`Window._prior_gram`); when it is there only
    the origin's rows and columns are recomputed instead of the whole ``2n x 2n x k`` product.
    """
    L = win.prior_L
    G = getattr(win, "_pgram", None)
    if G is None or G.shape != (L.shape[1], L.shape[1]):
        return L.T @ L
    G = G.copy()
    oc = [2 * win.origin, 2 * win.origin + 1]
    col = L.T @ L[:, oc]
    G[:, oc] = col
    G[oc, :] = col.T
    return G


def _solve_psd(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A^-1 B`` for a symmetric positive semi-definite ``A``, by its pseudo-inverse where singular.

    Marginalising robots out of an information matrix (a Schur complement)
    meets a singular block when the prior says nothing about some direction
    of the robots dropped (e.g. a robot whose every range was rejected).  For
    a positive semi-definite matrix the columns of ``B`` then lie in the range
    of ``A``, and the pseudo-inverse gives the exact marginal: the direction
    without information contributes nothing.
    """
    try:
        return np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(0.5 * (A + A.T))
        ok = w > 1e-12 * max(float(w.max()), 1e-300)
        return V[:, ok] @ ((V[:, ok].T @ B) / w[ok][:, None])


def prior_for(win: Window, robots: np.ndarray, Lam: np.ndarray, mu: np.ndarray) -> Window:
    """``win`` with the prior (from :func:`marginal_prior`) mapped onto its robots.

    Robots of the prior missing from ``win`` are marginalised out; robots of
    ``win`` without prior get none.  The translation null space of ``Lam``
    is dropped, so only relative positions (and the rotation) are constrained:
    the prior's ``2c - 2`` rows (``c`` robots in common) are a square root of
    the information matrix (:func:`_prior_root`), and its rows keep weight 1 in
    the robust fit (:meth:`Window.robust_rows`), so only ``L^T L`` matters.
    """
    gl = {int(g): i for i, g in enumerate(robots)}
    common = [(j, gl[int(g)]) for j, g in enumerate(win.robots) if int(g) in gl]
    if len(common) < 2:
        return win
    keep_old = np.array([o for _, o in common])
    drop_old = np.setdiff1d(np.arange(len(robots)), keep_old)
    kv = np.stack([2 * keep_old, 2 * keep_old + 1], axis=1).ravel()
    if drop_old.size:
        dv = np.stack([2 * drop_old, 2 * drop_old + 1], axis=1).ravel()
        A = Lam[np.ix_(kv, kv)] - Lam[np.ix_(kv, dv)] @ _solve_psd(Lam[np.ix_(dv, dv)], Lam[np.ix_(dv, kv)])
        A = 0.5 * (A + A.T)
    else:   # the prior's robots in the prior's order (tracking the same robots): the matrix itself, no copy
        A = Lam if np.array_equal(kv, np.arange(len(Lam))) else Lam[np.ix_(kv, kv)]
        A = A if _is_symmetric(A) else 0.5 * (A + A.T)
    n = win.n
    new = np.array([j for j, _ in common])
    nv_ = np.stack([2 * new, 2 * new + 1], axis=1).ravel()
    Lc, Gc = _prior_root(A)
    prefix = np.array_equal(nv_, np.arange(len(nv_)))   # the common robots first, in order (joiners after)
    if prefix and len(nv_) == 2 * n:
        L = Lc
    else:
        L = np.zeros((len(Lc), 2 * n))
        if prefix:
            L[:, :len(nv_)] = Lc
        else:
            L[:, nv_] = Lc
    m = np.zeros((n, 2))
    m[new] = mu[keep_old] - mu[gl[int(win.robots[win.origin])]] if int(win.robots[win.origin]) in gl else mu[keep_old]
    out = win.with_prior(L, m)
    # the normal matrix's prior block v^T v (origin columns zeroed, Window._prior_gram) is L^T L,
    # known here without the (2n, k, 2n) product
    if prefix and len(nv_) == 2 * n:
        G = Gc
    else:
        G = np.zeros((2 * n, 2 * n))
        if prefix:
            G[:len(nv_), :len(nv_)] = Gc
        else:
            G[np.ix_(nv_, nv_)] = Gc
    oc = [2 * win.origin, 2 * win.origin + 1]
    G[oc, :] = 0.0
    G[:, oc] = 0.0
    object.__setattr__(out, "_pgram", G)
    return out


def _is_symmetric(A: np.ndarray) -> bool:
    """Whether square ``A`` equals its transpose exactly (then ``0.5 * (A + A.T)`` is ``A`` itself)."""
    return bool(np.array_equal(A, A.T))


#: Relative threshold below which an eigenvalue of the prior's information is taken as zero
#: (:func:`_prior_root_eigh`); a Cholesky pivot this small sends :func:`_prior_root` there.
PRIOR_RANK_RTOL = 1e-9


def _prior_root(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``L`` (k, 2c) with ``L^T L = A`` for a translation-invariant information ``A`` (2c, 2c); and ``L^T L``.

    ``A`` (robot, axis) order annihilates the common translations ``t_x = (1, 0, 1, 0, ...)``
    and ``t_y`` (it comes from ranges, odometry and earlier priors, all translation free).
    Then ``z^T A z = y^T A_rr y`` with ``y`` the positions relative to the first robot and
    ``A_rr`` the block of the other robots, so a Cholesky factor ``A_rr = C C^T`` gives
    ``L = C^T S`` (``S``: ``z -> y``): ``2c - 2`` rows, the rank of ``A`` with its
    translation null space removed -- the same rows :func:`_prior_root_eigh` keeps when no
    other eigenvalue falls below its threshold, at a fraction of the cost (a Cholesky of
    ``2c - 2`` unknowns instead of a ``2c x 2c`` eigendecomposition).  Where ``A_rr`` is not
    clearly positive definite (a Cholesky pivot below ``PRIOR_RANK_RTOL`` of the largest
    diagonal entry, e.g. a robot the prior knows nothing about) or ``A`` does not annihilate
    the translations (row sums above 1e-8 of it), the eigendecomposition decides the rank.
    The second output ``L^T L`` is ``S^T A_rr S`` (sums of ``A_rr``'s blocks, no product).
    """
    Arr = A[2:, 2:]
    if not len(Arr):
        return np.zeros((0, len(A))), np.zeros_like(A)
    scale = max(float(np.max(np.abs(np.diag(A)))), 1e-300)
    if np.max(np.abs(A.reshape(len(A), -1, 2).sum(axis=1))) > 1e-8 * scale:
        return _prior_root_eigh(A)     # not translation invariant: let the eigenvalues decide
    try:
        C = np.linalg.cholesky(Arr)
    except np.linalg.LinAlgError:
        return _prior_root_eigh(A)
    dg = np.diag(C)
    if dg.min() ** 2 <= PRIOR_RANK_RTOL * scale:
        return _prior_root_eigh(A)
    L = np.empty((len(Arr), len(A)))
    L[:, 2:] = C.T
    Ct = C.T.reshape(len(Arr), -1, 2)
    L[:, :2] = -Ct.sum(axis=1)     # the first robot: minus the others (relative coordinates)
    G = np.empty_like(A)
    G[2:, 2:] = Arr
    r = Arr.reshape(len(Arr), -1, 2).sum(axis=1)      # (2c - 2, 2): each row's sum per axis
    G[2:, :2] = -r
    G[:2, 2:] = -r.T
    G[:2, :2] = r.reshape(-1, 2, 2).sum(axis=0)
    return L, G


def _prior_root_eigh(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``L = sqrt(w) V^T`` of the eigenvalues ``w`` of ``A`` above ``PRIOR_RANK_RTOL`` of the largest; ``L^T L``.

    The general square root (any positive semi-definite ``A``), and the reference the Cholesky
    path of :func:`_prior_root` is tested against (tests/test_scale.py).
    """
    w, V = np.linalg.eigh(A)
    ok = w > PRIOR_RANK_RTOL * max(w.max(), 1e-300)
    L = np.sqrt(w[ok])[:, None] * V[:, ok].T
    return L, L.T @ L


# ---------------------------------------------------------------------------------------
# compiled range rows (numba; the numpy paths above are the reference and the fallback)

if HAVE_NUMBA:  # pragma: no branch
    import numba

    @numba.njit(cache=True, nogil=True)
    def _range_residuals(P, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, out):
        for q in range(len(r)):
            i, j, m, k = a[q], b[q], ma[q], mb[q]
            d0 = ((1 - wa[q]) * P[i, m, 0] + wa[q] * P[i, m + 1, 0] + dlta[q, 0]
                  - (1 - wb[q]) * P[j, k, 0] - wb[q] * P[j, k + 1, 0] - dltb[q, 0])
            d1 = ((1 - wa[q]) * P[i, m, 1] + wa[q] * P[i, m + 1, 1] + dlta[q, 1]
                  - (1 - wb[q]) * P[j, k, 1] - wb[q] * P[j, k + 1, 1] - dltb[q, 1])
            out[q] = (np.sqrt(d0 * d0 + d1 * d1 + dz[q] * dz[q]) - r[q]) / sig[q]

    @numba.njit(cache=True, nogil=True)
    def _range_row(P, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, sig, q, cols, vals):
        """Columns (-1: a fixed unknown) and whitened Jacobian of range row ``q`` into ``cols, vals`` (8)."""
        i, j, m, k = a[q], b[q], ma[q], mb[q]
        d0 = ((1 - wa[q]) * P[i, m, 0] + wa[q] * P[i, m + 1, 0] + dlta[q, 0]
              - (1 - wb[q]) * P[j, k, 0] - wb[q] * P[j, k + 1, 0] - dltb[q, 0])
        d1 = ((1 - wa[q]) * P[i, m, 1] + wa[q] * P[i, m + 1, 1] + dlta[q, 1]
              - (1 - wb[q]) * P[j, k, 1] - wb[q] * P[j, k + 1, 1] - dltb[q, 1])
        rho = np.sqrt(d0 * d0 + d1 * d1 + dz[q] * dz[q])
        s = 1.0 / (max(rho, 1e-9) * sig[q])
        g0, g1 = d0 * s, d1 * s
        cols[0], cols[1], cols[2], cols[3] = cm[i, m, 0], cm[i, m, 1], cm[i, m + 1, 0], cm[i, m + 1, 1]
        cols[4], cols[5], cols[6], cols[7] = cm[j, k, 0], cm[j, k, 1], cm[j, k + 1, 0], cm[j, k + 1, 1]
        vals[0], vals[1] = (1 - wa[q]) * g0, (1 - wa[q]) * g1
        vals[2], vals[3] = wa[q] * g0, wa[q] * g1
        vals[4], vals[5] = -(1 - wb[q]) * g0, -(1 - wb[q]) * g1
        vals[6], vals[7] = -wb[q] * g0, -wb[q] * g1

    @numba.njit(cache=True, nogil=True)
    def _add_row(H, g, cols, vals, nv, wq, eq):
        """``H += wq v v^T``, ``g += wq v eq`` over the first ``nv`` columns of one row (-1 skipped)."""
        for u in range(nv):
            cu = cols[u]
            if cu < 0:
                continue
            vu = vals[u] * wq
            g[cu] += vu * eq
            for v in range(nv):
                cv = cols[v]
                if cv >= 0:
                    H[cu, cv] += vu * vals[v]

    @numba.njit(cache=True, nogil=True)
    def _range_normal(P, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, r, sig, w, e, H, g):
        cols = np.empty(8, np.int64)
        vals = np.empty(8)
        for q in range(len(r)):
            wq = w[q]
            if wq == 0.0:
                continue
            _range_row(P, cm, a, ma, wa, dlta, b, mb, wb, dltb, dz, sig, q, cols, vals)
            _add_row(H, g, cols, vals, 8, wq, e[q])
