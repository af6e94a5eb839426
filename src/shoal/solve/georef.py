"""Absolute position: the solved configuration in latitude / longitude, from GPS fixes.

The solver's configuration is relative: each robot's (north, east) minus the
origin robot's.  When a member surfaces and reports a GPS fix (the heartbeat's
``gps`` field), the whole configuration can be placed on the Earth
(paper section 10).  :func:`georeference` does it for every cycle:

1. **Anchor** -- the unknown is the origin robot's absolute position ``O_k``
   at each cycle time ``t_k`` (north, east, metres, in a local NED frame whose
   geodetic reference is the first fix).  A fix from robot ``j`` at ``t_f``
   says ``O_k = fix + [DR_j(t_k) - DR_j(t_f)] - q_j(t_k)``, with ``q_j`` the
   robot's position relative to the origin (the solved configuration at the
   nearest cycle) and ``DR`` its dead-reckoned track; its covariance is the
   GPS error ``gps_noise_m^2 I`` plus the relative covariance of ``q_j``
   plus the dead-reckoning error over ``|t_k - t_f|``.  Only fixes of the
   origin itself or of a robot committed (``unique``) in that cycle are used.
2. **Carried between fixes** by the swarm's dead-reckoned motion: from cycle
   ``k-1`` to ``k`` the anchor moves by the mean over the robots committed in
   both cycles of ``DR_i(t_k) - DR_i(t_k-1) - (q_i(t_k) - q_i(t_k-1))`` (the
   origin's own dead reckoning when no robot is committed in both).  Method 1
   dead-reckons speed-log speed along the compass heading; Method 2 has no
   speed log and uses the speed it recovers
   (:class:`~shoal.solve._heading_options.HeadingCycleEstimate` ``speed_mps``) along
   the heading.  The anchor's variance grows per cycle by
   ``(dr_frac * |motion|)^2`` per axis.  Dead reckoning is through the
   water, so a current moves the whole swarm unseen: with
   ``current_std_mps > 0`` the current is a state of the filter (prior std
   ``current_std_mps``, slowly wandering), estimated from successive fixes;
   the anchor follows it between fixes and its std grows with the current's
   remaining uncertainty times the time since the last fix.
3. **Re-anchoring** -- the anchor is a Kalman filter over the cycles: every
   fix is combined with the carried anchor, each weighted by its covariance.
   When another member surfaces after a long dive the carried anchor's error
   has grown, so the new fix takes over (it is combined, not blindly
   substituted: right after a previous fix the two are averaged).  With
   ``smooth=True`` (default) a backward pass (Rauch-Tung-Striebel) also
   places the cycles *before* the first fix and lets later fixes improve
   earlier cycles -- what an offline log allows; ``smooth=False`` gives what
   the swarm knew at each cycle (causal).
4. **Every member** -- ``p_i = O_k + q_i(t_k)``, covariance ``P_O + C_i``
   (the anchor's and the robot's relative covariance; their correlation is
   not kept, which errs on the large side), converted with pymap3d's
   ``ned2geodetic`` at ``h = -depth``.  Positions are given for the origin
   and for every robot committed (``unique``) in that cycle; NaN elsewhere.

GPS fixes are taken as independent, each with ``gps_noise_m`` per horizontal
axis (the heartbeat carries no accuracy figure).  Real GPS errors are
correlated over tens of seconds, so averaging many fixes of one surfacing is
optimistic there; the sigma never goes below ``gps_floor_m``.

References
----------
R. dell'Erba, sections 8 (constellations as GPS satellites) and 10.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from shoal.model import Heartbeat
from shoal.solve._result import Solution
from shoal.solve.epochs import Epochs, build_epochs

__all__ = ["GeoFix", "Georeference", "georeference"]

#: 4 km/h, the paper's top speed: bounds a robot's motion where nothing dead-reckons it
_MAX_SPEED_MPS = 4.0 / 3.6


@dataclass(frozen=True)
class GeoFix:
    """One GPS fix of the log and what became of it.

    Attributes
    ----------
    robot : int
        Robot id.
    t : float
        Time of the fix (the heartbeat's emission time), s.
    lat, lon : float
        WGS84, degrees.
    cycle : int
        The solution cycle it was attached to (nearest cycle time); -1 if none.
    used : bool
        Whether it entered the anchor.
    reason : str
        Why not, when not used.
    """

    robot: int
    t: float
    lat: float
    lon: float
    cycle: int
    used: bool
    reason: str = ""


@dataclass(frozen=True)
class Georeference:
    """Absolute positions of every robot at every cycle.

    Attributes
    ----------
    ids : ndarray of int, shape (n_robots,)
        Robot ids, as in the :class:`~shoal.solve.Solution`.
    times : ndarray, shape (n_cycles,)
        Cycle times, s.
    lat, lon : ndarray, shape (n_cycles, n_robots)
        WGS84 latitude / longitude, degrees; NaN where not known.
    sigma_m : ndarray, shape (n_cycles, n_robots, 2)
        Standard deviation of the absolute position, (north, east), metres:
        GPS error, relative covariance and dead-reckoning growth together.
    anchor_ned : ndarray, shape (n_cycles, 2)
        The origin robot's (north, east) in the local frame of ``reference``,
        metres; NaN where not known.
    anchor_cov : ndarray, shape (n_cycles, 2, 2)
        Its covariance, m^2.
    reference : tuple of float
        (lat, lon) in degrees of the local NED frame's zero (the first fix);
        NaNs when the log has no fix.
    fixes : tuple of GeoFix
        Every fix of the log, used or not.
    message : str
    current_mps : ndarray, shape (n_cycles, 2)
        The water current the anchor filter estimated (north, east, m/s; 0
        when ``current_std_mps`` is 0; NaN where the anchor is not known).
    """

    ids: np.ndarray
    times: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    sigma_m: np.ndarray
    anchor_ned: np.ndarray
    anchor_cov: np.ndarray
    reference: tuple[float, float]
    fixes: tuple[GeoFix, ...]
    message: str
    current_mps: np.ndarray | None = None

    @property
    def known(self) -> np.ndarray:
        """Where lat/lon are known, shape (n_cycles, n_robots)."""
        return np.isfinite(self.lat) & np.isfinite(self.lon)

    @property
    def n_fixes_used(self) -> int:
        return sum(f.used for f in self.fixes)

    def to_columns(self) -> dict[str, np.ndarray]:
        """Estimate-table columns ``lat, lon, sigma_lat_m, sigma_lon_m``.

        One row per cycle and robot, in the order of
        :meth:`~shoal.solve.Solution.to_estimate_table` (cycle-major).
        """
        return {"lat": self.lat.ravel(), "lon": self.lon.ravel(),
                "sigma_lat_m": self.sigma_m[..., 0].ravel(), "sigma_lon_m": self.sigma_m[..., 1].ravel()}


# ---------------------------------------------------------------------------------------
# dead reckoning for the anchor


def _recovered_speed_epochs(ep: Epochs, sol: Solution) -> Epochs | None:
    """``ep`` with each heartbeat's speed replaced by Method 2's recovered speed (None: none)."""
    sp = np.array([getattr(c, "speed_mps", None) if getattr(c, "speed_mps", None) is not None
                   else np.full(len(sol.ids), np.nan) for c in sol.cycles], float).reshape(len(sol.cycles), -1)
    if not np.isfinite(sp).any():
        return None
    out = np.full(len(ep.hb_t), np.nan)
    for i in range(ep.n_robots):
        ok = np.isfinite(sp[:, i])
        if not ok.any():
            continue
        sel = ep.hb_robot == i
        cyc = np.flatnonzero(ok)
        out[sel] = np.interp(ep.hb_cycle[sel], cyc, sp[cyc, i])
    keep = np.isfinite(ep.speed_mps)     # a measured speed stays as it is
    out[keep] = ep.speed_mps[keep]
    return replace(ep, speed_mps=out, _cache={})


def _dead_reckoning(ep: Epochs, sol: Solution):
    """A ``dr(robot_index, t) -> (..., 2)`` function (NaN where no speed at all)."""
    if bool(np.all(ep.has_speed())):
        return ep.dead_reckon
    alt = _recovered_speed_epochs(ep, sol)
    return (alt if alt is not None else ep).dead_reckon


# ---------------------------------------------------------------------------------------
# the anchor filter: state (O_north, O_east, current_north, current_east)

#: prior variance of the anchor before any fix (m^2): "unknown", far above any real one
_DIFFUSE = 1e10


def _kalman(times, motion, meas, Q, current_var, current_tau_s):
    """Forward Kalman filter and RTS smoother over the cycles.

    State: the anchor (north, east), plus the water current (north, east) when
    ``current_var > 0``.  The anchor moves by the swarm's dead-reckoned motion
    (plus the current times the time step); the current wanders slowly.
    Returns the filtered and the smoothed (mean, covariance) per cycle, with
    the anchor in the first two entries and the current (0 when not a state)
    in the last two.
    """
    n = len(times)
    ns = 4 if current_var > 0 else 2
    H = np.eye(2, ns)

    def transition(dt):
        F = np.eye(ns)
        if ns == 4:
            F[0, 2] = F[1, 3] = dt
        return F

    xp, Pp = np.zeros((n, ns)), np.zeros((n, ns, ns))
    xf, Pf = np.zeros((n, ns)), np.zeros((n, ns, ns))
    x = np.zeros(ns)
    P = np.diag([_DIFFUSE, _DIFFUSE, current_var, current_var][:ns])
    for k in range(n):
        if k > 0:
            dt = times[k] - times[k - 1]
            F = transition(dt)
            x = F @ x
            x[:2] += motion[k]
            Qk = np.zeros((ns, ns))
            Qk[:2, :2] = Q[k]
            if ns == 4:
                Qk[2:, 2:] = current_var * min(dt / current_tau_s, 1.0) * np.eye(2)
            P = F @ P @ F.T + Qk
        xp[k], Pp[k] = x, P
        for z, R in meas.get(k, ()):
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (z - H @ x)
            IK = np.eye(ns) - K @ H
            P = IK @ P @ IK.T + K @ R @ K.T                  # Joseph form: stays symmetric and positive
        xf[k], Pf[k] = x, P
    xs, Ps = xf.copy(), Pf.copy()
    for k in range(n - 2, -1, -1):
        F = transition(times[k + 1] - times[k])
        C = np.linalg.solve(Pp[k + 1], F @ Pf[k]).T          # Pf F^T Pp^-1 (both symmetric)
        xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.T
        Ps[k] = 0.5 * (Ps[k] + Ps[k].T)
    if ns == 2:
        pad = lambda a: np.concatenate([a, np.zeros(a.shape[:-1] + (2,))], axis=-1)  # noqa: E731
        padP = lambda a: np.pad(a, ((0, 0), (0, 2), (0, 2)))  # noqa: E731
        return pad(xf), padP(Pf), pad(xs), padP(Ps)
    return xf, Pf, xs, Ps


# ---------------------------------------------------------------------------------------
# entry point


def georeference(solution: Solution, heartbeats: Sequence[Heartbeat], *, gps_noise_m: float = 2.0,
                 gps_floor_m: float = 0.0, dr_frac: float | None = None, current_std_mps: float = 0.0,
                 current_tau_s: float = 600.0, smooth: bool = True, epochs: Epochs | None = None) -> Georeference:
    """Latitude / longitude of every robot at every cycle, from the log's GPS fixes.

    Parameters
    ----------
    solution : Solution
        From :func:`shoal.solve.solve` on the same log.
    heartbeats : sequence of Heartbeat
        The log; fixes are the heartbeats' ``gps`` fields.
    gps_noise_m : float
        GPS error, std per horizontal axis, metres (the heartbeat carries no
        accuracy figure; the simulator's default is 2 m).
    gps_floor_m : float
        Lower bound on the anchor's std per axis, metres (correlated GPS
        errors do not average away).
    dr_frac : float, optional
        Dead-reckoning error as a fraction of the distance moved, std per
        axis; default 0.05 with a speed log (3 % speed, 2 deg compass) and
        0.10 with Method 2's recovered speeds.
    current_std_mps : float
        Unknown water current to allow for, std per axis, m/s (0: none).  The
        current is a state of the anchor filter: its prior std is this, and
        successive fixes estimate it, so between fixes the anchor follows the
        estimated current and its std grows with the current's remaining
        uncertainty times the time since the last fix.
    current_tau_s : float
        How fast the current may change: its variance is renewed by
        ``current_std_mps^2 * dt / current_tau_s`` per step, seconds.
    smooth : bool
        Use every fix for every cycle (True) or only the fixes up to each
        cycle (False, causal).
    epochs : Epochs, optional
        The log's epochs, when already built (same period as ``solution``).

    Returns
    -------
    Georeference
        NaN lat/lon where not known (no usable fix, or the robot is not
        committed); ``message`` says how many fixes were used.

    Raises
    ------
    ValueError
        A bad parameter, or epochs that do not match the solution's robots.

    Examples
    --------
    >>> from shoal.model import GpsFix, Heartbeat
    >>> from shoal.solve import solve
    >>> hbs = [Heartbeat(id=1, t=0.0, speed=0.0, heading=0.0, gps=GpsFix(42.0, 12.0)),
    ...        Heartbeat(id=1, t=4.0, speed=0.0, heading=0.0)]
    >>> geo = georeference(solve(hbs, method="speed"), hbs)
    >>> round(float(geo.lat[0, 0]), 6), round(float(geo.sigma_m[0, 0, 0]), 2)
    (42.0, 2.0)
    """
    for name, v in (("gps_noise_m", gps_noise_m), ("gps_floor_m", gps_floor_m),
                    ("current_std_mps", current_std_mps)):
        if not isinstance(v, (int, float, np.floating)):
            raise TypeError(f"The '{name}' parameter of georeference must be a number. Got {v!r} instead.")
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"The '{name}' parameter of georeference must be a number >= 0. Got {v!r} instead.")
    if not (np.isfinite(current_tau_s) and current_tau_s > 0):
        raise ValueError(f"The 'current_tau_s' parameter of georeference must be a number > 0. "
                         f"Got {current_tau_s!r} instead.")
    if dr_frac is not None and not (np.isfinite(dr_frac) and dr_frac >= 0):
        raise ValueError(f"The 'dr_frac' parameter of georeference must be a number >= 0. Got {dr_frac!r} instead.")
    sol = solution
    hbs = list(heartbeats)
    ids = np.asarray(sol.ids)
    n, nc = len(ids), len(sol.cycles)
    times = sol.times
    empty = np.full((nc, n), np.nan)

    def result(fixes, msg, lat=empty, lon=empty, sig=None, am=None, ac=None, ref=(np.nan, np.nan), cur=None):
        return Georeference(ids.copy(), times, lat, lon, np.full((nc, n, 2), np.nan) if sig is None else sig,
                            np.full((nc, 2), np.nan) if am is None else am,
                            np.full((nc, 2, 2), np.nan) if ac is None else ac, ref, tuple(fixes), msg,
                            np.full((nc, 2), np.nan) if cur is None else cur)

    raw = [(hb.id, float(hb.t), float(hb.gps.lat), float(hb.gps.lon), hb.depth)
           for hb in hbs if hb.gps is not None]
    raw.sort(key=lambda f: (f[1], f[0]))
    if not raw or nc == 0:
        fixes = [GeoFix(r, t, la, lo, -1, False, "no solved cycle") for r, t, la, lo, _ in raw]
        return result(fixes, "no GPS fix in the log" if not raw else "no solved cycle")

    ep = epochs if epochs is not None else build_epochs(hbs, period_s=sol.period_s,
                                                        sound_speed_mps=sol.sound_speed_mps)
    if not np.array_equal(ep.ids, ids):
        raise ValueError("the epochs' robots differ from the solution's: georeference needs the same log")
    dr = _dead_reckoning(ep, sol)
    if dr_frac is None:
        dr_frac = 0.05 if bool(np.all(ep.has_speed())) else 0.10
    origin = int(np.searchsorted(ids, sol.origin))

    import pymap3d

    lat0, lon0 = raw[0][2], raw[0][3]
    conf = sol.configurations                                        # (nc, n, 2)
    cov = sol.covariance                                             # (nc, n, 2, 2)
    committed = np.array([c.robot_status == "unique" for c in sol.cycles]).reshape(nc, n)
    committed &= np.all(np.isfinite(conf), axis=2)
    placed = committed.copy()
    placed[:, origin] = True
    rel = np.where(placed[..., None], conf, np.nan)
    rel[:, origin] = 0.0
    rcov = np.where(placed[..., None, None], np.nan_to_num(cov), np.nan)
    rcov[:, origin] = 0.0

    # 1. fixes -> measurements of the anchor
    meas: dict[int, list] = {}
    fixes = []
    for rid, t, la, lo, depth in raw:
        k = int(np.argmin(np.abs(times - t)))
        j = int(np.searchsorted(ids, rid))
        if j >= n or ids[j] != rid:
            fixes.append(GeoFix(rid, t, la, lo, -1, False, "robot not in the solution"))
            continue
        if not placed[k, j]:
            fixes.append(GeoFix(rid, t, la, lo, k, False, f"robot {rid} not committed at cycle {k}"))
            continue
        h = -float(depth) if depth is not None else 0.0
        fn, fe, _ = pymap3d.geodetic2ned(la, lo, h, lat0, lon0, 0.0)
        d = dr(np.array([j, j]), np.array([t, times[k]]))
        dt = abs(times[k] - t)
        if np.all(np.isfinite(d)):
            step = d[1] - d[0]
            var_dr = (dr_frac * float(np.hypot(*step))) ** 2 + (current_std_mps * dt) ** 2  # current: not a state here
        else:
            step = np.zeros(2)
            var_dr = (_MAX_SPEED_MPS * dt) ** 2
        z = np.array([fn, fe]) + step - rel[k, j]
        R = (gps_noise_m ** 2 + var_dr) * np.eye(2) + rcov[k, j]
        R = 0.5 * (R + R.T) + 1e-12 * np.eye(2)
        meas.setdefault(k, []).append((z, R))
        fixes.append(GeoFix(rid, t, la, lo, k, True))
    if not meas:
        return result(fixes, f"{len(raw)} GPS fix(es), none usable: the fixed robots were not committed")

    # 2. anchor motion and process noise per cycle (from cycle k-1 to k)
    motion = np.zeros((nc, 2))
    Q = np.zeros((nc, 2, 2))
    allr = np.arange(n)
    for k in range(1, nc):
        d = dr(allr, np.full(n, times[k])) - dr(allr, np.full(n, times[k - 1]))    # (n, 2)
        both = placed[k] & placed[k - 1] & np.all(np.isfinite(d), axis=1)
        dt = times[k] - times[k - 1]
        if both.any():
            u = np.mean(d[both] - (rel[k, both] - rel[k - 1, both]), axis=0)
            var = (dr_frac * float(np.hypot(*u))) ** 2
        else:
            u = np.zeros(2)
            var = (_MAX_SPEED_MPS * dt) ** 2
        motion[k] = u
        Q[k] = var * np.eye(2)

    # 3. filter (and smoother)
    xf, Pf, xs, Ps = _kalman(times, motion, meas, Q, current_std_mps ** 2, current_tau_s)
    x, P = (xs, Ps) if smooth else (xf, Pf)
    am = x[:, :2].copy()
    ac = P[:, :2, :2].copy()
    unknown = ~(np.max(np.diagonal(ac, axis1=1, axis2=2), axis=1) < 1e-4 * _DIFFUSE)
    am[unknown] = np.nan
    ac[unknown] = np.nan
    if gps_floor_m > 0:
        for k in np.flatnonzero(~unknown):
            ac[k] = ac[k] + max(0.0, gps_floor_m ** 2 - float(np.min(np.linalg.eigvalsh(ac[k])))) * np.eye(2)
    current = np.where(unknown[:, None], np.nan, x[:, 2:])

    # 4. every member
    known = placed & np.all(np.isfinite(am), axis=1)[:, None]
    ned = am[:, None, :] + rel                                       # (nc, n, 2)
    pc = ac[:, None] + rcov                                          # (nc, n, 2, 2)
    depth = np.array([c.depth for c in sol.cycles]).reshape(nc, n)
    lat, lon = np.full((nc, n), np.nan), np.full((nc, n), np.nan)
    if known.any():
        la, lo, _ = pymap3d.ned2geodetic(ned[known, 0], ned[known, 1], np.nan_to_num(depth[known]),
                                         lat0, lon0, 0.0)
        lat[known], lon[known] = la, lo
    sig = np.full((nc, n, 2), np.nan)
    sig[known] = np.sqrt(np.stack([pc[known][:, 0, 0], pc[known][:, 1, 1]], axis=1))
    n_used = sum(f.used for f in fixes)
    kk = np.flatnonzero(known.any(axis=1))
    msg = (f"{n_used} of {len(raw)} GPS fix(es) used, from robot(s) "
           f"{', '.join(str(r) for r in sorted({f.robot for f in fixes if f.used}))}; "
           f"lat/lon known at {int(known.sum())} robot-cycles"
           + (f" (cycles {kk[0]}-{kk[-1]})" if kk.size else ""))
    return result(fixes, msg, lat, lon, sig, np.where(known.any(axis=1)[:, None], am, np.nan), ac, (lat0, lon0),
                  current)
