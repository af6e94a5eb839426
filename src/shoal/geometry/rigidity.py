"""Can a robot be placed uniquely?  Flip risk from robust quadrilaterals.

Ranges fix a robot's position only when they brace it: a robot ranged to two
placed neighbours can sit on either side of the line through them, and one
ranged to three nearly collinear neighbours can *flip* across that line with
a small change of the ranges (a flip ambiguity).  Moore, Leonard, Rus and
Teller (2004) make this quantitative: a triangle is *robust* when

    b * sin(theta)^2 > d_min

(``b`` its shortest side, ``theta`` its smallest angle, ``d_min`` a length
set from the range noise), and a *robust quadrilateral* is four robots whose
four triangles are all robust.  A robot braced by a robust quadrilateral with
three other braced robots cannot flip by measurement noise of about
``d_min / 3``.

:func:`flip_risk` applies that test to every robot of a placed configuration
and its range graph, propagating like Moore's cluster growth (a neighbour
that is itself at risk braces nobody), and says for each robot why it is or
is not placed uniquely.  Pure numpy; no rigidity package is needed.

References
----------
D. Moore, J. Leonard, D. Rus, S. Teller, "Robust distributed network
localization with noisy range measurements", SenSys 2004.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

__all__ = ["FlipRisk", "flip_risk", "triangle_robustness"]


def triangle_robustness(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Moore's robustness ``b * sin(theta)^2`` of triangles (metres).

    Parameters
    ----------
    p, q, r : ndarray, shape (..., 2)
        The corners (north, east), metres.

    Returns
    -------
    ndarray, shape (...)
        Shortest side times the squared sine of the smallest angle, metres;
        0 for a degenerate (collinear) triangle.

    Examples
    --------
    >>> import numpy as np
    >>> round(float(triangle_robustness(np.array([0., 0]), np.array([10., 0]), np.array([0., 10]))), 3)
    5.0
    """
    p, q, r = (np.asarray(v, float) for v in (p, q, r))
    a = np.linalg.norm(q - r, axis=-1)
    b = np.linalg.norm(p - r, axis=-1)
    c = np.linalg.norm(p - q, axis=-1)
    d = q - p
    e = r - p
    area2 = np.abs(d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0])     # twice the area
    sides = np.stack([a, b, c], axis=-1)
    short = sides.min(axis=-1)
    prod = np.prod(sides, axis=-1)
    # sin of the angle opposite side s is area2 / (product of the other two) = area2 * s / prod;
    # the smallest angle is opposite the shortest side
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(prod > 0, area2 * short / prod, 0.0)
    return short * s * s


@dataclass(frozen=True)
class FlipRisk:
    """Per-robot uniqueness of a placement (see :func:`flip_risk`).

    Attributes
    ----------
    at_risk : ndarray of bool, shape (n,)
        True where the robot is not braced by a robust quadrilateral: it could
        reflect across a line of its neighbours (or is not placed at all).
    robustness_m : ndarray, shape (n,)
        Best quadrilateral robustness of the robot with three braced
        neighbours (the smallest ``b sin^2 theta`` of its four triangles),
        metres; 0 with fewer than three braced neighbours.
    reason : tuple of str
        Why each robot is at risk ("" when it is not).
    """

    at_risk: np.ndarray
    robustness_m: np.ndarray
    reason: tuple[str, ...]


_COMBOS: dict[int, np.ndarray] = {}


def _combos3(m: int) -> np.ndarray:
    """Index triples ``combinations(range(m), 3)``, (C(m, 3), 3), cached per ``m``."""
    c = _COMBOS.get(m)
    if c is None:
        c = _COMBOS[m] = np.array(list(combinations(range(m), 3)), np.int64).reshape(-1, 3)
    return c


def _best_quad(i: int, nb: np.ndarray, X: np.ndarray, max_neighbours: int) -> float:
    if nb.size < 3:
        return 0.0
    if nb.size > max_neighbours:  # the nearest ones: the longest sides are the least robust in practice
        d = np.linalg.norm(X[nb] - X[i], axis=1)
        nb = nb[np.argsort(d)[:max_neighbours]]
    tri = nb[_combos3(nb.size)]
    t = len(tri)
    pi = np.broadcast_to(X[i], (t, 2))
    pj, pk, pl = X[tri[:, 0]], X[tri[:, 1]], X[tri[:, 2]]
    # the quadrilateral's four triangles in one call: (i j k), (i j l), (i k l), (j k l)
    rob = triangle_robustness(np.concatenate([pi, pi, pi, pj]), np.concatenate([pj, pj, pk, pk]),
                              np.concatenate([pk, pl, pl, pl])).reshape(4, t).min(axis=0)
    return float(rob.max())


def flip_risk(positions: np.ndarray, edges: np.ndarray, *, d_min_m: float = 1.0,
              max_neighbours: int = 10, motion_known: np.ndarray | None = None) -> FlipRisk:
    """Which robots of a placed configuration could flip across a line of neighbours.

    A robot is *braced* when it is ranged to three braced robots ``j, k, l``
    such that the quadrilateral ``i, j, k, l`` is robust (all four triangles
    have ``b sin^2 theta >= d_min_m``; the triangle ``j, k, l`` is taken from
    the placed positions, as in Moore's cluster growth).  Starting from every
    placed robot with three or more ranged neighbours, robots that are not
    braced are removed until nothing changes; the rest are at risk.  Three
    (or fewer) placed robots ranged pairwise are never at risk: the only other
    realisation of a triangle is its mirror image as a whole, which the
    solvers rule out from the motion, not a flip of one robot.

    Parameters
    ----------
    positions : ndarray, shape (n, 2)
        Placed positions (north, east), metres; NaN rows are not placed.
    edges : ndarray of int, shape (m, 2)
        Ranged pairs (indices into ``positions``), either order, repeats allowed.
    d_min_m : float
        Robustness threshold (m).  Moore et al. bound the flip probability by
        choosing it a few times the range noise; the default 1 m is 10 sigma
        of the paper's 0.1 m ranges and flags triangles with an angle below
        about 15 deg at 15 m sides.
    max_neighbours : int
        Only the nearest this many ranged neighbours are tried per robot (cost).
    motion_known : ndarray of bool, shape (n,), optional
        Whether each robot's own motion was observed up to the placement's
        time (default: every robot's).  The mirror image of a ranged triangle
        is ruled out by the motion only where the motion is known: a robot of
        the triangle whose heartbeats stopped (its track extrapolated) is at
        risk -- its two ranges leave its mirror across the line of the other two.

    Returns
    -------
    FlipRisk

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0., 0], [10, 0], [0, 10], [10, 10], [5, 30]])
    >>> E = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3], [4, 2], [4, 3]])
    >>> fr = flip_risk(X, E)
    >>> fr.at_risk.tolist()
    [False, False, False, False, True]
    >>> fr.reason[4]
    'ranged to only 2 placed robot(s): it can reflect across the line through them'
    """
    X = np.asarray(positions, float)
    n = len(X)
    E = np.asarray(edges, np.int64).reshape(-1, 2)
    placed = np.all(np.isfinite(X), axis=1)
    E = E[(E[:, 0] != E[:, 1]) & placed[E[:, 0]] & placed[E[:, 1]]]
    adj = np.zeros((n, n), bool) if n <= 3000 else None
    nbrs: list[np.ndarray]
    if adj is not None:
        adj[E[:, 0], E[:, 1]] = True
        adj[E[:, 1], E[:, 0]] = True
        nbrs = [np.flatnonzero(adj[i]) for i in range(n)]
    else:  # pragma: no cover - very large swarms
        both = np.concatenate([E, E[:, ::-1]])
        both = np.unique(both, axis=0)
        split = np.searchsorted(both[:, 0], np.arange(n + 1))
        nbrs = [both[split[i]:split[i + 1], 1] for i in range(n)]
    braced = placed & np.array([len(v) >= 3 for v in nbrs])
    if placed.sum() <= 3 and all(len(nbrs[i]) == placed.sum() - 1 for i in np.flatnonzero(placed)):
        # a ranged triangle (or less) has no flip: reflecting one robot across the line of the
        # other two is a mirror image of the whole, congruent configuration -- the global
        # reflection that the solvers rule out from motion, not a flip ambiguity.
        known = np.ones(n, bool) if motion_known is None else np.asarray(motion_known, bool)
        blind = placed & ~known
        return FlipRisk(~placed | blind, np.where(placed & known, np.inf, 0.0),
                        tuple("not placed" if not placed[i] else
                              ("its own motion is not observed lately (track extrapolated) and it is ranged to "
                               f"only {len(nbrs[i])} placed robot(s): it can reflect across the line through them"
                               if blind[i] else "") for i in range(n)))
    rob = np.zeros(n)
    # Moore's growth run backwards: passes in index order over the braced robots until one
    # changes nothing.  A robot's figure depends only on which of its neighbours are braced, so
    # it is recomputed only when that set changed since it was last computed ("stale"): the same
    # passes, the same verdicts, without re-evaluating every robot in every pass.
    stale = np.ones(n, bool)
    changed = True
    while changed:
        changed = False
        for i in np.flatnonzero(braced):
            if not stale[i]:
                continue
            nb = nbrs[i][braced[nbrs[i]]]
            rob[i] = _best_quad(int(i), nb, X, max_neighbours)
            stale[i] = False
            if rob[i] < d_min_m:
                braced[i] = False
                stale[nbrs[i]] = True
                changed = True
    for i in np.flatnonzero(placed & stale):   # the final figures, against the final braced set (order-free)
        nb = nbrs[i][braced[nbrs[i]]]
        rob[i] = _best_quad(int(i), nb, X, max_neighbours)
    reasons = []
    for i in range(n):
        if braced[i]:
            reasons.append("")
        elif not placed[i]:
            reasons.append("not placed")
        else:
            k = int(np.sum(braced[nbrs[i]])) if len(nbrs[i]) else 0
            if len(nbrs[i]) < 3:
                reasons.append(f"ranged to only {len(nbrs[i])} placed robot(s): it can reflect across the line "
                               "through them")
            elif k < 3:
                reasons.append(f"ranged to only {k} braced robot(s) (of {len(nbrs[i])} ranged): it can reflect "
                               "across a line of its neighbours")
            else:
                reasons.append(f"no robust quadrilateral: best b*sin^2(theta) {rob[i]:.2f} m < {d_min_m:g} m "
                               "(its neighbours are nearly collinear; it can flip across their line)")
    return FlipRisk(~braced, rob, tuple(reasons))
