"""The constellation: the origin plus a few well-spread, pairwise-ranged neighbours.

:func:`_pair_ranges` is the mean horizontal range and count per robot pair over
some cycles (cached on the :class:`~shoal.solve.epochs.Epochs`);
:func:`choose_constellation` picks the constellation from it.  Both methods
start every cycle's search from it (:mod:`shoal.solve._speed`,
:mod:`shoal.solve._heading_search`).
"""

from __future__ import annotations

import numpy as np

from shoal.solve._window import _cycle_rows
from shoal.solve.epochs import Epochs

__all__ = ["choose_constellation"]


def _pair_ranges(ep: Epochs, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean horizontal range and count per robot pair over cycles k0..k1, (n, n) each.

    Read-only arrays, cached on ``ep`` for the last few ``(k0, k1)`` asked (a cycle asks for
    the same window several times); the depth differences come from the per-cycle cache of
    :func:`shoal.solve._window.make_window`.
    """
    key = ("pair_ranges", int(k0), int(k1))
    hit = ep._cache.get(key)
    if hit is not None:
        return hit
    out = _pair_ranges_uncached(ep, k0, k1)
    for a in out:
        a.setflags(write=False)
    old = [q for q in ep._cache if isinstance(q, tuple) and q and q[0] == "pair_ranges"]
    for q in old[:-7]:
        del ep._cache[q]
    ep._cache[key] = out
    return out


def _pair_ranges_uncached(ep: Epochs, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray]:
    R = ep.ranges
    parts = [_cycle_rows(ep, k) for k in range(k0, k1 + 1)]
    gid = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
    dz = np.concatenate([p[3] for p in parts]) if parts else np.zeros(0)
    a, b, r = R.rx[gid], R.tx[gid], R.r[gid]
    h = np.sqrt(np.maximum(r * r - dz * dz, 0.0))
    n = ep.n_robots
    s = np.bincount(a * n + b, weights=h, minlength=n * n).reshape(n, n)
    c = np.bincount(a * n + b, minlength=n * n).reshape(n, n).astype(float)
    s, c = s + s.T, c + c.T
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(c > 0, s / c, np.nan)
    np.fill_diagonal(m, 0.0)
    return m, c


def choose_constellation(ep: Epochs, origin: int, k0: int, k1: int, size: int,
                         allowed: np.ndarray | None = None) -> np.ndarray:
    """Origin plus up to ``size - 1`` neighbours, all pairwise ranged, well spread.

    Greedy: each new member must have ranges to every current member; among
    those, the one maximising the smallest singular value of the centred
    members' MDS coordinates (a fat, not collinear, constellation), ties by
    number of ranges.

    Returns
    -------
    ndarray of int
        Global robot indices, origin first.
    """
    m, c = _pair_ranges(ep, k0, k1)
    n = ep.n_robots
    ok = np.ones(n, bool) if allowed is None else allowed.copy()
    members = [origin]
    while len(members) < size:
        conn = np.all(c[np.ix_(np.arange(n), members)] > 0, axis=1) & ok
        conn[members] = False
        cand = np.flatnonzero(conn)
        if cand.size == 0:
            break
        cnt = c[np.ix_(cand, members)].sum(axis=1)
        if len(members) < 2:
            score = cnt * 1e3 - np.abs(m[cand, origin] - np.nanmedian(m[origin, cand]))
        else:
            # smallest singular value of the centred classical-MDS coordinates of members + j,
            # i.e. the square root of the second eigenvalue of B = -J D^2 J / 2, for every j at once
            k = len(members) + 1
            idx = np.concatenate([np.broadcast_to(members, (len(cand), k - 1)), cand[:, None]], axis=1)
            D = m[idx[:, :, None], idx[:, None, :]]
            Jc = np.eye(k) - 1.0 / k
            B = -0.5 * Jc @ (D * D) @ Jc
            w = np.linalg.eigvalsh(B)
            score = np.sqrt(np.clip(w[:, -2], 0.0, None)) * 1e3 + cnt
        members.append(int(cand[int(np.argmax(score))]))
    return np.array(members, np.int64)
