"""The configuration between cycles: at each heartbeat, or at any times asked for.

:func:`shoal.solve` estimates the swarm on a grid of cycles (every
``period_s``, the nodes of its window); ``solve(..., at="heartbeats")`` also
gives it at every heartbeat's emission time, what the origin robot displays as
each heartbeat arrives.  Every robot has a row at every time (NaN where not
placed), as in the cycle table.

* **live**: at time ``t``, the last cycle solved by then (the latest cycle
  whose end is at or before ``t``, what :class:`~shoal.solve.Tracker` holds
  once the heartbeat at ``t`` is in), each robot moved from that cycle's end to
  ``t`` by its dead reckoning from the heartbeats emitted up to ``t``
  (inclusive) and nothing later.  Status and candidates are that cycle's.  The
  covariance gains the extrapolation term
  (:func:`~shoal.solve.extrapolation.gap_inflation`) for the time since each robot's
  last heartbeat, in place of the cycle's own where no heartbeat of the robot
  came in since, plus the odometry of the displacement.  Before the first
  cycle is solved every row is ``unresolved``.
* **smoothed / window**: each robot's fitted track between the two cycle ends
  around ``t``: the nodes interpolated linearly in time plus the dead
  reckoning's wiggle between them, as the window places a range inside an
  interval (:func:`shoal.solve._window.make_window`).  A time in
  ``(end of cycle k-1, end of cycle k]`` takes cycle ``k``'s status and
  candidates; where cycle ``k-1`` did not place the robot or placed it with a
  weaker status (ambiguous before unique: a committed track is not pulled
  towards a mirror image), before the first cycle's end and past the last,
  the one node is moved by the dead reckoning.  The covariance is the
  larger of the two nodes' plus the odometry bridge between them (conservative:
  the nodes' cross-covariance is not kept).  At a cycle's end the row is the
  cycle's own.

Method 2 logs no speed: its dead reckoning uses the speeds it recovered
(live: those of the cycles solved by then), as georeferencing does; a robot
without any is held where its node is.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from shoal.solve._result import CycleEstimate, Solution
from shoal.solve.epochs import Epochs

__all__ = ["AT_CHOICES", "estimate_at", "output_times"]

#: the named output times of ``solve(..., at=...)``
AT_CHOICES = ("cycles", "heartbeats")
#: two times closer than this (s) are the same time (a heartbeat at a cycle's end)
TIME_ATOL_S = 1e-9


def output_times(at: Any, ep: Epochs) -> np.ndarray | None:
    """The output times ``at`` names for the log ``ep``: None for the cycles, else sorted times (s).

    Raises
    ------
    ValueError
        An unknown name, or times that are not finite numbers.
    """
    if isinstance(at, str):
        if at == "cycles":
            return None
        if at == "heartbeats":
            return np.unique(ep.hb_t)
        raise ValueError(f"The 'at' parameter of solve must be one of {', '.join(map(repr, AT_CHOICES))} "
                         f"or a sequence of times (s). Got {at!r} instead.")
    try:
        t = np.asarray(at, float).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"The 'at' parameter of solve must be one of {', '.join(map(repr, AT_CHOICES))} "
                         f"or a sequence of times (s). Got {at!r} instead.") from None
    if t.size == 0 or not np.all(np.isfinite(t)):
        raise ValueError(f"The 'at' parameter of solve must hold at least one finite time (s). Got {at!r} instead.")
    return np.unique(t)


def estimate_at(sol: Solution, ep: Epochs, times_s) -> tuple[CycleEstimate, ...]:
    """The estimate of ``sol`` at each of ``times_s`` (s), one :class:`CycleEstimate` per time.

    Parameters
    ----------
    sol : Solution
        A solve of ``ep`` (its cycles on ``ep``'s grid, rows in ``ep.ids`` order).
    ep : Epochs
        The log it was solved from (screened as the solve read it).
    times_s : ndarray, shape (m,)
        Output times, ascending (s).

    Returns
    -------
    tuple of CycleEstimate
        ``t`` the output time, ``cycle`` the cycle its status and candidates
        come from (-1 before the first live cycle); positions relative to the
        origin at ``t`` (north, east; metres), sigma and covariance at ``t``,
        depth measured at ``t`` (live: from the heartbeats up to ``t``).
    """
    times = np.asarray(times_s, float)
    if not sol.cycles:
        return tuple(_nothing_yet(sol, ep, float(t)) for t in times)
    if len(sol.ids) != ep.n_robots or not np.array_equal(sol.ids, ep.ids):
        raise ValueError("the solution's robots are not the log's")
    from shoal.solve.smoother import _noise_of

    noise = _noise_of(sol.options)
    if sol.estimate == "live":
        return _live_at(sol, ep, times, noise)
    return _track_at(sol, ep, times, noise)


# ------------------------------------------------------------------------------------- live

def _live_at(sol: Solution, ep: Epochs, times: np.ndarray, noise) -> tuple[CycleEstimate, ...]:
    """The live rows at ``times`` (ascending): each from the last cycle by then and the heartbeats up to it."""
    ct = sol.times
    n, o = ep.n_robots, int(np.searchsorted(sol.ids, sol.origin))
    kt = np.searchsorted(ct, times + TIME_ATOL_S, side="right") - 1
    rows = [np.flatnonzero(ep.hb_robot == i) for i in range(n)]    # each robot's, in emission order
    inflated = "noise" in sol.options          # the cycles' covariance holds the extrapolation to their end
    window = int(sol.options.get("window") or 4)
    out: list[CycleEstimate] = []
    for k in np.unique(kt):
        tg = times[kt == k]
        if k < 0:
            out += [_nothing_yet(sol, ep, float(t)) for t in tg]
            continue
        est, tk = sol.cycles[k], float(ct[k])
        disp, depth = np.zeros((len(tg), n, 2)), np.zeros((len(tg), n))
        last_t, last_k = np.full((len(tg), n), np.nan), np.full(n, np.nan)
        cut = replace(sol, cycles=sol.cycles[:k + 1])                 # Method 2: the speeds recovered by then
        sig = _extrapolation_sigma(ep, tk, noise, window)             # each robot's, as the cycle's had it
        for i in range(n):
            ts = ep.hb_t[rows[i]]
            nk = int(np.searchsorted(ts, tk, side="left"))
            last_k[i] = ts[nk - 1] if nk else np.nan
            lo = max(0, int(np.searchsorted(ts, tk - ep.period_s, side="left")) - 2)
            hi_t = np.searchsorted(ts, tg, side="right")              # its heartbeats up to each time
            for hi in np.unique(hi_t[hi_t > 0]):
                q = np.flatnonzero(hi_t == hi)
                view = _own_view(ep, rows[i][lo:hi], k, float(tg[q[-1]]))
                d = _dead_reckoning(view, cut)(np.full(len(q) + 1, i), np.concatenate([[tk], tg[q]]))
                disp[q, i] = np.nan_to_num(d[1:] - d[0])              # a robot without any: held
                depth[q, i] = view.depth(np.full(len(q), i), tg[q])
                last_t[q, i] = ts[hi - 1]
        for q, t in enumerate(tg):
            # the extrapolation past each robot's last heartbeat: from the one up to t, in place of the
            # cycle's own where no heartbeat of the robot came in since the cycle's end
            heard = np.isfinite(last_t[q])
            gap = np.where(heard, t - last_t[q], 0.0)
            add = _gap_cov(gap, o, noise, sig)
            if inflated:
                add = add - _gap_cov(np.where(heard & (last_t[q] == last_k), tk - last_k, 0.0), o, noise, sig)
            var = (np.clip(_axis_var(est.covariance) + _axis_var(add), 0.0, None)
                   + _odometry_axis(noise, disp[q], o, (t - tk) / ep.period_s))
            out.append(_moved(est, float(t), est.positions + disp[q] - disp[q, o], var, depth[q]))
    return tuple(out)


def _own_view(ep: Epochs, rows: np.ndarray, k: int, t: float) -> Epochs:
    """Heartbeats ``rows`` of one robot alone, without ranges, on ``ep``'s grid through cycle ``k + 1`` and ``t``.

    What that robot's dead reckoning and depth read (:meth:`Epochs.dead_reckon`
    reads a robot's own samples and the grid's start only): its heartbeats
    from a period before cycle ``k``'s end up to an output time and its last
    two before, so that the rows at a time read nothing emitted after it.
    """
    P = ep.period_s
    m = max(k + 2, int(np.ceil((t - ep.start_s) / P + TIME_ATOL_S)) + 1)
    R = ep.ranges.select(np.zeros(len(ep.ranges), bool))
    return Epochs(ep.ids, P, ep.start_s + P * np.arange(m + 1), ep.hb_robot[rows], ep.hb_t[rows],
                  np.minimum(ep.hb_cycle[rows], m - 1), ep.depth_m[rows], ep.heading_deg[rows],
                  ep.speed_mps[rows], R, ep.sound_speed_mps, **ep.move_rows(rows))


# ------------------------------------------------------------------------------ smoothed / window

def _track_at(sol: Solution, ep: Epochs, times: np.ndarray, noise) -> tuple[CycleEstimate, ...]:
    ct = sol.times
    n, o = ep.n_robots, int(np.searchsorted(sol.ids, sol.origin))
    dr = _dead_reckoning(ep, sol)
    robots = np.arange(n)[:, None]
    d_t = dr(robots, times[None, :])                       # (n, m, 2)
    d_c = dr(robots, ct[None, :])                          # (n, n_cycles, 2)
    depth = ep.depth(robots, times[None, :])               # (n, m)
    X = sol.configurations                                 # (n_cycles, n, 2)
    out = []
    for q, t in enumerate(times):
        j = int(np.searchsorted(ct, t - TIME_ATOL_S, side="left"))
        if j < len(ct) and abs(ct[j] - t) <= TIME_ATOL_S:
            out.append(replace(sol.cycles[j], t=float(t)))   # a cycle's end: the cycle's own row
            continue
        r = min(j, len(ct) - 1)
        est, tr = sol.cycles[r], float(ct[r])
        # one node: the dead reckoning from it (before the first cycle's end, past the last, after a gap)
        disp = np.nan_to_num(d_t[:, q] - d_c[:, r])
        pos = X[r] + disp - disp[o]
        var = _axis_var(est.covariance) + _odometry_axis(noise, disp, o, abs(t - tr) / ep.period_s)
        if 0 < j < len(ct):
            tl = float(ct[j - 1])
            w = (t - tl) / (tr - tl)
            both = (np.all(np.isfinite(X[j - 1]), axis=1) & np.all(np.isfinite(X[r]), axis=1)
                    & (_rank(sol.cycles[j - 1].robot_status) >= _rank(est.robot_status)))
            wig = np.nan_to_num(d_t[:, q] - (1 - w) * d_c[:, j - 1] - w * d_c[:, r])
            step = d_c[:, r] - d_c[:, j - 1]
            step = np.where(np.isfinite(step), step, X[r] - X[j - 1])
            inter = (1 - w) * X[j - 1] + w * X[r] + wig - wig[o]
            ivar = (np.maximum(_axis_var(sol.cycles[j - 1].covariance), _axis_var(est.covariance))
                    + w * (1 - w) * _odometry_axis(noise, np.nan_to_num(step), o, 1.0))
            pos[both], var[both] = inter[both], ivar[both]
        out.append(_moved(est, float(t), pos, var, depth[:, q]))
    return tuple(out)


# ------------------------------------------------------------------------------------- shared

def _dead_reckoning(ep: Epochs, sol: Solution):
    from shoal.solve.georef import _dead_reckoning as dead_reckoning   # Method 2: its recovered speeds

    return dead_reckoning(ep, sol)


def _gap_cov(gap: np.ndarray, origin: int, noise, sigma_m: np.ndarray) -> np.ndarray:
    from shoal.solve.extrapolation import gap_inflation

    return gap_inflation(gap, origin, noise, sigma_m)


def _extrapolation_sigma(ep: Epochs, t_s: float, noise, window: int) -> np.ndarray:
    """Each robot's extrapolation std at the horizon (m) from the log before ``t_s``, over the window before it."""
    from shoal.solve.extrapolation import extrapolation_sigma

    return extrapolation_sigma(ep.until(t_s), np.arange(ep.n_robots), noise,
                               since_s=t_s - window * ep.period_s)


def _rank(robot_status) -> np.ndarray:
    """Per robot: 2 ``unique``, 1 ``ambiguous``, 0 otherwise (a committed node is not pulled by a worse one)."""
    st = np.asarray(robot_status, dtype=object)
    return (st == "unique") * 2 + (st == "ambiguous") * 1


def _axis_var(cov: np.ndarray) -> np.ndarray:
    cov = np.asarray(cov, float)
    return np.stack([cov[:, 0, 0], cov[:, 1, 1]], axis=1)


def _odometry_axis(noise, disp: np.ndarray, origin: int, cycles: float) -> np.ndarray:
    """(n, 2) per-axis variance (m^2) of each robot's displacement ``disp`` relative to the origin's."""
    v = 0.5 * noise.odometry_variance_m2(np.linalg.norm(disp, axis=1), cycles) if cycles > 0 else \
        np.zeros(len(disp))
    rel = v + v[origin]
    rel[origin] = 0.0
    return np.repeat(rel[:, None], 2, axis=1)


def _moved(est: CycleEstimate, t: float, pos: np.ndarray, var: np.ndarray, depth: np.ndarray) -> CycleEstimate:
    """``est`` at time ``t``: positions, per-axis variance and depth there (NaN where ``est`` placed none)."""
    placed = np.all(np.isfinite(est.positions), axis=1)
    pos = np.where(placed[:, None], pos, np.nan)
    cov = np.array(est.covariance, float, copy=True)
    known = placed & np.all(np.isfinite(var), axis=1) & np.isfinite(cov[:, 0, 0])
    cov[known] = var[known][:, :, None] * np.eye(2)
    sigma = np.array(est.sigma, float, copy=True)
    sigma[known] = np.sqrt(var[known])
    return replace(est, t=t, positions=pos, covariance=cov, sigma=sigma, depth=np.asarray(depth, float))


def _nothing_yet(sol: Solution, ep: Epochs, t: float) -> CycleEstimate:
    """Every robot ``unresolved`` at ``t``: no cycle solved yet (live, before the first cycle's end)."""
    n = ep.n_robots
    nan2 = np.full((n, 2), np.nan)
    kw = dict(cycle=-1, t=t, status="unresolved", message="no cycle solved yet", positions=nan2,
              robot_status=np.array(["unresolved"] * n, dtype=object),
              depth=ep.until(np.nextafter(t, np.inf)).depth(np.arange(n), np.full(n, t)), sigma=nan2.copy(),
              covariance=np.full((n, 2, 2), np.nan), candidates=(), n_candidates=0, cost=float("nan"), dof=0,
              nfev=0, n_rejected=0, rotation_std_deg=float("inf"), robot_flip_risk=None, robot_reason=(),
              range_scale=(), robot_move=())
    if sol.cycles:
        first = sol.cycles[0]
        if getattr(first, "speed_mps", None) is not None:
            kw["speed_mps"] = np.full(n, np.nan)
        return replace(first, **kw)
    return CycleEstimate(**kw)
