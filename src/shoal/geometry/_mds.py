"""Classical (Torgerson) multidimensional scaling with a deterministic sign."""

from __future__ import annotations

import numpy as np

__all__ = ["classical_mds", "complete_distances"]


def classical_mds(distances: np.ndarray, n_components: int = 2) -> np.ndarray:
    """Configuration whose pairwise distances best match ``distances``.

    Double-centres the squared distances, ``B = -J D**2 J / 2``, and returns the
    top ``n_components`` eigenvectors scaled by the square roots of their
    eigenvalues (negative eigenvalues, from noise, are clipped to zero).  The
    result is centred on the centroid and is determined only up to rotation and
    reflection; to make it deterministic, each axis is flipped so that its
    largest-magnitude coordinate is positive (scikit-learn's ``svd_flip`` rule).

    Parameters
    ----------
    distances : ndarray, shape (n, n)
        Symmetric matrix of distances in metres, zero diagonal, no NaN.
    n_components : int
        Dimension of the output (2 for a horizontal configuration).

    Returns
    -------
    ndarray, shape (n, n_components)
        Coordinates in metres (axes along the principal directions).

    Raises
    ------
    ValueError
        If the matrix is not square, not symmetric, has NaN, or
        ``n_components`` is not in [1, n].

    References
    ----------
    Borg & Groenen, *Modern Multidimensional Scaling*, 2nd ed., ch. 12.

    Examples
    --------
    >>> p = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]])
    >>> d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    >>> x = classical_mds(d)
    >>> bool(np.allclose(np.linalg.norm(x[:, None] - x[None], axis=-1), d))
    True
    """
    d = np.asarray(distances, dtype=float)
    if d.ndim != 2 or d.shape[0] != d.shape[1]:
        raise ValueError(f"distances must be a square matrix; got shape {d.shape}")
    n = d.shape[0]
    if not (isinstance(n_components, (int, np.integer)) and 1 <= n_components <= max(n, 1)):
        raise ValueError(f"The 'n_components' parameter of classical_mds must be an int in the range "
                         f"[1, {n}]. Got {n_components!r} instead.")
    if not np.all(np.isfinite(d)):
        raise ValueError("distances must be finite (no NaN: complete the matrix first)")
    if not np.allclose(d, d.T, atol=1e-9 * max(1.0, float(np.abs(d).max(initial=0.0)))):
        raise ValueError("distances must be symmetric")
    j = np.eye(n) - 1.0 / n
    b = -0.5 * j @ (d * d) @ j
    w, v = np.linalg.eigh(b)
    order = np.argsort(w)[::-1][:n_components]
    w, v = np.clip(w[order], 0.0, None), v[:, order]
    x = v * np.sqrt(w)
    # Deterministic sign: the largest-magnitude entry of each axis is positive.
    big = np.argmax(np.abs(v), axis=0)
    signs = np.sign(v[big, np.arange(v.shape[1])])
    signs[signs == 0] = 1.0
    return x * signs


def complete_distances(distances: np.ndarray) -> np.ndarray:
    """``distances`` with each missing (NaN) entry filled by the shortest path through the known ones.

    Parameters
    ----------
    distances : ndarray, shape (n, n)
        Symmetric distances, metres; NaN where unknown.

    Returns
    -------
    ndarray, shape (n, n)
        The same distances, NaN left only between disconnected robots.

    Examples
    --------
    >>> d = np.array([[0.0, 3.0, np.nan], [3.0, 0.0, 4.0], [np.nan, 4.0, 0.0]])
    >>> complete_distances(d)[0, 2]
    np.float64(7.0)
    """
    d = np.asarray(distances, dtype=float)
    if np.all(np.isfinite(d)):
        return d
    from scipy.sparse.csgraph import shortest_path

    s = shortest_path(np.where(np.isfinite(d), d, 0.0), method="D", directed=False)
    s[np.isinf(s)] = np.nan
    return np.where(np.isfinite(d), d, s)
