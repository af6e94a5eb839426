"""Whole swarm (paper sections 8 and 10): several constellations, merged into one.

When the swarm is wider than the acoustic range, no single origin hears
everyone.  Then, like GPS receivers that see different satellites, the swarm
is solved in pieces:

1. **Clusters** (:func:`cluster_range_graph`): constellations with different
   origins, each the origin's range-graph neighbourhood, chosen greedily so
   that every robot is in one and neighbouring clusters share robots.
2. **Per cluster**: Method 1 (:func:`shoal.solve._speed.solve_speed`) runs
   on the cluster's robots only (:func:`restrict_epochs`); a committed
   cluster solution is already in the compass (north) frame.
3. **Merge** (:func:`merge_clusters`, :func:`check_merge`): each committed
   cluster is mapped onto the configuration built so far by a rigid
   alignment on the shared robots.  Handedness-safe: the best proper fit is
   compared explicitly with the best mirror-image fit, and a merge is
   refused when the mirror fits better, when it needs more than a small
   rotation (both pieces are north-referenced, so a large rotation is a red
   flag), when the shared robots are too few or too collinear to tell a
   mirror from a rotation, or when they do not agree (RMS / largest residual).
4. **Joint refinement**: one window fit of the whole merged swarm (all ranges
   between every pair, odometry, the fixed-lag prior while tracking), tested
   by chi-square like any candidate, with its own common-heading prior
   (``SwarmOptions.joint_common_heading_deg``) so that the whole swarm, not
   the origin's cluster, fixes the rotation; once committed it is tracked, warm
   started, cycle by cycle, and the clusters only serve to bring in robots
   not yet placed or to start again when the track is lost.
5. **Uniqueness per robot** (:func:`shoal.geometry.rigidity.flip_risk`): a
   robot not braced by a robust quadrilateral of ranges is not ``unique``
   (``ambiguous``, with the reason in the cycle message and in
   ``CycleEstimate.robot_reason``).

Positions are relative to the chosen origin robot, as everywhere in shoal.
"""

from __future__ import annotations

import time
from dataclasses import asdict, replace

import numpy as np

from shoal.geometry import rigid_align
from shoal.geometry.rigidity import flip_risk
from shoal.solve._fit import fit_window, relative_covariance, rotation_std, _normal_matrix
from shoal.solve._result import CycleEstimate, Solution, with_move_report
from shoal.solve._speed import (SpeedStepper, _placeable, _shift, _Track, _track_of, _trackable,
                                online_scale_update, place_remaining)
from shoal.solve._speed_options import SpeedOptions
from shoal.solve.sound_speed import OnlineScale, scale_window
from shoal.solve._window import make_window, marginal_prior, prior_for
from shoal.solve.constellations import (Cluster, SwarmOptions, _window_epochs, check_merge, cluster_range_graph,
                                        merge_clusters, pair_counts, restrict_epochs)
from shoal.solve.epochs import Epochs
from shoal.solve.stepper import Stepper

__all__ = ["SwarmStepper", "solve_swarm"]


# ---------------------------------------------------------------------------------------
# driver


def _cluster_log(ep: Epochs, cl: Cluster, k0: int) -> Epochs:
    """The log of a cluster's Method 1 run started at cycle ``k0``: its robots, cycles ``k0`` on."""
    return restrict_epochs(_window_epochs(ep, k0, ep.n_cycles - 1) if k0 > 0 else ep, cl.robots)


class _LiveClusterStepper(SpeedStepper):
    """A cluster's causal Method 1 run (``opts.causal``): it solves every cycle it is asked for.

    Its log holds the cluster's heartbeats only, the last of which may come
    early in the swarm log's last cycle; which cycles there are is the
    swarm's decision (its own end-of-log rule), not the cluster's, or a
    cluster whose robots emit early in the cycle would drop the last cycle of
    a log cut there and not of the whole log.
    """

    @property
    def done(self) -> bool:
        return self.next_cycle >= self.ep.n_cycles


def _clusters(ep: Epochs, origin: int, swarm: "SwarmOptions", allowed: np.ndarray,
              counts: np.ndarray | None = None) -> list[Cluster]:
    """The constellations of ``ep``: its range graph over its first ``graph_cycles`` cycles (or ``counts``)."""
    ncyc = min(ep.n_cycles, swarm.graph_cycles)
    if counts is None:
        counts = pair_counts(ep, 0, ncyc - 1)
    return cluster_range_graph(counts, origin, min_count=max(1, int(np.ceil(swarm.min_pair_frac * ncyc))),
                               max_cluster=swarm.max_cluster, min_overlap=swarm.min_overlap, allowed=allowed)


class SwarmStepper(Stepper):
    """Method 1 over the whole swarm by merged constellations, resumable cycle by cycle.

    Each :meth:`step` solves the next cycle of ``ep`` (see the module
    docstring): it holds what the merged swarm carries from one cycle to the
    next (the constellations, each constellation's Method 1 run, the joint
    track, the last covariance, the running range scale).  :func:`solve_swarm`
    is this stepper run to the end; :class:`~shoal.solve.tracker.Tracker`
    steps it as heartbeats arrive (``method="swarm"``), giving each step the
    log as known then.

    Parameters
    ----------
    ep : Epochs
    origin : int
        Index of the swarm's origin robot (positions are relative to it).
    opts : SpeedOptions
        Method 1's options, for each cluster and the joint refinement.
    swarm : SwarmOptions
    keep_history : bool
        Keep every cycle's estimate (:meth:`solution`); False keeps the last only.
    cluster_hook : callable, optional
        ``hook(cluster_index, cycle, positions) -> positions``: a test seam to
        tamper with a cluster's committed solution before it is merged.

    Notes
    -----
    With ``opts.causal`` every cycle ``k`` reads only ``ep.until(ep.boundaries[k + 1])``,
    so that its estimate equals the last cycle's of the log cut there
    (``tests/test_causal.py``): the clusters come from the range graph of the
    cycles up to ``k`` (the first ``graph_cycles`` of them, read until cycle
    ``graph_cycles + 1`` and then kept; re-clustered when it or who moves
    changes, a changed cluster starting a run of its own), each cluster's
    Method 1 run is causal too, and so is the joint window.  Otherwise the
    clusters come from the whole log's first ``graph_cycles`` cycles and every
    cycle reads the heartbeats up to the first one after its end.
    """

    method = "speed"

    def __init__(self, ep: Epochs, origin: int, opts: SpeedOptions = SpeedOptions(),
                 swarm: SwarmOptions = SwarmOptions(), *, keep_history: bool = True, cluster_hook=None):
        super().__init__(ep, origin, opts, keep_history=keep_history)
        self.swarm = swarm
        self._hook = cluster_hook
        self._jnoise = opts.noise if swarm.joint_common_heading_deg is None else \
            replace(opts.noise, sigma_common_heading_deg=float(swarm.joint_common_heading_deg))
        self._has_motion = ep.has_speed()
        self._clusters: list[Cluster] = [] if opts.causal else _clusters(ep, self.origin, swarm, self._has_motion)
        self._graph_key = None       # with opts.causal: what the clusters were last made from
        self._graph = None           # with opts.causal: (ids, pair counts, ranges, cycles) once the graph is read
        self._batch: dict[int, int] = {}   # cycle -> start cycle of the clusters' Method 1 run that serves it
        self._runs: dict = {}        # (cluster origin id, robot ids) -> {start cycle: (stepper, {cycle: positions})}
        self._track: _Track | None = None
        n = ep.n_robots
        self._cov_last = np.full((n, 2, 2), np.nan)   # the last per-robot covariance computed, and its cycle
        self._cov_cycle = -10 ** 9
        self._scale = OnlineScale()   # the joint window's range scale (opts.online_scale); clusters keep their own
        self._applied_prev = 1.0

    def reads_from(self, k: int) -> int:
        """The earliest cycle whose heartbeats cycle ``k`` and later still read (a tracker keeps them)."""
        first = max(0, k - self.opts.window + 1)
        if self.opts.causal and self._graph is None:
            return 0                  # the range graph is read from the first cycles
        starts = [k0 for runs in self._runs.values() for k0 in runs] + list(self._batch.values())
        return max(0, min([first] + [k0 - 1 for k0 in starts]))   # a run's log: one period before its start

    def reindex(self, index: np.ndarray) -> None:
        """Renumber the robots the carried state refers to: old index ``i`` becomes ``index[i]``."""
        index = np.asarray(index, np.int64)
        self.origin = int(index[self.origin])
        self._clusters = [Cluster(int(index[c.origin]), index[c.robots]) for c in self._clusters]
        if self._track is not None:
            tr = self._track
            self._track = _Track(replace(tr.win, robots=index[tr.win.robots]), tr.fit, tr.rejected)
        cov = np.full((int(index.max()) + 1, 2, 2), np.nan)
        cov[index] = self._cov_last
        self._cov_last = cov

    def _solution_options(self) -> dict:
        return {**asdict(self.opts), "swarm": asdict(self.swarm),
                "clusters": [int(self.ep.ids[c.origin]) for c in self._clusters]}

    # ------------------------------------------------------------------ the constellations
    def _cluster_solution(self, cl: Cluster, k0: int, k1: int) -> dict[int, np.ndarray]:
        """Method 1 on one cluster from cycle k0 to k1: {cycle: positions (n, 2)} of its committed cycles.

        Resumable: the cluster's :class:`~shoal.solve._speed.SpeedStepper`
        (kept per cluster and start cycle) is advanced from the cycle it
        stopped at to ``k1`` only, so asking for ``k1 + 1`` next costs one
        cycle of Method 1, as an on-board solver would spend it, instead of a
        batch of cycles solved ahead of the data.  Cycle ``c`` of the run reads
        the ranges of its window and the heartbeats up to each robot's next one
        after the cycle (the dead reckoning interpolates towards it), nothing
        later (``tests/test_swarm.py`` cuts the log after cycle ``c + 1``: same
        estimate).  A cluster's runs from earlier start cycles are dropped
        when a later one starts.
        """
        log, opts = self.ep, self.opts
        key = (int(log.ids[cl.origin]), log.ids[cl.robots].tobytes())
        runs = self._runs.setdefault(key, {})
        if k0 not in runs:
            for old in [q for q in runs if q < k0]:
                del runs[old]
            sub = _cluster_log(log, cl, k0)
            stepper = _LiveClusterStepper if opts.causal else SpeedStepper
            runs[k0] = (stepper(sub, int(np.searchsorted(sub.ids, log.ids[cl.origin])), opts), {})
        st, per = runs[k0]
        while k0 + st.next_cycle <= k1:
            c = k0 + st.next_cycle
            est = st.step(_cluster_log(log, cl, k0) if self._given else None)
            if est is None:
                break
            if est.status == "unique":
                ok = est.robot_status == "unique"
                per[c] = (st.ep.ids[ok], est.positions[ok])
        out = {}
        for c, (ids, X) in per.items():
            if c <= k1:
                Y = np.full((log.n_robots, 2), np.nan)
                Y[np.searchsorted(log.ids, ids)] = X
                out[c] = Y
        return out

    def _pieces(self, k: int, which) -> list[np.ndarray]:
        """Committed cluster configurations at cycle k (all-NaN where not committed or not asked for)."""
        swarm, n = self.swarm, self.ep.n_robots
        if k not in self._batch:
            k0 = max(0, k - self.opts.window + 1) if k >= swarm.init_cycles else 0
            for kk in range(k, max(k, k0 + swarm.init_cycles - 1) + 1):
                self._batch.setdefault(kk, k0)
        k0 = self._batch[k]
        out = []
        for ci, cl in enumerate(self._clusters):
            X = None
            if ci in which:   # advanced to cycle k on the data up to cycle k (one cycle if asked for at k - 1)
                X = self._cluster_solution(cl, k0, k).get(k)
            if X is None:
                X = np.full((n, 2), np.nan)
            elif self._hook is not None:
                X = np.asarray(self._hook(ci, k, X.copy()), float)
            out.append(X)
        return out

    def _merge_all(self, ep: Epochs, k: int, notes: list[str]):
        clusters, origin = self._clusters, self.origin
        pcs = self._pieces(k, range(len(clusters)))
        n_comm = sum(bool(np.any(np.isfinite(p))) for p in pcs)
        if not np.any(np.isfinite(pcs[0])):     # the origin's cluster comes first
            notes.append(f"{len(clusters)} constellations, {n_comm} committed; the origin's is not yet")
            return None
        merged, _, checks = merge_clusters(pcs, 0, self.swarm)
        n_ok = 1 + sum(1 for ch in checks if ch is not None and ch.accepted)
        notes.append(f"{len(clusters)} constellations, {n_comm} committed, {n_ok} merged")
        for ci, ch in enumerate(checks):
            if ch is not None and not ch.accepted and np.any(np.isfinite(pcs[ci])):
                notes.append(f"constellation of robot {int(ep.ids[clusters[ci].origin])} not merged: {ch.reason}")
        return merged - merged[origin]

    def _regraph(self, ep: Epochs, k: int, has_motion: np.ndarray) -> None:
        """With ``opts.causal``: the clusters of the range graph known at cycle ``k`` (made again if it changed)."""
        swarm = self.swarm
        ncyc = min(ep.n_cycles, swarm.graph_cycles)
        if self._graph is None:
            counts, n_r = pair_counts(ep, 0, ncyc - 1), int(np.count_nonzero(ep.ranges.cycle < ncyc))
            if k >= swarm.graph_cycles + 1:   # every heartbeat carrying a range of the graph's cycles is in
                self._graph = (ep.ids.copy(), counts, n_r, ncyc)
        else:
            gids, C, n_r, ncyc = self._graph
            loc = np.searchsorted(ep.ids, gids)
            counts = np.zeros((ep.n_robots, ep.n_robots), np.int64)
            counts[np.ix_(loc, loc)] = C
        # the graph's cycles, its ranges (a prefix of the log's: their number says which) and who moves
        key = (ncyc, n_r, ep.ids.tobytes(), has_motion.tobytes())
        if key != self._graph_key:
            self._clusters, self._graph_key = _clusters(ep, self.origin, swarm, has_motion, counts), key

    # ------------------------------------------------------------------ one cycle
    def _solve(self, k: int) -> CycleEstimate:
        log, opts, swarm, origin = self.ep, self.opts, self.swarm, self.origin
        n = log.n_robots
        ep, has_motion = log, self._has_motion
        if opts.causal:      # every read of this cycle from its causal view
            ep = log.until(log.boundaries[k + 1])
            has_motion = ep.has_speed()
            self._regraph(ep, k, has_motion)
        clusters, track = self._clusters, self._track
        if self._cov_last.shape[0] < n:   # the roster grew
            cov = np.full((n, 2, 2), np.nan)
            cov[:self._cov_last.shape[0]] = self._cov_last
            self._cov_last = cov
        applied = self._scale.applied if opts.online_scale else 1.0
        ratio = applied / self._applied_prev   # the track (prior, warm start) is at the previous cycle's scale
        self._applied_prev = applied
        jnoise = self._jnoise

        def mkwin(robots, k0, k):        # the joint window: ranges at the running scale
            return scale_window(make_window(ep, robots, origin, k0, k, noise=jnoise), applied)
        t_start = time.perf_counter()
        k0 = max(0, k - opts.window + 1)
        t_end = ep.boundaries[k + 1]
        depth = ep.depth(np.arange(n), np.full(n, t_end))
        notes: list[str] = []
        nfev = 0
        fit = fwin = None
        merged = None
        status = "unresolved"
        rot_std = float("inf")
        # 1. tracking the merged swarm: warm start; robots not in it join from their clusters
        if track is not None:
            stay = _trackable(ep, track.win.robots, origin, k0, k)
            P_old = _shift(ep, track, mkwin(stay, k0, k))
            oi_s = int(np.flatnonzero(stay == origin)[0])
            if ratio != 1.0:
                P_old = P_old[oi_s, 0] + (P_old - P_old[oi_s, 0]) * ratio
            end = np.full((n, 2), np.nan)
            end[stay] = P_old[:, -1] - P_old[oi_s, -1]
            wanted = has_motion & ~np.isin(np.arange(n), stay) & _recently_ranged(ep, k)
            join: dict[int, np.ndarray] = {}
            if wanted.any():
                which = [ci for ci, cl in enumerate(clusters) if wanted[cl.robots].any()]
                for ci, Y in zip(range(len(clusters)), self._pieces(k, which)):
                    if ci not in which or not np.any(np.isfinite(Y)):
                        continue
                    chk = check_merge(Y, end, swarm)
                    if not chk.accepted:
                        notes.append(f"constellation of robot {int(ep.ids[clusters[ci].origin])} not merged "
                                     f"into the track: {chk.reason}")
                        continue
                    Z = chk.apply(Y)
                    for j in np.flatnonzero(wanted & np.all(np.isfinite(Z), axis=1)):
                        join.setdefault(int(j), Z[j])
            base = np.concatenate([stay, np.array(sorted(join), np.int64)])
            # the rest that can be: multilaterated against the track like GPS receivers (>= 3 ranges)
            gps = _placeable(ep, base, np.flatnonzero(wanted & ~np.isin(np.arange(n), base)), k0, k, recent=2)
            robots = np.concatenate([base, np.array(gps, np.int64)])

            carried: list = []   # the track's marginal prior, computed once per cycle

            def start(robots):
                fw = mkwin(robots, k0, k)
                if opts.carry_prior and k0 == track.win.cycles[0] + 1:
                    if not carried:
                        rb, lam, mu = marginal_prior(track.win, track.fit.x, track.fit.keep)
                        carried.append((rb, lam / ratio ** 2, mu * ratio))
                    fw = prior_for(fw, *carried[0])
                P = np.full((fw.n, fw.n_nodes, 2), np.nan)
                P[:len(stay)] = P_old
                for q, j in enumerate(sorted(join)):
                    li = len(stay) + q
                    P[li] = join[j] + P_old[oi_s, -1] + fw.drn[li] - fw.drn[li, -1]
                return fw, P

            fwin, P0 = start(robots)
            if gps:
                P0 = place_remaining(fwin, P0)
                ok = np.all(np.isfinite(P0), axis=(1, 2))
                if not ok.all():
                    fwin, P0 = start(robots[ok])
                    P0 = place_remaining(fwin, P0)
                gps = [int(g) for g in fwin.robots[len(base):]]
            join.update({g: None for g in gps})
            P0 = P0 - P0[fwin.origin, 0]
            f = fit_window(fwin, fwin.pack(P0), opts.fit)
            nfev += f.nfev
            if f.passed:
                fit = f
                notes.append(f"tracking the merged swarm ({fwin.n} robots, chi-square {f.chi2:.1f}, dof {f.dof}, "
                             f"{f.n_rejected} ranges rejected" + (f", {len(join)} joined" if join else "") + ")")
            else:
                notes.append(f"merged swarm no longer fits ({f.message}); merging again")
                track = None
        # 2. merge the committed constellations and refine the whole swarm jointly
        if fit is None:
            merged = self._merge_all(ep, k, notes)
        if fit is None and merged is not None:
            placed = np.flatnonzero(np.all(np.isfinite(merged), axis=1))
            robots = np.array([origin] + [int(j) for j in placed if j != origin], np.int64)
            if len(robots) >= 3:
                fwin = mkwin(robots, k0, k)
                X = merged[robots]
                P0 = X[:, None, :] + fwin.drn - fwin.drn[:, -1:, :]
                P0 = P0 - P0[0, 0]
                f = fit_window(fwin, fwin.pack(P0), opts.fit)
                nfev += f.nfev
                status = "ambiguous"
                if f.passed:
                    rs = rotation_std(fwin, f, _normal_matrix(fwin, f))
                    end = f.P[:, -1] - f.P[fwin.origin, -1]
                    # how far the refinement moved the merged configuration: its shape (after the best
                    # rotation and translation) and, apart, its rotation.  The merge keeps the origin's
                    # cluster's rotation, which the whole swarm's ranges and dead reckoning correct: over
                    # 250 m, 1 deg is 2 m RMS, a better estimate of the same configuration, not another one.
                    mv = rigid_align(X, end, allow_reflection=False)
                    moved, turned = mv.rms_m, float(np.rad2deg(mv.angle))
                    if rs > np.deg2rad(opts.max_rotation_std_deg):
                        notes.append(f"joint refinement: rotation std {np.rad2deg(rs):.1f} deg > "
                                     f"{opts.max_rotation_std_deg} deg; waiting")
                    elif moved > 2 * opts.consistency_tol_m:
                        notes.append(f"joint refinement moved the merged configuration's shape by {moved:.2f} m "
                                     "RMS; not committed")
                    elif abs(turned) > swarm.max_merge_rotation_deg:
                        notes.append(f"joint refinement turned the merged configuration by {turned:.1f} deg "
                                     f"(> {swarm.max_merge_rotation_deg:g} deg); not committed")
                    else:
                        fit = f
                        rot_std = rs
                        notes.append(f"joint refinement of {fwin.n} robots fits (chi-square {f.chi2:.1f}, "
                                     f"dof {f.dof}, {f.n_rejected} ranges rejected, rotation std "
                                     f"{np.rad2deg(rs):.2f} deg, turned the merge by {turned:+.2f} deg)")
                else:
                    notes.append(f"joint refinement does not fit ({f.message})")
        positions = np.full((n, 2), np.nan)
        sigma = np.full((n, 2), np.nan)
        cov = np.full((n, 2, 2), np.nan)
        robot_status = np.full(n, "unresolved", dtype=object)
        reason = [""] * n
        risk = np.zeros(n, bool)
        cands: tuple[np.ndarray, ...] = ()
        if fit is not None:
            status = "unique"
            track = _track_of(ep, fwin, fit)
            if opts.online_scale:
                self._scale = online_scale_update(ep, origin, fwin, fit, self._scale, replace(opts, noise=jnoise))
            H = _normal_matrix(fwin, fit)
            if not np.isfinite(rot_std):
                rot_std = rotation_std(fwin, fit, H)
            q = fit.P[:, -1] - fit.P[fwin.origin, -1]
            positions[fwin.robots] = q
            every = swarm.covariance_every or (1 if fwin.n_x < swarm.covariance_full_unknowns else 5)
            have = np.all(np.isfinite(self._cov_last[fwin.robots].reshape(fwin.n, 4)), axis=1)
            have[fwin.origin] = True
            if k - self._cov_cycle < every and have.all():
                cv = self._cov_last[fwin.robots]
                cv[fwin.origin] = 0.0
                notes.append(f"covariance from cycle {self._cov_cycle}")
            else:
                cv = relative_covariance(fwin, fit, H)
                self._cov_last[:] = np.nan
                self._cov_last[fwin.robots] = cv
                self._cov_cycle = k
            cov[fwin.robots] = cv
            sigma[fwin.robots] = np.sqrt(np.stack([cv[:, 0, 0], cv[:, 1, 1]], axis=1))
            fr = flip_risk(q, np.stack([fwin.a[fit.keep], fwin.b[fit.keep]], axis=1), d_min_m=swarm.flip_d_min_m)
            robot_status[fwin.robots] = np.where(fr.at_risk, "ambiguous", "unique")
            for li, g in enumerate(fwin.robots):
                reason[g] = fr.reason[li]
                risk[g] = fr.at_risk[li]
            risk[origin] = False
            robot_status[origin] = "unique"
            reason[origin] = ""
            if risk.any():
                ids_r = [int(ep.ids[g]) for g in np.flatnonzero(risk)]
                notes.append(f"{len(ids_r)} robot(s) not placed uniquely (flip risk): "
                             + ", ".join(f"{i}: {reason[g]}" for i, g in zip(ids_r[:5], np.flatnonzero(risk)[:5]))
                             + (" ..." if len(ids_r) > 5 else ""))
            cands = (positions.copy(),)
        elif merged is not None and status == "ambiguous":
            positions = merged.copy()
            robot_status[np.all(np.isfinite(positions), axis=1)] = "ambiguous"
            cands = (positions.copy(),)
        for g in np.flatnonzero(robot_status == "unresolved"):
            if not reason[g]:
                reason[g] = "not placed: no committed constellation places it" if has_motion[g] else \
                    "no speed log"
        est = CycleEstimate(
            cycle=k, t=float(t_end), status=status, message="; ".join(notes), positions=positions,
            robot_status=robot_status, depth=depth, sigma=sigma, covariance=cov, candidates=cands,
            n_candidates=len(cands), cost=float(fit.chi2) if fit is not None else float("nan"),
            dof=int(fit.dof) if fit is not None else 0, nfev=int(nfev),
            n_rejected=int(fit.n_rejected) if fit is not None else 0,
            rotation_std_deg=float(np.rad2deg(rot_std)), solve_time_s=time.perf_counter() - t_start,
            robot_flip_risk=risk, robot_reason=tuple(reason),
            range_scale=self._scale.report(applied) if opts.online_scale else ())
        est = with_move_report(est, ep)
        self._track = track
        for c in [c for c in self._batch if c <= k]:
            del self._batch[c]
        serving = set(self._batch.values())   # the runs no later cycle is served by are dropped
        for key in list(self._runs):
            runs = self._runs[key]
            for k0 in [q for q in runs if q not in serving]:
                del runs[k0]
            if not runs:
                del self._runs[key]
        return est


def solve_swarm(ep: Epochs, origin: int, opts: SpeedOptions = SpeedOptions(),
                swarm: SwarmOptions = SwarmOptions(), *, cluster_hook=None) -> Solution:
    """Method 1 over the whole swarm by merged constellations (see the module docstring and :class:`SwarmStepper`).

    Parameters
    ----------
    ep : Epochs
    origin : int
        Index of the swarm's origin robot (positions are relative to it).
    opts : SpeedOptions
        Method 1's options, for each cluster and the joint refinement.
    swarm : SwarmOptions
    cluster_hook : callable, optional
        ``hook(cluster_index, cycle, positions) -> positions``: a test seam to
        tamper with a cluster's committed solution before it is merged.

    Returns
    -------
    Solution
        ``method`` ``"speed"``, ``options["clusters"]`` the clusters' origin ids
        (with ``opts.causal``, those of the last cycle).
        Per cycle, ``robot_flip_risk`` and ``robot_reason`` say which robots
        are not placed uniquely and why.
    """
    st = SwarmStepper(ep, origin, opts, swarm, cluster_hook=cluster_hook)
    while st.step() is not None:
        pass
    return st.solution()


def _recently_ranged(ep: Epochs, k: int) -> np.ndarray:
    R = ep.ranges
    sel = (R.cycle >= max(0, k - 1)) & (R.cycle <= k)
    out = np.zeros(ep.n_robots, bool)
    out[R.rx[sel]] = True
    out[R.tx[sel]] = True
    return out
