"""Small helpers on planar configurations (north, east) in metres."""

from __future__ import annotations

import numpy as np

__all__ = ["configuration_distance", "horizontal_range", "reflect", "rotation_matrix"]


def rotation_matrix(theta: float) -> np.ndarray:
    """The 2x2 rotation by ``theta`` radians in the (north, east) plane.

    A positive ``theta`` turns north towards east (clockwise seen from above,
    like a compass heading): ``rotation_matrix(pi/2) @ [1, 0] == [0, 1]``.

    Parameters
    ----------
    theta : float
        Angle in radians.

    Returns
    -------
    ndarray, shape (2, 2)

    Examples
    --------
    >>> np.round(rotation_matrix(np.pi / 2) @ [1.0, 0.0], 12)
    array([0., 1.])
    """
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def reflect(points: np.ndarray, axis_angle: float = 0.0) -> np.ndarray:
    """Mirror points across the line through the origin at ``axis_angle`` radians.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        (north, east) in metres.
    axis_angle : float
        Direction of the mirror line, radians from north towards east;
        ``0`` mirrors across the north axis (east -> -east).

    Returns
    -------
    ndarray, shape (n, 2)

    Examples
    --------
    >>> reflect(np.array([[1.0, 2.0]]))
    array([[ 1., -2.]])
    """
    p = np.asarray(points, dtype=float)
    c, s = np.cos(2 * axis_angle), np.sin(2 * axis_angle)
    m = np.array([[c, s], [s, -c]])
    return p @ m.T


def horizontal_range(slant_m, depth_diff_m, *, min_fraction: float = 0.0):
    """Horizontal range from a slant range and a depth difference.

    ``h = sqrt(r**2 - dd**2)``; when noise makes ``r < |dd|`` the result is
    clipped to ``min_fraction * r`` instead of becoming NaN.

    Parameters
    ----------
    slant_m : float or ndarray
        Slant (3-D) range, metres.
    depth_diff_m : float or ndarray
        Depth difference of the two robots, metres.
    min_fraction : float
        Floor of the result as a fraction of the slant range.

    Returns
    -------
    float or ndarray
        Horizontal range, metres.

    Examples
    --------
    >>> float(horizontal_range(5.0, 3.0))
    4.0
    >>> float(horizontal_range(2.9, 3.0))
    0.0
    """
    r = np.asarray(slant_m, dtype=float)
    dd = np.asarray(depth_diff_m, dtype=float)
    h2 = r * r - dd * dd
    h = np.sqrt(np.maximum(h2, (min_fraction * r) ** 2))
    return h if h.ndim else h[()]


def configuration_distance(a: np.ndarray, b: np.ndarray, origin: int = 0) -> float:
    """RMS distance (m) between two configurations after subtracting an origin point.

    Both configurations are translated so that row ``origin`` is at zero;
    no rotation is removed (a rotated candidate is a *different* candidate).
    NaN rows (robots not placed in either) are ignored.

    Parameters
    ----------
    a, b : ndarray, shape (..., n, 2)
        Configurations; leading dimensions (e.g. nodes in time) are flattened.
    origin : int
        Row index of the origin robot.

    Returns
    -------
    float
        RMS of the per-robot distances, metres.

    Examples
    --------
    >>> a = np.array([[0.0, 0.0], [3.0, 4.0]])
    >>> configuration_distance(a, a + 7.0)
    0.0
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ra = a - a[..., origin:origin + 1, :]
    rb = b - b[..., origin:origin + 1, :]
    d2 = np.sum((ra - rb) ** 2, axis=-1)
    d2 = d2[np.isfinite(d2)]
    return float(np.sqrt(np.mean(d2))) if d2.size else float("nan")
