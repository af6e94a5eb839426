"""Sound speed: a global range scale factor, estimated where the data can see it.

Every range is time of flight times an *assumed* sound speed, so a wrong
assumption scales every range by the same factor ``k = c_true / c_assumed``
(true path = ``k`` x logged range).  Ranges alone cannot see it: a scaled
configuration fits scaled ranges exactly.  Two things in the data are in true
metres and break that symmetry:

* **dead-reckoned displacements** (Method 1: speed log along the compass):
  a configuration scaled by ``k`` would need relative displacements scaled by
  ``k`` too, which the odometry contradicts;
* **depth differences** (the depth meter): a slant range is
  ``sqrt(h^2 + dz^2)`` with ``dz`` measured, so only ``k = 1`` fits ranges
  between robots at different depths with one horizontal shape.

:func:`estimate_range_scale` profiles the chi-square of committed Method 1
windows over ``k``: for each trial ``k`` the logged ranges are multiplied by
``k`` (``dataclasses.replace`` on the window of
:func:`~shoal.solve._window.make_window`) and every window is refitted,
warm-started, with the outlier set held fixed; the pooled chi-square is
minimised (bounded Brent) and the standard deviation read from its curvature
(delta chi-square = 1).  Windows are disjoint blocks of ``window`` (default 2)
consecutive committed cycles, so no range is counted twice.  The curvature
alone is optimistic: errors shared by many ranges (each depth sample serves
every range of its robot over two cycles, each depth meter has its own bias)
make the windows disagree more than their curvatures allow, so the std is
inflated by the scatter of the windows' own estimates (Birge ratio), and by
``sqrt(chi2 / dof)`` when the fit is worse than its sigmas say.  The range
sigmas are scaled with ``k`` too (range noise is timing noise times the sound
speed).  Measured over 10 seeds of 12 robots (``benchmarks/bench_sound_speed.py``):
RMS error 0.14 %, RMS of error / std 1.35-1.5, so the std is still somewhat
optimistic.

When it is **not observable** the result says so (``status =
"unobservable"``, ``scale`` NaN) and never gives a number:

* Method 2 (no speed log): the speeds are unknowns, so a scale of the ranges
  is absorbed by the speeds; only depth differences could fix it, and this
  estimator does not use them without a speed log;
* no committed Method 1 window (nothing to profile);
* the curvature is too small (std above ``max_std``, 0.2 %): e.g. robots
  at nearly one depth.  Such weak estimates scatter several times their std
  in the simulator (near-surface swarms with a surfacing scout), so they are
  withheld rather than reported.

**On board** (:class:`OnlineScale`, ``SpeedOptions.online_scale``, on by
default): the two-pass estimate above solves twice and reads the whole log.
Method 1 instead, after each committed cycle, takes the last
``online_scale_block`` (2) cycles' ranges -- a block disjoint from the earlier
ones -- linearised at the committed fit, and makes one Gauss-Newton step in
the scale with the other unknowns profiled out (:func:`block_scale_step`, a
Schur complement: one more factorisation of the block's normal matrix); the
blocks are pooled by their information with the same Birge-ratio inflation,
and later cycles' ranges are multiplied by the pooled scale once its std is
below 0.1 % (``online_scale_min_blocks``: from the first block on by default).  Causal: cycle ``k`` uses data up to ``k``.
Measured (``docs/georef.md``, "The on-board estimate"): RMS error
0.05-0.13 % of the final estimate over 20 seeds each of 12, 20, 60 and 200
robots; its std is optimistic by RMS(error / std) 1.3-2.3, and on the
200-robot swarms it is short by 0.04 % on average, like the two-pass one.

A speed-log scale error looks, to the odometry part, like a sound-speed error
(both trade metres of displacement against metres of range); depth
differences do not share it.

References
----------
R. dell'Erba, section 10 (sound speed as an open question); the simulator's
``acoustics.sound_speed_model`` / ``assumed_sound_speed_mps``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from shoal.model import Heartbeat
from shoal.solve._fit import FitOptions, fit_window
from shoal.solve._lsq import levenberg_marquardt
from shoal.solve._result import Solution
from shoal.noise import SensorNoise
from shoal.solve._window import make_window
from shoal.solve.epochs import Epochs, build_epochs

__all__ = ["OnlineScale", "RangeScale", "block_scale_step", "correct_sound_speed", "estimate_range_scale",
           "pool_online_scale", "rescale_ranges", "scale_window"]


@dataclass(frozen=True)
class RangeScale:
    """The range scale factor a log supports.

    Attributes
    ----------
    status : str
        ``estimated`` or ``unobservable``.
    scale : float
        ``k = c_true / c_assumed``: true path = ``k`` x logged range; NaN when
        unobservable.  E.g. 1.01 means the water carries sound 1 % faster than
        assumed and every range is 1 % short.
    std : float
        Its standard deviation (NaN when unobservable).
    sound_speed_mps : float
        The corrected sound speed, ``k`` x the assumed one (m/s).
    assumed_sound_speed_mps : float
    message : str
        What was used, or why it is not observable.
    n_windows, n_ranges : int
        Disjoint windows and ranges pooled.
    chi2 : float
        Pooled chi-square at ``scale``.
    dof : int
        Its degrees of freedom (one taken by the scale).
    """

    status: str
    scale: float
    std: float
    sound_speed_mps: float
    assumed_sound_speed_mps: float
    message: str
    n_windows: int = 0
    n_ranges: int = 0
    chi2: float = float("nan")
    dof: int = 0

    def to_dict(self) -> dict:
        """JSON-ready (NaN as None)."""
        out = {}
        for k, v in self.__dict__.items():
            out[k] = None if isinstance(v, float) and not np.isfinite(v) else v
        return out


def rescale_ranges(heartbeats: Sequence[Heartbeat], scale: float) -> tuple[Heartbeat, ...]:
    """The log with every range multiplied by ``scale`` (re-solve with a corrected sound speed).

    Examples
    --------
    >>> from shoal.model import Range
    >>> hb = rescale_ranges([Heartbeat(id=1, t=0.0, ranges=(Range(2, 10.0),))], 1.01)[0]
    >>> round(hb.ranges[0].r, 6)
    10.1
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0; got {scale!r}")
    return tuple(replace(hb, ranges=tuple(replace(rg, r=rg.r * scale) for rg in hb.ranges)) for hb in heartbeats)


def _unobservable(why: str, assumed: float, **kw) -> RangeScale:
    return RangeScale("unobservable", float("nan"), float("nan"), float("nan"), assumed, why, **kw)


def _method_of(sol: Solution) -> str:
    return str(sol.options.get("picked", sol.method)) if sol.method == "auto" else sol.method


def _blocks(sol: Solution, window: int) -> list[tuple[int, int]]:
    """Disjoint runs of ``window`` consecutive committed cycles (first, last)."""
    out = []
    k = 0
    ok = [c.status == "unique" for c in sol.cycles]
    while k + window <= len(ok):
        if all(ok[k:k + window]):
            out.append((k, k + window - 1))
            k += window
        else:
            k += 1
    return out


def _scaled(win, s: float):
    """``win`` with every range multiplied by ``s`` (its sparsity pattern reused).

    The range sigmas are multiplied too: range noise is timing noise times the
    sound speed, in the logged metres, so the residual stays the logged-range
    residual ``(rho / s - r) / sigma``.  Scaling only the ranges would shrink
    every noise residual with ``s`` and pull the estimate low (a planar swarm,
    where ``k`` is unobservable, would then "prefer" ``k -> 0``).
    """
    ws = replace(win, r=win.r * s, sig_r=win.sig_r * s)
    pat = getattr(win, "_pat", None)   # the Jacobian pattern does not depend on r
    if pat is not None:
        object.__setattr__(ws, "_pat", pat)
    return ws


def _initial_nodes(sol: Solution, win, k0: int, k1: int) -> np.ndarray:
    """Node positions of ``win`` from the committed configurations (origin dead-reckoned)."""
    idx = win.robots
    P = np.zeros((win.n, win.n_nodes, 2))
    track = win.drn[win.origin] - win.drn[win.origin, 0]            # origin's DR, (n_nodes, 2)
    for m in range(1, win.n_nodes):
        P[:, m] = sol.cycles[k0 + m - 1].positions[idx] + track[m]
    P[:, 0] = P[:, 1] - (win.drn[:, 1] - win.drn[:, 0])
    return P


def estimate_range_scale(solution: Solution, heartbeats: Sequence[Heartbeat] | Epochs, *,
                         assumed_sound_speed_mps: float | None = None, window: int = 2,
                         noise: SensorNoise | None = None, fit: FitOptions | None = None,
                         bounds: tuple[float, float] = (0.9, 1.1), max_std: float = 0.002,
                         blas_threads: int | None = 1) -> RangeScale:
    """Estimate the global range scale factor ``k = c_true / c_assumed``.

    Parameters
    ----------
    solution : Solution
        A Method 1 solution (``method="speed"``, or ``"auto"`` that picked it)
        of the same log.
    heartbeats : sequence of Heartbeat, or Epochs
        The log.
    assumed_sound_speed_mps : float, optional
        The speed the ranges were converted with (m/s); default the
        solution's (:attr:`Solution.sound_speed_mps`).
    window : int
        Cycles per pooled window.  Short windows give more of them, so their
        scatter (which inflates the std) is better estimated; the scale is
        seen mostly through depth differences, within each cycle.
    noise : SensorNoise, optional
        Sensor noise (default the solution's, else the defaults); its
        ``range_scale_frac`` is set to 0, since the scale is now estimated.
    fit : FitOptions, optional
        Outlier rejection of the first fit (default the solver's).
    bounds : (float, float)
        Search interval for ``k``.
    max_std : float
        A std above this means "not observable" (no number is reported).
        0.2 % by default: in logs whose depths barely differ the estimate
        scatters several times its std (measured: RMS error / std 2.3, up
        to 1.8 % off), so only well-pinned estimates are reported.
    blas_threads : int or None
        BLAS threads while fitting (as in :func:`shoal.solve.solve`; many
        small factorisations are far slower multi-threaded).

    Returns
    -------
    RangeScale
    """
    from shoal.solve import _blas_limit

    lo, hi = map(float, bounds)
    with _blas_limit(blas_threads):
        return _estimate(solution, heartbeats, assumed_sound_speed_mps, window, noise, fit, lo, hi, max_std)


def _estimate(solution, heartbeats, assumed_sound_speed_mps, window, noise, fit, lo, hi, max_std) -> RangeScale:
    bounds = (lo, hi)
    if not (0 < lo < 1 < hi):
        raise ValueError(f"The 'bounds' parameter of estimate_range_scale must satisfy 0 < lo < 1 < hi. "
                         f"Got {bounds!r} instead.")
    assumed = float(solution.sound_speed_mps if assumed_sound_speed_mps is None else assumed_sound_speed_mps)
    sol = solution
    method = _method_of(sol)
    if method != "speed":
        return _unobservable(
            f"method {method!r} has no speed log: the displacements are unknown in metres, so a scale of the "
            "ranges is absorbed by the recovered speeds (only depth differences could fix it, which this "
            "estimator does not use without a speed log)", assumed)
    opts = sol.options or {}
    W = int(window)
    if W < 1:
        raise ValueError(f"The 'window' parameter of estimate_range_scale must be an int >= 1. Got {window!r} instead.")
    if noise is None:
        nz = opts.get("noise")
        noise = SensorNoise(**nz) if isinstance(nz, dict) else SensorNoise()
    if fit is None:
        fo = opts.get("fit")
        fit = FitOptions(**fo) if isinstance(fo, dict) else FitOptions()
    blocks = _blocks(sol, W)
    if not blocks:
        return _unobservable(f"no {W} consecutive committed cycles to estimate it from", assumed)
    ep = heartbeats if isinstance(heartbeats, Epochs) else build_epochs(list(heartbeats), period_s=sol.period_s,
                                                                       sound_speed_mps=assumed)
    origin = int(np.searchsorted(ep.ids, sol.origin))
    flat = replace(noise, range_scale_frac=0.0)

    # windows: robots committed in every cycle of the block; outliers from a fit at k = 1
    wins = []
    for k0, k1 in blocks:
        ok = np.all([sol.cycles[k].robot_status == "unique" for k in range(k0, k1 + 1)], axis=0)
        ok &= np.all([np.all(np.isfinite(sol.cycles[k].positions), axis=1) for k in range(k0, k1 + 1)], axis=0)
        ok[origin] = True
        robots = np.r_[origin, np.flatnonzero(ok & (np.arange(ep.n_robots) != origin))]
        if len(robots) < 3:
            continue
        w0 = make_window(ep, robots, origin, k0, k1, noise=noise)
        f0 = fit_window(w0, w0.pack(_initial_nodes(sol, w0, k0, k1)), fit)
        wins.append([make_window(ep, robots, origin, k0, k1, noise=flat), f0.x, f0.keep])
    if not wins:
        return _unobservable("no committed window with 3 or more robots", assumed)

    def refit(w, x, keep, s):
        ws = _scaled(w, s)
        m = ws.range_mask(keep)
        res = levenberg_marquardt(ws.residuals, None, x, normal=ws.normal_equations, mask=m, huber_k=None,
                                  max_iter=20, xtol=1e-5, ftol=1e-10)
        return res, m

    def chi2_at(s: float, update: bool = True) -> float:
        tot = 0.0
        for rec in wins:
            res, m = refit(*rec, s)
            if update:
                rec[1] = res.x
            tot += float(np.sum(res.residuals[m] ** 2))
        return tot

    from scipy.optimize import minimize_scalar

    s_hat = 1.0
    for _ in range(2):   # the second round re-decides the outliers at the estimated scale
        r = minimize_scalar(chi2_at, bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
        s_hat = float(r.x)
        changed = False
        for rec in wins:
            res, _ = refit(*rec, s_hat)
            new = np.abs(res.residuals[:rec[0].n_ranges]) <= fit.reject_sigma
            keep = rec[2]
            if not np.array_equal(new, keep):
                rec[2] = new
                changed = True
        if not changed:
            break
    # curvature per window (delta chi-square = 1), and the scatter of the windows' own estimates
    def per_window(s):
        return np.array([float(np.sum(res.residuals[m] ** 2)) for res, m in (refit(*rec, s) for rec in wins)])

    chi2_at(s_hat)                      # warm starts at the estimate
    h = 1e-3
    c0, cp, cm = per_window(s_hat), per_window(s_hat + h), per_window(s_hat - h)
    d2w = (cp - 2 * c0 + cm) / h ** 2
    d1w = (cp - cm) / (2 * h)
    d2 = float(d2w.sum())
    n_r = int(sum(int(rec[2].sum()) for rec in wins))
    dof = int(sum(int(rec[0].range_mask(rec[2]).sum()) - rec[0].n_x for rec in wins)) - 1
    c0 = float(c0.sum())
    kw = dict(n_windows=len(wins), n_ranges=n_r, chi2=c0, dof=dof)
    if not d2 > 0:
        return _unobservable("the chi-square does not curve in the scale: the data do not constrain it", assumed,
                             **kw)
    std = float(np.sqrt(2.0 / d2))
    infl = np.sqrt(max(1.0, c0 / max(dof, 1)))
    if len(wins) >= 2 and np.all(d2w > 0):
        s_w = s_hat - d1w / d2w                               # each window's own estimate (Newton step)
        birge = float(np.sqrt(np.sum((s_w - s_hat) ** 2 * d2w / 2.0) / (len(wins) - 1)))
        infl = max(infl, birge)
    std *= float(infl)
    if std > max_std or not (lo < s_hat < hi):
        return _unobservable(f"barely constrained by the data (std {std:.4f} > {max_std}): too little depth "
                             "difference and relative motion", assumed, **kw)
    msg = (f"range scale {s_hat:.5f} +/- {std:.5f} (sound speed {s_hat * assumed:.1f} m/s for an assumed "
           f"{assumed:.1f}) from {len(wins)} windows, {n_r} ranges, chi-square {c0:.1f} / dof {dof}")
    return RangeScale("estimated", s_hat, std, s_hat * assumed, assumed, msg, **kw)


def correct_sound_speed(heartbeats: Sequence[Heartbeat], *, method: str = "speed",
                        assumed_sound_speed_mps: float = 1500.0, loose_scale_frac: float = 0.02,
                        solution: Solution | None = None, **solve_kwargs) -> tuple[Solution, RangeScale, tuple[Heartbeat, ...]]:
    """Solve, estimate the range scale, and re-solve with every range corrected.

    A large sound-speed error can keep Method 1 from committing at all where
    the depths differ much (exactly where the scale is observable: the
    solver's ``range_scale_frac`` of 0.3 % cannot absorb 1 % on 20 m depth
    differences).  Then the log is solved once more with ranges allowed
    ``loose_scale_frac`` of scale error, only to get a committed configuration
    to estimate from.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    method : str
        Solver method; the scale is observable only with ``"speed"`` (and
        ``"auto"`` that picks it).
    assumed_sound_speed_mps : float
    loose_scale_frac : float
        ``range_scale_frac`` of the fallback solve (0: no fallback).
    solution : Solution, optional
        The first solve, when already done (same method and options).
    **solve_kwargs
        Passed to :func:`shoal.solve.solve` (e.g. ``origin``, ``window``, ``noise``).

    Returns
    -------
    solution : Solution
        On the corrected ranges when the scale was estimated, else the first solve.
    scale : RangeScale
    heartbeats : tuple of Heartbeat
        The (corrected) log the solution belongs to.
    """
    from shoal.solve import solve

    hbs = tuple(heartbeats)
    kw = dict(solve_kwargs, method=method, sound_speed_mps=assumed_sound_speed_mps)
    sol = solution if solution is not None else solve(hbs, **kw)
    est = estimate_range_scale(sol, hbs, assumed_sound_speed_mps=assumed_sound_speed_mps)
    if est.status != "estimated" and loose_scale_frac > 0 and _method_of(sol) == "speed" and est.n_windows == 0:
        base = solve_kwargs.get("noise") or SensorNoise()
        loose = solve(hbs, **dict(kw, method="speed", noise=replace(base, range_scale_frac=loose_scale_frac)))
        est = estimate_range_scale(loose, hbs, assumed_sound_speed_mps=assumed_sound_speed_mps, noise=base)
        if est.status == "estimated":
            est = replace(est, message=est.message + f" (from a first solve allowing {loose_scale_frac:.1%} "
                          "range scale error: with the assumed sound speed nothing committed)")
    if est.status != "estimated":
        return sol, est, hbs
    fixed = rescale_ranges(hbs, est.scale)
    return solve(fixed, **kw), est, fixed


# ---------------------------------------------------------------------------------------
# on board: a causal running estimate, one Gauss-Newton step per disjoint block of cycles


@dataclass(frozen=True)
class OnlineScale:
    """The running, causal range scale estimate of Method 1 (``SpeedOptions.online_scale``).

    After a committed cycle ``k``, the last ``block`` cycles' ranges (a block
    disjoint from every earlier one: no range is counted twice) give one
    Gauss-Newton step in the scale with the window's other unknowns profiled
    out (:func:`block_scale_step`); the blocks' estimates are pooled by their
    information, and the std is inflated by the blocks' scatter (Birge ratio)
    as :func:`estimate_range_scale` does.  Cycle ``k + 1`` and later multiply
    their ranges by ``applied``, which follows ``scale`` once ``std`` is below
    the threshold (and ``min_blocks`` blocks are pooled): cycle ``k`` never
    uses data after it.

    Attributes
    ----------
    scale : float
        ``k = c_true / c_assumed`` pooled so far (NaN before the first block).
    std : float
        Its std (NaN before the first block; inflated by the Birge ratio).
    applied : float
        The scale the next windows' ranges are multiplied by.
    last_cycle : int
        Last cycle of the last block used (-1: none).
    n_blocks : int
        Blocks pooled so far.
    info : float
        Their total information (1 / variance, in ``k``).
    scatter : float
        Their information-weighted squared deviation from ``scale`` (the Birge
        ratio's chi-square), updated block by block: the state has a fixed
        size however long the mission.
    """

    scale: float = float("nan")
    std: float = float("nan")
    applied: float = 1.0
    last_cycle: int = -1
    n_blocks: int = 0
    info: float = 0.0
    scatter: float = 0.0

    def report(self, used: float) -> tuple[float, float, float]:
        """``(scale, std, used)``, the :attr:`CycleEstimate.range_scale` field: this estimate
        and the scale ``used`` on the cycle's own ranges (the ``applied`` of the state before it)."""
        return (float(self.scale), float(self.std), float(used))


def pool_online_scale(state: OnlineScale, k_block: float, info: float, last_cycle: int, *,
                      max_std: float = 0.001, min_blocks: int = 1) -> OnlineScale:
    """``state`` with one more block's estimate ``k_block`` (information ``info``, 1/var) pooled in.

    The pooled std is ``1 / sqrt(sum info)`` times the Birge ratio
    ``sqrt(chi2 / (n - 1))`` of the blocks about their mean when above 1 (the
    blocks disagree more than their information allows: shared errors).  The
    estimate is applied once its std is below ``max_std`` and ``min_blocks``
    blocks are pooled (one block has no scatter to check its std with; while
    the std is above ``max_std`` the last applied value stays).

    Examples
    --------
    >>> s = pool_online_scale(OnlineScale(), 1.01, 1e7, 3, min_blocks=2)
    >>> round(s.scale, 4), s.applied
    (1.01, 1.0)
    >>> s = pool_online_scale(s, 1.0102, 1e7, 5, min_blocks=2)
    >>> round(s.scale, 4), round(s.applied, 4)
    (1.0101, 1.0101)
    """
    if not (np.isfinite(k_block) and np.isfinite(info) and info > 0):
        return replace(state, last_cycle=int(last_cycle))
    k, w = float(k_block), float(info)
    n = state.n_blocks + 1
    total = state.info + w
    prev = state.scale if state.n_blocks else k
    k_hat = prev + (w / total) * (k - prev)                       # weighted running mean (West 1979)
    scatter = state.scatter + w * (k - prev) * (k - k_hat)
    std = float(1.0 / np.sqrt(total))
    if n >= 2:
        std *= max(1.0, float(np.sqrt(max(scatter, 0.0) / (n - 1))))
    applied = k_hat if (std < max_std and n >= min_blocks) else state.applied
    return OnlineScale(float(k_hat), std, float(applied), int(last_cycle), n, float(total), float(scatter))


def block_scale_step(win, x: np.ndarray, keep: np.ndarray, huber_k: float | None,
                     iterations: int = 2) -> tuple[float, float]:
    """A Gauss-Newton step in the range scale of ``win`` at ``x``, the other unknowns profiled out.

    The ranges are taken as scaled by ``1 + s`` (sigmas too, see :func:`_scaled`),
    so a range row's column in ``s`` is ``d e / d s = -rho / sigma_r``.  With the
    normal matrix ``H`` (rejected ranges ``~keep`` weight 0, and the window's
    fixed-lag prior rows left out: they hold earlier cycles' ranges, already
    counted in earlier blocks) the joint step in ``(x, s)`` is, by the Schur
    complement on ``s``::

        s = -(g_s - H_sx H_xx^-1 g_x) / I,   I = H_ss - H_sx H_xx^-1 H_xs,
        dx = -H_xx^-1 (g_x + H_xs s)

    (one factorisation of ``H_xx``, two right-hand sides).  The first
    iteration is plain least squares (at ``x`` the residuals carry the scale
    error itself, which a Huber loss would take for outliers); each further
    one re-weights with the Huber weights of the residuals the linear model
    predicts after the step, from the same linearisation.  ``I`` is divided
    by ``chi2 / dof`` (of those predicted residuals) when the fit is worse
    than its sigmas say.  Returns ``(s, I)``; ``(nan, 0)`` when ``H_xx`` is
    singular.  ``win`` should carry range sigmas *without* a scale term
    (``SensorNoise.range_scale_frac = 0``): that term is the scale error itself.
    """
    from shoal.solve._fit import _solve_h
    from shoal.solve._lsq import huber_weights
    R = win.n_ranges
    e = win.residuals(x)
    m = win.range_mask(keep).astype(float)
    if getattr(win, "n_prior", 0):
        m[win.n_res - win.n_prior:] = 0.0
    J = win.jacobian(x)
    rho = e[:R] * win.sig_r + win.r
    js = np.zeros(win.n_res)
    js[:R] = -rho / win.sig_r
    w = m
    s, info, e1 = float("nan"), 0.0, e
    for it in range(max(1, iterations)):
        if it:
            w = huber_weights(e1, huber_k, win.robust_rows()) * m
        H, g = win.normal_equations(x, e, w)
        h_xs = np.asarray(J.T @ (w * js)).ravel()
        g_s = float(np.sum(w * js * e))
        h_ss = float(np.sum(w * js * js))
        sol = _solve_h(H, np.column_stack([h_xs, g]))
        if sol is None:
            return float("nan"), 0.0
        info = h_ss - float(h_xs @ sol[:, 0])
        if not info > 0:
            return float("nan"), 0.0
        s = -(g_s - float(h_xs @ sol[:, 1])) / info
        dx = -(sol[:, 1] + sol[:, 0] * s)
        e1 = e + np.asarray(J @ dx).ravel() + js * s
    kept = m > 0
    dof = int(kept.sum()) - win.n_x - 1
    c2 = float(np.sum(w[kept] * e1[kept] ** 2))
    if dof > 0 and c2 > dof:
        info *= dof / c2
    return float(s), float(info)


def scale_window(win, s: float):
    """``win`` with its ranges (and range sigmas) multiplied by ``s`` (1: ``win`` itself)."""
    return win if s == 1.0 else _scaled(win, float(s))
