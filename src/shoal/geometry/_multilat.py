"""Place one point from ranges to known anchors (GPS-style multilateration)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

__all__ = ["Multilateration", "multilaterate", "trilaterate_linear"]


@dataclass(frozen=True)
class Multilateration:
    """Result of :func:`multilaterate`.

    Attributes
    ----------
    position : ndarray, shape (2,)
        Estimated (north, east), metres, in the anchors' frame.
    covariance : ndarray, shape (2, 2)
        ``(J^T J)^-1`` of the normalised residuals, m^2 (NaN when singular).
    cost : float
        Sum of squared normalised residuals (chi-square with ``n - 2`` dof
        when the sigmas are right).
    residuals : ndarray, shape (m,)
        Normalised residuals ``(predicted - measured) / sigma``.
    success : bool
        Whether the optimiser converged and the covariance is finite.
    nfev : int
        Function evaluations.
    message : str
        The optimiser's message, or why the point is not determined.
    """

    position: np.ndarray
    covariance: np.ndarray
    cost: float
    residuals: np.ndarray
    success: bool
    nfev: int
    message: str


def trilaterate_linear(anchors: np.ndarray, ranges_m: np.ndarray) -> np.ndarray:
    """Closed-form planar position from ranges to 3 or more anchors (linearised).

    Subtracting the first range equation from the others gives a linear
    system ``2 (a_k - a_0) . x = |a_k|^2 - |a_0|^2 - r_k^2 + r_0^2``, solved by
    least squares.  Exact for exact data and non-collinear anchors; a good
    starting point for :func:`multilaterate` otherwise.

    Parameters
    ----------
    anchors : ndarray, shape (m, 2)
        Anchor positions (north, east), metres; m >= 3.
    ranges_m : ndarray, shape (m,)
        Horizontal ranges to the anchors, metres.

    Returns
    -------
    ndarray, shape (2,)

    Examples
    --------
    >>> a = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    >>> x = np.array([3.0, 4.0])
    >>> np.round(trilaterate_linear(a, np.linalg.norm(a - x, axis=1)), 9)
    array([3., 4.])
    """
    a = np.asarray(anchors, dtype=float)
    r = np.asarray(ranges_m, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) != len(r) or len(a) < 3:
        raise ValueError(f"need anchors of shape (m, 2) with m >= 3 and m ranges; got {a.shape}, {r.shape}")
    m = 2.0 * (a[1:] - a[0])
    b = np.sum(a[1:] ** 2, axis=1) - np.sum(a[0] ** 2) - r[1:] ** 2 + r[0] ** 2
    x, *_ = np.linalg.lstsq(m, b, rcond=None)
    return x


def multilaterate(anchors: np.ndarray, ranges_m: np.ndarray, *, sigma_m=1.0, depth_diff_m=None,
                  x0: np.ndarray | None = None, loss: str = "linear", f_scale: float = 1.0) -> Multilateration:
    """Place a point from (slant) ranges to anchors with known positions.

    Solves ``min sum_k rho(((sqrt(|x - a_k|^2 + dz_k^2) - r_k) / sigma_k)^2)``
    with :func:`scipy.optimize.least_squares` and an analytic Jacobian.
    Anchors may repeat (moving anchors: one row per range, each at the
    anchor's position when that range was measured).

    Parameters
    ----------
    anchors : ndarray, shape (m, 2)
        (north, east) of the anchor for each range, metres.
    ranges_m : ndarray, shape (m,)
        Measured ranges, metres (slant ranges when ``depth_diff_m`` is given).
    sigma_m : float or ndarray, shape (m,)
        Range noise, standard deviation, metres.
    depth_diff_m : ndarray, shape (m,), optional
        Depth of the point minus depth of the anchor for each range, metres;
        None: ranges are horizontal.
    x0 : ndarray, shape (2,), optional
        Starting point; default: :func:`trilaterate_linear` (with horizontal
        ranges) when there are 3 or more distinct anchors, else the anchor
        centroid shifted by the mean range.
    loss : str
        Any ``least_squares`` loss (``"linear"``, ``"huber"``, ``"cauchy"``...).
    f_scale : float
        Residual scale (in sigmas) where a robust loss starts to bend.

    Returns
    -------
    Multilateration
        Never raises on non-convergence: ``success`` is False and ``message``
        says why (e.g. fewer than 3 distinct anchors: the point may be mirrored).

    Raises
    ------
    ValueError
        On mismatched shapes or non-positive sigmas.

    Examples
    --------
    >>> a = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    >>> x = np.array([3.0, 4.0])
    >>> res = multilaterate(a, np.linalg.norm(a - x, axis=1), sigma_m=0.1)
    >>> np.round(res.position, 6), res.success
    (array([3., 4.]), True)
    """
    a = np.asarray(anchors, dtype=float)
    r = np.asarray(ranges_m, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or r.shape != (len(a),):
        raise ValueError(f"anchors must have shape (m, 2) and ranges shape (m,); got {a.shape}, {r.shape}")
    sig = np.broadcast_to(np.asarray(sigma_m, dtype=float), r.shape)
    if np.any(~(sig > 0)):
        raise ValueError("sigma_m must be > 0")
    dz = np.zeros_like(r) if depth_diff_m is None else np.broadcast_to(np.asarray(depth_diff_m, float), r.shape)
    nan2 = np.full(2, np.nan)
    if len(r) < 2:
        return Multilateration(nan2, np.full((2, 2), np.nan), np.nan, np.zeros(len(r)), False, 0,
                               f"{len(r)} range(s): a planar point needs at least 3 ranges to distinct anchors")
    hr = np.sqrt(np.maximum(r * r - dz * dz, 0.0))
    distinct = np.unique(np.round(a, 6), axis=0)
    if x0 is None:
        if len(distinct) >= 3:
            x0 = trilaterate_linear(a, hr)
            if not np.all(np.isfinite(x0)):
                x0 = None
        if x0 is None:
            c = a.mean(axis=0)
            x0 = c + np.array([np.mean(hr), 0.0])
    x0 = np.asarray(x0, dtype=float)

    def fun(x):
        d = x - a
        rho = np.sqrt(np.sum(d * d, axis=1) + dz * dz)
        return (rho - r) / sig

    def jac(x):
        d = x - a
        rho = np.sqrt(np.sum(d * d, axis=1) + dz * dz)
        rho = np.where(rho > 1e-12, rho, 1e-12)
        return d / (rho * sig)[:, None]

    res = least_squares(fun, x0, jac=jac, method="trf", loss=loss, f_scale=f_scale, x_scale="jac",
                        ftol=1e-12, xtol=1e-12, gtol=1e-12)
    e = fun(res.x)
    j = jac(res.x)
    jtj = j.T @ j
    with np.errstate(all="ignore"):
        try:
            cond = np.linalg.cond(jtj)
        except np.linalg.LinAlgError:
            cond = np.inf
        cov = np.linalg.inv(jtj) if np.isfinite(cond) and cond < 1e12 else np.full((2, 2), np.nan)
    ok = bool(res.success) and bool(np.all(np.isfinite(cov)))
    msg = res.message
    if len(distinct) < 3:
        ok = False
        msg = f"ranges to only {len(distinct)} distinct anchor position(s): the point may be mirrored"
    return Multilateration(res.x, cov, float(e @ e), e, ok, int(res.nfev), msg)
