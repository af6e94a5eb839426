"""The swarm simulator: motion, TDMA heartbeats, acoustic ranging, sensors, faults.

``simulate(scenario, rng=seed)`` returns a :class:`SimResult` holding the true
trajectories, every emission and every reception (columnar numpy arrays), and
builds the heartbeat log from them on demand.  See ``docs/simulator.md`` for
the models and their parameters.

What a heartbeat carries (the paper's heartbeat): sender id, emission time (the
sender's clock), compass heading, depth, speed through water where a speed log
is fitted, a GPS fix when at the surface, and the sender's latest range to each
neighbour heard since its previous heartbeat, stamped with the arrival time of
that neighbour's ping (the sender's clock).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from shoal.model import GpsFix, Heartbeat, Move, Range
from shoal.sim.acoustics import detection_loss_probability, sound_speed
from shoal.sim.motion import Trajectory, simulate_motion
from shoal.sim.scenario import Scenario, default_scenario
from shoal.sim.schedule import LineOfSight, emission_times, pair_rangings

__all__ = ["SimResult", "cycle_period", "simulate"]


def cycle_period(sc: Scenario) -> float:
    """Heartbeat cycle length in seconds for the scenario's schedule.

    ``fixed``: ``cycle_period_s``.  ``tdma``: ``n_robots`` slots, each long
    enough for the frame at the link bit rate, the longest flight time at the
    maximum range (at 1500 m/s) and a guard time.  ``random`` and ``rates``
    keep no cycle: ``cycle_period_s`` is their nominal one.

    Examples
    --------
    >>> sc = default_scenario().with_updates(schedule={"mode": "tdma", "bit_rate_bps": 80.0})
    >>> round(cycle_period(sc), 2)   # 20 slots of 32*8/80 s + 150/1500 s + 0.1 s
    68.0
    """
    s = sc.schedule
    if s.mode != "tdma":
        return s.cycle_period_s
    nbytes = s.heartbeat_bytes
    if s.wire_codec:  # the largest frame of this swarm (the period does not change frame sizes)
        from shoal.io.wire import WireLayout, max_frame_size_bytes

        nbytes = max_frame_size_bytes(WireLayout.tdma(sc.ids, 1.0))
    slot = nbytes * 8.0 / s.bit_rate_bps + sc.acoustics.max_range_m / 1500.0 + s.guard_s
    return sc.swarm.n_robots * slot


@dataclass(frozen=True)
class SimResult:
    """Everything a simulation produced.

    Attributes
    ----------
    scenario : Scenario
        The fully resolved scenario, its ``seed`` set.
    ids : ndarray of int, shape (n_robots,)
        Robot ids; robot index ``k`` has id ``ids[k]``.
    trajectory : Trajectory
        True motion.
    emissions : dict of ndarray
        One row per heartbeat emitted: ``robot`` (index), ``cycle``,
        ``t_true`` (s), ``t_stamp`` (sender's clock, s), ``heading`` (deg,
        measured), ``depth`` (m, measured; NaN for ``sensors.no_depth``),
        ``speed`` (m/s, measured, NaN without a speed log), ``lat``/``lon`` (deg, NaN unless surfaced).
    receptions : dict of ndarray
        One row per ping that arrived: ``rx``/``tx`` (robot index),
        ``emission`` (row in ``emissions``; -1 for a two-way ranging of
        ``ranging.mode = "pairs"``), ``t_arrival`` (true, s),
        ``t_stamp`` (receiver's clock, s), ``r`` (measured range, m),
        ``path_m`` (true travel path, m), ``c_true`` (m/s), ``outlier``
        (bool), ``reported`` (bool: carried in a later heartbeat).
    stats : dict
        Counts: pings attempted (in range), lost, received, outliers, ...
    pings : dict of ndarray
        Every ping attempted within ``max_range_m``, heard or not: ``tx``,
        ``rx``, ``t_emit`` (s), ``path_m``, ``p_loss`` (the loss probability
        applied) and ``heard`` (bool); for checking the loss model.
    own_navigation : dict of ndarray
        With ``output.own_navigation_hz``: one row per navigation record of
        the log robot (``output.log_receiver``, else the smallest id), the columns of
        ``emissions`` but ``cycle``, ``lat`` and ``lon``.  Empty otherwise.
    """

    scenario: Scenario
    ids: np.ndarray
    trajectory: Trajectory
    emissions: dict[str, np.ndarray]
    receptions: dict[str, np.ndarray]
    stats: dict[str, Any]
    pings: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    own_navigation: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def seed(self) -> int:
        return int(self.scenario.seed)

    @property
    def cycle_period_s(self) -> float:
        return cycle_period(self.scenario)

    def positions_at(self, t, ids) -> np.ndarray:
        """True NED positions (m) of robots ``ids`` at times ``t`` (broadcast)."""
        ids = np.asarray(ids)
        idx = np.searchsorted(self.ids, ids)
        return self.trajectory.positions_at(t, idx)

    @property
    def logged(self) -> np.ndarray:
        """Indices of the emissions that make up the log (all, or what ``log_receiver`` heard)."""
        if "logged" not in self._cache:
            rcv = self.scenario.output.log_receiver
            n_em = len(self.emissions["robot"])
            if rcv is None:
                sel = np.arange(n_em)
            else:
                k = int(np.searchsorted(self.ids, rcv))
                heard = np.zeros(n_em, bool)
                em_heard = self.receptions["emission"][self.receptions["rx"] == k]
                heard[em_heard[em_heard >= 0]] = True   # (a two-way ranging carries no emission: -1)
                heard |= self.emissions["robot"] == k
                sel = np.nonzero(heard)[0]
            self._cache["logged"] = sel
        return self._cache["logged"]

    @property
    def heartbeats(self) -> tuple[Heartbeat, ...]:
        """The heartbeat log, in emission order; the log robot's own navigation records among them, if any."""
        if "heartbeats" not in self._cache:
            log = list(self._iter_log())
            self._cache["heartbeats"] = tuple(hb for hb, _ in log)
            self._cache["sent"] = tuple(hb for hb, sent in log if sent)
        return self._cache["heartbeats"]

    @property
    def sent_heartbeats(self) -> tuple[Heartbeat, ...]:
        """:attr:`heartbeats` without the own navigation records (``output.own_navigation_hz``): those sent."""
        self.heartbeats
        return self._cache["sent"]

    def wire_layout(self):
        """The codec layout of this run's schedule (``shoal.io.wire.WireLayout``)."""
        from shoal.io.wire import WireLayout

        return WireLayout.tdma([int(i) for i in self.ids], self.cycle_period_s,
                               t0_s=self.scenario.schedule.start_s, on_stale="drop")

    @property
    def wire_stats(self) -> dict[str, int]:
        """With ``schedule.wire_codec``: heartbeats the codec refused, ranges it dropped as too old."""
        self.heartbeats
        return self._cache.get("wire", {})

    def iter_heartbeats(self):
        """Heartbeats in emission order; through the codec when ``schedule.wire_codec`` is set."""
        yield from (hb for hb, _ in self._iter_log())

    def _iter_log(self):
        """``(heartbeat, sent)`` of :meth:`iter_heartbeats`; ``sent`` False for an own navigation record."""
        if not self.scenario.schedule.wire_codec:
            yield from self._raw_heartbeats()
            return
        from shoal.io.wire import quantise

        layout = self.wire_layout()
        st = self._cache.setdefault("wire", {"refused": 0, "ranges_dropped": 0, "reasons": {}})
        for hb, sent in self._raw_heartbeats():
            if not sent:   # the log robot's own navigation record: kept on board, never on the wire
                yield hb, False
                continue
            try:
                q = quantise(hb, layout)
            except ValueError as exc:  # a value the wire cannot carry: counted, with the reason
                st["refused"] += 1
                key = str(getattr(exc, "field", "") or exc)[:80]
                st["reasons"][key] = st["reasons"].get(key, 0) + 1
                continue
            st["ranges_dropped"] += len(hb.ranges) - len(q.ranges)
            yield q, True

    def _raw_heartbeats(self):
        """``(heartbeat, sent)`` in time order: the logged emissions (sent) and the own navigation records (not)."""
        em, rc = self.emissions, self.receptions
        rep = np.nonzero(rc["reported"])[0]
        carrier = rc["carried_by"][rep]
        order = np.argsort(carrier, kind="stable")
        rep = rep[order]
        carrier = carrier[order]
        starts = np.searchsorted(carrier, np.arange(len(em["robot"]) + 1))
        ids = self.ids
        speed_log = self.scenario.sensors.speed_log
        own = self.own_navigation
        t_own = own.get("t_true", np.zeros(0))
        q = 0
        for e in self.logged:
            while q < len(t_own) and t_own[q] < em["t_true"][e]:
                yield self._own_record(q), False
                q += 1
            rows = rep[starts[e]:starts[e + 1]]
            ranges = tuple(Range(int(ids[rc["tx"][q]]), float(rc["r"][q]), float(rc["t_stamp"][q])) for q in rows)
            lat = em["lat"][e]
            gps = None if math.isnan(lat) else GpsFix(float(lat), float(em["lon"][e]))
            yield Heartbeat(
                id=int(ids[em["robot"][e]]), t=float(em["t_stamp"][e]),
                depth=None if math.isnan(em["depth"][e]) else float(em["depth"][e]),
                heading=float(em["heading"][e]), speed=float(em["speed"][e]) if speed_log else None,
                ranges=ranges, gps=gps, move=_move_of(em, e)), True
        for q in range(q, len(t_own)):
            yield self._own_record(q), False

    def _own_record(self, q: int) -> Heartbeat:
        """The log robot's own navigation record ``q`` (:attr:`own_navigation`): a heartbeat without ranges."""
        own = self.own_navigation
        return Heartbeat(id=int(self.ids[own["robot"][q]]), t=float(own["t_stamp"][q]),
                         depth=None if math.isnan(own["depth"][q]) else float(own["depth"][q]),
                         heading=float(own["heading"][q]),
                         speed=None if math.isnan(own["speed"][q]) else float(own["speed"][q]),
                         ranges=(), move=_move_of(own, q))

    def through_water(self, e: int) -> np.ndarray:
        """True displacement through water (north, east; m) over the interval of emission ``e``'s ``move``.

        What a perfect on-board integration would send: the ground track minus
        the current over the same interval; NaN where the heartbeat has no move.
        """
        em = self.emissions
        dt = em["move_dt"][e]
        if not np.isfinite(dt):
            return np.full(2, np.nan)
        k = int(em["robot"][e])
        same = np.flatnonzero((em["robot"] == k) & (em["t_true"] < em["t_true"][e]))
        t0, t1 = float(em["t_true"][same[-1]]), float(em["t_true"][e])
        p = self.trajectory.positions_at(np.array([t0, t1]), np.array([k, k]))
        m = self.scenario.motion
        return (p[1, :2] - p[0, :2]) - np.array([m.current_north_mps, m.current_east_mps]) * (t1 - t0)

    def truth(self, period_s: float | None = None) -> dict[str, np.ndarray]:
        """Truth table columns ``t,id,north,east,down`` sampled every ``period_s``."""
        period = period_s or self.scenario.output.truth_period_s
        tr = self.trajectory
        t = np.arange(0.0, tr.times[-1] + 1e-9, period)
        n = len(self.ids)
        tt = np.repeat(t, n)
        kk = np.tile(np.arange(n), len(t))
        p = tr.positions_at(tt, kk)
        return {"t": tt, "id": self.ids[kk], "north": p[:, 0], "east": p[:, 1], "down": p[:, 2]}


def _ou_bridge(t: np.ndarray, valid: np.ndarray, ends: np.ndarray, tau_s: float, sigma: float,
               rng: np.random.Generator) -> np.ndarray:
    """Ornstein-Uhlenbeck paths (std ``sigma``, correlation time ``tau_s``) pinned at both ends.

    One path per row: ``t`` (s, shape (n, L)) are its sample times, the first
    ``valid.sum(1)`` of each row used (its first and last used sample are the
    interval's ends), ``ends`` (shape (n, 2)) the values the path takes there.
    A free stationary path is drawn and conditioned on its two ends
    (pathwise conditioning, exact for a Markov process: the samples inside an
    interval depend on its two ends only).  ``tau_s = 0`` is white noise.
    """
    n, L = t.shape
    last = valid.sum(axis=1) - 1
    a = t[:, :1]
    b = t[np.arange(n), last][:, None]
    xi = sigma * rng.standard_normal((n, L))
    if tau_s <= 0:
        x = xi
        wa = (np.arange(L) == 0)[None, :] * np.ones((n, 1))
        wb = (np.arange(L)[None, :] == last[:, None]).astype(float)
    else:
        rho = np.exp(-np.diff(t, axis=1) / tau_s)
        x = np.empty((n, L))
        x[:, 0] = xi[:, 0]
        for j in range(1, L):                     # exact discretisation, all intervals at once
            x[:, j] = rho[:, j - 1] * x[:, j - 1] + np.sqrt(1.0 - rho[:, j - 1] ** 2) * xi[:, j]
        th = 1.0 / tau_s
        tt = np.minimum(t, b)
        den = -np.expm1(-2.0 * th * (b - a))
        den = np.where(den > 0, den, 1.0)
        wb = np.exp(-th * (b - tt)) * -np.expm1(-2.0 * th * (tt - a)) / den
        wa = np.exp(-th * (tt - a)) * -np.expm1(-2.0 * th * (b - tt)) / den
    xa, xb = x[:, :1], x[np.arange(n), last][:, None]
    return x + wa * (ends[:, :1] - xa) + wb * (ends[:, 1:] - xb)


def _movement_vectors(sc: Scenario, traj: Trajectory, rob: np.ndarray, t_em: np.ndarray, t_stamp: np.ndarray,
                      sends: np.ndarray, compass_bias: np.ndarray, speed_scale: np.ndarray,
                      z_heading: np.ndarray, z_speed: np.ndarray, g: np.random.Generator) -> dict[str, np.ndarray]:
    """Each heartbeat's movement vector, as its sender integrates its own sensors on board.

    Between two heartbeats of a robot its compass and speed log are sampled
    at ``sensors.sample_rate_hz`` (the interval cut into equal steps no longer
    than ``1 / sample_rate_hz``): true heading + the robot's compass bias + a
    correlated noise (Ornstein-Uhlenbeck, std ``compass_noise_deg``,
    correlation time ``compass_noise_tau_s``); true speed through water times
    the robot's scale and ``1 +`` a correlated noise (``speed_noise_frac``,
    ``speed_noise_tau_s``).  The noise is pinned to the heartbeats' own
    samples at both ends, so the vector and the samples share their errors.
    The displacement is the trapezoid sum of ``speed * (cos, sin)(heading)``
    (north, east; m): speed through water, so the current is not in it.  A
    robot without a speed log gets the circular mean of its compass samples
    (deg, trapezoid weights) instead.  ``dt`` is the time since the robot's
    previous heartbeat on its own clock (s).  NaN where a heartbeat has none:
    robots that do not send it, and each robot's first heartbeat.
    """
    n_em = len(rob)
    out = {k: np.full(n_em, np.nan) for k in ("move_north", "move_east", "move_heading", "move_dt")}
    if not sends.any() or n_em == 0:
        return out
    se = sc.sensors
    order = np.lexsort((t_em, rob))
    ro = rob[order]
    nxt = np.flatnonzero((ro[1:] == ro[:-1]) & sends[ro[1:]]) + 1   # heartbeats with a previous one
    if nxt.size == 0:
        return out
    e1, e0 = order[nxt], order[nxt - 1]
    span = t_em[e1] - t_em[e0]
    steps = np.maximum(np.ceil(span * se.sample_rate_hz - 1e-9), 1).astype(np.int64)
    L = int(steps.max()) + 1
    j = np.arange(L)[None, :]
    valid = j <= steps[:, None]
    t = np.where(valid, t_em[e0][:, None] + np.minimum(j, steps[:, None]) * (span / steps)[:, None],
                 t_em[e1][:, None])
    t[np.arange(len(e1)), steps] = t_em[e1]       # the ends are the heartbeats' own times exactly
    k = np.broadcast_to(rob[e1][:, None], t.shape)
    head_true, speed_true = traj.heading_speed_at(t, k)
    ends_h = se.compass_noise_deg * np.column_stack([z_heading[e0], z_heading[e1]])
    comp = np.deg2rad(head_true + compass_bias[k]
                      + _ou_bridge(t, valid, ends_h, se.compass_noise_tau_s, se.compass_noise_deg, g))
    w = np.zeros(t.shape)                          # trapezoid weights (s)
    h = np.diff(t, axis=1) * valid[:, 1:]
    w[:, 1:] += 0.5 * h
    w[:, :-1] += 0.5 * h
    if se.speed_log:
        ends_s = se.speed_noise_frac * np.column_stack([z_speed[e0], z_speed[e1]])
        f = _ou_bridge(t, valid, ends_s, se.speed_noise_tau_s, se.speed_noise_frac, g)
        sp = np.maximum(speed_true * speed_scale[k] * (1.0 + f), 0.0)
        out["move_north"][e1] = np.sum(w * sp * np.cos(comp), axis=1)
        out["move_east"][e1] = np.sum(w * sp * np.sin(comp), axis=1)
    else:
        c, s = np.sum(w * np.cos(comp), axis=1), np.sum(w * np.sin(comp), axis=1)
        out["move_heading"][e1] = np.mod(np.rad2deg(np.arctan2(s, c)), 360.0)
    out["move_dt"][e1] = t_stamp[e1] - t_stamp[e0]
    return out


def _sensor_samples(se, head_true: np.ndarray, speed_true: np.ndarray, depth_true: np.ndarray, compass_bias,
                    depth_bias, speed_scale, z_heading: np.ndarray, z_depth: np.ndarray,
                    z_speed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A robot's sensor samples (``sensors`` ``se``) from the truth and standard normal draws ``z_*``.

    Compass: true heading + bias + ``compass_noise_deg`` noise (deg, in [0, 360)); depth meter: true depth +
    bias + ``depth_noise_m`` noise, never below 0 (m); speed log: true speed through water times its scale
    and ``1 + speed_noise_frac`` noise, never below 0 (m/s; NaN without a speed log).
    """
    heading = (head_true + compass_bias + se.compass_noise_deg * z_heading) % 360.0
    heading = np.where(heading >= 360.0, 0.0, heading)
    depth = np.maximum(depth_true + depth_bias + se.depth_noise_m * z_depth, 0.0)
    speed = (np.maximum(speed_true * speed_scale * (1.0 + se.speed_noise_frac * z_speed), 0.0) if se.speed_log
             else np.full(np.shape(z_heading), np.nan))
    return heading, depth, speed


def _own_navigation(sc: Scenario, traj: Trajectory, index: dict[int, int], emissions: dict[str, np.ndarray],
                    lost_at: np.ndarray, t_end: float, clock, compass_bias: np.ndarray, depth_bias: np.ndarray,
                    speed_scale: np.ndarray, z_heading: np.ndarray, z_speed: np.ndarray, sends: np.ndarray,
                    seed: int) -> dict[str, np.ndarray]:
    """The log robot's own navigation records (``output.own_navigation_hz``): :attr:`SimResult.own_navigation`.

    The robot that keeps the log (``output.log_receiver``, else the smallest
    id: the solver's default origin) knows its own navigation at all times, not
    only at its heartbeats.  Its records are taken every ``1 /
    own_navigation_hz`` s from t = 0 to the mission's end (none within 1 ms of
    one of its heartbeats, none once it is lost), with the sensor model of its
    heartbeats (:func:`_sensor_samples`): compass, speed log and depth
    meter, drawn from their own random stream so that the rest
    of the run is the same with or without them.  Where the robot sends a
    movement vector, its records carry one too, and every movement vector of
    its own (records and heartbeats) covers the time since its previous record
    of either kind, integrated as :func:`_movement_vectors` does.
    """
    hz = sc.output.own_navigation_hz
    if hz <= 0:
        return {}
    rid = sc.output.log_receiver if sc.output.log_receiver is not None else min(index)
    k = index[int(rid)]
    se = sc.sensors
    mine = np.flatnonzero(emissions["robot"] == k)
    t = np.arange(0.0, t_end + 1e-9, 1.0 / hz)
    t = t[t < lost_at[k]]
    if mine.size:
        near = np.min(np.abs(t[:, None] - emissions["t_true"][mine][None, :]), axis=1)
        t = t[near > 1e-3]
    g = np.random.default_rng([seed, 7])
    m = len(t)
    kk = np.full(m, k)
    h_true, v_true = traj.heading_speed_at(t, kk)
    zh, zd = g.standard_normal(m), g.standard_normal(m)
    zs = g.standard_normal(m) if se.speed_log else np.zeros(m)
    heading, depth, speed = _sensor_samples(se, h_true, v_true, traj.positions_at(t, kk)[:, 2], compass_bias[k],
                                            depth_bias[k], speed_scale[k], zh, zd, zs)
    if rid in se.no_depth:
        depth[:] = np.nan
    own = {"robot": kk, "t_true": t, "t_stamp": clock(kk, t), "heading": heading, "depth": depth, "speed": speed}
    own.update({c: np.full(m, np.nan) for c in ("move_north", "move_east", "move_heading", "move_dt")})
    if sends[k] and m:
        n_mine = mine.size
        tc = np.concatenate([emissions["t_true"][mine], t])
        mv = _movement_vectors(sc, traj, np.full(len(tc), k), tc, np.concatenate([emissions["t_stamp"][mine],
                                                                                  own["t_stamp"]]),
                               sends, compass_bias, speed_scale, np.concatenate([z_heading[mine], zh]),
                               np.concatenate([z_speed[mine], zs]), np.random.default_rng([seed, 8]))
        for c, v in mv.items():
            emissions[c][mine] = v[:n_mine]
            own[c] = v[n_mine:]
    return own


def _move_of(em: dict[str, np.ndarray], e: int) -> Move | None:
    dt = em["move_dt"][e]
    if not np.isfinite(dt):
        return None
    if np.isfinite(em["move_north"][e]):
        return Move(dt=float(dt), north=float(em["move_north"][e]), east=float(em["move_east"][e]))
    return Move(dt=float(dt), heading=float(em["move_heading"][e]))


def _as_rng(rng) -> tuple[np.random.Generator, int]:
    if isinstance(rng, np.random.Generator):
        seed = int(rng.integers(0, 2**31 - 1))
        return np.random.default_rng(seed), seed
    if rng is None:
        seed = int(np.random.SeedSequence().entropy % (2**31 - 1))
    else:
        seed = int(rng)
    return np.random.default_rng(seed), seed


def simulate(scenario: Scenario | None = None, *, rng: np.random.Generator | int | None = None) -> SimResult:
    """Simulate a swarm mission and its heartbeat log.

    Parameters
    ----------
    scenario : Scenario, optional
        Default: :func:`~shoal.sim.scenario.default_scenario`.
    rng : Generator, int or None
        Randomness.  An int is a seed; ``None`` takes ``scenario.seed`` if set,
        else a fresh seed.  The seed used is written into ``result.scenario``,
        so ``simulate(result.scenario)`` repeats the run exactly.

    Examples
    --------
    >>> res = simulate(default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=20.0), rng=1)
    >>> len(res.heartbeats), res.heartbeats[0].id, res.scenario.seed
    (21, 1, 1)
    """
    sc = scenario if scenario is not None else default_scenario()
    if rng is None and sc.seed is not None:
        rng = sc.seed
    gen, seed = _as_rng(rng)
    sc = sc.with_updates(seed=seed)
    n = sc.swarm.n_robots
    ids = np.asarray(sc.ids, dtype=np.int64)
    index = {int(r): k for k, r in enumerate(ids)}

    traj = simulate_motion(sc, np.random.default_rng([seed, 1]))
    no_depth = np.array([index[r] for r in sc.sensors.no_depth], np.int64)
    if no_depth.size:   # surface craft: at depth 0, without a depth meter
        pos = traj.pos.copy()
        pos[:, no_depth, 2] = 0.0
        traj = replace(traj, pos=pos)
    g = np.random.default_rng([seed, 2])

    # per-robot constants: clocks and sensor biases
    clk_off = sc.clocks.offset_std_s * g.standard_normal(n)
    clk_drift = sc.clocks.drift_std_ppm * 1e-6 * g.standard_normal(n)
    compass_bias = sc.sensors.compass_bias_std_deg * g.standard_normal(n)
    depth_bias = sc.sensors.depth_bias_std_m * g.standard_normal(n)

    def clock(k, t):
        return t + clk_off[k] + clk_drift[k] * t

    # ---- emissions (schedule.mode: TDMA, round robin at a random rate, or per-robot rates) ----
    T = cycle_period(sc)
    slot = T / n
    if sc.schedule.mode == "fixed":
        need = sc.schedule.heartbeat_bytes * 8.0 / sc.schedule.bit_rate_bps + sc.acoustics.max_range_m / 1500.0
        if need > slot:
            warnings.warn(
                f"schedule: a {slot:.3f} s slot ({n} robots in {T:g} s) is shorter than one "
                f"{sc.schedule.heartbeat_bytes}-byte frame at {sc.schedule.bit_rate_bps:g} bit/s plus the flight time "
                f"over {sc.acoustics.max_range_m:g} m ({need:.3f} s): real frames would collide; the simulator does "
                f"not model collisions (use schedule.mode = 'tdma' to size slots from the link)", stacklevel=2)
    t_end = min(float(traj.times[-1]), sc.duration_s)  # no heartbeat after the mission ends
    cyc, rob, t_em = emission_times(sc, T, t_end, g, np.random.default_rng([seed, 3]))
    n_cycles = (int(np.floor((t_end - sc.schedule.start_s) / T)) + 1 if sc.schedule.mode in ("fixed", "tdma")
                else int(cyc.max(initial=-1)) + 1)
    keep = t_em <= t_end
    lost_at = np.full(n, np.inf)
    for w in sc.faults.lost:
        lost_at[index[w.robot]] = min(lost_at[index[w.robot]], w.start_s)
    keep &= t_em < lost_at[rob]
    for w in sc.faults.silent:
        k = index[w.robot]
        keep &= ~((rob == k) & (t_em >= w.start_s) & (t_em < w.end_s))
    cyc, rob, t_em = cyc[keep], rob[keep], t_em[keep]
    n_em = len(t_em)

    p_em = traj.positions_at(t_em, rob)
    head_true, speed_true = traj.heading_speed_at(t_em, rob)
    se = sc.sensors
    z_heading = g.standard_normal(n_em)
    z_depth = g.standard_normal(n_em)
    g_on_board = np.random.default_rng([seed, 3])   # its own stream: the samples above stay as they are
    speed_scale = 1.0 + se.speed_scale_std_frac * g_on_board.standard_normal(n)
    z_speed = g.standard_normal(n_em) if se.speed_log else np.zeros(n_em)
    heading_meas, depth_meas, speed_meas = _sensor_samples(se, head_true, speed_true, p_em[:, 2], compass_bias[rob],
                                                           depth_bias[rob], speed_scale[rob], z_heading, z_depth,
                                                           z_speed)
    depth_meas[np.isin(rob, no_depth)] = np.nan
    lat = np.full(n_em, np.nan)
    lon = np.full(n_em, np.nan)
    surf = p_em[:, 2] < se.surface_depth_m
    if np.any(surf):
        import pymap3d

        noisy = p_em[surf, :2] + se.gps_noise_m * g.standard_normal((int(surf.sum()), 2))
        la, lo, _ = pymap3d.ned2geodetic(noisy[:, 0], noisy[:, 1], p_em[surf, 2], sc.origin_lat_deg,
                                         sc.origin_lon_deg, 0.0)
        lat[surf], lon[surf] = la, lo
    emissions = {"robot": rob, "cycle": cyc, "t_true": t_em, "t_stamp": clock(rob, t_em),
                 "heading": heading_meas, "depth": depth_meas, "speed": speed_meas, "lat": lat, "lon": lon}
    sends = np.asarray(se.sends_move(ids), bool)
    emissions.update(_movement_vectors(sc, traj, rob, t_em, emissions["t_stamp"], sends, compass_bias,
                                       speed_scale, z_heading, z_speed, g_on_board))

    own = _own_navigation(sc, traj, index, emissions, lost_at, t_end, clock, compass_bias, depth_bias, speed_scale,
                          z_heading, z_speed, sends, seed)

    # ---- pings: every emission to every other robot in range (or, ranging.mode = 'pairs', every pair
    #      ranged two-way at its own rate) ----
    ac = sc.acoustics
    c_kw = dict(temperature_c=ac.temperature_c, temperature_gradient_c_per_m=ac.temperature_gradient_c_per_m,
                salinity_psu=ac.salinity_psu, constant_mps=ac.sound_speed_mps,
                latitude_deg=ac.latitude_deg, longitude_deg=sc.origin_lon_deg)
    los = LineOfSight(n, t_end, visible_mean_s=sc.ranging.visible_mean_s,
                      occlusion_mean_s=sc.ranging.occlusion_mean_s, rng=np.random.default_rng([seed, 4]))
    if sc.ranging.mode == "pairs":   # two-way: the distance at the ranging time, clocks cancel
        rx, tx, te = pair_rangings(n, sc.ranging.pair_rate_hz, sc.schedule.start_s, t_end,
                                   np.random.default_rng([seed, 5]))
        alive = (te < lost_at[rx]) & (te < lost_at[tx])
        rx, tx, te = rx[alive], tx[alive], te[alive]
        e = np.full(len(te), -1, np.int64)
        ps, pr, ta = traj.positions_at(te, tx), traj.positions_at(te, rx), te
        c_true = np.full(len(te), ac.assumed_sound_speed_mps)
    else:
        margin = sc.motion.max_speed_mps * T + 1.0  # pairs are culled at mid-cycle positions
        E, RX = [], []
        for c in range(n_cycles):
            sel = np.nonzero(cyc == c)[0]
            if len(sel) == 0:
                continue
            if n <= 200:
                e = np.repeat(sel, n)
                r = np.tile(np.arange(n), len(sel))
                ok = r != rob[e]
            else:
                from scipy.spatial import cKDTree

                pm = traj.positions_at(np.full(n, t_em[sel].mean()), np.arange(n))
                pairs = cKDTree(pm).query_pairs(ac.max_range_m + margin, output_type="ndarray")
                a = np.concatenate([pairs[:, 0], pairs[:, 1]])
                b = np.concatenate([pairs[:, 1], pairs[:, 0]])
                pos_of = np.full(n, -1)
                pos_of[rob[sel]] = sel
                e, r = pos_of[a], b
                ok = e >= 0
            E.append(e[ok])
            RX.append(r[ok])
        e = np.concatenate(E) if E else np.zeros(0, np.int64)
        rx = np.concatenate(RX) if RX else np.zeros(0, np.int64)
        tx = rob[e]
        te = t_em[e]
        ps = p_em[e]
        if np.isfinite(lost_at).any():  # a lost robot hears nothing any more
            alive = te < lost_at[rx]
            e, rx, tx, te, ps = e[alive], rx[alive], tx[alive], te[alive], ps[alive]
        # true sound speed: mean of the speeds at both ends' depths (straight ray)
        pr = traj.positions_at(te, rx)
        c_true = 0.5 * (sound_speed(ac.sound_speed_model, ps[:, 2], **c_kw)
                        + sound_speed(ac.sound_speed_model, pr[:, 2], **c_kw))
        # motion during flight: the receiver moves while the ping travels
        ta = te + np.linalg.norm(pr - ps, axis=1) / c_true
        for _ in range(1):  # each step gains a factor v/c ~ 1e-3: one leaves < 1e-4 m
            pr = traj.positions_at(ta, rx)
            ta = te + np.linalg.norm(pr - ps, axis=1) / c_true
        if np.isfinite(lost_at).any():  # ... nor anything arriving after it was lost
            alive = ta < lost_at[rx]
            e, rx, tx, te, ps, pr, ta, c_true = (a[alive] for a in (e, rx, tx, te, ps, pr, ta, c_true))
    path = np.linalg.norm(pr - ps, axis=1)
    in_range = path < ac.max_range_m
    p_loss = detection_loss_probability(path, base=ac.loss_base, exponent=ac.loss_exponent,
                                        max_range_m=ac.max_range_m)
    for b in sc.faults.loss_bursts:
        inb = (te >= b.start_s) & (te < b.end_s)
        p_loss = np.where(inb, np.maximum(p_loss, b.loss), p_loss)
    heard = g.uniform(size=len(e)) >= p_loss
    heard &= ~los.occluded(rx, tx, te)
    outlier = g.uniform(size=len(e)) < ac.outlier_rate
    extra = np.where(outlier, g.exponential(ac.outlier_extra_m, size=len(e)), 0.0)
    noise = ac.range_noise_m * g.standard_normal(len(e))
    t_rx_stamp = clock(rx, ta)
    if sc.ranging.mode == "pairs":
        r_meas = path + noise + extra
    else:
        r_meas = ac.assumed_sound_speed_mps * (t_rx_stamp - emissions["t_stamp"][e]) + noise + extra
    stats = {
        "seed": seed,
        "n_robots": n,
        "n_cycles": n_cycles,
        "cycle_period_s": T,
        "n_emissions": n_em,
        "n_pings_in_range": int(in_range.sum()),
        "n_lost": int((in_range & ~heard).sum()),
    }
    got = heard & in_range & (r_meas >= 0)
    rc = {"rx": rx[got], "tx": tx[got], "emission": e[got], "t_arrival": ta[got], "t_stamp": t_rx_stamp[got],
          "r": r_meas[got], "path_m": path[got], "c_true": c_true[got], "outlier": outlier[got],
          "p_loss": p_loss[got]}
    stats["n_received"] = int(got.sum())
    stats["n_negative_dropped"] = int((heard & in_range & (r_meas < 0)).sum())
    pings = {"tx": tx[in_range], "rx": rx[in_range], "t_emit": te[in_range], "path_m": path[in_range],
             "p_loss": p_loss[in_range], "heard": heard[in_range]}
    stats["n_outliers"] = int(rc["outlier"].sum())

    # ---- which reception each heartbeat reports: per receiver, the latest range to each
    #      neighbour since its previous heartbeat (ranging.report = 'all': every one) ----
    m = len(rc["rx"])
    carried = np.full(m, -1, dtype=np.int64)
    reported = np.zeros(m, bool)
    if m:
        big = float(t_end) + 10.0 * T + 10.0
        em_order = np.lexsort((t_em, rob))  # by robot, then time
        em_key = rob[em_order] * big + t_em[em_order]
        nxt = np.searchsorted(em_key, rc["rx"] * big + rc["t_arrival"], side="right")
        ok = nxt < n_em
        ok[ok] = rob[em_order[nxt[ok]]] == rc["rx"][ok]  # the next emission is the receiver's own
        carried[ok] = em_order[nxt[ok]]
        q = np.nonzero(ok)[0]
        if sc.ranging.report == "all":
            reported[q] = True
        else:   # only the latest range per (carrier, neighbour)
            key = carried[q] * (n + 1) + rc["tx"][q]
            order = np.lexsort((rc["t_arrival"][q], key))
            qs, ks = q[order], key[order]
            last = np.r_[ks[1:] != ks[:-1], True]
            reported[qs[last]] = True
    rc["carried_by"] = carried
    rc["reported"] = reported
    stats["n_reported"] = int(reported.sum())
    stats["n_unreported"] = int(m - reported.sum())
    return SimResult(sc, ids, traj, emissions, rc, stats, pings, own)
