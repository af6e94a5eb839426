"""Robot motion: Reynolds flocking, formation keeping, waypoint tracks, current.

State per robot: NED position (m), heading (deg clockwise from north, the
direction of the velocity *through water*), speed through water (m/s).  Ground
velocity is ``speed * (cos h, sin h) + current``, so course differs from
heading whenever there is a current.  Integration is explicit with step
``motion.dt_s``; speed, acceleration, turn rate and vertical speed are limited
at every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shoal.errors import ConfigError
from shoal.sim.scenario import Scenario, Swarm

__all__ = ["Trajectory", "initial_layout", "neighbour_pairs", "simulate_motion", "wrap_deg"]


@dataclass(frozen=True)
class Trajectory:
    """True motion sampled every ``dt`` seconds.

    Attributes
    ----------
    times : ndarray, shape (n_steps,)
        Sample times, s.
    pos : ndarray, shape (n_steps, n_robots, 3)
        NED position, m.
    heading : ndarray, shape (n_steps, n_robots)
        Heading through water, deg clockwise from north.
    speed : ndarray, shape (n_steps, n_robots)
        Speed through water, m/s.
    """

    times: np.ndarray
    pos: np.ndarray
    heading: np.ndarray
    speed: np.ndarray

    @property
    def dt(self) -> float:
        return float(self.times[1] - self.times[0]) if len(self.times) > 1 else 1.0

    def _index(self, t):
        t = np.asarray(t, dtype=float)
        x = np.clip((t - self.times[0]) / self.dt, 0.0, len(self.times) - 1.000001)
        k = np.floor(x).astype(np.int64)
        k = np.minimum(k, len(self.times) - 2) if len(self.times) > 1 else np.zeros_like(k)
        return k, (x - k)

    def positions_at(self, t, robot_index) -> np.ndarray:
        """True NED positions (m) of robots (by index) at times ``t``, linearly interpolated.

        ``t`` and ``robot_index`` broadcast; the result has their shape plus 3.
        """
        t, robot_index = np.broadcast_arrays(np.asarray(t, float), np.asarray(robot_index))
        if len(self.times) == 1:
            return self.pos[0, robot_index]
        k, f = self._index(t)
        n = self.pos.shape[1]
        flat = self.pos.reshape(-1, 3)
        q = (k * n + robot_index).ravel()
        a = flat.take(q, axis=0)
        b = flat.take(q + n, axis=0)
        out = a + (b - a) * f.ravel()[:, None]
        return out.reshape(t.shape + (3,))

    def heading_speed_at(self, t, robot_index) -> tuple[np.ndarray, np.ndarray]:
        """Heading (deg) and speed (m/s) through water in effect at ``t``.

        The integration step from ``times[k]`` to ``times[k+1]`` moves with the
        heading and speed stored at ``k+1`` (they are updated first), so those
        are the ones returned for any ``t`` in that step.
        """
        t, robot_index = np.broadcast_arrays(np.asarray(t, float), np.asarray(robot_index))
        k, f = self._index(t)
        k = np.minimum(k + 1, len(self.times) - 1)
        return self.heading[k, robot_index], self.speed[k, robot_index]


def wrap_deg(a):
    """Wrap angles to (-180, 180] degrees."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def neighbour_pairs(p2: np.ndarray, radius: float, max_neighbours: int = 16):
    """Ordered pairs (i, j), i != j, closer than ``radius`` horizontally.

    Returns ``i, j, d, u`` with ``u`` the unit vector from i to j, shape (m, 2).
    Small swarms (<= 400) use every neighbour in the radius; larger ones, for
    speed, each robot's ``max_neighbours`` nearest within it (topological
    interaction, as observed in starling flocks).
    """
    n = len(p2)
    if n <= 400:
        diff = p2[None, :, :] - p2[:, None, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        np.fill_diagonal(dist, np.inf)
        i, j = np.nonzero(dist < radius)
        d = dist[i, j]
        u = diff[i, j] / np.maximum(d, 1e-9)[:, None]
        return i, j, d, u
    from scipy.spatial import cKDTree

    k = min(max_neighbours + 1, n)
    dist, jj = cKDTree(p2).query(p2, k=k, distance_upper_bound=radius)
    dist, jj = dist[:, 1:], jj[:, 1:]  # drop self
    ok = np.isfinite(dist)
    i = np.nonzero(ok)[0]
    j = jj[ok]
    d = dist[ok]
    u = (p2[j] - p2[i]) / np.maximum(d, 1e-9)[:, None]
    return i, j, d, u


def initial_layout(swarm: Swarm, migration_heading_deg: float, rng: np.random.Generator):
    """Starting positions (n, 3) in NED m and headings (n,) in deg.

    Raises
    ------
    ConfigError
        When ``cluster`` cannot fit the robots ``min_separation_m`` apart.
    """
    n = swarm.n_robots
    if swarm.formation == "cluster":
        pts = np.empty((0, 2))
        attempts = 0
        while len(pts) < n:
            attempts += 1
            if attempts > 200 * n + 1000:
                raise ConfigError(
                    f"swarm.cluster_radius_m = {swarm.cluster_radius_m}: cannot place {n} robots "
                    f"{swarm.min_separation_m} m apart in it; use a larger radius",
                    problems=[("swarm.cluster_radius_m", "too small for n_robots and min_separation_m")])
            k = max(1, n - len(pts))
            r = swarm.cluster_radius_m * np.sqrt(rng.uniform(size=k))
            a = rng.uniform(0, 2 * np.pi, size=k)
            cand = np.c_[r * np.cos(a), r * np.sin(a)]
            for c in cand:
                if len(pts) == 0 or np.min(np.hypot(*(pts - c).T)) >= swarm.min_separation_m:
                    pts = np.vstack([pts, c])
                    if len(pts) == n:
                        break
    elif swarm.formation == "grid":
        cols = int(np.ceil(np.sqrt(n)))
        k = np.arange(n)
        pts = np.c_[(k // cols) * swarm.spacing_m, (k % cols) * swarm.spacing_m].astype(float)
        pts -= pts.mean(axis=0)
    else:  # line
        b = np.radians(swarm.line_bearing_deg)
        s = (np.arange(n) - (n - 1) / 2) * swarm.spacing_m
        pts = np.c_[s * np.cos(b), s * np.sin(b)]
    lo = max(swarm.depth_min_m, swarm.start_depth_m - swarm.start_depth_spread_m)
    hi = min(swarm.depth_max_m, swarm.start_depth_m + swarm.start_depth_spread_m)
    depth = rng.uniform(lo, max(lo, hi), size=n)
    heading = (migration_heading_deg + swarm.heading_spread_deg * rng.standard_normal(n)) % 360.0
    return np.c_[pts, depth], heading


def _sum_by(index, vec, n):
    """Sum rows of ``vec`` (m, 2) into ``n`` bins by ``index``: shape (n, 2), float."""
    out = np.zeros((n, 2))
    if len(index):
        out[:, 0] = np.bincount(index, vec[:, 0], minlength=n)
        out[:, 1] = np.bincount(index, vec[:, 1], minlength=n)
    return out


def _ou(x, tau, sigma, dt, rng):
    """One step of an Ornstein-Uhlenbeck process with stationary std ``sigma``."""
    a = np.exp(-dt / tau)
    return a * x + sigma * np.sqrt(1 - a * a) * rng.standard_normal(x.shape)


def simulate_motion(sc: Scenario, rng: np.random.Generator) -> Trajectory:
    """Integrate the swarm's motion over ``sc.duration_s``; see the module docstring."""
    m, sw = sc.motion, sc.swarm
    n = sw.n_robots
    dt = m.dt_s
    n_steps = int(np.floor(sc.duration_s / dt)) + 2
    times = np.arange(n_steps) * dt
    ids = sc.ids
    index = {rid: k for k, rid in enumerate(ids)}

    pos0, head0 = initial_layout(sw, m.migration_heading_deg, rng)
    cruise = np.clip(m.cruise_speed_mps * (1 + m.speed_spread * rng.standard_normal(n)),
                     0.2 * m.cruise_speed_mps, m.max_speed_mps)
    if m.mode == "waypoints":
        wps = [None] * n
        for w in m.waypoints:
            wps[index[w.robot]] = np.asarray(w.points, dtype=float)
        pos0 = np.array([wp[0] for wp in wps])
        wp_next = np.minimum(1, np.array([len(wp) - 1 for wp in wps]))
        d0 = np.array([wp[k] - wp[0] for wp, k in zip(wps, wp_next)])
        head0 = np.where(np.hypot(d0[:, 0], d0[:, 1]) > 0, np.degrees(np.arctan2(d0[:, 1], d0[:, 0])) % 360, 0.0)
    slots = pos0[:, :2] - pos0[:, :2].mean(axis=0)
    swarm_radius = m.swarm_radius_m or max(float(np.hypot(slots[:, 0], slots[:, 1]).max()), 10.0)

    pos = np.empty((n_steps, n, 3))
    heading = np.empty((n_steps, n))
    speed = np.empty((n_steps, n))
    p = pos0.copy()
    h = head0.copy()
    v = cruise.copy() if m.mode != "waypoints" else cruise.copy()
    wander = np.zeros(n)
    wander_rate = np.zeros(n)
    speed_dev = np.zeros(n)
    target_depth = p[:, 2].copy()
    mig = m.migration_heading_deg
    current = np.array([m.current_north_mps, m.current_east_mps])
    centre = pos0[:, :2].mean(axis=0)

    lost_at = np.full(n, np.inf)
    for w in sc.faults.lost:
        lost_at[index[w.robot]] = min(lost_at[index[w.robot]], w.start_s)
    surf = [(index[w.robot], w.start_s, w.end_s) for w in sc.faults.surface]

    sep_min = sw.min_separation_m
    for k in range(n_steps):
        t = times[k]
        pos[k], heading[k], speed[k] = p, h, v
        if k == n_steps - 1:
            break
        mig = mig + m.migration_turn_dps * np.sqrt(dt) * rng.standard_normal()
        mig_u = np.array([np.cos(np.radians(mig)), np.sin(np.radians(mig))])
        # heading wander: a smooth random turn rate (OU, 10 s memory, std wander_dps) integrated into an
        # offset that relaxes over a minute -- robots meander, they do not jitter
        wander_rate = _ou(wander_rate, 10.0, m.wander_dps, dt, rng)
        wander = wander * (1.0 - dt / 60.0) + wander_rate * dt
        speed_dev = _ou(speed_dev, 20.0, m.speed_wander, dt, rng)
        v_target = np.clip(cruise * (1 + speed_dev), 0.0, m.max_speed_mps)
        hu = np.c_[np.cos(np.radians(h)), np.sin(np.radians(h))]

        if m.mode == "waypoints":
            tgt = np.array([wp[min(j, len(wp) - 1)] for wp, j in zip(wps, wp_next)])
            dvec = tgt[:, :2] - p[:, :2]
            dist = np.hypot(dvec[:, 0], dvec[:, 1])
            reached = dist < 2.0
            last = wp_next >= np.array([len(wp) - 1 for wp in wps])
            wp_next = np.where(reached & ~last, wp_next + 1, wp_next)
            desired = dvec / np.maximum(dist, 1e-9)[:, None]
            v_target = np.where(reached & last, 0.0, np.minimum(cruise, dist / 5.0 + 0.05))
            target_depth = np.clip(tgt[:, 2], 0, sw.depth_max_m)
            slow = np.ones(n)
        else:
            i, j, d, u = neighbour_pairs(p[:, :2], max(m.neighbour_radius_m, m.separation_m))
            sep = np.zeros((n, 2))
            close = d < m.separation_m
            if np.any(close):
                w = (m.separation_m / np.maximum(d[close], 0.1) - 1.0)
                sep = -_sum_by(i[close], u[close] * w[:, None], n)
            # slow down when a close neighbour is ahead
            slow = np.ones(n)
            ahead = close & (np.einsum("ij,ij->i", u, hu[i]) > 0.0)
            if np.any(ahead):
                f = np.clip((d[ahead] - sep_min) / max(m.separation_m - sep_min, 1e-6), 0.0, 1.0)
                order = np.lexsort((f, i[ahead]))
                ia, fa = i[ahead][order], f[order]
                first = np.r_[True, ia[1:] != ia[:-1]]
                slow[ia[first]] = fa[first]
            if m.mode == "flocking":
                # Zones (Couzin et al. 2002): repulsion below separation_m (above), orientation up to
                # alignment_radius_m, attraction up to neighbour_radius_m.
                inr = d < m.neighbour_radius_m
                cnt = np.bincount(i[inr], minlength=n).astype(float)
                ori = inr & (d >= m.separation_m) & (d < m.alignment_radius_m)
                att = inr & (d >= m.alignment_radius_m)
                io, jo = i[ori], j[ori]
                align = hu + _sum_by(io, hu[jo], n)
                align /= np.maximum(np.hypot(align[:, 0], align[:, 1]), 1e-9)[:, None]
                ia = i[att]
                coh = _sum_by(ia, u[att], n)
                coh /= np.maximum(np.hypot(coh[:, 0], coh[:, 1]), 1.0)[:, None]
                # keep the group together, as the mission controller does: a straggler with fewer
                # than two neighbours, or a robot farther than swarm_radius_m from the swarm's
                # centroid, is pulled back towards it (a split sub-flock would never rejoin)
                to_c = p[:, :2].mean(axis=0) - p[:, :2]
                dc = np.hypot(to_c[:, 0], to_c[:, 1])
                far = np.clip((dc - swarm_radius) / swarm_radius, 0.0, 2.0)
                coh = coh + 2.0 * far[:, None] * to_c / np.maximum(dc, 1e-9)[:, None]
                few = cnt < 2
                if np.any(few):
                    coh[few] = 2.0 * to_c[few] / np.maximum(dc[few], 1e-9)[:, None]
                    align[few] = hu[few]
                desired = (m.w_separation * sep + m.w_alignment * align + m.w_cohesion * coh
                           + m.w_migration * mig_u[None, :])
                # speed matching: a robot ahead of its neighbours' centroid eases off, one behind catches up
                ii, jj = i[inr], j[inr]
                rel = p[jj, :2] - p[ii, :2]
                cen = _sum_by(ii, rel, n)
                cen /= np.maximum(cnt, 1.0)[:, None]
                cen = np.where(few[:, None], to_c, cen)
                ahead_m = -np.einsum("ij,ij->i", cen, hu)
                v_target = np.clip(v_target - m.speed_matching_gain * ahead_m, 0.0, m.max_speed_mps)
            else:  # formation: keep the slot relative to a centre moving on the migration heading
                centre = centre + m.cruise_speed_mps * mig_u * dt
                err = (centre + slots) - p[:, :2]
                vel = m.cruise_speed_mps * mig_u[None, :] + m.formation_gain * err
                desired = vel + m.w_separation * sep * 0.3
                v_target = np.clip(np.hypot(vel[:, 0], vel[:, 1]), 0, m.max_speed_mps)
        desired = desired + m.w_inertia * hu  # keep going unless the rules say otherwise
        # guidance is low-pass filtered (time constant guidance_tau_s): the rules steer, they do not jerk
        a = dt / (m.guidance_tau_s + dt)
        cmd = desired if k == 0 else (1 - a) * cmd + a * desired
        desired = cmd
        dn = np.hypot(desired[:, 0], desired[:, 1])
        h_des = np.where(dn > 1e-6, np.degrees(np.arctan2(desired[:, 1], desired[:, 0])), h) + wander
        # a heading autopilot: proportional turn (time constant 1 / heading_gain), limited in rate
        dh = np.clip(m.heading_gain * wrap_deg(h_des - h) * dt, -m.max_turn_rate_dps * dt, m.max_turn_rate_dps * dt)
        h = (h + dh) % 360.0
        v_target = v_target * slow
        v = v + np.clip(v_target - v, -m.max_accel_mps2 * dt, m.max_accel_mps2 * dt)
        v = np.clip(v, 0.0, m.max_speed_mps)
        gone = t >= lost_at
        v = np.where(gone, 0.0, v)

        # vertical motion
        if m.vertical and m.mode != "waypoints":
            change = rng.uniform(size=n) < dt / m.depth_change_period_s
            if np.any(change):
                nt = p[change, 2] + rng.uniform(-m.depth_step_m, m.depth_step_m, size=int(change.sum()))
                target_depth[change] = np.clip(nt, sw.depth_min_m, sw.depth_max_m)
        td = target_depth.copy()
        vmax_z = np.full(n, m.max_vertical_speed_mps)
        for ri, t0, t1 in surf:
            if t0 <= t < t1:  # a scout surfacing ascends at 3x the normal vertical speed, aiming above 0
                td[ri] = -1.0
                vmax_z[ri] = 3.0 * max(m.max_vertical_speed_mps, 0.1)
            elif t >= t1 and target_depth[ri] < sw.depth_min_m:
                target_depth[ri] = td[ri] = sw.depth_min_m
        vz = np.clip((td - p[:, 2]) * 0.05, -vmax_z, vmax_z)
        vz = np.where(gone, 0.0, vz)

        hr = np.radians(h)
        ground = np.c_[v * np.cos(hr), v * np.sin(hr)] + current
        p = p.copy()
        p[:, :2] += ground * dt
        p[:, 2] = np.clip(p[:, 2] + vz * dt, 0.0, sw.depth_max_m)
    return Trajectory(times, pos, heading, speed)
