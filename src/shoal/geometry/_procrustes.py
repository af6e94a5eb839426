"""Rigid alignment of planar configurations (Kabsch / orthogonal Procrustes)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RigidTransform", "rigid_align"]


@dataclass(frozen=True)
class RigidTransform:
    """``y = x @ rotation.T + translation``, the best map of one configuration onto another.

    Attributes
    ----------
    rotation : ndarray, shape (2, 2)
        Orthogonal matrix; a reflection when ``reflected`` is True (det -1).
    translation : ndarray, shape (2,)
        Metres.
    reflected : bool
        Whether the map includes a mirror image.
    angle : float
        Rotation angle in radians (north towards east); for a reflection, the
        angle of the rotation that follows the mirror across the north axis.
    rms_m : float
        RMS residual distance after alignment, metres.
    """

    rotation: np.ndarray
    translation: np.ndarray
    reflected: bool
    angle: float
    rms_m: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points, shape (n, 2), with this transform."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation


def rigid_align(source: np.ndarray, target: np.ndarray, *, allow_reflection: bool = False,
                weights: np.ndarray | None = None) -> RigidTransform:
    """Rotation (optionally reflection) and translation taking ``source`` onto ``target``.

    Minimises ``sum_i w_i |R s_i + t - y_i|^2`` (Kabsch).  With
    ``allow_reflection=False`` the result is a proper rotation even when a
    mirror image would fit better -- the mirror solution of a swarm is a
    *different* configuration, never silently accepted; ``reflected`` in the
    result says whether a reflection was used.

    Parameters
    ----------
    source, target : ndarray, shape (n, 2)
        Corresponding points, metres.  Rows with NaN in either are ignored.
    allow_reflection : bool
        Allow an improper orthogonal map (det -1).
    weights : ndarray, shape (n,), optional
        Non-negative weights per point.

    Returns
    -------
    RigidTransform

    Raises
    ------
    ValueError
        On mismatched shapes or fewer than 2 usable points.

    Examples
    --------
    >>> from shoal.geometry import rotation_matrix
    >>> x = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]])
    >>> y = x @ rotation_matrix(0.3).T + [1.0, 2.0]
    >>> tf = rigid_align(x, y)
    >>> round(tf.angle, 6), tf.reflected, tf.rms_m < 1e-12
    (0.3, False, True)
    """
    s = np.asarray(source, dtype=float)
    y = np.asarray(target, dtype=float)
    if s.shape != y.shape or s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"source and target must both have shape (n, 2); got {s.shape} and {y.shape}")
    ok = np.all(np.isfinite(s), axis=1) & np.all(np.isfinite(y), axis=1)
    w = np.ones(len(s)) if weights is None else np.asarray(weights, dtype=float)
    ok &= w > 0
    if ok.sum() < 2:
        raise ValueError(f"rigid_align needs at least 2 finite points; got {int(ok.sum())}")
    s, y, w = s[ok], y[ok], w[ok]
    w = w / w.sum()
    ms, my = w @ s, w @ y
    h = (s - ms).T @ ((y - my) * w[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    if d == 0:
        d = 1.0
    if not allow_reflection:
        r = vt.T @ np.diag([1.0, d]) @ u.T
    else:
        r = vt.T @ u.T
    reflected = bool(np.linalg.det(r) < 0)
    t = my - r @ ms
    res = s @ r.T + t - y
    rms = float(np.sqrt(np.sum(w * np.sum(res * res, axis=1))))
    rot = r @ np.diag([1.0, -1.0]) if reflected else r
    angle = float(np.arctan2(rot[1, 0], rot[0, 0]))
    return RigidTransform(r, t, reflected, angle, rms)
