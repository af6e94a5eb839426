"""A method resumable cycle by cycle: what the tracker drives, whatever the method.

Every method (Method 1, Method 2, the merged swarm) is a :class:`Stepper`:
it holds what the method carries from one cycle to the next and solves the
next cycle from the log it is given.  :func:`shoal.solve` runs a stepper to
the end of a finished log; :class:`~shoal.solve.tracker.Tracker` steps it as
heartbeats arrive, giving each step the log as known then.  The bookkeeping
they share (which cycle is next, when the log is done, the estimates kept,
the :class:`~shoal.solve._result.Solution`, the live estimate's uncertainty
for the motion since each robot's last heartbeat, and the robots not ranged
lately, carried along their tracks from their last placement) lives here
once; a method supplies :meth:`Stepper._solve` (one cycle),
:meth:`Stepper.reindex` and, to carry robots, :meth:`Stepper._carry_motion`.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

import numpy as np

from shoal.solve._result import CycleEstimate, Solution
from shoal.solve.epochs import Epochs
from shoal.solve.extrapolation import extrapolation_inflation

__all__ = ["Stepper"]


class Stepper:
    """A method resumable cycle by cycle: each :meth:`step` solves the next cycle of :attr:`ep`.

    Parameters
    ----------
    ep : Epochs
        The log (a finished one, or a tracker's tail of it).
    origin : int
        The origin robot's *index* in ``ep``.
    opts : options dataclass
        The method's options; ``opts.window`` cycles of ranges per estimate.
    keep_history : bool
        Keep every cycle's estimate (:meth:`solution`); False keeps the last
        only (a tracker's bounded memory).
    """

    #: the :attr:`Solution.method` of the estimates
    method = ""

    def __init__(self, ep: Epochs, origin: int, opts: Any, *, keep_history: bool = True):
        self.ep, self.origin, self.opts = ep, int(origin), opts
        self.cycles: list[CycleEstimate] = []
        self._keep_history = keep_history
        self._next = 0
        self._given = False                     # step() is given the log as known now (a tracker)
        self._t_last = float(ep.hb_t.max())     # the log's end: a trailing partial cycle is not solved
        # robot index -> (t placed, its covariance, t carried to, position rel. origin there,
        # the method's motion state there: see _carry_motion)
        self._placed_at: dict[int, tuple] = {}

    @property
    def next_cycle(self) -> int:
        """The cycle the next :meth:`step` solves."""
        return self._next

    @property
    def done(self) -> bool:
        """Whether every complete cycle of the log is solved (a trailing partial one is not)."""
        k, ep = self._next, self.ep
        return k >= ep.n_cycles or (k > 0 and ep.boundaries[k + 1] > self._t_last + 0.5 * ep.period_s)

    def reads_from(self, k: int) -> int:
        """The earliest cycle whose heartbeats cycle ``k`` and later still read (a tracker keeps them)."""
        return max(0, k - self.opts.window + 1)

    def step(self, ep: Epochs | None = None) -> CycleEstimate | None:
        """Solve the next cycle; its estimate, or None when the log has no further complete cycle.

        ``ep``: the log as known now, replacing :attr:`ep` (a tracker's tail of
        the log, on the same cycle grid and ids, holding the next cycle): that
        cycle is solved whatever the log's end.
        """
        if ep is not None:
            self.ep, self._given = self._view(ep), True
        elif self.done:
            return None
        est = self._live_covariance(self._solve(self._next))
        if not self._keep_history:
            self.cycles.clear()
        self.cycles.append(est)
        self._next += 1
        return est

    def solution(self) -> Solution:
        """The cycles solved so far as a :class:`Solution`."""
        ep = self.ep
        return Solution(self.method, ep.ids.copy(), int(ep.ids[self.origin]), ep.period_s, tuple(self.cycles),
                        options=self._solution_options())

    def _view(self, ep: Epochs) -> Epochs:
        """The log as the method reads it (a method may screen it first, as Method 1 its movement vectors)."""
        return ep

    def _solution_options(self) -> dict[str, Any]:
        return asdict(self.opts)

    def _live_covariance(self, est: CycleEstimate) -> CycleEstimate:
        """A live estimate (``opts.causal``) with the motion since each robot's last heartbeat in its covariance.

        Each robot's position at the cycle's end is extrapolated from its last
        heartbeat before it (the origin's too); what that misses
        (:func:`~shoal.solve.extrapolation.extrapolation_inflation`, the
        ``extrapolation_*`` model of the method's ``opts.noise``) is added to the
        covariance of every placed robot relative to the origin, a robot
        carried on its track included (:meth:`_carried`).
        """
        noise = getattr(self.opts, "noise", None)
        if not getattr(self.opts, "causal", False) or noise is None or noise.extrapolation_sigma_m <= 0:
            return est
        cov = np.asarray(est.covariance, float)
        placed = np.flatnonzero(np.isfinite(cov[:, 0, 0]))
        if placed.size == 0:
            return est
        robots = np.union1d(placed, [self.origin])
        add = np.zeros_like(cov)
        add[robots] = extrapolation_inflation(self.ep.until(est.t), robots, int(np.searchsorted(robots, self.origin)),
                                              est.t, noise, since_s=est.t - self.opts.window * self.ep.period_s)
        cov = cov.copy()
        cov[placed] += add[placed]
        sigma = np.array(est.sigma, float)
        sigma[placed] = np.sqrt(np.stack([cov[placed, 0, 0], cov[placed, 1, 1]], axis=1))
        return replace(est, covariance=cov, sigma=sigma)

    # ------------------------------------------------------------- robots not ranged lately
    def _dead_reckon_unplaced(self, ep: Epochs, t_end: float, positions: np.ndarray, robot_status: np.ndarray,
                              sigma: np.ndarray, cov: np.ndarray, tracked: np.ndarray, *,
                              place: bool, max_sigma_m: float = np.inf) -> tuple[str, ...]:
        """Carry every robot placed before to ``t_end``; with ``place`` (a committed cycle), place those the fit left out.

        Every robot placed ``unique`` is remembered with its time and
        covariance, and its position (relative to the origin) is carried from
        cycle to cycle along its own and the origin's track
        (:meth:`_carry_motion`, one cycle at a time, so a tracker's tail of
        the log carries it the same way) while its heartbeats keep coming and
        ``tracked`` holds for it and the origin (the method can follow its
        track: Method 1 its speed and heading, Method 2 its heading); a robot
        whose heartbeats stop (lost) is forgotten.  In a committed cycle, a
        robot the window could not place (not ranged to enough placed robots
        lately) gets the carried position and covariance (:meth:`_carried`:
        the one of its last placement, grown with the time since).  Its row is
        ``unique`` (the frame is committed) and its reason says
        ``dead-reckoned since t=...``; unless its sigma (the larger axis's)
        exceeds ``max_sigma_m`` (m): then it stays ``unresolved`` and its
        reason says so (it is still carried, should the limit allow it later).
        The arrays are filled in place; returns the per-robot reasons (empty
        strings elsewhere; empty without ``place``).
        """
        n, o = ep.n_robots, self.origin
        last = self._placed_at
        placed = robot_status == "unique"
        if place:
            for i in np.flatnonzero(placed):
                last[int(i)] = (float(t_end), cov[i].copy(), float(t_end), positions[i].copy(),
                                self._carry_start(int(i)))
        last_hb = np.full(n, -np.inf)
        np.maximum.at(last_hb, ep.hb_robot, ep.hb_t)
        for i in [i for i in last if not (place and placed[i])]:
            if not (tracked[i] and tracked[o] and t_end - last_hb[i] <= 2.0 * ep.period_s):
                del last[i]
                continue
            pos, state = self._carry_to(ep, i, t_end)
            last[i] = (last[i][0], last[i][1], float(t_end), pos, state)
        reason = [""] * n
        if not place:
            return ()
        for i in range(n):
            if placed[i] or i not in last:
                continue
            p, c = self._carried(ep, i, t_end)
            s = float(np.sqrt(np.max(np.diagonal(c))))
            if s > max_sigma_m:
                reason[i] = (f"not ranged since t={last[i][0]:.1f} s (last placed): its track's sigma {s:.2f} m "
                             f"> {max_sigma_m:.2f} m, the most a carried robot may have")
                continue
            positions[i], cov[i] = p, c
            sigma[i] = np.sqrt(np.diagonal(c))
            robot_status[i] = "unique"
            reason[i] = f"dead-reckoned since t={last[i][0]:.1f} s (last placed), sigma {s:.2f} m"
        return tuple(reason)

    @staticmethod
    def _dead_reckoned_note(reason: tuple[str, ...]) -> str:
        """The cycle message's note on the robots :meth:`_dead_reckon_unplaced` placed ('' when none)."""
        n = sum(r.startswith("dead-reckoned") for r in reason)
        return f"; {n} robot(s) not ranged lately, dead-reckoned from their last placement" if n else ""

    def _carry_to(self, ep: Epochs, i: int, t_s: float) -> tuple[np.ndarray, Any]:
        """Robot ``i``'s carried position relative to the origin at ``t_s`` (m) and the motion state there."""
        _, _, t_ref, p_ref, state = self._placed_at[int(i)]
        if t_s == t_ref:
            return p_ref.copy(), state
        return self._carry_motion(ep, int(i), t_ref, t_s, p_ref, state)

    def _carried(self, ep: Epochs, i: int, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Robot ``i``'s carried position relative to the origin at ``t_s`` (m) and its covariance (m^2).

        From where it was last carried, along its own and the origin's track
        (:meth:`_carry_to`); covariance that of its last placement, plus what
        the method's carried motion adds over the time since
        (:meth:`_carry_covariance`: Method 1 the odometry of both tracks,
        Method 2 the error of the carried speeds).  Its heartbeats keep
        coming, so the extrapolation model (the motion past a robot's last
        heartbeat) is not added here: a live estimate adds it to every placed
        robot (:meth:`_live_covariance`).
        """
        t0, c0 = self._placed_at[int(i)][:2]
        pos, state = self._carry_to(ep, i, t_s)
        return pos, c0 + self._carry_covariance(state)

    def _carry_start(self, i: int) -> Any:
        """The motion state of robot ``i`` just placed, which :meth:`_carry_motion` carries on (None: none)."""
        return None

    def _carry_covariance(self, state: Any) -> np.ndarray:
        """Covariance (m^2, (2, 2)) the carried motion ``state`` adds to the last placement's (none by default)."""
        return np.zeros((2, 2))

    def _carry_motion(self, ep: Epochs, i: int, t_from: float, t_to: float, p_from: np.ndarray,
                      state: Any) -> tuple[np.ndarray, Any]:   # pragma: no cover - every carrying method defines it
        """Robot ``i`` at ``p_from`` (relative to the origin, m) at ``t_from`` carried to ``t_to``: position, state."""
        raise NotImplementedError

    def _reindex_placed(self, index: np.ndarray) -> None:
        """Renumber the robots carried (:meth:`reindex`): old index ``i`` becomes ``index[i]``."""
        self._placed_at = {int(index[i]): v for i, v in self._placed_at.items()}

    def _solve(self, k: int) -> CycleEstimate:   # pragma: no cover - every method defines it
        """Cycle ``k``'s estimate from :attr:`ep`; updates the carried state."""
        raise NotImplementedError

    def reindex(self, index) -> None:   # pragma: no cover - every method defines it
        """Renumber the robots the carried state refers to: old index ``i`` becomes ``index[i]``."""
        raise NotImplementedError
