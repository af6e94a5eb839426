"""One robot's dead reckoning from its heading and speed samples, with its Jacobian.

The same interpolation as :meth:`shoal.solve.epochs.Epochs.dead_reckon`,
differentiated with respect to every sample, for the sample-level bound.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["dead_reckon_track"]

#: Gauss-Legendre nodes and weights on [0, 1] for the dead-reckoning integrals.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X, _GL_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W


def dead_reckon_track(t_s, heading_rad, speed_mps, t_query) -> tuple[np.ndarray, np.ndarray]:
    """One robot's dead reckoning from its samples, and its Jacobian.

    Heading and speed are linear between samples (the heading already
    unwrapped) and held before the first and after the last, as in
    :meth:`shoal.solve.epochs.Epochs.dead_reckon`; each interval's integral
    by 8-point Gauss-Legendre quadrature.

    Parameters
    ----------
    t_s : ndarray, shape (K,)
        Sample times, increasing, seconds.
    heading_rad : ndarray, shape (K,)
        Heading at each sample, radians clockwise from north, unwrapped.
    speed_mps : ndarray, shape (K,)
        Speed at each sample, m/s.
    t_query : ndarray, shape (m,)
        Times, seconds.

    Returns
    -------
    X : ndarray, shape (m, 2)
        (north, east) displacement from the position at ``t_s[0]``, metres.
    dX : ndarray, shape (m, 2, 2K)
        Its derivatives with respect to ``(heading_0..K-1, speed_0..K-1)``
        (m/rad, s).
    """
    t = np.asarray(t_s, float)
    psi = np.asarray(heading_rad, float)
    s = np.asarray(speed_mps, float)
    tq = np.asarray(t_query, float)
    K = len(t)
    if K == 0 or psi.shape != (K,) or s.shape != (K,):
        raise ValueError("t_s, heading_rad and speed_mps must be non-empty and of one length")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t_s must be strictly increasing")

    def interval(T, p0, p1, s0, s1, tau):
        a = tau[:, None] * _GL_X[None, :]
        ps = (1 - a) * p0[:, None] + a * p1[:, None]
        sp = (1 - a) * s0[:, None] + a * s1[:, None]
        u = np.stack([np.cos(ps), np.sin(ps)], axis=-1)
        up = np.stack([-np.sin(ps), np.cos(ps)], axis=-1)
        c = (T * tau)[:, None] * _GL_W[None, :]
        X = np.einsum("mg,mgc->mc", c * sp, u)
        d = np.stack([np.einsum("mg,mgc->mc", c * sp * (1 - a), up),
                      np.einsum("mg,mgc->mc", c * sp * a, up),
                      np.einsum("mg,mgc->mc", c * (1 - a), u),
                      np.einsum("mg,mgc->mc", c * a, u)], axis=-1)  # (m, 2, 4): psi0, psi1, s0, s1
        return X, d

    # cumulative displacement at each sample and its derivatives
    C = np.zeros((K, 2))
    dC = np.zeros((K, 2, 2 * K))
    if K > 1:
        j = np.arange(K - 1)
        Ij, Dj = interval(np.diff(t), psi[:-1], psi[1:], s[:-1], s[1:], np.ones(K - 1))
        C[1:] = np.cumsum(Ij, axis=0)
        step = np.zeros((K - 1, 2, 2 * K))
        for col, idx in enumerate((j, j + 1, K + j, K + j + 1)):
            step[j, :, idx] = Dj[:, :, col]
        dC[1:] = np.cumsum(step, axis=0)
    k = np.searchsorted(t, tq, side="right") - 1
    X = np.empty((len(tq), 2))
    dX = np.zeros((len(tq), 2, 2 * K))
    for sel, kk in ((k < 0, 0), (k >= K - 1, K - 1)):  # held heading and speed outside the samples
        if sel.any():
            dt = tq[sel] - t[kk]
            u = np.array([math.cos(psi[kk]), math.sin(psi[kk])])
            up = np.array([-u[1], u[0]])
            X[sel] = C[kk] + dt[:, None] * s[kk] * u
            dX[sel] = dC[kk]
            dX[sel, :, kk] += dt[:, None] * s[kk] * up
            dX[sel, :, K + kk] += dt[:, None] * u
    mid = (k >= 0) & (k < K - 1)
    if mid.any():
        km = k[mid]
        T = t[km + 1] - t[km]
        Im, Dm = interval(T, psi[km], psi[km + 1], s[km], s[km + 1], (tq[mid] - t[km]) / T)
        X[mid] = C[km] + Im
        dm = dC[km].copy()
        rows = np.arange(len(km))
        for col, idx in enumerate((km, km + 1, K + km, K + km + 1)):
            dm[rows, :, idx] += Dm[:, :, col]
        dX[mid] = dm
    return X, dX
