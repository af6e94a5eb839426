"""Whether a window's fit is accepted: its options, its result and the verdict, one test for every fit.

A candidate configuration is accepted when

1. its normalised residuals pass the chi-square test at significance
   ``FitOptions.chi2_alpha``,
2. it needed at most ``FitOptions.max_reject_frac`` of its ranges rejected as
   outliers, and
3. every robot's *own* residuals pass too (:func:`robot_consistency`): the
   rows that only that robot's data make (Method 1: its odometry, the
   displacement from its speed and heading between the window's nodes), each
   robot tested at ``chi2_alpha / n`` (Bonferroni over the window's ``n``
   robots) with the allowance ``FitOptions.robot_chi2_factor`` for the
   odometry's heavy tails.  The global test alone cannot see one robot placed wrong: a
   window of a few hundred ranges has a few hundred degrees of freedom, and a
   robot whose dead reckoning is off by metres (its heartbeats stopped while
   its neighbours kept ranging it, so its track was extrapolated) adds a few
   hundred to a chi-square whose limit is still above it.  Such a robot sits
   where its two ranging neighbours' ranges allow and its wrong track prefers
   -- the mirror image across their line -- and the fit must not be accepted.

Every fit (:func:`shoal.solve._fit.fit_window`, the batched and compiled fits
of :mod:`shoal.solve._batch`) ends in :func:`verdict`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.stats import chi2 as _chi2

__all__ = ["Fit", "FitOptions", "chi2_limit", "degrees_of_freedom", "robot_consistency", "verdict"]


@dataclass(frozen=True)
class FitOptions:
    """How a window is refined and accepted.

    Attributes
    ----------
    huber_k : float
        Huber threshold in sigmas (robust loss during refinement).
    reject_sigma : float
        A range whose normalised residual exceeds this after refinement is
        flagged as an outlier and excluded (then the window is refitted).
    max_reject_frac : float
        A candidate needing more than this fraction of its ranges rejected fails.
    chi2_alpha : float
        Significance of the chi-square acceptance test: a correct candidate
        is rejected with this probability when the sigmas are right.
    robot_chi2_factor : float
        A robot fails its own test (:func:`robot_consistency`) when its own
        residuals' chi-square exceeds this many times its Gaussian limit.
        Odometry errors have heavier tails than a Gaussian (a sharp turn or a
        hard acceleration between two heading and speed samples): in the
        simulator's default swarm (20 robots) a correct candidate's worst
        robot reaches chi-square 46-50 over 2 to 8 rows, 1.5 to 2.5 times its
        limit (19.8 for 2 rows, 33.5 for 8); in sparse200's wandering flock
        (4 deg/s) up to 5.6 times (seeds 1-20, every fit that passes the
        window's own test: ``python benchmarks/robot_residual_ratios.py``); a robot placed by a track extrapolated metres off
        reached 325 over 8 rows in a window of 3 robots (limit 28.9: 11
        times).  8 lies between the two (their geometric mean): at 4,
        sparse200's constellations of seeds 13 and 17 failed the test on a
        correct fit, merged cycles later, and the 20 seeds' window RMSE went
        from 0.394 to 0.406 m.  ``inf`` disables the per-robot test.
    max_iter : int
        Iterations per refinement.
    """

    huber_k: float = 2.5
    reject_sigma: float = 4.0
    max_reject_frac: float = 0.1
    chi2_alpha: float = 1e-3
    robot_chi2_factor: float = 8.0
    max_iter: int = 40


@dataclass(frozen=True)
class Fit:
    """One converged solution of a window problem."""

    x: np.ndarray
    P: np.ndarray          # (n, n_nodes, 2) node positions (origin at node 0 is (0, 0))
    delta: np.ndarray      # (n_intervals,) common heading offsets, rad
    chi2: float            # sum of squared normalised residuals of the kept residuals
    dof: int
    chi2_limit: float
    keep: np.ndarray       # (n_ranges,) ranges kept
    n_rejected: int
    nfev: int
    converged: bool
    passed: bool
    message: str
    robot_chi2: np.ndarray | None = None   # (n,) each robot's own residuals' chi-square (None: none tested)
    robot_limit: np.ndarray | None = None  # (n,) its limit (inf where the robot has no own rows)


@lru_cache(maxsize=4096)
def chi2_limit(alpha: float, dof: int) -> float:
    """Chi-square acceptance limit at significance ``alpha`` for ``dof`` degrees of freedom (cached:
    scipy's ppf costs ~0.1 ms a call)."""
    return float(_chi2.ppf(1 - alpha, dof))


def degrees_of_freedom(win, n_kept):
    """A window fit's degrees of freedom: its kept residual rows (``n_kept``, an int or an array of them)
    less its inequality rows (``win.n_inequality``: hinge rows are zero when satisfied, so they add to the
    chi-square when violated but not to the degrees of freedom) less its unknowns (``win.n_x``)."""
    return n_kept - win.n_inequality - win.n_x


def robot_consistency(win, e: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Each robot's own residuals against their chi-square limit: ``(chi2, limit)``, shape (n,) each.

    ``win.own_rows()`` names the robot that alone makes each residual row (-1
    for rows shared between robots: ranges, priors); a robot's statistic is the
    sum of its rows' squared normalised residuals ``e``, its limit the
    chi-square quantile at significance ``alpha / n`` (Bonferroni over the
    ``n`` robots with own rows) for as many degrees of freedom as it has rows.
    Counting every row as a degree of freedom ignores what the fit absorbed
    (a fitted residual is smaller than the noise), so the test errs towards
    accepting.  A robot without own rows gets limit ``inf``.  None when the
    window names no own rows (Method 2's windows).

    Parameters
    ----------
    win : window
        The window problem (``Window``: a robot's odometry rows are its own).
    e : ndarray, shape (win.n_res,)
        Normalised residuals at the fit.
    alpha : float
        Significance for all robots together.
    """
    own_rows = getattr(win, "own_rows", None)
    if own_rows is None:
        return None
    own = np.asarray(own_rows())
    n = int(win.n)
    sel = own >= 0
    stat = np.bincount(own[sel], weights=np.asarray(e)[sel] ** 2, minlength=n)[:n]
    rows = np.bincount(own[sel], minlength=n)[:n]
    m = max(int(np.sum(rows > 0)), 1)
    lim = np.array([chi2_limit(alpha / m, int(d)) if d > 0 else np.inf for d in rows])
    return stat, lim


def verdict(win, x: np.ndarray, chi2: float, dof: int, limit: float, keep: np.ndarray, nfev: int,
            converged: bool, opts: FitOptions, e: np.ndarray | None = None) -> Fit:
    """The :class:`Fit` of one converged start: the chi-square test (``chi2`` of the kept residuals against
    ``limit``, ``dof`` > 0), at most ``opts.max_reject_frac`` of the ranges rejected (``keep`` False) and
    every robot's own residuals within their limit (:func:`robot_consistency`; ``e``: the normalised
    residuals at ``x``, computed when not given), with the reason when it fails -- the acceptance of
    :func:`~shoal.solve._fit.fit_window` and of the batched fits (``_batch``)."""
    R = win.n_ranges
    nr = int(R - keep.sum())
    rc = None
    if hasattr(win, "own_rows") and np.isfinite(opts.robot_chi2_factor):
        rc = robot_consistency(win, win.residuals(x) if e is None else e, opts.chi2_alpha)
        rc = (rc[0], rc[1] * opts.robot_chi2_factor)
    bad = np.zeros(0, np.int64) if rc is None else np.flatnonzero(rc[0] > rc[1])
    passed = bool(dof > 0 and chi2 <= limit and nr <= opts.max_reject_frac * max(R, 1) and not bad.size)
    if passed:
        why = "ok"
    elif chi2 > limit:
        why = f"chi-square {chi2:.1f} > {limit:.1f} (dof {dof})"
    elif nr > opts.max_reject_frac * R:
        why = f"{nr} of {R} ranges rejected"
    elif bad.size:
        w = int(bad[np.argmax(rc[0][bad] - rc[1][bad])])
        why = (f"{bad.size} robot(s) fail their own residuals (worst: chi-square {rc[0][w]:.1f} > "
               f"{rc[1][w]:.1f}, its motion disagrees with its ranges)")
    else:
        why = f"dof {dof}"
    P, delta = win.unpack(x)
    return Fit(x, P, delta, chi2, dof, limit, keep, nr, nfev, converged, passed, why,
               None if rc is None else rc[0], None if rc is None else rc[1])
