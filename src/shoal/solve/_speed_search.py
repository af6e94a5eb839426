"""Method 1's candidates on one window: {reflection} x rotation grid, dead-reckoned scan, full fits.

:func:`search_candidates` starts the window problem from the ranges-only shape
(classical MDS, :func:`_initial_shape`) x {as is, mirrored} x a grid of
rotations (:func:`_starts`), descends all starts at once in the dead-reckoned
model, refines one start per basin in the full window model, and clusters the
converged solutions (:func:`_cluster`).
"""

from __future__ import annotations

import numpy as np

from shoal.geometry import classical_mds, configuration_distance, reflect, rotation_matrix
from shoal.solve._batch import BatchWindow, RigidWindow, fit_compiled
from shoal.solve._constellation import _pair_ranges
from shoal.solve._fit import Fit
from shoal.solve._speed_options import SpeedOptions
from shoal.solve._window import Window
from shoal.solve.epochs import Epochs

__all__ = ["search_candidates"]


def _relative_nodes(win: Window, P: np.ndarray) -> np.ndarray:
    """Node positions relative to the origin, shape (n_nodes, n, 2) (nodes first)."""
    return np.swapaxes(P - P[win.origin][None], 0, 1)


def _cluster(win: Window, fits: list[Fit], tol: float) -> list[Fit]:
    """Greedy clustering, best (lowest chi-square) first."""
    order = sorted(range(len(fits)), key=lambda i: fits[i].chi2)
    reps: list[Fit] = []
    for i in order:
        f = fits[i]
        rel = _relative_nodes(win, f.P)
        if any(configuration_distance(rel, _relative_nodes(win, g.P), origin=win.origin) < tol for g in reps):
            continue
        reps.append(f)
    return reps


def _initial_shape(ep: Epochs, win: Window) -> np.ndarray:
    """Ranges-only shape of the window's robots (MDS of the mean horizontal ranges)."""
    k0, k1 = win.cycles
    m, c = _pair_ranges(ep, k0, k1)
    sub = m[np.ix_(win.robots, win.robots)]
    if np.any(~np.isfinite(sub)):
        from scipy.sparse.csgraph import shortest_path
        g = np.where(np.isfinite(sub), sub, 0.0)
        sub = shortest_path(g, directed=False)
        sub[~np.isfinite(sub)] = np.nanmax(sub[np.isfinite(sub)]) if np.isfinite(sub).any() else 10.0
    return classical_mds(sub)


#: iteration limit of the candidate fits (the constellation problem is small; see search_candidates)
_SEARCH_MAX_ITER = 300


def _starts(ep: Epochs, win: Window, n_rotations: int) -> np.ndarray:
    """First-node shapes (2 n_rotations, n, 2): the ranges-only shape x {as is, mirrored} x rotations."""
    X0 = _initial_shape(ep, win)
    X0 = X0 - X0[win.origin]
    th = 2 * np.pi * np.arange(n_rotations) / n_rotations
    return np.array([(reflect(X0) if refl else X0) @ rotation_matrix(t).T for refl in (False, True) for t in th])


def _cluster_shapes(X: np.ndarray, cost: np.ndarray, tol: float) -> list[int]:
    """Greedy clustering of first-node shapes (K, n, 2) by RMS distance, lowest cost first."""
    reps: list[int] = []
    for i in np.argsort(cost, kind="stable"):
        if reps:
            d = np.sqrt(np.mean(np.sum((X[reps] - X[i]) ** 2, axis=2), axis=1))
            if np.any(d < tol):
                continue
        reps.append(int(i))
    return reps


def search_candidates(ep: Epochs, win: Window, opts: SpeedOptions) -> tuple[list[Fit], list[Fit], int]:
    """Candidates on ``win``: {reflection} x rotation grid, dead-reckoned scan, then full fits.

    1. Every start of the covering grid (the ranges-only shape, as is and
       mirrored, at ``opts.n_rotations`` rotations) is refined in the
       *dead-reckoned* model (:class:`~shoal.solve._batch.RigidWindow`: each
       robot exactly on its speed-and-heading track, unknowns only the
       first-node shape, robust loss), all starts at once;
    2. the converged shapes are clustered (``opts.cluster_tol_m``): one start
       per basin;
    3. each basin's shape is refined in the full window model (per-node
       positions, heading offsets, outlier rejection, chi-square test) --
       :func:`~shoal.solve._batch.fit_compiled`, i.e. ``fit_window`` (with
       exact rotation steps) compiled end to end -- and the results
       clustered again.

    The dead-reckoned model's minima sit within the odometry noise of the
    full model's, so every full-model basin reached from the grid is still
    reached (``tests/test_solve_speed.py`` compares with the exhaustive
    multi-start), at a fraction of the cost: the expensive fit runs from a
    handful of basins instead of every start.

    Returns
    -------
    passed : list of Fit
        Distinct candidates passing the chi-square test, best first.
    distinct : list of Fit
        All distinct converged solutions (passed or not), best first.
    nfev : int
    """
    bw = BatchWindow(win)
    rw = RigidWindow(win, bw)
    Z, cost = rw.fit(rw.pack(_starts(ep, win, opts.n_rotations)), huber_k=opts.fit.huber_k)
    X = rw.shapes(Z)
    reps = _cluster_shapes(X, cost, opts.cluster_tol_m)
    X0 = np.stack([rw.to_x(X[i]) for i in reps], axis=1)
    # run to convergence: a fit stopped half-way along a flat valley is no candidate of its own
    # compiled per start (same iterates as fit_batch, tests/test_solve_speed.py): the constellation
    # problem is so small that the batched numpy solver's call overhead dominated the search cycle
    fits = fit_compiled(win, X0, opts.fit, max_iter=max(opts.fit.max_iter, _SEARCH_MAX_ITER), rotate=True)
    nfev = sum(f.nfev for f in fits)
    distinct = _cluster(win, fits, opts.cluster_tol_m)
    return [f for f in distinct if f.passed], distinct, nfev
