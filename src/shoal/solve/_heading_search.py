"""Method 2's candidate search: the starts, the multi-start and one cycle's search.

:func:`starts` builds the multi-start's initial points (reflection x rotation
grid of the ranges-only shape x speed guesses, plus soft deformations),
:func:`multistart` fits from each and clusters the converged ones, and
:func:`_search` runs one cycle: constellation multi-start, whole-swarm
extension (:func:`_fit_swarm`: multilaterated or carried by the rigid map
between candidates) and pruning against the preceding cycle's candidates.
:func:`_ties` is the close-robots approximation (paper section 9).
"""

from __future__ import annotations

import numpy as np

from shoal.geometry import classical_mds, multilaterate, reflect, rotation_matrix
from shoal.solve._constellation import _pair_ranges, choose_constellation
from shoal.solve._fit import Fit, fit_window
from shoal.solve._heading_build import make_heading_window
from shoal.solve._heading_fit import (Candidate, _rms, cluster_configurations, flocking_score, group_fits,
                                      last_node_config, rotation_std, settle_fit)
from shoal.solve._heading_options import HeadingOptions
from shoal.solve._heading_window import HeadingWindow
from shoal.solve._speed import _placeable
from shoal.solve.epochs import Epochs

__all__ = ["multistart"]


def initial_shape(ep: Epochs, win: HeadingWindow) -> np.ndarray:
    """Ranges-only shape at the window's first cycle (classical MDS), relative to the origin."""
    k0 = win.cycles[0]
    m, _ = _pair_ranges(ep, k0, k0)
    sub = m[np.ix_(win.robots, win.robots)]
    if np.any(~np.isfinite(sub)):
        m2, _ = _pair_ranges(ep, *win.cycles)
        sub = np.where(np.isfinite(sub), sub, m2[np.ix_(win.robots, win.robots)])
    if np.any(~np.isfinite(sub)):
        from scipy.sparse.csgraph import shortest_path
        sub = shortest_path(np.where(np.isfinite(sub), sub, 0.0), directed=False)
        sub[~np.isfinite(sub)] = 10.0
    X = classical_mds(sub)
    return X - X[win.origin]


def speed_patterns(n: int, opts: HeadingOptions) -> list:
    """The multi-start's speed guesses for a window of ``n`` robots, ``(n_rotations, speeds)`` pairs.

    Every window: ``opts.n_rotations`` rotations with each of ``opts.start_speeds_mps``
    for all robots alike.  A window of at most ``opts.small_window_robots`` robots
    also: ``opts.small_window_rotations`` rotations with every per-robot combination
    of ``opts.small_window_speeds_mps``, and ``opts.n_rotations`` rotations with each
    of ``opts.small_window_uniform_mps`` for all alike (``speeds`` has shape (n,), m/s).
    """
    out = [(opts.n_rotations, np.full(n, float(s))) for s in opts.start_speeds_mps]
    if 0 < n <= opts.small_window_robots and opts.small_window_speeds_mps:
        lv = np.asarray(opts.small_window_speeds_mps, float)
        grid = np.stack(np.meshgrid(*([lv] * n), indexing="ij"), axis=-1).reshape(-1, n)
        out += [(opts.small_window_rotations, g) for g in grid]
        out += [(opts.n_rotations, np.full(n, float(s))) for s in opts.small_window_uniform_mps]
    return out


def soft_deformation(X: np.ndarray, sigma_m: float) -> np.ndarray:
    """The start shape's least determined deformation, per range sigma, shape (n, 2) (m).

    The rigidity matrix ``J`` of every pairwise range of ``X`` (rows ``u_ij^T / sigma_m``
    at robots ``i`` and ``-u_ij^T / sigma_m`` at ``j``, ``u_ij`` the unit vector from
    ``j`` to ``i``; horizontal, as the start shape) has the rigid motions in its null
    space; among the other deformations the right singular vector of the smallest
    nonzero singular value ``s`` changes the ranges least.  Returned is that vector
    over ``s``: the deformation that changes the ranges by one sigma (root sum of
    squares).  Its sign is arbitrary.  Zeros for fewer than 3 robots or coincident
    robots.
    """
    X = np.asarray(X, float)
    n = len(X)
    if n < 3:
        return np.zeros_like(X)
    i, j = np.triu_indices(n, 1)
    d = X[i] - X[j]
    L = np.linalg.norm(d, axis=1)
    if np.any(L <= 1e-9):
        return np.zeros_like(X)
    u = d / L[:, None] / float(sigma_m)
    J = np.zeros((len(i), n, 2))
    J[np.arange(len(i)), i] = u
    J[np.arange(len(i)), j] = -u
    _, sv, Vt = np.linalg.svd(J.reshape(len(i), 2 * n))
    k = min(len(i), 2 * n - 3) - 1          # the last of the 2n - 3 deformation modes
    if k < 0 or sv[k] <= 1e-12 * sv[0]:
        return np.zeros_like(X)
    return Vt[k].reshape(n, 2) / sv[k]


def _flex(X: np.ndarray, v: np.ndarray, target: float) -> np.ndarray:
    """``X + t v``, ``t = 1`` unless the pairwise ranges' actual change (root sum of squares, m) at
    ``t = 1`` exceeds ``target``; then the smallest ``t`` in (0, 1) where it reaches ``target``
    (bisection).  ``v`` changes the ranges by ``target`` to first order; a near-collinear shape
    changes them to second order along ``v`` as well, and the linear deformation of one sigma
    can then be tens of metres (measured: up to 62 m in the 100 cases)."""
    i, j = np.triu_indices(len(X), 1)
    L0 = np.linalg.norm(X[i] - X[j], axis=1)

    def miss(t):
        Y = X + t * v
        return float(np.sqrt(np.sum((np.linalg.norm(Y[i] - Y[j], axis=1) - L0) ** 2)))

    if miss(1.0) <= target:
        return X + v
    lo, hi = 0.0, 1.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if miss(mid) < target else (lo, mid)
    return X + hi * v


def start_shapes(win: HeadingWindow, X0: np.ndarray, opts: HeadingOptions) -> list:
    """The first-node shapes the multi-start starts from: ``X0``, and for a small window the
    shapes deformed by ``opts.small_window_flex_sigmas`` (see :class:`HeadingOptions`) at the
    window's median range sigma, either way along :func:`soft_deformation`: that many sigmas to
    first order, never more than that many in the actual ranges (:func:`_flex`).  Each relative
    to the origin (m)."""
    X0 = np.asarray(X0, float)
    out = [X0]
    c = float(opts.small_window_flex_sigmas)
    if 0 < win.n <= opts.small_window_robots and c > 0 and len(win.sig_r):
        sig = float(np.median(win.sig_r))
        v = c * soft_deformation(X0, sig)
        for sg in (1.0, -1.0):
            Y = _flex(X0, sg * v, c * sig)
            if float(np.max(np.linalg.norm(Y - X0, axis=1))) >= opts.small_window_flex_min_m:
                out.append(Y - Y[win.origin])
    return out


def starts(win: HeadingWindow, X0: np.ndarray, opts: HeadingOptions):
    """The covering set of starts: start shape x reflection x rotation grid x speed guesses (x vectors).

    The start shapes are :func:`start_shapes`' (``X0``, deformed too in small windows), the
    speed guesses and their rotation grids :func:`speed_patterns`'.
    """
    out = []
    for S in start_shapes(win, X0, opts):
        for refl in (False, True):
            Y = reflect(S) if refl else S
            for n_rot, sp in speed_patterns(win.n, opts):
                for th in 2 * np.pi * np.arange(n_rot) / n_rot:
                    X = Y @ rotation_matrix(th).T
                    U = np.zeros((win.n, win.M, 2))
                    if win.model == "along":
                        U[..., 0] = sp[:, None]
                    else:
                        U[..., 0] = sp[:, None] * np.cos(win.heading_rad)
                        U[..., 1] = sp[:, None] * np.sin(win.heading_rad)
                    out.append(win.pack(X, U))
    return out


def multistart(win: HeadingWindow, x_starts, opts: HeadingOptions):
    """Every candidate: screen each start briefly, refine one per basin, cluster, chi-square.

    Returns
    -------
    passed : list of Candidate
        Clusters of solutions passing the chi-square test, best first.
    n_distinct : int
        Distinct converged solutions (passed or not).
    nfev : int
    """
    nfev = 0
    screened = []
    for x0 in x_starts:
        f = fit_window(win, x0, opts.fit, max_iter=10, max_rounds=1)
        nfev += f.nfev
        screened.append(f)
    # one refinement per basin (tight linkage so that separate basins are not merged)
    Q = np.array([last_node_config(win, f) for f in screened])
    lab = cluster_configurations(Q, 0.25 * opts.cluster_tol_m)
    reps = [min(np.flatnonzero(lab == k), key=lambda i: screened[i].chi2) for k in range(lab.max() + 1)]
    # a start still 10x above the acceptance limit after screening is not refined (measured: such
    # starts never passed after refinement; 4x above did)
    reps = [i for i in reps if screened[i].chi2 <= 10.0 * screened[i].chi2_limit]
    fits = []
    for i in reps:
        f = settle_fit(win, fit_window(win, screened[i].x, opts.fit), opts.fit)
        nfev += f.nfev
        fits.append(f)
    # grouped only now, after every fit has settled: a fit continued off a slope may join another's cluster
    passed = [f for f in fits if f.passed]
    return group_fits(win, passed, opts.cluster_tol_m), len(fits), nfev


def _extend(ep: Epochs, cwin: HeadingWindow, cfit: Fit, fwin: HeadingWindow, opts: HeadingOptions):
    """Initial x of ``fwin`` (more robots, possibly fewer cycles) from a constellation fit.

    Constellation robots keep their positions at ``fwin``'s nodes and their
    speeds; every other robot is multilaterated at each cycle of ``fwin``
    against robots already placed (their positions at the ranges' times),
    and its speed initialised from consecutive fixes projected on its heading.
    Returns None when some robot cannot be placed.
    """
    n, M = fwin.n, fwin.M
    off = int(np.searchsorted(cwin.nodes_t, fwin.nodes_t[0] - 1e-9))
    Pc, Uc = cwin.unpack(cfit.x)
    X = np.full((n, 2), np.nan)
    U = np.zeros((n, M, 2))
    gl = {int(g): i for i, g in enumerate(fwin.robots)}
    placed = np.zeros(n, bool)
    for ci, g in enumerate(cwin.robots):
        j = gl[int(g)]
        X[j] = Pc[ci, off]
        U[j] = Uc[ci, off:off + M]
        placed[j] = True
    U[~placed, :, 0] = float(np.median(Uc[..., 0])) if fwin.model == "along" else 0.0

    def pos(rows, end):   # positions of the placed ends of range rows at their times (current X, U)
        P = fwin.node_positions(np.nan_to_num(X), U)
        m = fwin.ma[rows] if end == "a" else fwin.mb[rows]
        B = fwin.Ba[rows] if end == "a" else fwin.Bb[rows]
        rr = fwin.a[rows] if end == "a" else fwin.b[rows]
        return P[rr, m] + np.einsum("rc,rcd->rd", U[rr, m], B)

    for _ in range(n):
        progress = False
        for j in np.flatnonzero(~placed):
            fixes = []
            for m in range(M):
                sa = np.flatnonzero((fwin.a == j) & placed[fwin.b] & (fwin.ma == m))
                sb = np.flatnonzero((fwin.b == j) & placed[fwin.a] & (fwin.mb == m))
                if len(np.unique(np.r_[fwin.b[sa], fwin.a[sb]])) < 3:
                    fixes.append(None)
                    continue
                A = np.concatenate([pos(sa, "b"), pos(sb, "a")])
                rr = np.concatenate([fwin.r[sa], fwin.r[sb]])
                dz = np.concatenate([fwin.dz[sa], -fwin.dz[sb]])
                res = multilaterate(A, rr, sigma_m=0.1, depth_diff_m=dz, loss="huber", f_scale=2.5)
                fixes.append(res.position if np.all(np.isfinite(res.position)) else None)
            ok = [m for m, f in enumerate(fixes) if f is not None]
            if not ok:
                continue
            # fixes are mid-cycle positions: X from the first, speeds from differences
            psi = fwin.heading_rad[j]
            s0 = U[j, 0, 0]
            fix0 = fixes[ok[0]]
            X[j] = fix0 - (ok[0] + 0.5) * np.diff(fwin.nodes_t).mean() * s0 * np.array(
                [np.cos(psi[0]), np.sin(psi[0])])
            for m0, m1 in zip(ok[:-1], ok[1:]):
                d = (fixes[m1] - fixes[m0]) / (fwin.nodes_t[m1] - fwin.nodes_t[m0])
                for m in range(m0, m1):
                    if fwin.model == "along":
                        U[j, m, 0] = float(np.clip(d @ [np.cos(psi[m]), np.sin(psi[m])], 0, opts.v_max_mps))
                    else:
                        U[j, m] = d
            placed[j] = True
            progress = True
        if placed.all() or not progress:
            break
    if not placed.all():
        return None
    return fwin.pack(X, U)


def _prev_match(win: HeadingWindow, cand: "Candidate", prev) -> bool:
    """Is the candidate (at its node for the previous cycle's end) near a previous candidate?"""
    robots, rel, t_prev, tol = prev
    k = np.flatnonzero(np.isclose(win.nodes_t, t_prev))
    if not k.size:
        return True
    P = cand.fit.P
    q = P[:, k[0]] - P[win.origin, k[0]]
    gl = {int(g): i for i, g in enumerate(robots)}
    common = [(i, gl[int(g)]) for i, g in enumerate(win.robots) if int(g) in gl]
    if len(common) < 3:
        return True
    a = np.array([q[i] for i, _ in common])
    b = np.array([rel[j] for _, j in common])
    return _rms(a, b) <= tol


def _search(ep: Epochs, origin: int, k0: int, k: int, opts: HeadingOptions, prev, has_heading):
    """Every candidate of cycles ``k0..k``: constellation multi-start, whole-swarm extension, pruning.

    Returns ``(candidates, n_found, message, nfev, history_dropped)``; each
    candidate carries its window (the whole swarm's when it extends to it).
    """
    const = choose_constellation(ep, origin, k0, k, opts.constellation_size, allowed=has_heading)
    if len(const) < 3:
        return [], 0, f"constellation incomplete: origin has full ranges to only {len(const) - 1} robot(s)", 0, False
    cwin = make_heading_window(ep, const, origin, k0, k, opts)
    X0 = initial_shape(ep, cwin)
    passed, n_dist, nfev = multistart(cwin, starts(cwin, X0, opts), opts)
    for c in passed:
        c.win = cwin
    msg = "" if passed else f"no candidate passes the chi-square test ({n_dist} distinct solutions)"
    others = np.array(_placeable(ep, const, np.flatnonzero(has_heading), k0, k), np.int64)
    if opts.close_robots_m > 0 and others.size:
        tied = _ties(ep, k, const, others, opts.close_robots_m, k0)
        others = np.array(_placeable(ep, const, np.setdiff1d(others, list(tied)), k0, k), np.int64)
    if others.size and passed:
        # staged extension: a big swarm first tests every candidate with the first
        # ``extend_stage`` other robots of the placement order; only survivors are extended to all
        stages = [others]
        if 0 < opts.extend_stage < len(others):
            stages = [others[:opts.extend_stage], others]
        todo = passed[:opts.max_extend]
        for st in stages:
            robots = np.concatenate([const, st])
            full, keep_c = [], []
            fwin, base = None, None
            for c in todo:
                fwin, f, nf, x0 = _fit_swarm(ep, cwin, c.fit, robots, origin, k, opts, fwin, base)
                if base is not None and not (f is not None and f.passed):     # a poor carried start: place afresh
                    nfev += nf
                    fwin, f, nf, x0 = _fit_swarm(ep, cwin, c.fit, robots, origin, k, opts, fwin, None)
                if base is None and x0 is not None:
                    base = (c.fit, x0)
                nfev += nf
                if f is not None and f.passed:
                    full.append(Candidate(f, [f], c.extent_m, win=fwin))
                    keep_c.append(c)
            todo = keep_c
        extra = passed[opts.max_extend:]
        if full:
            fwin = full[0].win
            groups = group_fits(fwin, [c.fit for c in full], opts.cluster_tol_m)
            ext = {id(c.fit): c.extent_m for c in full}
            for g in groups:
                g.win = fwin
                g.extent_m = max(g.extent_m, max(ext[id(m)] for m in g.members))
            passed = groups + extra
        else:
            msg = "no constellation candidate extends to the whole swarm"
            passed = []
    n_found = len(passed)
    dropped = False
    if prev is not None and passed:
        kept = [c for c in passed if any(_prev_match(c.win, c, p) for p in prev)]
        if not kept:    # the preceding set missed these: keep them all (not committed this cycle)
            msg = (f"{n_found} candidate(s) fit but none is compatible with the preceding configurations; "
                   "the preceding ones are dropped")
            dropped = True
        else:
            passed = kept
    for c in passed:
        c.rotation_std = rotation_std(c.win, c.fit)
        if opts.flocking_prior:
            c.prior_score = flocking_score(c.win, last_node_config(c.win, c.fit), c.fit.x)
    if opts.flocking_prior:
        passed.sort(key=lambda c: c.prior_score)
    return passed, n_found, msg, nfev, dropped


def _ties(ep: Epochs, k: int, placed: np.ndarray, pool: np.ndarray, close_m: float, k0: int | None = None) -> dict:
    """The close-robots approximation (paper section 9): robots of ``pool`` tied to a close placed robot.

    A robot whose mean horizontal range to a robot of ``placed`` over cycles
    ``k0..k`` (default: cycle ``k`` alone) is below ``close_m`` is not solved
    for: it is reported at that robot's position, with an error bounded by
    the range, which does not grow with time while they stay close.  Each
    robot ties to its closest such robot.  Returns ``{robot: (partner, range_m)}``.
    """
    m, _ = _pair_ranges(ep, k if k0 is None else k0, k)
    placed = np.asarray(placed, np.int64)
    out = {}
    if placed.size == 0:
        return out
    for j in np.asarray(pool, np.int64):
        d = m[j, placed]
        if np.any(np.isfinite(d)):
            q = int(np.nanargmin(d))
            if d[q] < close_m:
                out[int(j)] = (int(placed[q]), float(d[q]))
    return out


def _fit_swarm(ep, cwin, cfit, robots, origin, k, opts, fwin=None, base=None):
    """Whole-swarm fit of one constellation candidate; returns ``(fwin, fit or None, nfev, x0)``.

    The first candidate's other robots are multilaterated (:func:`_extend`);
    with ``base = (cfit0, x0_0)`` from it, they are instead carried to this
    candidate by the rigid map (rotation, reflection) between the two
    constellation candidates' shapes at ``fwin``'s first node, as Method 1 does
    (one multilateration per search instead of one per candidate).
    """
    if fwin is None:
        k0 = max(cwin.cycles[0], k - opts.swarm_window + 1)
        fwin = make_heading_window(ep, robots, origin, k0, k, opts)
    x0 = _extend(ep, cwin, cfit, fwin, opts) if base is None else _transfer(cwin, base[0], cfit, fwin, base[1])
    if x0 is None:
        return fwin, None, 0, None
    f = fit_window(fwin, x0, opts.fit)
    return fwin, f, f.nfev, x0


def _transfer(cwin: HeadingWindow, cfit0: Fit, cfit: Fit, fwin: HeadingWindow, x0_0: np.ndarray) -> np.ndarray:
    """Initial x of ``fwin`` for ``cfit`` from the one built for ``cfit0`` (rigid map between them)."""
    from shoal.geometry import rigid_align
    off = int(np.searchsorted(cwin.nodes_t, fwin.nodes_t[0] - 1e-9))
    a = cfit0.P[:, off] - cfit0.P[cwin.origin, off]
    b = cfit.P[:, off] - cfit.P[cwin.origin, off]
    tf = rigid_align(a, b, allow_reflection=True)
    X0, U0 = fwin.split(fwin.theta(x0_0))
    X = X0 @ tf.rotation.T + tf.translation
    U = U0.copy()
    if fwin.model == "sign":       # velocity components turn with the configuration
        U = U0 @ tf.rotation.T
    elif tf.reflected:             # a mirror image turns left-of-heading into right-of-heading
        U[..., 1] = -U[..., 1]
    Pc, Uc = cwin.unpack(cfit.x)
    gl = {int(g): i for i, g in enumerate(fwin.robots)}
    for ci, g in enumerate(cwin.robots):
        j = gl[int(g)]
        X[j] = Pc[ci, off]
        U[j] = Uc[ci, off:off + fwin.M]
    return fwin.pack(X, U)
