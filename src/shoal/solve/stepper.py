"""A method resumable cycle by cycle: what the tracker drives, whatever the method.

Every method (Method 1, Method 2, the merged swarm) is a :class:`Stepper`:
it holds what the method carries from one cycle to the next and solves the
next cycle from the log it is given.  :func:`shoal.solve` runs a stepper to
the end of a finished log; :class:`~shoal.solve.tracker.Tracker` steps it as
heartbeats arrive, giving each step the log as known then.  The bookkeeping
they share (which cycle is next, when the log is done, the estimates kept,
the :class:`~shoal.solve._result.Solution`, and the live estimate's
uncertainty for the motion since each robot's last heartbeat) lives here
once; a method supplies :meth:`Stepper._solve` (one cycle) and
:meth:`Stepper.reindex`.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from shoal.solve._result import CycleEstimate, Solution
from shoal.solve.epochs import Epochs, extrapolation_covariance_m2, extrapolation_misses_m

if TYPE_CHECKING:
    from shoal.solve._window import SensorNoise

__all__ = ["Stepper", "extrapolation_inflation"]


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
        (:func:`~shoal.solve.epochs.extrapolation_covariance_m2`, the
        ``opts.noise.extrapolation_*`` model of :class:`~shoal.solve.SensorNoise`)
        is added to the covariance of every placed robot relative to the origin.
        Methods without that model (no ``opts.noise``) are left as they are.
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

    def _solve(self, k: int) -> CycleEstimate:   # pragma: no cover - every method defines it
        """Cycle ``k``'s estimate from :attr:`ep`; updates the carried state."""
        raise NotImplementedError

    def reindex(self, index) -> None:   # pragma: no cover - every method defines it
        """Renumber the robots the carried state refers to: old index ``i`` becomes ``index[i]``."""
        raise NotImplementedError


def extrapolation_inflation(ep: Epochs, robots: np.ndarray, origin: int, t_s: float,
                            noise: "SensorNoise", *, since_s: float = -np.inf) -> np.ndarray:
    """(n, 2, 2) covariance (m^2) to add to a live estimate of ``robots`` at ``t_s`` for their extrapolation.

    Each robot's dead reckoning runs from its last heartbeat in ``ep`` to
    ``t_s``; what it misses (:func:`shoal.solve.epochs.extrapolation_covariance_m2`,
    the ``noise.extrapolation_*`` model) enters its position relative to the
    origin (``origin``: the local index in ``robots``), the origin's own gap
    included.  Each robot's std at the horizon is ``extrapolation_sigma_m``,
    or ``extrapolation_gain`` times how far its own extrapolations have missed
    lately (:func:`shoal.solve.epochs.extrapolation_misses_m`, over the
    intervals that end at ``since_s`` or later) where that is larger: a robot
    that turns and accelerates more than the model's flock is less predictable
    past its last heartbeat.
    """
    robots = np.asarray(robots, np.int64)
    last = np.full(ep.n_robots, -np.inf)
    np.maximum.at(last, ep.hb_robot, ep.hb_t)
    gap = np.where(np.isfinite(last[robots]), t_s - last[robots], 0.0)
    if noise.extrapolation_sigma_m <= 0:
        return np.zeros((len(robots), 2, 2))
    sigma = np.full(len(robots), float(noise.extrapolation_sigma_m))
    if noise.extrapolation_gain > 0:
        miss = extrapolation_misses_m(ep, robots, horizon_s=noise.extrapolation_horizon_s,
                                      exponent=noise.extrapolation_exponent, since_s=since_s)
        sigma = np.fmax(sigma, noise.extrapolation_gain * miss)
    E = extrapolation_covariance_m2(gap, sigma_m=sigma,
                                    horizon_s=noise.extrapolation_horizon_s,
                                    exponent=noise.extrapolation_exponent,
                                    correlation=noise.extrapolation_correlation, origin=int(origin))
    return np.diagonal(E)[:, None, None] * np.eye(2)
