"""Exact heartbeat logs from straight tracks: reference cases for tests and examples.

Robots move on straight lines at constant velocity; every robot emits a
heartbeat in its TDMA slot each cycle and reports the exact slant range to
every other robot's latest ping (arrival time solved for the moving receiver).
No noise unless asked: these are the hand-checkable reference cases.
"""

from __future__ import annotations

import numpy as np

from types import MappingProxyType

from shoal.model import Heartbeat, Range
from shoal.noise import SensorNoise

__all__ = ["EXACT_HEADING_OPTIONS", "EXACT_SPEED_NOISE", "exact_log"]

#: Method 1's sensor noise for an exact log (:func:`exact_log`): every sigma small, no model error, so the
#: fit follows the exact data to the numerics' precision (``solve(log, noise=EXACT_SPEED_NOISE)``).
EXACT_SPEED_NOISE = SensorNoise(range_noise_m=0.01, depth_noise_m=0.01, speed_noise_frac=0.001,
                                compass_noise_deg=0.05, odo_frac=0.0, odo_floor_m=0.005, range_scale_frac=0.0,
                                sigma_common_heading_deg=0.05)
#: Method 2's options for an exact log: near-exact sensors and a tight prior on the cross-track speed
#: (``solve(log, method="heading", **EXACT_HEADING_OPTIONS)``, or ``HeadingOptions(**EXACT_HEADING_OPTIONS)``).
EXACT_HEADING_OPTIONS = MappingProxyType(
    {"noise": SensorNoise(range_noise_m=0.03, compass_noise_deg=0.5, range_scale_frac=0.0), "cross_sigma_mps": 0.005})


def exact_log(positions_m, velocities_mps, depths_m, *, n_cycles: int = 4, period_s: float = 4.0,
              ids=None, sound_speed_mps: float = 1500.0, range_noise_m: float = 0.0,
              rng: np.random.Generator | int | None = None, drop=()) -> tuple[tuple[Heartbeat, ...], callable]:
    """A heartbeat log of robots on straight tracks, and the truth function.

    Parameters
    ----------
    positions_m : array, shape (n, 2)
        (north, east) at t = 0, metres.
    velocities_mps : array, shape (n, 2)
        Constant ground velocity (north, east), m/s; heading and speed are
        reported from it.
    depths_m : array, shape (n,)
        Constant depths, metres.
    n_cycles : int
    period_s : float
    ids : sequence of int, optional
        Robot ids (default 1..n); slot order follows this sequence.
    range_noise_m : float
        Gaussian range noise std (0: exact).
    drop : iterable of (receiver_id, transmitter_id)
        Pairs whose ranges are never reported.

    Returns
    -------
    heartbeats : tuple of Heartbeat
    truth : callable
        ``truth(t) -> (n, 2)`` true (north, east) of every robot (in ``ids`` order).

    Examples
    --------
    >>> hbs, truth = exact_log([[0, 0], [10, 0]], [[0.5, 0], [0, 0.5]], [10, 12], n_cycles=1)
    >>> [hb.id for hb in hbs], round(hbs[1].ranges[0].r, 3)
    ([1, 2], 10.198)
    """
    p0 = np.asarray(positions_m, float)
    v = np.asarray(velocities_mps, float)
    z = np.asarray(depths_m, float)
    n = len(p0)
    ids = list(range(1, n + 1)) if ids is None else [int(i) for i in ids]
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    drop = {(int(a), int(b)) for a, b in drop}
    slot = period_s / n

    def truth(t):
        return p0 + v * np.asarray(t, float)

    speed = np.linalg.norm(v, axis=1)
    heading = np.mod(np.degrees(np.arctan2(v[:, 1], v[:, 0])), 360.0)
    heading = np.where(heading >= 360.0, 0.0, heading)
    last_ping: dict[int, float] = {}
    hbs = []
    for k in range(n_cycles):
        for i in range(n):
            t = k * period_s + i * slot
            ranges = []
            for j in range(n):
                if j == i or j not in last_ping or (ids[i], ids[j]) in drop:
                    continue
                te = last_ping[j]
                pj = truth(te)[j]
                ta = te
                for _ in range(5):
                    d = np.sqrt(np.sum((truth(ta)[i] - pj) ** 2) + (z[i] - z[j]) ** 2)
                    ta = te + d / sound_speed_mps
                r = d + range_noise_m * gen.standard_normal()
                ranges.append(Range(ids[j], float(max(r, 0.0)), float(ta)))
            hbs.append(Heartbeat(id=ids[i], t=float(t), depth=float(z[i]), heading=float(heading[i]),
                                 speed=float(speed[i]), ranges=tuple(ranges)))
            last_ping[i] = t
    return tuple(hbs), truth
