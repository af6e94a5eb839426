"""What the dead reckoning of the true samples misses, and the extrapolation model fitted to it.

The motion between heartbeats that the samples do not show
(:func:`motion_residual_sigma_m`) and the motion after a robot's last
heartbeat that the solver's extrapolation does not predict
(:func:`extrapolation_residual_sigma_m`, :func:`extrapolation_errors_m`),
measured on a simulation; :func:`calibrate_extrapolation` fits
:attr:`SensorNoise.extrapolation_sigma_m` and its growth to the latter, for
the filtering bound.
"""

from __future__ import annotations

import numpy as np

from shoal.eval.crlb._dead_reckoning import dead_reckon_track
from shoal.eval.crlb._noise import scenario_noise
from shoal.noise import SensorNoise

__all__ = ["calibrate_extrapolation", "extrapolation_errors_m", "extrapolation_residual_sigma_m",
           "motion_residual_sigma_m"]


def motion_residual_sigma_m(result) -> float:
    """Per-axis RMS (m) of what each interval's true displacement adds to its dead reckoning.

    The dead reckoning is that of the TRUE heading and speed samples
    (:func:`dead_reckon_track`), so this is the motion between heartbeats that
    the samples do not show (wander, speed changes, current), the scale for
    :attr:`BoundUnknowns.process_sigma_m`.
    """
    em, tr = result.emissions, result.trajectory
    d = []
    for i in range(len(result.ids)):
        t = np.sort(em["t_true"][em["robot"] == i])
        if len(t) < 2:
            continue
        h, v = tr.heading_speed_at(t, np.full(len(t), i))
        X = dead_reckon_track(t, np.unwrap(np.deg2rad(h)), v, t)[0]
        P = tr.positions_at(t, np.full(len(t), i))[:, :2]
        d.append(np.diff(P - X, axis=0))
    if not d:
        raise ValueError("no robot has two heartbeats")
    d = np.concatenate(d)
    return float(np.sqrt(np.mean(d ** 2)))


def _true_sample_epochs(result):
    """The log's heartbeats at their true times with the TRUE heading and speed (no ranges), as epochs."""
    import dataclasses

    from shoal.solve.epochs import build_epochs

    em, tr = result.emissions, result.trajectory
    lg = np.asarray(result.logged)
    t_true, rob = em["t_true"][lg], em["robot"][lg]
    h, v = tr.heading_speed_at(t_true, rob)
    ep = build_epochs([dataclasses.replace(hb, t=float(t), heading=float(hh) % 360.0, speed=float(vv), ranges=())
                       for hb, t, hh, vv in zip(result.sent_heartbeats, t_true, h, v)])
    if not np.array_equal(np.asarray(ep.ids), np.asarray(result.ids)):
        raise ValueError("the log's robots differ from the simulation's")
    return ep


def extrapolation_residual_sigma_m(result, gaps_s) -> np.ndarray:
    """Per-axis RMS (m) of what the solver's extrapolation past a heartbeat misses, at each gap.

    For every logged heartbeat of a robot with an earlier one, the solver's
    dead reckoning (:meth:`shoal.solve.epochs.Epochs.dead_reckon` of the log
    cut just after it: speed held, the heading turning on at the rate between
    the last two samples for at most one period, then held) of the TRUE
    heading and speed samples is compared with the true displacement
    ``gap`` seconds later: the motion after a robot's last sample that the
    samples do not predict (wander, speed changes, current), the scale for
    :attr:`SensorNoise.extrapolation_sigma_m`.

    Parameters
    ----------
    result : SimResult
    gaps_s : sequence of float
        Gaps past the heartbeat, s (> 0).

    Returns
    -------
    ndarray, shape (len(gaps_s),)
        Metres.
    """
    g = np.asarray(gaps_s, float).reshape(-1)
    if not (g.size and np.all(g > 0) and np.all(np.isfinite(g))):
        raise ValueError(f"gaps_s must be positive and finite; got {gaps_s!r}")
    tr = result.trajectory
    ep = _true_sample_epochs(result)
    e, seen = [], np.zeros(len(ep.ids), int)
    for i, tj in zip(ep.hb_robot, ep.hb_t):
        seen[i] += 1
        if seen[i] < 2:
            continue
        view = ep.until(tj + 1e-6)
        d = view.dead_reckon(np.full(len(g) + 1, i), np.r_[tj, tj + g])
        P = tr.positions_at(np.r_[tj, tj + g], np.full(len(g) + 1, i))
        e.append((P[1:, :2] - P[0, :2]) - (d[1:] - d[0]))
    if not e:
        raise ValueError("no robot has two heartbeats")
    return np.sqrt(np.mean(np.square(e), axis=(0, 2)))


def extrapolation_errors_m(result, t_s) -> tuple[np.ndarray, np.ndarray]:
    """What the solver's extrapolation of the TRUE samples misses at given times, robot by robot.

    At each time, each robot is extrapolated from its last logged heartbeat
    before it as the solver does (:meth:`shoal.solve.epochs.Epochs.dead_reckon`
    of the log cut there, with the true heading and speed samples): the
    realised unpredicted motion that :attr:`SensorNoise.extrapolation_sigma_m`
    models.

    Parameters
    ----------
    result : SimResult
    t_s : sequence of float
        Times, s (e.g. the cycle ends).

    Returns
    -------
    error_m : ndarray, shape (Q, n_robots, 2)
        True position minus the extrapolation (north, east), metres; NaN for a
        robot with fewer than two heartbeats before the time.
    gap_s : ndarray, shape (Q, n_robots)
        Time since that last heartbeat, s (``inf`` without one).
    """
    tr = result.trajectory
    ep = _true_sample_epochs(result)
    tq = np.asarray(t_s, float).reshape(-1)
    n = len(ep.ids)
    err = np.full((len(tq), n, 2), np.nan)
    gap = np.full((len(tq), n), np.inf)
    for q, cut in enumerate(tq):
        view = ep.until(cut)
        cnt = np.bincount(view.hb_robot, minlength=n)
        for i in np.flatnonzero(cnt >= 1):
            gap[q, i] = cut - view.hb_t[view.hb_robot == i].max()
        rob = np.flatnonzero(cnt >= 2)
        if not len(rob):
            continue
        m = len(rob)
        last = cut - gap[q, rob]
        d = view.dead_reckon(np.r_[rob, rob], np.r_[last, np.full(m, cut)])
        P = tr.positions_at(np.r_[last, np.full(m, cut)], np.r_[rob, rob])[:, :2]
        err[q, rob] = (P[m:] - P[:m]) - (d[m:] - d[:m])
    return err, gap


def _extrapolation_correlation(result, noise: SensorNoise) -> float:
    """:attr:`SensorNoise.extrapolation_correlation` matched to the pairs' relative errors at the cycle ends.

    At every cycle end, :func:`extrapolation_errors_m` ``e_i`` at gap
    ``tau_i`` of each robot heard twice before it; the configuration sees the
    differences ``e_i - e_j``, so ``rho`` is chosen to give their summed
    square over all pairs, cycle ends and axes its model value
    ``sum (s_i^2 + s_j^2 - 2 rho s_i s_j)``, ``s = sigma(tau)`` (clipped to
    [0, 0.95]).
    """
    from shoal.solve.epochs import build_epochs

    err, gap = extrapolation_errors_m(result, np.asarray(build_epochs(result.sent_heartbeats).boundaries, float)[1:])
    se = ss = sc = 0.0
    for e, g in zip(err, gap):
        ok = np.isfinite(e[:, 0])
        m = int(ok.sum())
        if m < 2:
            continue
        e = e[ok]
        s = np.sqrt(noise.extrapolation_variance_m2(g[ok]))
        se += float(np.sum(m * (e ** 2).sum(axis=0) - e.sum(axis=0) ** 2))  # sum over pairs of (e_i - e_j)^2
        ss += 2.0 * (m - 1) * float(np.sum(s ** 2))  # both axes
        sc += 2.0 * float(s.sum() ** 2 - np.sum(s ** 2))  # 2 * sum over pairs of s_i s_j, both axes
    return float(np.clip((ss - se) / sc, 0.0, 0.95)) if sc > 0 else 0.0


def calibrate_extrapolation(result, noise: SensorNoise | None = None) -> SensorNoise:
    """``noise`` with its extrapolation model fitted to a simulation.

    :func:`extrapolation_residual_sigma_m` at a quarter, half, three
    quarters and one cycle period; the power law
    ``sigma(gap) = sigma_T (gap / T) ** gamma`` fitted to them in log-log
    (least squares): ``extrapolation_sigma_m = sigma_T``,
    ``extrapolation_horizon_s = T`` (the period),
    ``extrapolation_exponent = gamma``; ``extrapolation_correlation`` such
    that the model gives the summed square of the differences of two robots'
    extrapolation errors at the cycle ends (what the configuration sees:
    the swarm turns and speeds up together).

    Parameters
    ----------
    result : SimResult
    noise : SensorNoise, optional
        Default: the scenario's sensors (as :func:`crlb_for_sim`).

    Returns
    -------
    SensorNoise
    """
    import dataclasses

    from shoal.solve.epochs import build_epochs

    noise = scenario_noise(result.scenario)[0] if noise is None else noise
    T = float(build_epochs(result.sent_heartbeats).period_s)
    x = np.array([0.25, 0.5, 0.75, 1.0])
    s = extrapolation_residual_sigma_m(result, x * T)
    if not np.all(s > 0):
        raise ValueError("the motion past the heartbeats is predicted exactly; no extrapolation model to fit")
    gamma, log_s = np.polyfit(np.log(x), np.log(s), 1)
    fitted = dataclasses.replace(noise, extrapolation_sigma_m=float(np.exp(log_s)), extrapolation_horizon_s=T,
                                 extrapolation_exponent=float(gamma), extrapolation_correlation=0.0)
    return dataclasses.replace(fitted, extrapolation_correlation=_extrapolation_correlation(result, fitted))
