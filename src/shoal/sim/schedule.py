"""When robots transmit and when pairs can hear each other: heartbeat schedules, pair ranging, line of sight.

* :func:`emission_times` -- every heartbeat's robot and true emission time:
  TDMA (``fixed`` / ``tdma``: one slot per robot, in id order, every cycle),
  ``random`` (round robin at a random rate: each gap between two heartbeats
  drawn around ``cycle_period_s / n_robots``) or ``rates`` (each robot on its
  own period, with its own phase: no common cycle at all);
* :func:`pair_rangings` -- the ``ranging.mode = "pairs"`` link (a radio): every
  pair ranged two-way at ``pair_rate_hz``, apart from the heartbeats;
* :class:`LineOfSight` -- each pair in view or occluded, an alternating
  renewal process (exponential lengths with means ``visible_mean_s`` and
  ``occlusion_mean_s``), so a pair is ranged only now and then.

Times are true times (s); robots are indices ``0..n_robots-1`` in id order.
"""

from __future__ import annotations

import numpy as np

from shoal.sim.scenario import Scenario

__all__ = ["LineOfSight", "emission_times", "pair_rangings", "robot_periods"]


def robot_periods(sc: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Each robot's nominal heartbeat period (s), shape (n_robots,), in schedule mode ``rates``.

    ``schedule.robot_periods_s`` repeated over the swarm when given, else
    uniform within ``cycle_period_s * (1 +/- period_spread)``.
    """
    s, n = sc.schedule, sc.swarm.n_robots
    if s.robot_periods_s:
        return np.resize(np.asarray(s.robot_periods_s, float), n)
    return s.cycle_period_s * (1.0 + s.period_spread * rng.uniform(-1.0, 1.0, n))


def emission_times(sc: Scenario, T: float, t_end: float, g: np.random.Generator,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every heartbeat to emit before ``t_end``: ``(cycle, robot, t_true)``, in emission order.

    Parameters
    ----------
    sc : Scenario
    T : float
        The cycle period (s): the TDMA cycle, or the nominal one of ``random`` /
        ``rates`` (``shoal.sim.cycle_period``), which only groups emissions
        there (``cycle`` is ``floor((t - start_s) / T)``, the round of ``random``).
    t_end : float
        No heartbeat after this (s).
    g : Generator
        The TDMA modes' emission jitter (the simulator's sensor stream).
    rng : Generator
        The draws of ``random`` and ``rates`` (periods, phases, gaps, jitter).

    Returns
    -------
    cycle, robot : ndarray of int
    t_true : ndarray
        Seconds, never below 0; faults are not applied here.  TDMA: by cycle then
        robot (its slot order); ``random`` and ``rates``: by time.
    """
    s, n = sc.schedule, sc.swarm.n_robots
    if s.mode in ("fixed", "tdma"):
        slot = T / n
        n_cycles = int(np.floor((t_end - s.start_s) / T)) + 1
        cyc = np.repeat(np.arange(n_cycles), n)
        rob = np.tile(np.arange(n), n_cycles)
        jitter = np.clip(s.jitter_std_s * g.standard_normal(len(cyc)), -0.25 * slot, 0.25 * slot)
        t_em = np.maximum(s.start_s + cyc * T + rob * slot + jitter, 0.0)
        return cyc, rob, t_em
    j = s.interval_jitter
    if s.mode == "random":
        slot = T / n
        m = int(np.ceil((t_end - s.start_s) / (slot * (1.0 - j)))) + 1
        gaps = slot * (1.0 + j * rng.uniform(-1.0, 1.0, m - 1))
        t = s.start_s + np.concatenate([[0.0], np.cumsum(gaps)])
        idx = np.arange(m)
        cyc, rob = idx // n, idx % n
    else:   # rates
        per = robot_periods(sc, rng)
        ts, rs = [], []
        for k in range(n):
            m = int(np.ceil((t_end - s.start_s) / (per[k] * (1.0 - j)))) + 2
            gaps = per[k] * (1.0 + j * rng.uniform(-1.0, 1.0, m - 1))
            ts.append(s.start_s + per[k] * rng.uniform() + np.concatenate([[0.0], np.cumsum(gaps)]))
            rs.append(np.full(m, k))
        t, rob = np.concatenate(ts), np.concatenate(rs)
        cyc = np.floor((t - s.start_s) / T).astype(np.int64)
    t = np.maximum(t + s.jitter_std_s * rng.standard_normal(len(t)), 0.0)
    keep = t <= t_end
    cyc, rob, t = cyc[keep], rob[keep], t[keep]
    o = np.argsort(t, kind="stable")   # emission order (the log's order)
    return cyc[o].astype(np.int64), rob[o].astype(np.int64), t[o]


def pair_rangings(n: int, rate_hz: float, start_s: float, t_end: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-way rangings of every pair at ``rate_hz``: ``(initiator, responder, t_true)``, in time order.

    Each pair starts at a random phase and ranges every ``1 / rate_hz`` s; the
    two ends take turns as initiator (the one that measures and reports it).
    """
    a, b = np.triu_indices(n, 1)
    step = 1.0 / rate_hz
    m = max(int(np.floor((t_end - start_s) / step)), 0) + 1
    phase = step * rng.uniform(size=len(a))
    t = start_s + phase[:, None] + step * np.arange(m)[None, :]
    k = np.broadcast_to(np.arange(m), t.shape)
    first = np.broadcast_to(a[:, None], t.shape)
    second = np.broadcast_to(b[:, None], t.shape)
    init = np.where(k % 2 == 0, first, second).ravel()
    resp = np.where(k % 2 == 0, second, first).ravel()
    t = t.ravel()
    keep = t <= t_end
    init, resp, t = init[keep], resp[keep], t[keep]
    o = np.argsort(t, kind="stable")
    return init[o].astype(np.int64), resp[o].astype(np.int64), t[o]


class LineOfSight:
    """Which pairs see each other when: each pair alternates between in view and occluded.

    Lengths are exponential with means ``visible_mean_s`` and
    ``occlusion_mean_s``; a pair starts occluded with the stationary
    probability ``o / (o + v)``.  With ``occlusion_mean_s = 0`` every pair is
    always in view (and nothing is drawn).

    Examples
    --------
    >>> import numpy as np
    >>> los = LineOfSight(3, 100.0, visible_mean_s=10.0, occlusion_mean_s=10.0, rng=np.random.default_rng(0))
    >>> t = np.linspace(0.0, 100.0, 2001)
    >>> frac = los.occluded(np.zeros_like(t, dtype=int), np.ones_like(t, dtype=int), t).mean()
    >>> bool(0.0 < frac < 1.0)
    True
    """

    def __init__(self, n: int, t_end: float, *, visible_mean_s: float, occlusion_mean_s: float,
                 rng: np.random.Generator):
        self.n = int(n)
        self._switch: dict[int, tuple[np.ndarray, bool]] = {}
        self._on = occlusion_mean_s > 0
        if not self._on:
            return
        v, o = float(visible_mean_s), float(occlusion_mean_s)
        a, b = np.triu_indices(self.n, 1)
        for i, j in zip(a, b):
            occ0 = bool(rng.uniform() < o / (o + v))
            t, state, sw = 0.0, occ0, []
            while t <= t_end:
                t += rng.exponential(o if state else v)
                sw.append(t)
                state = not state
            self._switch[int(i) * self.n + int(j)] = (np.asarray(sw), occ0)

    def occluded(self, i: np.ndarray, j: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Whether the pair ``(i, j)`` (robot indices, either order) is occluded at true time ``t`` (s)."""
        i, j, t = np.broadcast_arrays(np.asarray(i, np.int64), np.asarray(j, np.int64), np.asarray(t, float))
        out = np.zeros(t.shape, bool)
        if not self._on:
            return out
        key = np.minimum(i, j) * self.n + np.maximum(i, j)
        for q in np.unique(key):
            sel = key == q
            sw, occ0 = self._switch[int(q)]
            flips = np.searchsorted(sw, t[sel], side="right")
            out[sel] = (flips % 2 == 1) ^ occ0
        return out
