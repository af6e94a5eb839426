"""Whether a window's fit is accepted: its options, its result and the verdict, one test for every fit.

A candidate configuration is accepted when its normalised residuals pass the
chi-square test at significance ``FitOptions.chi2_alpha`` and it needed at most
``FitOptions.max_reject_frac`` of its ranges rejected as outliers.  Every fit
(:func:`shoal.solve._fit.fit_window`, the batched and compiled fits of
:mod:`shoal.solve._batch`) ends in :func:`verdict`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.stats import chi2 as _chi2

__all__ = ["Fit", "FitOptions", "chi2_limit", "verdict"]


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
    max_iter : int
        Iterations per refinement.
    """

    huber_k: float = 2.5
    reject_sigma: float = 4.0
    max_reject_frac: float = 0.1
    chi2_alpha: float = 1e-3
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


@lru_cache(maxsize=4096)
def chi2_limit(alpha: float, dof: int) -> float:
    """Chi-square acceptance limit at significance ``alpha`` for ``dof`` degrees of freedom (cached:
    scipy's ppf costs ~0.1 ms a call)."""
    return float(_chi2.ppf(1 - alpha, dof))


def verdict(win, x: np.ndarray, chi2: float, dof: int, limit: float, keep: np.ndarray, nfev: int,
             converged: bool, opts: FitOptions) -> Fit:
    """The :class:`Fit` of one converged start: the chi-square test (``chi2`` of the kept residuals against
    ``limit``, ``dof`` > 0) and at most ``opts.max_reject_frac`` of the ranges rejected (``keep`` False),
    with the reason when it fails -- the acceptance of
    :func:`~shoal.solve._fit.fit_window` and of the batched fits (``_batch``)."""
    R = win.n_ranges
    nr = int(R - keep.sum())
    passed = bool(dof > 0 and chi2 <= limit and nr <= opts.max_reject_frac * max(R, 1))
    why = "ok" if passed else (
        f"chi-square {chi2:.1f} > {limit:.1f} (dof {dof})" if chi2 > limit else
        f"{nr} of {R} ranges rejected" if nr > opts.max_reject_frac * R else f"dof {dof}")
    P, delta = win.unpack(x)
    return Fit(x, P, delta, chi2, dof, limit, keep, nr, nfev, converged, passed, why)
