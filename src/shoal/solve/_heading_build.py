"""Method 2's window built from the log: heading curves, motion bases, cross-track prior.

:func:`heading_series` is one robot's compass curve (bent to its reported move
vectors), :func:`window_from_arrays` builds a :class:`~shoal.solve._heading_window.HeadingWindow`
from plain arrays (the integrals of the unit heading vector over each interval,
the correlated cross-track prior of :func:`cross_track_covariance`), and
:func:`make_heading_window` does it for some robots and cycles of an
:class:`~shoal.solve.epochs.Epochs`.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from shoal.solve._heading_options import HeadingOptions
from shoal.solve._heading_window import HeadingWindow
from shoal.solve.epochs import Epochs

__all__ = ["make_heading_window", "window_from_arrays"]


def _bases(model: str, psi_fn, robots_local, t_from: np.ndarray, t_to: np.ndarray, n_sub: int = 8):
    """Integrated unit vectors from ``t_from`` to ``t_to`` (per row), shape (R, 2 [c], 2 [axis]).

    ``psi_fn(i, t)``: heading (rad) of local robot ``i`` at times ``t``.
    """
    R = len(t_from)
    out = np.zeros((R, 2, 2))
    if model == "sign":
        dt = t_to - t_from
        out[:, 0, 0] = dt
        out[:, 1, 1] = dt
        return out
    s = (np.arange(n_sub) + 0.5) / n_sub
    for i in np.unique(robots_local):
        sel = robots_local == i
        tt = t_from[sel, None] + (t_to - t_from)[sel, None] * s[None, :]
        psi = psi_fn(int(i), tt)
        w = ((t_to - t_from)[sel] / n_sub)[:, None]
        c, sn = np.cos(psi), np.sin(psi)
        out[sel, 0, 0] = np.sum(c * w, axis=1)
        out[sel, 0, 1] = np.sum(sn * w, axis=1)
        out[sel, 1, 0] = np.sum(-sn * w, axis=1)
        out[sel, 1, 1] = np.sum(c * w, axis=1)
    return out


def window_from_arrays(*, nodes_t, a, b, t_a, t_b, r, dz, sig_r, psi_fn, origin: int = 0, n: int,
                       opts: HeadingOptions = HeadingOptions(), robots=None, gid=None, rcycle=None,
                       cycles=(0, 0), sample_t=None) -> HeadingWindow:
    """A :class:`~shoal.solve._heading_window.HeadingWindow` from raw arrays (local robot indices ``0..n-1``).

    Parameters
    ----------
    nodes_t : ndarray, shape (M + 1,)
        Node times (s).
    a, b : ndarray of int, shape (R,)
        Receiver and transmitter of each range.
    t_a, t_b : ndarray, shape (R,)
        When each end was where the range measures it (s).
    r, dz, sig_r : ndarray, shape (R,)
        Slant range, depth difference ``z_a - z_b`` and range std (m).
    psi_fn : callable
        ``psi_fn(i, t) -> heading (rad)`` of robot ``i`` at times ``t`` (array).
    sample_t : list of ndarray, optional
        Times of each robot's heading samples (s), the points ``psi_fn``
        interpolates: with them the cross-track prior is correlated as the
        compass noise makes it (:func:`cross_track_covariance`); without, it
        is diagonal (``cross_sigma_mps``).
    """
    nodes = np.asarray(nodes_t, float)
    M = len(nodes) - 1
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    t_a, t_b = np.asarray(t_a, float), np.asarray(t_b, float)

    def seg(t):
        return np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, M - 1)

    ma, mb = seg(t_a), seg(t_b)
    Ba = _bases(opts.model, psi_fn, a, nodes[ma], t_a)
    Bb = _bases(opts.model, psi_fn, b, nodes[mb], t_b)
    ii = np.repeat(np.arange(n), M)
    mmi = np.tile(np.arange(M), n)
    Bf = _bases(opts.model, psi_fn, ii, nodes[mmi], nodes[mmi + 1]).reshape(n, M, 2, 2)
    mid = 0.5 * (nodes[:-1] + nodes[1:])
    heading = np.array([psi_fn(i, mid) for i in range(n)]).reshape(n, M)
    n_theta = 2 * n + 2 * n * M
    ucol = (2 * n + (np.arange(n)[:, None, None] * M + np.arange(M)[None, :, None]) * 2
            + np.arange(2)[None, None, :])                                      # (n, M, 2)
    free = np.ones(n_theta, bool)
    free[2 * origin:2 * origin + 2] = False
    tol_heading = np.sin(2.0 * np.deg2rad(opts.noise.compass_noise_deg))
    if opts.model == "along":
        xt = None
        if opts.cross_sigma_mps > 0 and sample_t is not None and opts.correlated_cross_track:
            prior_col, prior_sig = np.zeros(0, np.int64), np.zeros(0)
            xc, xv, v0 = [], [], []
            for i in range(n):
                C = cross_track_covariance(nodes, sample_t[i], opts)
                Lc = np.linalg.cholesky(C)
                xv.append(sla.solve_triangular(Lc, np.eye(M), lower=True))     # rows of C^-1/2
                xc.append(np.tile(ucol[i, :, 1], (M, 1)))
                v0.append(C[0, 0])
            xt = (np.concatenate(xc), np.concatenate(xv), np.array(v0))
        elif opts.cross_sigma_mps > 0:
            prior_col = ucol[:, :, 1].ravel()
            prior_sig = np.full(len(prior_col), opts.cross_sigma_mps)
        else:
            free[ucol[:, :, 1].ravel()] = False
            prior_col, prior_sig = np.zeros(0, np.int64), np.zeros(0)
        sc = np.zeros((0, 2), np.int64)
        if opts.speed_change_sigma_mps > 0 and M > 1:
            sc = np.stack([ucol[:, :-1, 0].ravel(), ucol[:, 1:, 0].ravel()], axis=1)
        s_cols = ucol[:, :, 0].ravel()
        hin_col = np.concatenate([s_cols, s_cols])
        hin_bound = np.concatenate([np.zeros(len(s_cols)), np.full(len(s_cols), opts.v_max_mps)])
        hin_sign = np.concatenate([-np.ones(len(s_cols)), np.ones(len(s_cols))])
    else:
        xt = None
        prior_col, prior_sig = np.zeros(0, np.int64), np.zeros(0)
        sc = np.zeros((0, 2), np.int64)
        cols, bounds, signs = [], [], []
        for ax, f in ((0, np.cos), (1, np.sin)):
            comp = f(heading)                                                   # (n, M)
            c = ucol[:, :, ax]
            pos, neg = comp > tol_heading, comp < -tol_heading
            cols += [c[pos], c[neg]]
            bounds += [np.zeros(pos.sum()), np.zeros(neg.sum())]
            signs += [-np.ones(pos.sum()), np.ones(neg.sum())]
            cols += [c.ravel(), c.ravel()]                                      # |v_axis| <= v_max
            bounds += [np.full(c.size, opts.v_max_mps), np.full(c.size, -opts.v_max_mps)]
            signs += [np.ones(c.size), -np.ones(c.size)]
        hin_col, hin_bound, hin_sign = np.concatenate(cols), np.concatenate(bounds), np.concatenate(signs)
    r = np.asarray(r, float)
    return HeadingWindow(
        robots=np.arange(n) if robots is None else np.asarray(robots, np.int64), origin=int(origin),
        nodes_t=nodes, cycles=tuple(cycles), model=opts.model,
        gid=np.arange(len(r)) if gid is None else np.asarray(gid), a=a, b=b, ma=ma, mb=mb, Ba=Ba, Bb=Bb,
        r=r, dz=np.asarray(dz, float), sig_r=np.asarray(sig_r, float),
        rcycle=np.zeros(len(r), np.int64) if rcycle is None else np.asarray(rcycle),
        Bf=Bf, heading_rad=heading, free=free, prior_col=np.asarray(prior_col, np.int64),
        prior_sig=np.asarray(prior_sig, float), sc_cols=np.asarray(sc, np.int64),
        sc_sig=float(opts.speed_change_sigma_mps), hin_col=np.asarray(hin_col, np.int64),
        hin_bound=np.asarray(hin_bound, float), hin_sign=np.asarray(hin_sign, float),
        hin_sig=float(opts.bound_tol_mps), v_max=float(opts.v_max_mps),
        **({} if xt is None else dict(xt_cols=xt[0], xt_vals=xt[1], xt_var0=xt[2])))


def cross_track_covariance(nodes_t: np.ndarray, sample_t: np.ndarray, opts: HeadingOptions,
                           n_sub: int = 16) -> np.ndarray:
    """Prior covariance (m^2/s^2) of one robot's mean cross-track speeds over the intervals, (M, M).

    The heading between nodes is interpolated between compass samples, so a
    sample's noise (``compass_noise_deg``) enters every interval its
    interpolation weight reaches (adjacent intervals share samples), and the
    robot's compass bias (``compass_bias_std_deg``) enters all of them alike.  At
    the speed ``nominal_speed_mps`` a heading error ``d`` is a cross-track
    speed ``v d``.  Plus an independent ``cross_sigma_mps`` per interval
    (turns between samples, model error):
    ``C = (v s_psi)^2 W W^T + (v s_b)^2 1 1^T + s_x^2 I``, with ``W[m, j]`` the
    mean over interval ``m`` of sample ``j``'s interpolation weight.
    The same where a movement vector's mean heading bends the curve
    (:func:`heading_series`): shrinking it there by the vector's own noise
    committed earlier and overconfidently (NEES 1.3-1.9 per axis against
    0.94, ``benchmarks/accept_move.py --case heading --seeds 2``).
    """
    nodes = np.asarray(nodes_t, float)
    M = len(nodes) - 1
    ts = np.asarray(sample_t, float)
    v = opts.nominal_speed_mps
    C = np.eye(M) * opts.cross_sigma_mps ** 2 + (v * np.deg2rad(opts.compass_bias_std_deg)) ** 2
    if ts.size and opts.noise.compass_noise_deg > 0:
        lo, hi = np.searchsorted(ts, nodes[0], "right") - 1, np.searchsorted(ts, nodes[-1], "left") + 1
        idx = np.arange(max(lo, 0), min(hi, len(ts) - 1) + 1)
        fr = (np.arange(n_sub) + 0.5) / n_sub
        tt = nodes[:-1, None] + np.diff(nodes)[:, None] * fr[None, :]             # (M, n_sub)
        W = np.zeros((M, len(idx)))
        for q, j in enumerate(idx):
            e = np.zeros(len(ts))
            e[j] = 1.0
            W[:, q] = np.interp(tt, ts, e).mean(axis=1)
        C = C + (v * np.deg2rad(opts.noise.compass_noise_deg)) ** 2 * (W @ W.T)
    return C


#: Points per interval of the heading curve between two compass samples a movement vector shapes.
_MOVE_POINTS = 8


def heading_series(ep: Epochs, i: int):
    """Times and unwrapped headings (rad) of robot ``i`` (global index), to interpolate linearly; empty when none.

    The compass samples, and where the robot's movement vector over the
    interval between two of them was used (:func:`shoal.solve.epochs.screen_moves`:
    its mean heading, or the direction of its displacement), the curve
    between them bends to that mean: ``psi(u) = (1 - u) h0 + u h1 + 6 (m -
    (h0 + h1) / 2) u (1 - u)`` at ``_MOVE_POINTS - 1`` points inside (``u``
    the fraction of the interval, ``m`` the vector's mean heading), whose
    mean over the interval is ``m``: the conditional mean of a deviation
    from the chord pinned at both samples, given its mean.
    """
    key = (i, "heading_only")
    if key not in ep._cache:
        sel = (ep.hb_robot == i) & np.isfinite(ep.heading_deg)
        t = ep.hb_t[sel]
        o = np.argsort(t)
        t, h = t[o], np.unwrap(np.deg2rad(ep.heading_deg[sel][o]))
        ep._cache[key] = _bend_to_moves(ep, np.flatnonzero(sel)[o], t, h)
    return ep._cache[key]


def _bend_to_moves(ep: Epochs, rows: np.ndarray, t: np.ndarray, h: np.ndarray):
    """The heading curve of :func:`heading_series` through samples ``(t, h)`` (heartbeat rows ``rows``)."""
    if ep.move_check is None or t.size < 2:
        return t, h
    used = ep.move_check[rows[1:], 0] == 1.0
    mv = ep.move[rows[1:]]
    starts = t[1:] - mv[:, 2]
    used &= np.abs(starts - t[:-1]) <= 1e-6 * np.maximum(1.0, np.abs(t[:-1]))   # the whole interval
    if not used.any():
        return t, h
    mean = np.where(np.isfinite(mv[:, 3]), np.deg2rad(mv[:, 3]), np.arctan2(mv[:, 1], mv[:, 0]))
    chord = 0.5 * (h[:-1] + h[1:])
    bump = 6.0 * (np.mod(mean - chord + np.pi, 2 * np.pi) - np.pi)
    u = np.arange(1, _MOVE_POINTS) / _MOVE_POINTS
    ts, hs = [t[:1]], [h[:1]]
    for k in range(len(t) - 1):
        if used[k]:
            ts.append(t[k] + u * (t[k + 1] - t[k]))
            hs.append((1 - u) * h[k] + u * h[k + 1] + bump[k] * u * (1 - u))
        ts.append(t[k + 1:k + 2])
        hs.append(h[k + 1:k + 2])
    return np.concatenate(ts), np.concatenate(hs)


def make_heading_window(ep: Epochs, robots: np.ndarray, origin: int, k0: int, k1: int,
                        opts: HeadingOptions = HeadingOptions(), exclude: np.ndarray | None = None) -> HeadingWindow:
    """The window problem for cycles ``k0..k1`` and the given robots (global indices).

    Raises
    ------
    ValueError
        If a robot of the problem never reports a heading.
    """
    robots = np.asarray(robots, np.int64)
    loc = np.full(ep.n_robots, -1, np.int64)
    loc[robots] = np.arange(len(robots))
    nodes = ep.boundaries[k0:k1 + 2]
    R = ep.ranges
    sel = (R.cycle >= k0) & (R.cycle <= k1) & (loc[R.rx] >= 0) & (loc[R.tx] >= 0)
    if exclude is not None:
        sel &= ~exclude
    gid = np.flatnonzero(sel)
    series = [heading_series(ep, int(g)) for g in robots]
    bad = [int(ep.ids[g]) for g, (t, _) in zip(robots, series) if t.size == 0]
    if bad:
        raise ValueError(f"method 'heading' needs a compass heading from every robot; robot(s) "
                         f"{', '.join(map(str, bad))} report none")

    def psi_fn(i, t):
        ts, h = series[i]
        return np.interp(t, ts, h)

    r = R.r[gid]
    dz = ep.depth(R.rx[gid], R.t_rx[gid]) - ep.depth(R.tx[gid], R.t_tx[gid])
    frac = np.clip(np.abs(dz) / np.maximum(r, 1e-6), 0, 1)
    sig_r = np.sqrt(opts.noise.range_noise_m ** 2 + 2 * (frac * opts.noise.depth_noise_m) ** 2
                    + (opts.noise.range_scale_frac * r) ** 2)
    return window_from_arrays(nodes_t=nodes, a=loc[R.rx[gid]], b=loc[R.tx[gid]], t_a=R.t_rx[gid],
                              t_b=R.t_tx[gid], r=r, dz=dz, sig_r=sig_r, psi_fn=psi_fn,
                              origin=int(loc[origin]), n=len(robots), opts=opts, robots=robots, gid=gid,
                              rcycle=R.cycle[gid], cycles=(k0, k1),
                              sample_t=[np.sort(ep.hb_t[(ep.hb_robot == g) & np.isfinite(ep.heading_deg)])
                                        for g in robots])   # the compass samples, not the curve's points
