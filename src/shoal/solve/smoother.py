"""Smoothing a finished log: one least-squares fit over every committed cycle.

Method 1 (:mod:`shoal.solve._speed`) is a *live* solver: cycle ``k``'s estimate
is the last node of a window of the last few cycles, so it uses only data up to
``k`` and the rows jump from cycle to cycle.  After the mission the whole log
is there, and a *smoothed* estimate of cycle ``k`` may use the cycles after it
too (``DESIGN.md``, "Live and smoothed").  :func:`smooth` does that:

1. the committed cycles (status ``unique``) are cut into maximal runs of
   consecutive cycles;
2. each run becomes ONE window problem (:func:`shoal.solve._window.make_window`)
   whose nodes are every cycle boundary of the run -- plus the ``window - 1``
   cycles before it, whose data the run's first committed estimate already
   used -- with every robot the live solver placed in the run and the origin;
3. it is warm-started from the live rows (each cycle's configuration at its end
   node, the origin dead-reckoned between nodes, a robot missing at a node
   dead-reckoned from its nearest placed one) and fitted with the live solver's
   robust model (:func:`shoal.solve._fit.fit_window`: Huber loss, outlier
   rejection, chi-square verdict; sparse factorisation for large problems);
4. each committed cycle's row becomes the fit's end node of that cycle,
   relative to the origin at the same time, with its covariance from the whole
   window's normal matrix (:func:`shoal.solve._fit.node_relative_covariances`).

The smoother never decides anything the live solver did not: statuses, per-robot
statuses and candidate counts are the input's, and a robot gets a smoothed
position only in the rows where the live solver placed it.  Cycles outside the
committed runs keep their rows.  A run whose whole fit fails its chi-square
test keeps its live rows, and its messages say so.

The range scale (sound speed): the live solver multiplies each cycle's ranges by
its running on-board estimate (``SpeedOptions.online_scale``); the smoother
multiplies every range of a run by the one the live solver used on the run's
last cycle, its estimate from the most data.  Re-estimating one scale over the
whole run (a Gauss-Newton step at the fit, then a refit) moved it by less than
its std and the RMSE by under 3 mm on the default scenario, so it is not done;
the range sigmas keep the live model's ``range_scale_frac``, which also covers
the dead-reckoning error at the ranges' own times (without it a 200-robot
run fails its chi-square test).

Variance components (``estimate_noise=True``): a whole log has enough residuals to
check the noise model's odometry sigma.  It is multiplied by ``sqrt(sum e^2 / r)``
of the odometry rows (``e`` their normalised residuals, ``r = sum (1 - j^T H^-1 j)``
their redundancy, from the band of ``H^-1``) and the run refitted, a few rounds
(Helmert / Forstner variance-component estimation); it converges to the same
sigma from a start 3x too large (``tests/test_smoother.py``).  On the default
scenario it finds the odometry sigma 0.7-0.8 times the live model's and lowers
the RMSE by about 3 % (``benchmarks/accept_smooth.py --estimate-noise``).  The
common-heading prior is not estimated: once it is tight its rows carry almost
no redundancy, and the estimate wandered (0.1-0.7 times) from start to start.

Merged-swarm solutions (:func:`shoal.solve.swarm.solve_swarm`, e.g.
``examples/sparse200.toml``) have the same rows (relative to one origin,
committed per cycle) and their joint window is the same problem, so
:func:`smooth` applies to them unchanged (with the joint window's
common-heading prior, ``SwarmOptions.joint_common_heading_deg``).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from shoal.solve._fit import FitOptions, _normal_matrix, band_inverse, fit_window, node_relative_covariances
from shoal.solve._result import CycleEstimate, Solution
from shoal.noise import SensorNoise
from shoal.solve._window import Window, make_window
from shoal.solve.epochs import Epochs
from shoal.solve.sound_speed import scale_window

__all__ = ["smooth"]

#: At most this many variance-component rounds (``estimate_noise``): estimate, refit; they stop
#: earlier once the factor changes by less than ``VCE_TOL``.
VCE_ROUNDS = 4
VCE_TOL = 0.02
#: Bounds on the estimated odometry sigma factor (relative to the input noise).
VCE_LIMITS = (0.1, 10.0)


def smooth(ep: Epochs, sol: Solution, *, noise: SensorNoise | None = None,
           fit: FitOptions | None = None, estimate_noise: bool = False, blas_threads: int | None = 1) -> Solution:
    """The smoothed estimate of every committed cycle of a Method 1 solution.

    Parameters
    ----------
    ep : Epochs
        The cycles ``sol`` was computed on (``shoal.solve.build_epochs`` of the
        same log and period).
    sol : Solution
        A Method 1 solution: ``shoal.solve(..., method="speed")`` (or ``"auto"``
        that picked it), including merged-swarm solutions; the origin is ``sol``'s.
    noise : SensorNoise, optional
        Sensor noise of the fit (default: the one ``sol`` ran with, with a
        merged swarm's joint common-heading prior).
    fit : FitOptions, optional
        Robust loss, outlier rejection and chi-square test (default: ``sol``'s).
    estimate_noise : bool
        Also estimate, per run, a factor on the odometry sigma from the fit's
        own residuals (variance components, module docstring), and refit with
        it.  Off: the noise as given.
    blas_threads : int or None
        BLAS threads while fitting (as in :func:`shoal.solve.solve`: many small
        factorisations are far slower multi-threaded; None: leave as is).

    Returns
    -------
    Solution
        ``sol`` with the committed rows smoothed (positions at each cycle's
        end, relative to the origin at the same time, NED metres; ``sigma`` and
        ``covariance`` from the whole run's fit; ``cost``/``dof`` the run's
        chi-square), every status unchanged, ``options["estimate"] ==
        "smoothed"`` and ``options["smoother"]`` one record per run.

    Raises
    ------
    ValueError
        ``sol`` is not a Method 1 solution, or ``ep`` holds other robots.

    Examples
    --------
    >>> from shoal.solve import build_epochs, solve
    >>> from shoal.solve import exact_log
    >>> hbs, truth = exact_log([[0, 0], [12, 3], [4, 14], [-9, 7]],
    ...                        [[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2]], [10, 14, 8, 20], n_cycles=4)
    >>> ep = build_epochs(hbs)
    >>> sm = smooth(ep, solve(ep, method="speed"))
    >>> sm.options["estimate"], sm.status == solve(ep, method="speed").status
    ('smoothed', True)
    """
    method = str(sol.options.get("picked", sol.method)) if sol.method == "auto" else sol.method
    if method != "speed":
        raise ValueError(f"smooth needs a Method 1 solution (method 'speed'); got method {method!r}")
    if not np.array_equal(np.asarray(ep.ids), np.asarray(sol.ids)):
        raise ValueError("smooth: the epochs hold other robots than the solution "
                         f"({len(ep.ids)} robots against {len(sol.ids)})")
    if len(sol.cycles) > ep.n_cycles:
        raise ValueError(f"smooth: the solution has {len(sol.cycles)} cycles, the epochs only {ep.n_cycles}")
    from shoal.solve import _blas_limit
    with _blas_limit(blas_threads):
        return _smooth(ep, sol, noise, fit, estimate_noise)


def _smooth(ep: Epochs, sol: Solution, noise: SensorNoise | None, fit: FitOptions | None,
            estimate_noise: bool) -> Solution:
    opts = sol.options or {}
    noise = _noise_of(opts) if noise is None else noise
    fit = _fit_of(opts) if fit is None else fit
    lead = max(int(opts.get("window", 4)) - 1, 0)
    origin = ep.index_of(int(sol.origin))
    cycles = list(sol.cycles)
    records = []
    for k0, k1 in _committed_runs(sol):
        t0 = time.perf_counter()
        rows, rec = _smooth_run(ep, sol, origin, k0, k1, max(0, k0 - lead), noise, fit, estimate_noise)
        rec["solve_time_s"] = time.perf_counter() - t0
        records.append(rec)
        for k, c in zip(range(k0, k1 + 1), rows):
            cycles[k] = c
    options = {**opts, "estimate": "smoothed", "smoother": records}
    return replace(sol, cycles=tuple(cycles), options=options)


def _noise_of(opts: dict) -> SensorNoise:
    nz = opts.get("noise")
    noise = SensorNoise(**nz) if isinstance(nz, dict) else nz if isinstance(nz, SensorNoise) else SensorNoise()
    joint = (opts.get("swarm") or {}).get("joint_common_heading_deg") if isinstance(opts.get("swarm"), dict) else None
    if joint is not None:   # a merged swarm's joint window has its own common-heading prior (solve_swarm)
        noise = replace(noise, sigma_common_heading_deg=float(joint))
    return noise


def _fit_of(opts: dict) -> FitOptions:
    fo = opts.get("fit")
    return FitOptions(**fo) if isinstance(fo, dict) else fo if isinstance(fo, FitOptions) else FitOptions()


def _committed_runs(sol: Solution) -> list[tuple[int, int]]:
    """Maximal runs ``(first, last)`` of consecutive cycles with status ``unique``."""
    out, start = [], None
    for k, c in enumerate(sol.cycles):
        if c.status == "unique" and start is None:
            start = k
        elif c.status != "unique" and start is not None:
            out.append((start, k - 1))
            start = None
    if start is not None:
        out.append((start, len(sol.cycles) - 1))
    return out


def _placed(sol: Solution, k0: int, k1: int) -> np.ndarray:
    """(n_cycles_in_run, n_robots) bool: where the live rows of cycles ``k0..k1`` place a robot."""
    return np.array([np.all(np.isfinite(sol.cycles[k].positions), axis=1) for k in range(k0, k1 + 1)])


def _warm_start(sol: Solution, win: Window, a: int, k0: int, k1: int) -> np.ndarray:
    """Node positions (n, n_nodes, 2) of ``win`` (cycles ``a..k1``) from the live rows of ``k0..k1``.

    Node ``m`` is the end of cycle ``a + m - 1``; a live row holds positions
    relative to the origin there, so the origin's own dead reckoning is added
    (the window's translation is free, only the origin's first node is pinned).
    A robot without a live row at a node is dead-reckoned from its nearest
    node that has one.
    """
    n, N = win.n, win.n_nodes
    track = win.drn[win.origin] - win.drn[win.origin, 0]
    P = np.full((n, N, 2), np.nan)
    for k in range(k0, k1 + 1):
        m = k - a + 1
        P[:, m] = sol.cycles[k].positions[win.robots] + track[m]
    have = np.all(np.isfinite(P), axis=2)               # (n, N)
    for i in range(n):
        idx = np.flatnonzero(have[i])
        if idx.size == 0 or idx.size == N:
            continue
        near = idx[np.argmin(np.abs(np.arange(N)[:, None] - idx[None, :]), axis=1)]
        miss = ~have[i]
        P[i, miss] = P[i, near[miss]] + win.drn[i, miss] - win.drn[i, near[miss]]
    return P - P[win.origin, 0]


def _live_scale(sol: Solution, k1: int) -> float:
    """The range scale the live solver used on cycle ``k1`` (1 without the on-board estimate)."""
    rs = sol.cycles[k1].range_scale
    return float(rs[2]) if len(rs) >= 3 and np.isfinite(rs[2]) else 1.0


def _smooth_run(ep: Epochs, sol: Solution, origin: int, k0: int, k1: int, a: int, noise: SensorNoise,
                fopts: FitOptions, estimate_noise: bool) -> tuple[list[CycleEstimate], dict]:
    """The smoothed rows of the committed run ``k0..k1`` (window from cycle ``a``) and the run's record."""
    placed = _placed(sol, k0, k1)
    others = np.flatnonzero(placed.any(axis=0) & (np.arange(ep.n_robots) != origin))
    robots = np.concatenate([[origin], others]).astype(np.int64)
    live = [sol.cycles[k] for k in range(k0, k1 + 1)]
    rec = {"cycles": [int(k0), int(k1)], "first_window_cycle": int(a), "robots": int(len(robots))}
    if len(robots) < 3:
        rec.update(passed=False, message="fewer than 3 robots placed: live rows kept")
        return live, rec
    s = _live_scale(sol, k1)
    win = scale_window(make_window(ep, robots, origin, a, k1, noise=noise), s)
    f = fit_window(win, win.pack(_warm_start(sol, win, a, k0, k1)), fopts)
    nfev = f.nfev
    c_o = 1.0
    for _ in range(VCE_ROUNDS if f.passed and estimate_noise else 0):
        est = _odometry_factor(win, f)
        if est is None:
            break
        c_o = float(np.clip(c_o * est, *VCE_LIMITS))
        w1 = scale_window(make_window(ep, robots, origin, a, k1, noise=_scaled_noise(noise, c_o)), s)
        g = fit_window(w1, f.x, fopts, keep=f.keep)
        nfev += g.nfev
        if not g.passed:
            break
        f, win = g, w1
        rec["odometry_sigma_factor"] = c_o
        if abs(est - 1) < VCE_TOL:
            break
    rec.update(passed=bool(f.passed), chi2=float(f.chi2), dof=int(f.dof), n_rejected=int(f.n_rejected),
               n_ranges=int(win.n_ranges), n_unknowns=int(win.n_x), nfev=int(nfev), range_scale=float(s))
    if not f.passed:
        why = (f"smoother: the fit of cycles {a}..{k1} fails its test ({f.message}); live rows kept")
        rec["message"] = why
        return [replace(c, message=f"{why}; {c.message}") for c in live], rec
    cov, rot = node_relative_covariances(win, f, _normal_matrix(win, f))
    what = (f"smoothed: one fit of cycles {a}..{k1}, {win.n} robots (chi-square {f.chi2:.1f}, dof {f.dof}, "
            f"{f.n_rejected} ranges rejected, ranges at scale {s:.5f})")
    rec["message"] = what
    rows = []
    for j, c in enumerate(live):
        m = k0 + j - a + 1
        q = f.P[:, m] - f.P[win.origin, m]
        ok = placed[j][robots]
        pos = np.array(c.positions, float)
        sig = np.array(c.sigma, float)
        cv = np.array(c.covariance, float)
        pos[robots[ok]] = q[ok]
        cv[robots[ok]] = cov[m][ok]
        sig[robots[ok]] = np.sqrt(np.stack([cov[m][ok, 0, 0], cov[m][ok, 1, 1]], axis=1))
        rows.append(replace(c, positions=pos, sigma=sig, covariance=cv, candidates=(pos.copy(),) + c.candidates[1:],
                            cost=float(f.chi2), dof=int(f.dof), n_rejected=int(f.n_rejected),
                            rotation_std_deg=float(np.rad2deg(rot[m])), message=f"{what}; {sol.estimate}: {c.message}"))
    return rows, rec


def _scaled_noise(noise: SensorNoise, c: float) -> SensorNoise:
    """``noise`` with the odometry sigma (every term of it, the movement vectors' too) multiplied by ``c``."""
    return replace(noise, speed_noise_frac=noise.speed_noise_frac * c, compass_noise_deg=noise.compass_noise_deg * c,
                   odo_frac=noise.odo_frac * c, odo_floor_m=noise.odo_floor_m * c,
                   move_frac=noise.move_frac * c, move_floor_m=noise.move_floor_m * c)


def _odometry_factor(win: Window, f) -> float | None:
    """Variance-component estimate at the fit: the factor ``sqrt(sum e^2 / r)`` of the odometry rows
    (``e`` their normalised residuals, ``r = sum (1 - j^T H^-1 j)`` their redundancy, from the band
    of ``H^-1``: :func:`shoal.solve._fit.band_inverse`); None when ``H`` is singular."""
    band = band_inverse(win, _normal_matrix(win, f))
    if band is None:
        return None
    groups, Z = band
    R, M = win.n_ranges, win.n_nodes - 1
    e = win.residuals(f.x)[R:R + 2 * win.n * M]
    c, v = win._blocks(f.x, ranges=False)[0]      # the odometry rows: columns (node m+1, node m, delta_m)
    mm = win._pattern()[3]
    q = np.zeros(len(c))
    pos = np.full(win.n_x, -1, np.int64)
    for m in range(M):                            # the rows of interval m touch node groups m and m+1 only
        rows = np.flatnonzero(mm == m)
        cols = np.concatenate([groups[m], groups[m + 1]])
        pos[cols] = np.arange(len(cols))
        g0 = len(groups[m])
        Zs = np.empty((len(cols), len(cols)))
        Zs[:g0, :g0], Zs[g0:, g0:] = Z[m, m], Z[m + 1, m + 1]
        Zs[g0:, :g0] = Z[m + 1, m]
        Zs[:g0, g0:] = Z[m + 1, m].T
        p = pos[c[rows]]
        vv = np.where(p >= 0, v[rows], 0.0)       # a fixed unknown (the gauge) has no column
        p = np.maximum(p, 0)
        q[rows] = np.einsum("ri,rij,rj->r", vv, Zs[p[:, :, None], p[:, None, :]], vv)
    r = float(np.sum(1.0 - q))
    return float(np.sqrt(np.sum(e ** 2) / r)) if r > 0 else None
