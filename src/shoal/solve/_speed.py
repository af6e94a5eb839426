"""Method 1 (paper section 8): known speed and heading.

At every cycle ``k`` the solver looks at a window of the last ``window``
cycles and asks: which configurations fit *both* the ranges (each at its own
measurement time) and the known displacements (speed along heading)?

1. **Constellation** (:func:`~shoal.solve._constellation.choose_constellation`): the origin plus a few
   neighbours, all pairwise ranged, chosen for good triangle geometry.
2. **Candidates** (:func:`~shoal.solve._speed_search.search_candidates`): ranges alone fix the
   constellation only up to rotation and reflection, so the window problem is
   started from the ranges-only shape (classical MDS) x {as is, mirrored} x a
   grid of rotations; every start descends in the dead-reckoned model (all
   starts at once, :mod:`shoal.solve._batch`), one start per basin is refined
   in the full window model (robust loss, outlier rejection), the converged
   solutions clustered, and each cluster accepted by a chi-square test on its
   cost.
3. **Whole swarm**: every other robot is placed against each candidate like a
   GPS receiver against satellites (multilateration,
   :func:`shoal.solve._batch.multilaterate_batch`),
   then the whole window is refined jointly and tested again.  A robot
   ranged to fewer than 3 placed robots stays ``unresolved``.
4. **Decision**: ``unique`` when exactly one candidate passes, its rotation is
   determined (standard deviation below ``max_rotation_std_deg``) and it is
   consistent with the previous cycle's candidates; afterwards the committed
   solution is tracked (warm-started each cycle) while it keeps passing.
   When the rotation is not determined -- e.g. a uniform translation, where
   all relative displacements vanish -- the status says so and never guesses.

This module is steps 3 and 4 (:class:`SpeedStepper`, :func:`solve_speed`);
the options are :mod:`shoal.solve._speed_options`, step 1
:mod:`shoal.solve._constellation` and step 2 :mod:`shoal.solve._speed_search`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from shoal.solve._batch import multilaterate_batch
from shoal.solve._constellation import _pair_ranges, choose_constellation
from shoal.solve._fit import Fit, _normal_matrix, fit_window, relative_covariance, rotation_std
from shoal.solve._result import CycleEstimate, Solution, with_move_report
from shoal.solve._speed_options import SpeedOptions
from shoal.solve._speed_search import _cluster, search_candidates
from shoal.solve._window import Window, interval_odometry_variance_m2, marginal_prior, prior_for
from shoal.solve._window import make_window as _make_window
from shoal.solve.epochs import Epochs, screen_moves
from shoal.solve.sound_speed import OnlineScale, block_scale_step, pool_online_scale, scale_window
from shoal.solve.stepper import Stepper

__all__ = ["SpeedStepper", "solve_speed"]


def _placeable(ep: Epochs, base: np.ndarray, pool: np.ndarray, k0: int, k1: int,
               recent: int | None = None) -> list[int]:
    """Order in which robots of ``pool`` can be placed: each needs ranges to >= 3 placed robots.

    Ranges count over cycles ``k0..k1``, or only the last ``recent`` of them.
    """
    _, c = _pair_ranges(ep, k0 if recent is None else max(k0, k1 - recent + 1), k1)
    linked = c > 0
    is_placed = np.zeros(len(c), bool)
    is_placed[np.asarray(base, np.int64)] = True
    left = np.zeros(len(c), bool)
    left[np.asarray(pool, np.int64)] = True
    left &= ~is_placed
    cnt = linked[:, is_placed].sum(axis=1)
    order = []
    while left.any():
        # most ranges to placed robots first, ties by the smaller index
        j = int(np.argmax(np.where(left, cnt, -1)))
        if cnt[j] < 3:
            break
        order.append(j)
        left[j] = False
        cnt += linked[:, j]
    return order


def extend_to_swarm(ep: Epochs, cwin: Window, cfit: Fit, fwin: Window) -> np.ndarray:
    """Initial node positions of ``fwin``'s robots from a constellation solution.

    Constellation robots keep their node positions; every other robot is
    placed by :func:`place_remaining`.
    """
    P = np.full((fwin.n, fwin.n_nodes, 2), np.nan)
    gl = {int(g): i for i, g in enumerate(fwin.robots)}
    for ci, g in enumerate(cwin.robots):
        P[gl[int(g)]] = cfit.P[ci]
    return place_remaining(fwin, P)


def place_remaining(fwin: Window, P: np.ndarray) -> np.ndarray:
    """Fill the NaN rows of ``P`` (n, n_nodes, 2) by multilateration against the placed robots.

    Each unplaced robot ``j`` is placed against the robots placed so far,
    like a GPS receiver against satellites: its position at the first node
    ``X_j`` is the unknown, its track ``X_j + DR_j(t) - DR_j(T_0)``, and each
    range to a placed robot ``k`` gives the anchor
    ``p_k(t_k) - (DR_j(t_j) - DR_j(T_0))``.  Robots are placed in waves: every
    robot ranged to at least 3 placed robots at once
    (:func:`~shoal.solve._batch.multilaterate_batch`), then those ranged to
    the robots just placed, and so on.  Rows that cannot be placed stay NaN.
    """
    P = np.array(P, float)
    placed = np.all(np.isfinite(P), axis=(1, 2))
    a, b = fwin.a, fwin.b
    while not placed.all():
        # ranges with one end placed, the other not: (robot to place, its side)
        sa = ~placed[a] & placed[b]
        sb = ~placed[b] & placed[a]
        j_of = np.concatenate([a[sa], b[sb]])
        other = np.concatenate([b[sa], a[sb]])
        if not j_of.size:
            break
        pairs = np.unique(np.stack([j_of, other], axis=1), axis=0)
        cnt = np.bincount(pairs[:, 0], minlength=fwin.n)
        wave = np.flatnonzero((cnt >= 3) & ~placed)
        if not wave.size:
            break
        rows_a, rows_b = np.flatnonzero(sa & np.isin(a, wave)), np.flatnonzero(sb & np.isin(b, wave))
        # anchors: the placed robot at its time, minus the robot's own dead-reckoned wiggle
        pk = np.concatenate([fwin.positions(P, b[rows_a], fwin.mb[rows_a], fwin.wb[rows_a], fwin.dlt_b[rows_a]),
                             fwin.positions(P, a[rows_b], fwin.ma[rows_b], fwin.wa[rows_b], fwin.dlt_a[rows_b])])
        jj = np.concatenate([a[rows_a], b[rows_b]])
        mj = np.concatenate([fwin.ma[rows_a], fwin.mb[rows_b]])
        wj = np.concatenate([fwin.wa[rows_a], fwin.wb[rows_b]])
        dj = np.concatenate([fwin.dlt_a[rows_a], fwin.dlt_b[rows_b]])
        own = (1 - wj)[:, None] * fwin.drn[jj, mj] + wj[:, None] * fwin.drn[jj, mj + 1] + dj - fwin.drn[jj, 0]
        anc = pk - own
        rr = np.concatenate([fwin.r[rows_a], fwin.r[rows_b]])
        dzz = np.concatenate([fwin.dz[rows_a], -fwin.dz[rows_b]])
        # pad per robot
        slot = np.searchsorted(wave, jj)
        order = np.argsort(slot, kind="stable")
        slot, anc, rr, dzz = slot[order], anc[order], rr[order], dzz[order]
        counts = np.bincount(slot, minlength=len(wave))
        pos = np.arange(len(slot)) - np.repeat(np.cumsum(counts) - counts, counts)
        m = int(counts.max())
        A = np.zeros((len(wave), m, 2))
        R_ = np.zeros((len(wave), m))
        Dz = np.zeros((len(wave), m))
        V = np.zeros((len(wave), m), bool)
        A[slot, pos], R_[slot, pos], Dz[slot, pos], V[slot, pos] = anc, rr, dzz, True
        X = multilaterate_batch(A, R_, Dz, V, sigma_m=0.1, f_scale=2.5)
        ok = np.all(np.isfinite(X), axis=1)
        if not ok.any():
            break
        for j, x in zip(wave[ok], X[ok]):
            P[j] = x + fwin.drn[j] - fwin.drn[j, 0]
        placed[wave[ok]] = True
    return P


def _trackable(ep: Epochs, robots: np.ndarray, origin: int, k0: int, k: int, recent: int = 2) -> np.ndarray:
    """Robots that can stay in (or join) a tracked solution at cycle ``k``.

    A robot must have ranges to at least 3 other such robots within the last
    ``recent`` cycles (a robot that fell silent or was lost is dropped and
    becomes ``unresolved`` instead of being dead-reckoned on); the origin always
    stays.  Robots not yet tracked may join on the same terms.
    """
    _, c = _pair_ranges(ep, max(k0, k - recent + 1), k)
    # peeling to the largest set in which every member but the origin has >= 3 ranged members:
    # that set is unique (removing a robot only lowers the others' counts), so removing every
    # robot below 3 at once gives the same set as removing them one by one
    A = np.asarray(c) > 0
    A = A & ~np.eye(len(A), dtype=bool)
    keep = np.zeros(len(A), bool)
    keep[np.asarray(robots, np.int64)] = True
    while True:
        deg = A[:, keep].sum(axis=1)
        bad = keep & (deg < 3)
        bad[origin] = False
        if not bad.any():
            break
        keep &= ~bad
    keep[origin] = False
    return np.concatenate([[origin], np.flatnonzero(keep)]).astype(np.int64)


def _transfer(cwin: Window, cbase: Fit, cf: Fit, fwin: Window, Pbase: np.ndarray) -> np.ndarray:
    """Initial whole-swarm positions for candidate ``cf`` from those built for ``cbase``.

    The two constellation candidates differ (nearly) by a rotation or a
    reflection about the origin: the map between their first-node shapes is
    applied to every other robot's first-node position, which is then
    dead-reckoned forward; constellation robots keep ``cf``'s nodes.
    """
    from shoal.geometry import rigid_align
    a = cbase.P[:, 0] - cbase.P[cwin.origin, 0]
    b = cf.P[:, 0] - cf.P[cwin.origin, 0]
    tf = rigid_align(a, b, allow_reflection=True)
    X = Pbase[:, 0] - Pbase[fwin.origin, 0]
    Y = X @ tf.rotation.T + tf.translation
    P = Y[:, None, :] + fwin.drn - fwin.drn[:, :1, :]
    gl = {int(g): i for i, g in enumerate(fwin.robots)}
    for ci, g in enumerate(cwin.robots):
        P[gl[int(g)]] = cf.P[ci]
    return P


# ---------------------------------------------------------------------------------------
# driver


@dataclass
class _Track:
    win: Window
    fit: Fit
    rejected: np.ndarray   # uids (RangeArrays.uid) of the ranges the fit rejected


def _track_of(ep: Epochs, win: Window, fit: Fit) -> _Track:
    """A fit to carry to the next cycle; ``win`` was built on ``ep``."""
    return _Track(win, fit, ep.ranges.uid[win.gid[~np.asarray(fit.keep, bool)]])


def _shift(ep: Epochs, prev: _Track, new: Window) -> np.ndarray:
    """Warm start on ``new`` from a fit on ``prev.win`` (same robots or a subset)."""
    P = np.full((new.n, new.n_nodes, 2), np.nan)
    loc = {int(g): i for i, g in enumerate(prev.win.robots)}
    pi = np.array([loc.get(int(g), -1) for g in new.robots])
    have = pi >= 0
    # node m of the new window is node k of the previous one where their times agree
    close = np.isclose(new.nodes_t[:, None], prev.win.nodes_t[None, :])
    for m in range(new.n_nodes):
        k = np.flatnonzero(close[m])
        if k.size:
            P[have, m] = prev.fit.P[pi[have], k[0]]
        elif m > 0:  # a new node: dead-reckon from the latest known one
            P[have, m] = P[have, m - 1] + new.drn[have, m] - new.drn[have, m - 1]
        else:        # (unreachable while windows slide by one cycle; as the loop it replaces did)
            P[have, m] = new.drn[have, m] - new.drn[have, -1]
    return P - P[new.origin, 0]


def _carry_keep(prev: _Track, new: Window, ep: Epochs) -> np.ndarray:
    """Start verdicts for ``new``'s ranges (built on ``ep``): those ``prev`` rejected stay out at first.

    Ranges are matched by :attr:`RangeArrays.uid`, across the tails and subsets of a log (see fit_window).
    """
    keep = np.ones(new.n_ranges, bool)
    if prev.rejected.size:
        keep[np.isin(ep.ranges.uid[new.gid], prev.rejected)] = False
    return keep


def _positions_at_end(ep: Epochs, win: Window, fit: Fit) -> np.ndarray:
    """(n_robots, 2) positions relative to the origin at the window's last node (NaN: not in win)."""
    out = np.full((ep.n_robots, 2), np.nan)
    q = fit.P[:, -1] - fit.P[win.origin, -1]
    out[win.robots] = q
    return out


class SpeedStepper(Stepper):
    """Method 1 resumable cycle by cycle: each :meth:`step` solves the next cycle of ``ep``.

    It holds what Method 1 carries from one cycle to the next (the committed
    track, a provisional lone candidate, the previous cycle's candidates), so
    a caller can advance it one cycle at a time, as an on-board solver would,
    instead of solving the whole log at once; :func:`solve_speed` is this
    stepper run to the end (same estimates, ``tests/test_solve_speed.py``).

    Cycle ``k`` reads the ranges of its window (cycles ``k - window + 1 .. k``)
    and the heartbeats up to the first one after the cycle's end (speed,
    heading and depth are interpolated to the node times), nothing later:
    truncating the log after cycle ``k`` leaves cycle ``k``'s estimate unchanged
    (``tests/test_solve_speed.py``) -- except through two whole-log facts read
    once here: which robots ever report speed and heading, and the last
    heartbeat time (a trailing partial cycle is not solved).

    Parameters
    ----------
    ep : Epochs
    origin : int
        The origin robot's *index*.
    opts : SpeedOptions
    """

    method = "speed"

    def __init__(self, ep: Epochs, origin: int, opts: SpeedOptions = SpeedOptions(), *,
                 keep_history: bool = True):
        super().__init__(self._screen(ep, opts), origin, opts, keep_history=keep_history)
        self._track: _Track | None = None
        self._prov: _Track | None = None   # a lone candidate followed, not committed, while its rotation is uncertain
        self._prev_cands: list | None = None   # previous cycle's candidates at its end node (rel)
        self._prev_free = True                 # previous cycle had a free rotation / nothing
        self._has_motion = ep.has_speed()
        self.scale = OnlineScale()             # the on-board range scale (opts.online_scale)
        self._applied_prev = 1.0

    @staticmethod
    def _screen(ep: Epochs, opts: SpeedOptions) -> Epochs:
        return screen_moves(ep, opts.noise)   # each movement vector checked against the robot's own samples

    def _view(self, ep: Epochs) -> Epochs:
        return self._screen(ep, self.opts)

    def _solve(self, k: int) -> CycleEstimate:
        origin, opts = self.origin, self.opts
        ep = self.ep.until(self.ep.boundaries[k + 1]) if opts.causal else self.ep
        n = ep.n_robots
        applied = self.scale.applied if opts.online_scale else 1.0

        ratio = applied / self._applied_prev   # the track (prior, warm start) is at the previous cycle's scale
        self._applied_prev = applied

        def make_window(*a, **kw):   # every window of this cycle: ranges at the running scale
            return scale_window(_make_window(*a, **kw), applied)

        def carried(tr):             # the track's fixed-lag prior, rescaled to this cycle's scale
            rb, lam, mu = marginal_prior(tr.win, tr.fit.x, tr.fit.keep)
            return rb, lam / ratio ** 2, mu * ratio

        has_motion = ep.has_speed() if opts.causal else self._has_motion
        track, prov, prev_cands, prev_free = self._track, self._prov, self._prev_cands, self._prev_free

        t_start = time.perf_counter()
        k0 = max(0, k - opts.window + 1)
        t_end = ep.boundaries[k + 1]
        depth = ep.depth(np.arange(n), np.full(n, t_end))
        nfev = 0
        msg_lost = ""
        status, msg = "unresolved", ""
        best_fit, best_win, cands = None, None, []
        rot_std = float("inf")
        best_H = None   # normal matrix of best_fit on best_win (shared by rotation std and covariance)
        n_cand = 0

        # 1. tracking a committed solution
        if track is not None:
            stay = _trackable(ep, track.win.robots, origin, k0, k)
            join = [int(j) for j in _placeable(ep, stay, np.flatnonzero(has_motion), k0, k, recent=2)]
            robots = np.concatenate([stay, np.array(join, np.int64)])
            fwin = make_window(ep, robots, origin, k0, k, noise=opts.noise)
            prior = carried(track) if opts.carry_prior and k0 == track.win.cycles[0] + 1 else None
            prior = self._with_carried(ep, prior, join, float(fwin.nodes_t[0]))
            if prior is not None:
                fwin = prior_for(fwin, *prior)
            P0 = _shift(ep, track, fwin)
            if ratio != 1.0:
                P0 = P0[fwin.origin, 0] + (P0 - P0[fwin.origin, 0]) * ratio
            if join:   # a robot placed before rejoins where its track has carried it, else by multilateration
                P0 = place_remaining(fwin, self._carried_rows(ep, fwin, P0))
                if not np.all(np.isfinite(P0)):   # a joining robot could not be placed: leave it out
                    ok = np.all(np.isfinite(P0), axis=(1, 2))
                    fwin = make_window(ep, robots[ok], origin, k0, k, noise=opts.noise)
                    if prior is not None:
                        fwin = prior_for(fwin, *prior)
                    P0 = P0[ok]
            f = fit_window(fwin, fwin.pack(P0), opts.fit, keep=_carry_keep(track, fwin, ep))
            nfev += f.nfev
            if f.passed:
                H = _normal_matrix(fwin, f)
                rs = rotation_std(fwin, f, H)
                best_H = H
                track = _track_of(ep, fwin, f)
                best_fit, best_win, cands, rot_std, n_cand = f, fwin, [f], rs, 1
                status = "unique"
                msg = f"tracking the committed candidate (chi-square {f.chi2:.1f}, dof {f.dof}, " \
                      f"{f.n_rejected} ranges rejected)"
            else:
                track = None
                msg_lost = f"committed candidate no longer fits ({f.message}); searching again"

        # 2. search
        if best_fit is None:
            const = choose_constellation(ep, origin, k0, k, opts.constellation_size, allowed=has_motion)
            if len(const) < 3:
                msg = f"constellation incomplete: origin has full ranges to only {len(const) - 1} robot(s)"
            else:
                cwin = make_window(ep, const, origin, k0, k, noise=opts.noise)
                c_passed, c_all, nf = search_candidates(ep, cwin, opts)
                nfev += nf
                order = _placeable(ep, const, np.flatnonzero(has_motion), k0, k)
                robots = np.concatenate([const, np.array(order, np.int64)])
                fwin = make_window(ep, robots, origin, k0, k, noise=opts.noise) if order else cwin
                starts = []
                base = None
                for cf in c_passed[:opts.max_extend]:
                    if not order:
                        P0 = cf.P
                    elif base is None:  # multilaterate the rest against the best candidate ...
                        base = (cf, extend_to_swarm(ep, cwin, cf, fwin))
                        P0 = base[1]
                    else:               # ... and carry them to the others by the rigid map between them
                        P0 = _transfer(cwin, base[0], cf, fwin, base[1])
                    if np.all(np.isfinite(P0)):
                        starts.append(fwin.pack(P0))
                # the whole-swarm problem is large enough for fit_window's compiled kernel to beat
                # the batched fit (benchmarks/bench_solve.py); the constellation's is not
                full = [fit_window(fwin, x0, opts.fit) for x0 in starts]
                nfev += sum(f.nfev for f in full)
                distinct = _cluster(fwin, full, opts.cluster_tol_m)
                passed = [f for f in distinct if f.passed]
                n_cand = len(passed) + max(0, len(c_passed) - opts.max_extend)
                if passed:
                    best_fit, best_win = passed[0], fwin
                    cands = passed
                    best_H = _normal_matrix(fwin, best_fit)
                    rot_std = rotation_std(fwin, best_fit, best_H)
                elif c_all:
                    msg = f"no candidate passes the chi-square test (best: {(distinct or c_all)[0].message})"
                if msg_lost:
                    msg = msg_lost + ("; " + msg if msg else "")

        # 2b. a lone candidate found again: follow it with the information of the cycles before
        #     (fixed-lag, as when tracking), so its rotation can become known; it is committed
        #     below only if that followed fit agrees with the fresh search's one candidate.
        if status != "unique" and best_fit is not None and n_cand == 1 and opts.carry_prior:
            pf = None
            if prov is not None:
                stay = _trackable(ep, prov.win.robots, origin, k0, k)
                if len(stay) >= 3 and np.all(np.isin(stay, best_win.robots)):
                    pwin = make_window(ep, stay, origin, k0, k, noise=opts.noise)
                    if k0 == prov.win.cycles[0] + 1:
                        pwin = prior_for(pwin, *marginal_prior(prov.win, prov.fit.x, prov.fit.keep))
                    g = fit_window(pwin, pwin.pack(_shift(ep, prov, pwin)), opts.fit,
                                   keep=_carry_keep(prov, pwin, ep))
                    nfev += g.nfev
                    if g.passed and _agree(ep, pwin, g, best_win, best_fit, opts.consistency_tol_m):
                        pf = (pwin, g)
            if pf is not None:
                prov = _track_of(ep, *pf)
                rs = rotation_std(pf[0], pf[1], _normal_matrix(pf[0], pf[1]))
                if rs < rot_std:  # the accumulated information decides; the fit stays the search's
                    rot_std = rs
            else:
                prov = _track_of(ep, best_win, best_fit)
        elif status != "unique":
            prov = None
        else:
            prov = None

        # 3. decide
        positions = np.full((n, 2), np.nan)
        sigma = np.full((n, 2), np.nan)
        cov = np.full((n, 2, 2), np.nan)
        robot_status = np.full(n, "unresolved", dtype=object)
        cand_confs: tuple[np.ndarray, ...] = ()
        this_free = True
        if best_fit is not None:
            cand_confs = tuple(_positions_at_end(ep, best_win, f) for f in cands)
            rot_ok = rot_std <= np.deg2rad(opts.max_rotation_std_deg)
            motion = float(np.max(np.linalg.norm(best_win.drn[:, -1] - best_win.drn[:, 0], axis=1)))
            rel_disp = best_win.drn[:, -1] - best_win.drn[:, 0]
            rel_disp = rel_disp - rel_disp.mean(axis=0)
            spread = float(np.sqrt(np.mean(np.sum(rel_disp ** 2, axis=1))))
            this_free = not rot_ok
            if status == "unique":
                pass
            elif not rot_ok:
                noise_m = float(np.sqrt(np.sum(best_win.sig_odo ** 2, axis=1)).mean())
                if motion < opts.min_motion_m:
                    status = "unresolved"
                    msg = (f"no motion yet (largest displacement {motion:.2f} m): ranges fix the shape only "
                           f"up to rotation and reflection")
                elif spread < 2.0 * noise_m:
                    status = "ambiguous"
                    msg = (f"the motion carries no rotation information: relative displacements spread "
                           f"{spread:.2f} m over the window, below the odometry noise {noise_m:.2f} m "
                           f"(a uniform translation); rotation std {np.rad2deg(rot_std):.1f} deg, "
                           f"{n_cand} candidate(s) found, rotation and reflection free")
                else:
                    status = "ambiguous"
                    msg = (f"rotation not yet determined: std {np.rad2deg(rot_std):.1f} deg > "
                           f"{opts.max_rotation_std_deg} deg with {n_cand} candidate(s); waiting for more motion")
            elif n_cand > 1:
                status = "ambiguous"
                msg = f"{n_cand} candidates fit the data"
            else:
                consistent = prev_free or prev_cands is None or any(
                    _consistent(ep, best_win, best_fit, pc, opts.consistency_tol_m) for pc in prev_cands)
                if consistent:
                    status = "unique"
                    msg = (f"one candidate fits (chi-square {best_fit.chi2:.1f}, dof {best_fit.dof}, "
                           f"{best_fit.n_rejected} ranges rejected, rotation std "
                           f"{np.rad2deg(rot_std):.2f} deg)")
                    track = _track_of(ep, best_win, best_fit)
                else:
                    status = "ambiguous"
                    msg = "one candidate fits but it matches none of the previous cycle's candidates"
            if status != "unresolved":
                positions = cand_confs[0].copy()
                cv = relative_covariance(best_win, best_fit, best_H)   # live: inflated in Stepper.step
                cov[best_win.robots] = cv
                sigma[best_win.robots] = np.sqrt(np.stack([cv[:, 0, 0], cv[:, 1, 1]], axis=1))
                robot_status[best_win.robots] = status
            prev_cands = [(best_win.robots, f.P[:, -1] - f.P[best_win.origin, -1]) for f in cands]
        else:
            prev_cands = None
        prev_free = this_free
        reason = self._dead_reckon_unplaced(ep, t_end, positions, robot_status, sigma, cov, has_motion,
                                            place=status == "unique")
        msg += self._dead_reckoned_note(reason)
        est = CycleEstimate(
            cycle=k, t=float(t_end), status=status, message=msg, positions=positions,
            robot_status=robot_status, depth=depth, sigma=sigma, covariance=cov, candidates=cand_confs,
            n_candidates=int(n_cand), cost=float(best_fit.chi2) if best_fit else float("nan"),
            dof=int(best_fit.dof) if best_fit else 0, nfev=int(nfev),
            n_rejected=int(best_fit.n_rejected) if best_fit else 0,
            rotation_std_deg=float(np.rad2deg(rot_std)), solve_time_s=time.perf_counter() - t_start,
            robot_reason=reason)
        est = with_move_report(est, ep)
        if opts.online_scale:
            if status == "unique":
                self.scale = online_scale_update(ep, origin, best_win, best_fit, self.scale, opts)
            est = replace(est, range_scale=self.scale.report(applied))
        self._track, self._prov, self._prev_cands, self._prev_free = track, prov, prev_cands, prev_free
        return est

    def _carry_start(self, i: int) -> float:
        """Nothing carried yet: the odometry variance added up so far (m^2, both axes together)."""
        return 0.0

    def _carry_motion(self, ep: Epochs, i: int, t_from: float, t_to: float, p_from: np.ndarray,
                      state: float) -> tuple[np.ndarray, float]:
        """Robot ``i`` carried from ``p_from`` at ``t_from`` to ``t_to`` along its own and the origin's dead reckoning.

        (:meth:`~shoal.solve.epochs.Epochs.dead_reckon`: speed along heading.)
        ``state`` adds up the odometry variance of both displacements, as the
        window weighs one interval's
        (:func:`~shoal.solve._window.interval_odometry_variance_m2`),
        independent from step to step: the covariance a carried robot gains
        (:meth:`_carry_covariance`).
        """
        o = self.origin
        d = ep.dead_reckon(np.array([i, i, o, o]), np.array([t_from, t_to, t_from, t_to]))
        step = np.array([[np.linalg.norm(d[1] - d[0])], [np.linalg.norm(d[3] - d[2])]])
        nodes = np.sort([t_from, t_to])
        var = interval_odometry_variance_m2(ep, self.opts.noise, np.array([i, o]), nodes, step)
        ok = np.isfinite(var)
        return p_from + (d[1] - d[0]) - (d[3] - d[2]), state + float(np.sum(var[ok]))

    def _carry_covariance(self, state: float) -> np.ndarray:
        """The odometry variance added up (``state``), half per axis (m^2)."""
        return 0.5 * float(state) * np.eye(2)

    def _with_carried(self, ep: Epochs, prior, join, t0: float):
        """The window prior ``prior`` (``(robots, Lambda, mu)`` or None) with the joiners' carried positions added.

        A joining robot placed before has a Gaussian estimate of its position
        relative to the origin at the window's first node ``t0`` (s) from its
        last placement and its track (:meth:`_carried`): its information
        ``J = C^-1`` enters the prior on ``p_j - p_origin``, so that a robot
        ranged again by only a few neighbours stays in its own basin instead of
        sliding to the mirror image those ranges allow.
        """
        add = [int(g) for g in join if int(g) in self._placed_at]
        if prior is not None:
            add = [g for g in add if g not in set(map(int, prior[0]))]
        if not add:
            return prior
        o = self.origin
        if prior is None:
            rb, lam, mu = np.array([o], np.int64), np.zeros((2, 2)), np.zeros((1, 2))
        else:
            rb, lam, mu = prior
        io = int(np.flatnonzero(np.asarray(rb) == o)[0]) if o in set(map(int, rb)) else None
        if io is None:
            return prior
        n0, n1 = len(rb), len(rb) + len(add)
        L = np.zeros((2 * n1, 2 * n1))
        L[:2 * n0, :2 * n0] = lam
        mu2 = np.zeros((n1, 2))
        mu2[:n0] = mu
        so = slice(2 * io, 2 * io + 2)
        for j, g in enumerate(add):
            rel, C = self._carried(ep, g, t0)
            if not np.all(np.isfinite(rel)):
                continue
            J = np.linalg.inv(C + 1e-9 * np.eye(2))
            sa = slice(2 * (n0 + j), 2 * (n0 + j) + 2)
            L[sa, sa] += J
            L[so, so] += J
            L[sa, so] -= J
            L[so, sa] -= J
            mu2[n0 + j] = mu2[io] + rel
        return np.concatenate([np.asarray(rb, np.int64), np.array(add, np.int64)]), L, mu2

    def _carried_rows(self, ep: Epochs, win: Window, P: np.ndarray) -> np.ndarray:
        """``P`` (n, n_nodes, 2) with the NaN rows of robots placed before filled from their last placement.

        At each node the robot is where its dead reckoning since its last
        placement puts it relative to the origin's node (as
        :meth:`~shoal.solve.stepper.Stepper._dead_reckon_unplaced` places it), so a robot that was not
        ranged for a while rejoins the fit in its own basin, not in the mirror
        image a few fresh ranges could multilaterate it into.
        """
        P = np.array(P, float)
        for li, g in enumerate(win.robots):
            if np.all(np.isfinite(P[li])) or int(g) not in self._placed_at:
                continue
            rel = np.array([self._carried(ep, int(g), float(t))[0] for t in win.nodes_t])
            if np.all(np.isfinite(rel)):
                P[li] = P[win.origin] + rel
        return P

    def reindex(self, index: np.ndarray) -> None:
        """Renumber the robots the carried state refers to: old index ``i`` becomes ``index[i]``.

        For a roster that grows (a robot heard for the first time whose id
        sorts before others'); :attr:`ep` must then be replaced on the next :meth:`step`.
        """
        index = np.asarray(index, np.int64)
        self.origin = int(index[self.origin])
        for name in ("_track", "_prov"):
            tr = getattr(self, name)
            if tr is not None:
                setattr(self, name, _Track(replace(tr.win, robots=index[tr.win.robots]), tr.fit, tr.rejected))
        if self._prev_cands is not None:
            self._prev_cands = [(index[rb], rel) for rb, rel in self._prev_cands]
        self._reindex_placed(index)


def online_scale_update(ep: Epochs, origin: int, win: Window, fit: Fit, state: OnlineScale,
                        opts: SpeedOptions) -> OnlineScale:
    """``state`` after the committed fit ``fit`` of ``win`` (cycles ``k0..k``, ranges at ``state.applied``).

    When the last ``opts.online_scale_block`` cycles are all after ``state.last_cycle``
    (and inside ``win``), their ranges between ``win``'s robots (those the fit
    rejected left out) form a block window, linearised at the fit's node
    positions and heading offsets, whose Gauss-Newton scale step
    (:func:`~shoal.solve.sound_speed.block_scale_step`) is pooled into ``state``.
    Otherwise ``state`` is returned unchanged.  ``origin``: the global index of ``win``'s origin.
    """
    k0, k = win.cycles
    j0 = k - opts.online_scale_block + 1
    if j0 <= state.last_cycle or j0 < k0:
        return state
    excl = np.zeros(len(ep.ranges), bool)
    excl[win.gid[~fit.keep]] = True
    noise = replace(opts.noise, range_scale_frac=0.0)   # the scale term is what is estimated here
    sub = scale_window(_make_window(ep, win.robots, origin, j0, k, noise=noise, exclude=excl), state.applied)
    if sub.n_ranges == 0:
        return state
    P = fit.P[:, j0 - k0:]
    delta = fit.delta[j0 - k0:] if len(fit.delta) else None
    s, info = block_scale_step(sub, sub.pack(P, delta), np.ones(sub.n_ranges, bool), opts.fit.huber_k)
    a = state.applied
    return pool_online_scale(state, a * (1.0 + s), info / a ** 2, k, max_std=opts.online_scale_max_std,
                             min_blocks=opts.online_scale_min_blocks)


def solve_speed(ep: Epochs, origin: int, opts: SpeedOptions = SpeedOptions()) -> Solution:
    """Run Method 1 over every cycle of ``ep`` with ``origin`` (a robot *index*); see :class:`SpeedStepper`."""
    st = SpeedStepper(ep, origin, opts)
    while st.step() is not None:
        pass
    return st.solution()


def _agree(ep: Epochs, wa: Window, fa: Fit, wb: Window, fb: Fit, tol: float) -> bool:
    """Whether two fits give the same configuration (shared robots, last node, RMS within ``tol`` m)."""
    ia = {int(g): i for i, g in enumerate(wa.robots)}
    ib = {int(g): i for i, g in enumerate(wb.robots)}
    common = [g for g in ia if g in ib]
    if len(common) < 3:
        return False
    qa = np.array([fa.P[ia[g], -1] - fa.P[wa.origin, -1] for g in common])
    qb = np.array([fb.P[ib[g], -1] - fb.P[wb.origin, -1] for g in common])
    return float(np.sqrt(np.mean(np.sum((qa - qb) ** 2, axis=1)))) <= tol


def _consistent(ep: Epochs, win: Window, fit: Fit, prev, tol: float) -> bool:
    """Does ``fit`` match a previous candidate (given at the previous window's end node)?"""
    robots, rel = prev
    # the previous end node is this window's second-to-last node
    if win.n_nodes < 2:
        return True
    q = fit.P[:, -2] - fit.P[win.origin, -2]
    gl = {int(g): i for i, g in enumerate(robots)}
    common = [(i, gl[int(g)]) for i, g in enumerate(win.robots) if int(g) in gl]
    if len(common) < 2:
        return True
    a = np.array([q[i] for i, _ in common])
    b = np.array([rel[j] for _, j in common])
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1)))) < tol
