"""Method 2 (paper section 9): compass heading and depth, no speed.

The robots report heading and depth but not speed, so every displacement has
a known direction and an unknown length.  At every cycle ``k`` the solver
takes a window of the last ``window`` cycles and finds *every* configuration
of a constellation (origin + a few well-spread neighbours) compatible with the
ranges and the motion constraints, then keeps only those compatible with the
preceding cycle's candidates, and commits (``unique``) when one remains.

Unknowns (:class:`~shoal.solve._heading_window.HeadingWindow`), per window: each robot's horizontal
position at the first node ``X_i`` (the origin's is fixed at 0; depths are
measured), and per robot and interval two motion unknowns ``U[i, m]``:

* ``model="along"`` (default, the stronger model): ``U = (s, e)``, the speed
  through water along the compass heading and a small cross-track speed
  ``e`` with a Gaussian prior, correlated over one robot's intervals as
  the compass noise and bias make it (:func:`~shoal.solve._heading_build.cross_track_covariance`).
  The position at time ``t`` in interval ``m`` is
  ``X_i + sum_{m'<m} (s D + e D_perp) + s G(t) + e G_perp(t)`` with
  ``D``, ``G`` the integrals of the unit heading vector ``(cos psi, sin psi)``
  over the interval / from its start to ``t`` (heading interpolated on the
  circle).  Constraint: ``0 <= s <= v_max`` (a tolerant hinge penalty); an
  optional prior on the speed change between intervals.
* ``model="sign"`` (the paper's constraints): ``U = (v_north, v_east)``, free
  velocity components with the paper's three kinds of constraint as tolerant
  hinges: heading sign (``cos psi > 0`` -> north grows; skipped where the sign
  is within compass noise of zero), maximum speed per axis.

Range bounds (the paper's second kind) are the range residuals themselves
plus the global search's per-range pruning (:mod:`shoal.solve.global_search`).
Both models constrain the *through-water* displacement: a uniform current
adds the same ground displacement to every robot, which cancels in every
range, so course != heading costs nothing (``docs/method2.md``).

Candidates: multi-start local optimisation (reflection x rotation grid of the
ranges-only shape x speed guesses) with the shared Levenberg-Marquardt / Huber
/ outlier / chi-square machinery (:func:`shoal.solve._fit.fit_window`),
converged solutions clustered by their last-node configuration (single
linkage), compatible-with-previous pruning, commit when one compact
candidate with a determined rotation remains.  Then the whole swarm is
placed against the committed constellation and tracked; each robot's speed
through water is recovered (:attr:`~shoal.solve._heading_options.HeadingCycleEstimate.speed_mps`).

This module is the cycle loop (:class:`HeadingStepper`, :func:`solve_heading`)
and the tracking of a committed or lone candidate.  Its parts: the options
(:mod:`shoal.solve._heading_options`), the window problem and its priors
(:mod:`shoal.solve._heading_window`), the window built from the log
(:mod:`shoal.solve._heading_build`), one fit and its judgement
(:mod:`shoal.solve._heading_fit`), the starts and the candidate search
(:mod:`shoal.solve._heading_search`).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from shoal.solve._fit import Fit, fit_window
from shoal.solve._heading_build import _bases, heading_series, make_heading_window
from shoal.solve._heading_fit import (Candidate, _radius, _rms, last_motion, last_node_config,
                                      relative_covariance, rotation_std)
from shoal.solve._heading_options import HeadingCycleEstimate, HeadingOptions
from shoal.solve._heading_search import _search, _ties
from shoal.solve._heading_window import HeadingWindow, carry
from shoal.solve._result import Solution, with_move_report
from shoal.solve.epochs import Epochs
from shoal.solve.stepper import Stepper

__all__ = ["solve_heading"]


def _shift_track(ep, win: HeadingWindow, fit: Fit, new: HeadingWindow):
    """Warm start on ``new`` (same robots, window moved on) from ``fit`` on ``win``."""
    P, U = win.unpack(fit.x)
    X = np.zeros((new.n, 2))
    Un = np.zeros((new.n, new.M, 2))
    gl = {int(g): i for i, g in enumerate(win.robots)}
    k0 = int(np.argmin(np.abs(win.nodes_t - new.nodes_t[0])))
    for i, g in enumerate(new.robots):
        j = gl[int(g)]
        X[i] = P[j, k0]
        for m in range(new.M):
            mm = k0 + m
            Un[i, m] = U[j, min(mm, win.M - 1)]
    return new.pack(X, Un)


def _agree(wa: HeadingWindow, fa: Fit, wb: HeadingWindow, fb: Fit, tol: float) -> bool:
    """Whether two fits give the same last-node configuration (common robots, RMS within ``tol`` m)."""
    ia = {int(g): i for i, g in enumerate(wa.robots)}
    common = [(ia[int(g)], j) for j, g in enumerate(wb.robots) if int(g) in ia]
    if len(common) < 3:
        return False
    qa, qb = last_node_config(wa, fa), last_node_config(wb, fb)
    return _rms(np.array([qa[i] for i, _ in common]), np.array([qb[j] for _, j in common])) <= tol


def _follow(ep: Epochs, origin: int, k: int, prov, win: HeadingWindow, fit: Fit, rot: float,
            opts: HeadingOptions):
    """Provisional tracking: the lone candidate of earlier cycles refitted at cycle ``k`` with its prior.

    ``prov`` is the followed ``(win, fit)`` of cycle ``k - 1``.  The refit
    covers the cycles of this cycle's search window ``win``, plus, when that
    window has moved on by one cycle, the information of the cycle that left
    it (its prior, :func:`~shoal.solve._heading_window.carry`).  Returns ``((win, fit), nfev)`` when the
    refit passes and agrees with this cycle's search candidate ``fit`` (same
    robots), else ``(None, nfev)``.
    """
    if prov is None:
        return None, 0
    pwin0, pfit0 = prov
    if set(pwin0.robots.tolist()) != set(win.robots.tolist()) or pwin0.cycles[1] != k - 1:
        return None, 0
    if win.cycles[0] not in (pwin0.cycles[0], pwin0.cycles[0] + 1):
        return None, 0
    pwin = carry(pwin0, pfit0, make_heading_window(ep, pwin0.robots, origin, win.cycles[0], k, opts))
    if pwin.n_pr == 0:
        return None, 0       # nothing beyond the search's own information
    g = fit_window(pwin, _shift_track(ep, pwin0, pfit0, pwin), opts.fit)
    q = last_node_config(win, fit)
    radius = float(np.sqrt(np.mean(np.sum(q * q, axis=1))))
    tol = max(opts.consistency_tol_m, 3.0 * rot * radius) if np.isfinite(rot) else opts.consistency_tol_m
    if g.passed and _agree(pwin, g, win, fit, tol):
        return (pwin, g), g.nfev
    return None, g.nfev


class HeadingStepper(Stepper):
    """Method 2 resumable cycle by cycle: each :meth:`step` solves the next cycle of ``ep``.

    It holds what Method 2 carries from one cycle to the next (the committed
    track, a provisional lone candidate, the previous cycle's candidates);
    :func:`solve_heading` is this stepper run to the end, and
    :class:`~shoal.solve.tracker.Tracker` steps it as heartbeats arrive.
    Cycle ``k`` reads the ranges of its window and the heartbeats up to the
    first one after its end; with ``opts.causal`` only the heartbeats emitted
    before its end (``ep.until(ep.boundaries[k + 1])``), so that its estimate
    equals the last cycle's of the log cut there (``tests/test_causal.py``).

    A robot not ranged lately (ranged to fewer than 3 others in the cycle, or
    left out of the window) is still placed in a committed cycle, as Method 1
    places it (:meth:`~shoal.solve.stepper.Stepper._dead_reckon_unplaced`):
    from its last placement, carried along its compass headings since at the
    motion the fit estimated for it then (:func:`~shoal.solve._heading_fit.last_motion`: its speed along
    the heading and cross-track over the last interval), the origin along its
    own at its latest estimate.  Its covariance is the last placement's, plus
    the error of those speeds times the heading integrals since (each robot's
    speed error taken as constant over the gap; the speed's variance is the
    fit's plus ``carry_speed_sigma_mps ** 2``): on the intermittent preset
    the carried robots' errors grow as that constant speed error does, about
    linearly with the gap, not as the extrapolation model's power law
    (``python benchmarks/carried_calibration.py``); its reason says
    ``dead-reckoned since t=...``.

    Parameters
    ----------
    ep : Epochs
    origin : int
        The origin robot's *index*.
    opts : HeadingOptions
    keep_history : bool
        Keep every cycle's estimate (:meth:`solution`); False keeps the last only.
    """

    method = "heading"

    def __init__(self, ep: Epochs, origin: int, opts: HeadingOptions = HeadingOptions(), *,
                 keep_history: bool = True):
        super().__init__(ep, origin, opts, keep_history=keep_history)
        self._track = None            # (win, fit) of the committed whole swarm
        self._prev = None             # previous cycle's candidates: list of (robots, rel at end, t_end, tol)
        self._prov = None             # (win, fit) of a lone candidate followed, not committed
        self._has_heading = _heard(ep)
        # robot index -> its last-interval motion unknowns and their covariance at its last placement
        self._motion: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def reindex(self, index: np.ndarray) -> None:
        """Renumber the robots the carried state refers to: old index ``i`` becomes ``index[i]``."""
        index = np.asarray(index, np.int64)
        self.origin = int(index[self.origin])
        for name in ("_track", "_prov"):
            tr = getattr(self, name)
            if tr is not None:
                setattr(self, name, (replace(tr[0], robots=index[tr[0].robots]), tr[1]))
        if self._prev is not None:
            self._prev = [(index[rb], q, t, tol) for rb, q, t, tol in self._prev]
        self._motion = {int(index[i]): v for i, v in self._motion.items()}
        self._reindex_placed(index)

    def _carry_start(self, i: int):
        """Nothing carried yet: the square roots of the motion's covariance integrated so far (robot, origin)."""
        return np.zeros((2, 2)), np.zeros((2, 2))

    def _carry_motion(self, ep: Epochs, i: int, t_from: float, t_to: float, p_from: np.ndarray, state):
        """Robot ``i`` carried from ``p_from`` at ``t_from`` to ``t_to``: each end along its heading at its motion.

        Robot ``i`` moves at the motion of its last placement, the origin at
        its latest (:attr:`_motion`), along the basis the window uses
        (:func:`~shoal.solve._heading_build._bases`: the integrals of the interpolated heading);
        ``state`` accumulates each end's ``B^T C^{1/2}`` (``C`` the motion's
        covariance), so that :meth:`_carry_covariance` is the error of a
        constant motion over the whole gap.
        """
        o = self.origin
        pos = p_from.copy()
        roots = []
        for j, sign, acc in ((i, 1.0, state[0]), (o, -1.0, state[1])):
            U, C = self._motion[j]
            ts, h = heading_series(ep, j)
            B = _bases(self.opts.model, lambda _, t: np.interp(t, ts, h), np.zeros(1, np.int64),
                       np.array([t_from]), np.array([t_to]))[0]          # (2 unknowns, 2 axes)
            pos = pos + sign * (U @ B)
            w, V = np.linalg.eigh(np.nan_to_num(C))
            roots.append(acc + B.T @ (V * np.sqrt(np.clip(w, 0.0, None))))
        return pos, tuple(roots)

    def _carry_covariance(self, state) -> np.ndarray:
        return state[0] @ state[0].T + state[1] @ state[1].T

    def _solve(self, k: int):
        log, opts, origin = self.ep, self.opts, self.origin
        n = log.n_robots
        track, prev, prov = self._track, self._prev, self._prov
        ep, has_heading = log, (_heard(log) if self._given else self._has_heading)
        if opts.causal:               # every read of this cycle from its causal view
            ep = log.until(log.boundaries[k + 1])
            has_heading = _heard(ep)
        t0 = time.perf_counter()
        t_end = float(ep.boundaries[k + 1])
        depth = ep.depth(np.arange(n), np.full(n, t_end))
        k0 = max(0, k - opts.window + 1)
        status, msg, nfev = "unresolved", "", 0
        best_win, best_fit, cands, n_cand, rot = None, None, [], 0, float("inf")
        lost = ""
        if track is not None:
            twin, tfit = track
            fwin = make_heading_window(ep, twin.robots, origin, max(k0, k - opts.swarm_window + 1), k, opts)
            if opts.carry_prior:
                fwin = carry(twin, tfit, fwin)
            f = fit_window(fwin, _shift_track(ep, twin, tfit, fwin), opts.fit)
            nfev += f.nfev
            if f.passed:
                track = (fwin, f)
                best_win, best_fit = fwin, f
                cands = [Candidate(f, [f], 0.0, win=fwin)]
                n_cand, rot = 1, rotation_std(fwin, f)
                status = "unique"
                msg = (f"tracking the committed candidate (chi-square {f.chi2:.1f}, dof {f.dof}, "
                       f"{f.n_rejected} ranges rejected)")
            else:
                track = None
                lost = f"committed candidate no longer fits ({f.message}); searching again"
        if best_fit is None:
            cands, n_found, msg, nf, dropped = _search(ep, origin, k0, k, opts, prev, has_heading)
            nfev += nf
            n_cand = len(cands)
            if not cands:
                prov = None
            if cands:
                best = cands[0]
                best_win, best_fit, rot = best.win, best.fit, best.rotation_std
                _, U = best_win.split(best_win.theta(best_fit.x))
                motion = float(np.max((best_win.speeds(U) * np.diff(best_win.nodes_t)[None, :]).sum(axis=1)))
                compact = best.extent_m <= opts.commit_extent_m
                followed = ""
                if opts.carry_prior and n_cand == 1 and compact:
                    pf, nf = _follow(ep, origin, k, prov, best_win, best_fit, rot, opts)
                    nfev += nf
                    if pf is not None:
                        prov = pf
                        rs = rotation_std(*pf)
                        if rs < rot:       # the followed fit holds the earlier cycles' information too
                            best_win, best_fit, rot = pf[0], pf[1], rs
                            cands = [Candidate(pf[1], [pf[1]], best.extent_m, rs, win=pf[0])]
                            followed = " (followed since an earlier cycle with the fixed-lag prior)"
                    else:
                        prov = (best_win, best_fit)
                else:
                    prov = None
                shift = rot * _radius(last_node_config(best_win, best_fit))
                rot_ok = rot <= np.deg2rad(opts.max_rotation_std_deg) or shift <= opts.max_rotation_shift_m
                alone = n_found == 1 or not opts.commit_requires_unpruned
                dof_ok = best_fit.dof >= opts.min_commit_dof
                if n_cand == 1 and compact and rot_ok and alone and dof_ok and not dropped:
                    status = "unique"
                    msg = (f"one candidate fits (chi-square {best_fit.chi2:.1f}, dof {best_fit.dof}, "
                           f"{best_fit.n_rejected} ranges rejected, rotation std {np.rad2deg(rot):.2f} deg)"
                           + followed)
                    track = (best_win, best_fit)
                    prov = None
                elif motion < opts.min_motion_m and n_cand == 1:
                    status = "unresolved"
                    msg = (f"no motion yet (largest displacement {motion:.2f} m): ranges fix the shape "
                           "only up to rotation and reflection")
                else:
                    status = "ambiguous"
                    why = [] if n_cand == 1 else [f"{n_cand} candidates fit the data"]
                    if dropped:
                        why.append(msg)
                    if not compact:
                        why.append(f"the solutions span {best.extent_m:.1f} m (a continuum)")
                    if n_cand == 1 and not dof_ok:
                        why.append(f"dof {best_fit.dof} < {opts.min_commit_dof}")
                    if n_cand == 1 and not alone:
                        why.append(f"{n_found} candidates fit before the pruning by the preceding cycles")
                    if not rot_ok:
                        why.append(f"rotation std {np.rad2deg(rot):.1f} deg > {opts.max_rotation_std_deg} deg"
                                   + (f" and x radius {shift:.2f} m > {opts.max_rotation_shift_m} m"
                                      if opts.max_rotation_shift_m > 0 else ""))
                    msg = "; ".join(why) + "; waiting for more motion"
            if lost:
                msg = lost + "; " + msg
        # outputs
        positions = np.full((n, 2), np.nan)
        sigma = np.full((n, 2), np.nan)
        cov = np.full((n, 2, 2), np.nan)
        speed = np.full(n, np.nan)
        robot_status = np.full(n, "unresolved", dtype=object)
        confs = []
        if best_fit is not None:
            for c in cands:
                q = np.full((n, 2), np.nan)
                q[c.win.robots] = last_node_config(c.win, c.fit)
                confs.append(q)
            if status != "unresolved":
                positions = confs[0].copy()
                # a robot ranged to fewer than 3 others in this cycle is not placed (its last
                # interval is then only bounded by the speed constraints)
                sel = best_win.rcycle == k
                partners = [set() for _ in range(best_win.n)]
                for a_, b_ in zip(best_win.a[sel][best_fit.keep[sel]], best_win.b[sel][best_fit.keep[sel]]):
                    partners[a_].add(int(b_))
                    partners[b_].add(int(a_))
                # (3 robots: 2 partners, all there are, is enough -- the fit places them jointly; with
                # "< 3" a committed 3-robot swarm reported no robot at all)
                need = min(3, best_win.n - 1)
                weak = np.array([len(p) < need for p in partners]) & (np.arange(best_win.n) != best_win.origin)
                positions[best_win.robots[weak]] = np.nan
                cv = relative_covariance(best_win, best_fit)
                cov[best_win.robots] = cv
                sigma[best_win.robots] = np.sqrt(np.stack([cv[:, 0, 0], cv[:, 1, 1]], axis=1))
                robot_status[best_win.robots] = status
                robot_status[best_win.robots[weak]] = "unresolved"
                if status == "unique":
                    _, U = best_win.split(best_win.theta(best_fit.x))
                    speed[best_win.robots] = best_win.speeds(U).mean(axis=1)
                tied = {}
                if opts.close_robots_m > 0:
                    out_w = np.setdiff1d(np.flatnonzero(has_heading), best_win.robots)
                    placed_w = best_win.robots[~weak]
                    tied = _ties(ep, k, placed_w, out_w, opts.close_robots_m)
                    for j, (i, d) in tied.items():
                        positions[j] = positions[i]
                        cov[j] = cov[i] + np.eye(2) * d * d / 2.0
                        sigma[j] = np.sqrt(np.diag(cov[j]))
                        robot_status[j] = robot_status[i]
                        speed[j] = speed[i]
                if status == "unique":   # the motion each robot placed now is carried on with once unranged
                    U_last, C_last = last_motion(best_win, best_fit)
                    if opts.model == "along":   # the speed over the gap: the last interval's and how far it strays
                        C_last[:, 0, 0] += opts.carry_speed_sigma_mps ** 2
                    for li in np.flatnonzero(~weak):
                        self._motion[int(best_win.robots[li])] = (U_last[li], C_last[li])
                    for j, (i, _) in tied.items():
                        self._motion[int(j)] = self._motion[int(i)]
            discrete = all(c.extent_m <= 2 * opts.consistency_tol_m and c.rotation_std <= np.deg2rad(30.0)
                           for c in cands)
            prev = None
            if cands and discrete:
                prev = []
                for c in cands:
                    q = last_node_config(c.win, c.fit)
                    radius = float(np.sqrt(np.mean(np.sum(q * q, axis=1))))
                    tol = max(opts.consistency_tol_m, 3.0 * c.rotation_std * radius)
                    prev.append((c.win.robots, q, t_end, tol))
        else:
            prev = None
        tracked = has_heading & np.isin(np.arange(n), list(self._motion))
        reason = self._dead_reckon_unplaced(ep, t_end, positions, robot_status, sigma, cov, tracked,
                                            place=status == "unique", max_sigma_m=opts.carry_max_sigma_m)
        est = HeadingCycleEstimate(
            cycle=k, t=t_end, status=status, message=(msg or "no candidate yet") + self._dead_reckoned_note(reason),
            positions=positions, robot_status=robot_status, depth=depth, sigma=sigma, covariance=cov,
            candidates=tuple(confs), n_candidates=int(n_cand), cost=float(best_fit.chi2) if best_fit else float("nan"),
            dof=int(best_fit.dof) if best_fit else 0, nfev=int(nfev),
            n_rejected=int(best_fit.n_rejected) if best_fit else 0, rotation_std_deg=float(np.rad2deg(rot)),
            solve_time_s=time.perf_counter() - t0, speed_mps=speed, robot_reason=reason)
        est = with_move_report(est, ep)
        self._track, self._prev, self._prov = track, prev, prov
        return est


def _heard(ep: Epochs) -> np.ndarray:
    """Per robot: whether it has a heading sample in ``ep``."""
    return np.array([heading_series(ep, i)[0].size > 0 for i in range(ep.n_robots)])


def solve_heading(ep: Epochs, origin: int, opts: HeadingOptions = HeadingOptions()) -> Solution:
    """Run Method 2 over every cycle of ``ep`` with ``origin`` (a robot *index*); see :class:`HeadingStepper`."""
    st = HeadingStepper(ep, origin, opts)
    while st.step() is not None:
        pass
    return st.solution()
