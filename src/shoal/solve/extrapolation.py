"""The live estimate's extrapolation: each robot dead-reckoned past its last heartbeat, and what that misses.

A live estimate at time ``t`` places each robot where its dead reckoning
carries it from its last heartbeat; the motion it does not predict
(the ``extrapolation_*`` model of :class:`shoal.SensorNoise`,
:func:`shoal.noise.extrapolation_covariance_m2`) grows with the gap.
:func:`extrapolation_misses_m` measures how far a robot's own extrapolations
have missed lately, from its navigation alone; :func:`extrapolation_sigma`
turns that into each robot's std at the model's horizon, and
:func:`extrapolation_inflation` / :func:`gap_inflation` into the covariance
added to each robot relative to the origin (every method's live estimate,
:meth:`shoal.solve.stepper.Stepper._live_covariance`, and the rows between
cycles, :mod:`shoal.solve._at`).
"""

from __future__ import annotations

import numpy as np

from shoal.noise import SensorNoise, extrapolation_covariance_m2
from shoal.solve.epochs import Epochs, turn_past_last

__all__ = ["extrapolation_inflation", "extrapolation_misses_m", "extrapolation_sigma", "gap_inflation"]


def extrapolation_misses_m(ep: Epochs, robots, *, horizon_s: float, exponent: float, since_s: float = -np.inf,
                           prior_count: float = 4.0) -> np.ndarray:
    """Per robot, how far its dead reckoning's extrapolations have missed lately: RMS per axis (m) at ``horizon_s``.

    Each of a robot's heartbeats ``k`` whose next one is at ``since_s`` or
    later is extrapolated to the next one's time as :meth:`Epochs.dead_reckon` does past
    a robot's last sample (the speed held, the heading turning on at the rate
    between samples ``k - 1`` and ``k`` for at most a period), and compared
    with the dead reckoning through both samples (speed and heading
    interpolated).  The difference is what the later sample showed the
    extrapolation to have missed: the robot's own turns and accelerations,
    known from its navigation alone, without ranges or truth.  Each interval's
    miss is scaled to ``horizon_s`` by ``(horizon_s / dt) ** exponent`` (the
    growth of :func:`extrapolation_covariance_m2`); a robot's mean square is
    shrunk towards the swarm's (``prior_count`` intervals of it), so a robot
    with few intervals takes the swarm's.

    On the simulator this follows the extrapolation error measured against
    the truth (``shoal.eval.crlb.calibrate_extrapolation``): 0.19-0.24 m
    against 0.24-0.27 m on the default flock, 0.36-0.38 m against
    0.38-0.42 m on sparse60 and sparse200 (seeds 1-2, 20 cycles;
    ``python benchmarks/extrapolation_misses.py``).

    Parameters
    ----------
    ep : Epochs
        The log as known at the estimate's time (:meth:`Epochs.until`).
    robots : array of int
        Robot indices.
    horizon_s, exponent : float
        The extrapolation model's horizon (s) and growth exponent.
    since_s : float
        The intervals that end at this time (s) or later are judged (a live
        estimate: its window's start, from which a tracker keeps the log, with
        each robot's two heartbeats before it).
    prior_count : float
        Weight of the swarm's mean square in each robot's, in intervals.

    Returns
    -------
    ndarray, shape (len(robots),)
        Metres per axis; NaN where no robot of ``ep`` has an interval to judge (fewer than three
        heartbeats with speed and heading).
    """
    robots = np.asarray(robots, np.int64)
    ok = np.isfinite(ep.speed_mps) & np.isfinite(ep.heading_deg)
    rob, t = ep.hb_robot[ok], ep.hb_t[ok]
    order = np.lexsort((t, rob))
    rob, t = rob[order], t[order]
    spd = ep.speed_mps[ok][order]
    hdg = np.deg2rad(ep.heading_deg[ok][order])
    # k - 1, k, k + 1 of one robot; the heading unwrapped along the triple
    k = np.flatnonzero((rob[1:-1] == rob[:-2]) & (rob[1:-1] == rob[2:])) + 1
    per = float(ep.period_s)
    k = k[(t[k + 1] >= since_s) & (t[k + 1] - t[k] >= 0.1 * per)]
    dtp, dt = t[k] - t[k - 1], t[k + 1] - t[k]
    out = np.full(len(robots), np.nan)
    if k.size == 0:
        return out
    h0 = hdg[k]
    dh_prev = np.angle(np.exp(1j * (h0 - hdg[k - 1])))
    dh = np.angle(np.exp(1j * (hdg[k + 1] - h0)))
    u = np.linspace(0.0, 1.0, 9)
    h_ex = h0[:, None] + turn_past_last(dh_prev[:, None], dtp[:, None], dt[:, None] * u[None, :], per)
    h_in = h0[:, None] + dh[:, None] * u[None, :]
    s_in = spd[k][:, None] + (spd[k + 1] - spd[k])[:, None] * u[None, :]
    dv = np.stack([spd[k][:, None] * np.cos(h_ex) - s_in * np.cos(h_in),
                   spd[k][:, None] * np.sin(h_ex) - s_in * np.sin(h_in)], axis=-1)
    miss = 0.5 * (dv[:, 1:] + dv[:, :-1]).sum(axis=1) * (dt / (len(u) - 1))[:, None]
    sq = 0.5 * np.sum(miss ** 2, axis=1) * (horizon_s / dt) ** (2.0 * exponent)
    n_rob = max(int(ep.n_robots), int(robots.max(initial=-1)) + 1)
    total = np.bincount(rob[k], weights=sq, minlength=n_rob)
    count = np.bincount(rob[k], minlength=n_rob).astype(float)
    pool = float(sq.mean())
    return np.sqrt((total[robots] + prior_count * pool) / (count[robots] + prior_count))


def extrapolation_inflation(ep: Epochs, robots: np.ndarray, origin: int, t_s: float,
                            noise: SensorNoise, *, since_s: float = -np.inf) -> np.ndarray:
    """(n, 2, 2) covariance (m^2) to add to a live estimate of ``robots`` at ``t_s`` for their extrapolation.

    Each robot's dead reckoning runs from its last heartbeat in ``ep`` to
    ``t_s``; what it misses (:func:`shoal.solve.epochs.extrapolation_covariance_m2`,
    the ``noise.extrapolation_*`` model) enters its position relative to the
    origin (``origin``: the local index in ``robots``), the origin's own gap
    included.  Each robot's std at the horizon is :func:`extrapolation_sigma`.
    """
    robots = np.asarray(robots, np.int64)
    last = np.full(ep.n_robots, -np.inf)
    np.maximum.at(last, ep.hb_robot, ep.hb_t)
    gap = np.where(np.isfinite(last[robots]), t_s - last[robots], 0.0)
    if noise.extrapolation_sigma_m <= 0:
        return np.zeros((len(robots), 2, 2))
    return gap_inflation(gap, origin, noise, extrapolation_sigma(ep, robots, noise, since_s=since_s))


def extrapolation_sigma(ep: Epochs, robots: np.ndarray, noise: SensorNoise, *,
                        since_s: float = -np.inf) -> np.ndarray:
    """Per robot, the extrapolation model's std at its horizon (m per axis), from the log as known (``ep``).

    ``noise.extrapolation_sigma_m``, or ``noise.extrapolation_gain`` times how
    far the robot's own extrapolations have missed lately
    (:func:`shoal.solve.epochs.extrapolation_misses_m`, over the intervals that
    end at ``since_s`` or later) where that is larger: a robot that turns and
    accelerates more than the model's flock is less predictable past its last
    heartbeat.
    """
    robots = np.asarray(robots, np.int64)
    sigma = np.full(len(robots), float(noise.extrapolation_sigma_m))
    if noise.extrapolation_gain > 0:
        miss = extrapolation_misses_m(ep, robots, horizon_s=noise.extrapolation_horizon_s,
                                      exponent=noise.extrapolation_exponent, since_s=since_s)
        sigma = np.fmax(sigma, noise.extrapolation_gain * miss)
    return sigma


def gap_inflation(gap_s: np.ndarray, origin: int, noise: SensorNoise, sigma_m=None) -> np.ndarray:
    """(n, 2, 2) covariance (m^2) of each robot relative to the origin for gaps ``gap_s`` (s) past its last sample.

    The diagonal of :func:`shoal.solve.epochs.extrapolation_covariance_m2`
    (the ``noise.extrapolation_*`` model) per axis; ``origin`` is the local
    index of the origin in ``gap_s``; ``sigma_m`` each robot's std at the
    horizon (:func:`extrapolation_sigma`; default ``noise.extrapolation_sigma_m``).
    """
    gap = np.asarray(gap_s, float)
    if noise.extrapolation_sigma_m <= 0:
        return np.zeros((len(gap), 2, 2))
    sigma = np.full(len(gap), float(noise.extrapolation_sigma_m)) if sigma_m is None else np.asarray(sigma_m, float)
    E = extrapolation_covariance_m2(gap, sigma_m=sigma,
                                    horizon_s=noise.extrapolation_horizon_s,
                                    exponent=noise.extrapolation_exponent,
                                    correlation=noise.extrapolation_correlation, origin=int(origin))
    return np.diagonal(E)[:, None, None] * np.eye(2)
