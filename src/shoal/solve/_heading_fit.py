"""Method 2's fits and their judgement: one fit, settling, clustering, spread.

A :class:`~shoal.solve._heading_window.HeadingWindow` is fitted by the shared
Levenberg-Marquardt / Huber / outlier / chi-square machinery
(:func:`shoal.solve._fit.fit_window`); :func:`settle_fit` carries a fit
on to a local minimum; :func:`cluster_configurations` and :func:`group_fits`
group converged fits by their last-node configuration into :class:`Candidate`
objects; :func:`rotation_std`, :func:`relative_covariance`, :func:`last_motion`
and :func:`flocking_score` measure one fit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla

from shoal.solve._fit import Fit, FitOptions, fit_window
from shoal.solve._heading_window import HeadingWindow, _ucol

__all__ = ["cluster_configurations"]


def last_node_config(win: HeadingWindow, fit: Fit) -> np.ndarray:
    """(n, 2) last-node positions relative to the origin."""
    return fit.P[:, -1] - fit.P[win.origin, -1]


def cluster_configurations(Q: np.ndarray, link_m: float) -> np.ndarray:
    """Single-linkage clusters of configurations, labels 0..k-1.

    Two configurations (shape (n, 2) each, relative to the origin) are linked
    when their RMS distance over robots is at most ``link_m``; clusters are the
    connected components.  Large inputs are first binned on a lattice of
    ``link_m / 4`` (the global search returns up to millions of grid points).

    Parameters
    ----------
    Q : ndarray, shape (N, n, 2)
    link_m : float

    Returns
    -------
    ndarray of int, shape (N,)
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    Q = np.asarray(Q, float)
    N = len(Q)
    if N == 0:
        return np.zeros(0, np.int64)
    n = Q.shape[1]
    F = Q.reshape(N, -1)
    rad = link_m * np.sqrt(n)
    if N > 2000:
        cell = link_m / 4.0
        keys = np.floor(F / cell).astype(np.int64)
        uk, inv = np.unique(keys, axis=0, return_inverse=True)
        pts = (uk + 0.5) * cell
        rad = rad + cell * np.sqrt(F.shape[1])     # bins: a link may be up to a cell diagonal longer
    else:
        pts, inv = F, np.arange(N)
    tree = cKDTree(pts)
    pairs = tree.query_pairs(rad, output_type="ndarray")
    m = len(pts)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m)) if len(pairs) else \
        coo_matrix((m, m))
    _, lab = connected_components(g, directed=False)
    lab = lab[np.ravel(inv)]
    # relabel in order of first appearance
    _, first = np.unique(lab, return_index=True)
    order = np.argsort(first)
    remap = np.empty(len(order), np.int64)
    remap[order] = np.arange(len(order))
    return remap[lab]


@dataclass
class Candidate:
    """A cluster of converged solutions: the best fit plus the cluster's spread."""

    fit: Fit
    members: list
    extent_m: float
    rotation_std: float = float("inf")
    prior_score: float = 0.0
    win: "HeadingWindow" = None


def _radius(q: np.ndarray) -> float:
    """RMS distance (m) of a configuration's robots from its origin (``q`` relative to the origin)."""
    ok = np.all(np.isfinite(q), axis=1)
    return float(np.sqrt(np.mean(np.sum(q[ok] ** 2, axis=1)))) if ok.any() else float("inf")


def _rms(a, b):
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    return float(np.sqrt(np.mean(np.sum((a[ok] - b[ok]) ** 2, axis=1)))) if ok.any() else float("inf")


def group_fits(win: HeadingWindow, fits: list[Fit], link_m: float) -> list[Candidate]:
    """Cluster fits by last-node configuration; best (lowest chi-square) first, with extents."""
    if not fits:
        return []
    Q = np.array([last_node_config(win, f) for f in fits])
    lab = cluster_configurations(Q, link_m)
    out = []
    for k in range(lab.max() + 1):
        idx = np.flatnonzero(lab == k)
        best = min(idx, key=lambda i: fits[i].chi2)
        ext = max((_rms(Q[i], Q[best]) for i in idx), default=0.0)
        out.append(Candidate(fits[best], [fits[i] for i in idx], ext))
    out.sort(key=lambda c: c.fit.chi2)
    return out


def rotation_std(win: HeadingWindow, fit: Fit) -> float:
    """Std (rad) of the rotation of the last-node configuration, from ``(J^T J)^-1``."""
    m = win.range_mask(fit.keep).astype(float)
    e = win.residuals(fit.x)
    H, _ = win.normal_equations(fit.x, e, m)
    q = last_node_config(win, fit)
    S = float(np.sum(q * q))
    if S <= 0:
        return float("inf")
    ga = np.column_stack([-q[:, 1], q[:, 0]]) / S
    ga[win.origin] -= ga.sum(axis=0)
    a = win.last_node_map().T @ ga.ravel()
    try:
        c = sla.cho_factor(H + 1e-12 * np.eye(len(H)) * max(np.trace(H), 1.0), check_finite=False)
        var = float(a @ sla.cho_solve(c, a, check_finite=False))
    except (np.linalg.LinAlgError, ValueError):
        return float("inf")
    return float(np.sqrt(var)) if var > 0 else float("inf")


def relative_covariance(win: HeadingWindow, fit: Fit) -> np.ndarray:
    """Covariance (m^2) of each robot's last-node position relative to the origin, (n, 2, 2)."""
    m = win.range_mask(fit.keep).astype(float)
    H, _ = win.normal_equations(fit.x, win.residuals(fit.x), m)
    A = win.last_node_map()
    out = np.full((win.n, 2, 2), np.nan)
    try:
        c = sla.cho_factor(H, check_finite=False)
        C = A @ sla.cho_solve(c, A.T, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return out
    C = C.reshape(win.n, 2, win.n, 2)
    o = win.origin
    for i in range(win.n):
        out[i] = C[i, :, i, :] + C[o, :, o, :] - C[i, :, o, :] - C[o, :, i, :]
    out[o] = 0.0
    return out


def last_motion(win: HeadingWindow, fit: Fit) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's motion unknowns over the window's last interval and their covariance.

    Returns
    -------
    U : ndarray, shape (n, 2)
        ``model="along"``: speed along the compass heading and cross-track
        speed; ``"sign"``: velocity (north, east); m/s.
    cov : ndarray, shape (n, 2, 2)
        Their covariance (m^2/s^2) from ``(J^T J)^-1`` of the ranges the fit
        kept and the priors, not the speed bounds: a speed the ranges hardly
        see sits at a bound, and its active hinge row (``bound_tol_mps``)
        would claim it known to a few cm/s.  0 for an unknown held fixed, NaN
        when the normal matrix is singular.
    """
    m = win.range_mask(fit.keep).astype(float)
    m[win.n_obs:] = 0.0                                          # the hinge rows
    H, _ = win.normal_equations(fit.x, win.residuals(fit.x), m)
    U = win.split(win.theta(fit.x))[1][:, -1].copy()
    cols = win.colmap()[_ucol(win.n, win.M)[:, -1, :]]          # (n, 2) columns of x, -1 where fixed
    out = np.zeros((win.n, 2, 2))
    sel = cols[cols >= 0]
    try:
        c = sla.cho_factor(H, check_finite=False)
        S = sla.cho_solve(c, np.eye(len(H))[:, sel], check_finite=False)[sel]
    except (np.linalg.LinAlgError, ValueError):
        return U, np.full((win.n, 2, 2), np.nan)
    at = np.full(cols.shape, -1, np.int64)
    at[cols >= 0] = np.arange(len(sel))
    for i in range(win.n):
        for a in range(2):
            for b in range(2):
                if at[i, a] >= 0 and at[i, b] >= 0:
                    out[i, a, b] = S[at[i, a], at[i, b]]
    return U, out


def gauss_newton_step(win: HeadingWindow, fit: Fit, fopts: FitOptions, *, direction: bool = False):
    """``(decrement, step)`` of one full Gauss-Newton step at ``fit``.

    ``decrement = g^T H^-1 g``: the decrease of the objective (chi-square
    units) the step predicts, with ``H = J^T W J``, ``g = J^T W e`` of the
    fit's own objective (kept ranges, Huber weights at ``fopts.huber_k``, hinge
    and prior rows); ``step = max |H^-1 g|`` over the unknowns (m, m/s).  Both
    are zero at a stationary point.  On the slope of a flat valley the damped
    steps of Levenberg-Marquardt are tiny and its cost test stops the fit
    part-way down, while the full step still reaches down the valley (metres)
    and promises a decrease (``docs/method2.md``, global search).  ``H`` is
    regularised by ``1e-9`` of its diagonal, so a direction the data leave
    open (an undetermined rotation), along which the gradient vanishes,
    contributes nothing.  ``(inf, inf)`` when ``H`` cannot be factorised.
    ``direction=True``: ``(decrement, step, dx)`` with the step itself (``x - dx`` is the
    Gauss-Newton point; None when ``H`` cannot be factorised).
    """
    from shoal.solve._lsq import huber_weights
    e = win.residuals(fit.x)
    m = win.range_mask(fit.keep)
    w = huber_weights(e, fopts.huber_k) * m
    H, g = win.normal_equations(fit.x, e, w)
    d = np.diag(H).copy()
    d[d <= 0] = 1.0
    try:
        c = sla.cho_factor(H + np.diag(1e-9 * d), check_finite=False)
        dx = sla.cho_solve(c, g, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return (float("inf"), float("inf"), None) if direction else (float("inf"), float("inf"))
    dec, step = float(g @ dx), float(np.max(np.abs(dx), initial=0.0))
    if not (np.isfinite(dec) and np.isfinite(step)):
        dec, step, dx = float("inf"), float("inf"), None
    return (dec, step, dx) if direction else (dec, step)


def newton_decrement(win: HeadingWindow, fit: Fit, fopts: FitOptions) -> float:
    """The chi-square decrease one full Gauss-Newton step predicts at ``fit`` (:func:`gauss_newton_step`)."""
    return gauss_newton_step(win, fit, fopts)[0]


SETTLE_REL = 1e-7        # fraction of its chi-square a Gauss-Newton step may still promise at a minimum ...
SETTLE_ABS = 1e-10       # ... plus this (chi-square units): exact solutions have chi-square ~1e-20
SETTLE_MOVE = 1e-3       # or: a continuation moved no unknown by more than this (m, m/s)
SETTLE_ROUNDS = 30       # continuations of one refinement at most (was 4: in flat valleys fits still sliding after
                         # 4 were counted, 3-robot cases 6 and 68; settling them took up to 16, docs/method2.md) ...
SETTLE_ITER = 200        # ... of at most this many iterations each
SETTLE_LINE = 2.0 ** -np.arange(0, 21)   # fractions of the Gauss-Newton step tried when Levenberg-Marquardt is stuck


def _line_search(win: HeadingWindow, f: Fit, fopts: FitOptions):
    """A point down the Gauss-Newton direction from ``f`` with a lower objective, or None.

    Tried at the fractions ``SETTLE_LINE`` of the full step (1 down to 1e-6), the
    first that lowers the fit's objective (kept ranges, Huber at ``fopts.huber_k``,
    hinge and prior rows) wins; None also when that point moves no unknown by more
    than ``SETTLE_MOVE`` and lowers the objective by no more than
    ``SETTLE_REL * chi2 + SETTLE_ABS`` (numerical noise at a minimum).  Used where Levenberg-Marquardt stopped although
    the full step still promises a decrease: in a valley so flat that the
    Gauss-Newton step is tens of metres long, the damping has grown until the
    steps are below its step stop (measured, ``docs/method2.md``: the 3-robot
    case 3 of the equivalence run, a point at chi-square 0.054 promising 0.050,
    with a 49 m step, reported as a candidate 2.7 m from the 0.029 minimum).
    """
    from shoal.solve._lsq import _rho
    dec, _, dx = gauss_newton_step(win, f, fopts, direction=True)
    if dx is None or not dec > 0:
        return None
    m = win.range_mask(f.keep)
    c0 = _rho(win.residuals(f.x), fopts.huber_k, m)
    for t in SETTLE_LINE:
        x = f.x - t * dx
        c = _rho(win.residuals(x), fopts.huber_k, m)
        if np.isfinite(c) and c < c0 - 1e-12 * max(1.0, c0):
            small = t * float(np.max(np.abs(dx))) <= SETTLE_MOVE
            # a tiny move that still lowers the objective by more than rounding is a slope, not a minimum
            # (equivalence case 68: a point at chi-square 0.016 whose whole chi-square was its Newton
            # decrement, 10.6 m from the exact solution it slides to when continued)
            return None if small and c0 - c <= SETTLE_REL * f.chi2 + SETTLE_ABS else x
    return None


def settle_fit(win: HeadingWindow, f: Fit, fopts: FitOptions, rounds: int | None = None) -> Fit:
    """Continue a refinement until it is a local minimum: converged and stationary.

    Stationary: the full Gauss-Newton step promises at most ``SETTLE_REL * chi2 +
    SETTLE_ABS`` (:func:`newton_decrement`; relative, because on the floor of
    a valley of near-exact fits, chi-square 1e-5, a slope point has a
    decrement of 1e-5 too, and tight, because in a very flat valley a slope
    point 1.2 m from the minimum promised only 4e-6 of its chi-square).  A fit
    that is not is continued from its own solution by Levenberg-Marquardt
    without the relative cost-decrease stop (``ftol=0``; a step below 1e-4, no
    further descent or ``SETTLE_ITER`` iterations end it), on the fit's kept
    ranges, then re-fitted by :func:`~shoal.solve._fit.fit_window` (outlier verdicts,
    chi-square test); when that continuation moved no unknown by more than
    ``SETTLE_MOVE`` the fit is settled too.  The cost-decrease stop is what
    ends fits part-way down a flat valley: damped steps there are tiny and
    decrease the cost by less than 1e-4 relative (``docs/method2.md``).
    ``nfev`` of the returned fit counts every continuation.  A fit not settled
    after ``rounds`` continuations (default ``SETTLE_ROUNDS``, read at the
    call) is returned with ``converged=False`` and its message saying so (the
    caller decides; the multi-start still counts it when it passes).
    """
    from shoal.solve._lsq import levenberg_marquardt
    rounds = SETTLE_ROUNDS if rounds is None else int(rounds)
    nfev = f.nfev
    for k in range(rounds + 1):
        if f.converged and newton_decrement(win, f, fopts) <= SETTLE_REL * f.chi2 + SETTLE_ABS:
            return replace(f, nfev=nfev)
        if k == rounds:
            break
        r = levenberg_marquardt(win.residuals, None, f.x, normal=win.normal_equations, mask=win.range_mask(f.keep),
                                huber_k=fopts.huber_k, max_iter=SETTLE_ITER, xtol=1e-4, ftol=0.0)
        moved = float(np.max(np.abs(r.x - f.x), initial=0.0))
        f = fit_window(win, r.x, fopts, keep=f.keep)
        nfev += r.nfev + f.nfev
        if f.converged and moved <= SETTLE_MOVE:
            # stuck: settled only when the Gauss-Newton direction does not descend either
            x = _line_search(win, f, fopts)
            nfev += len(SETTLE_LINE)
            if x is None:
                return replace(f, nfev=nfev)
            f = fit_window(win, x, fopts, keep=f.keep)
            nfev += f.nfev
    return replace(f, nfev=nfev, converged=False, message=f.message + "; not settled")


def flocking_score(win: HeadingWindow, q: np.ndarray, x: np.ndarray | None = None) -> float:
    """Flocking prior: how unlike near neighbours move in a candidate (lower = likelier).

    In a flock, near robots align their velocities (Reynolds' alignment
    rule).  Headings alone cannot rank the usual ghosts: a rotated or
    mirrored configuration keeps every pairwise distance, so "alike headings
    close together" scores it the same as the truth.  The recovered speeds
    differ between candidates, though (a ghost turned by 180 deg needs
    speeds ``c - s``), so with ``x`` the score is the distance-weighted mean
    of ``|v_i - v_j|^2`` over pairs, ``v`` the last interval's velocity
    through water (m^2/s^2); without ``x``, the mean ``1 - cos`` of heading
    differences.  Weights ``exp(-d / median d)``.  Used only to rank
    candidates, never to reject one.
    """
    psi = win.heading_rad[:, -1]
    d = np.linalg.norm(q[:, None] - q[None], axis=2)
    iu = np.triu_indices(len(q), 1)
    dd = d[iu]
    if dd.size == 0:
        return 0.0
    w = np.exp(-dd / max(np.median(dd), 1e-6))
    if x is None:
        c = 1 - np.cos(psi[iu[0]] - psi[iu[1]])
    else:
        _, U = win.split(win.theta(x))
        if win.model == "along":
            v = U[:, -1, 0, None] * np.column_stack([np.cos(psi), np.sin(psi)])
        else:
            v = U[:, -1]
        c = np.sum((v[iu[0]] - v[iu[1]]) ** 2, axis=1)
    return float(np.sum(w * c) / np.sum(w))
