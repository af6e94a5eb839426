"""The frozen result of :func:`shoal.solve.solve`."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

__all__ = ["CycleEstimate", "Solution", "cycle_state"]


def cycle_state(status: str, n_candidates: int, message: str = "") -> str:
    """A cycle's state in words, for figures, reports and the terminal.

    Two states are not unique and must not be confused: several discrete
    candidates fit the data (``ambiguous: 3 candidates``), or one candidate
    fits but its rotation (and mirror image) is not yet known because the
    swarm has not moved enough (``rotation not yet known (1 candidate)``).
    Both carry the status ``ambiguous``; the count and the solver's message
    tell them apart.

    Parameters
    ----------
    status : {"unique", "ambiguous", "unresolved"}
        The cycle's status (:attr:`CycleEstimate.status`).
    n_candidates : int
        How many configurations fit (:attr:`CycleEstimate.n_candidates`).
    message : str
        The solver's reason (:attr:`CycleEstimate.message`).

    Returns
    -------
    str
        One of ``unique (committed)``, ``ambiguous: N candidates``,
        ``rotation not yet known (1 candidate)``, ``rotation not observable:
        uniform translation (1 candidate)``, ``1 candidate, not yet confirmed``,
        ``no motion yet: rotation and mirror free``, ``unresolved`` (with the
        reason when the message is short), or the status itself.

    Examples
    --------
    >>> cycle_state("ambiguous", 3)
    'ambiguous: 3 candidates'
    >>> cycle_state("ambiguous", 1, "rotation not yet determined: std 9.1 deg > 2.5 deg with 1 candidate(s)")
    'rotation not yet known (1 candidate)'
    >>> cycle_state("unique", 1)
    'unique (committed)'
    """
    n = int(n_candidates)
    msg = message or ""
    if status == "unique":
        return "unique (committed)"
    if status == "ambiguous":
        if n > 1:
            return f"ambiguous: {n} candidates"
        if "uniform translation" in msg:
            return "rotation not observable: uniform translation (1 candidate)"
        if "rotation" in msg:
            return "rotation not yet known (1 candidate)"
        if n == 1:
            return "1 candidate, not yet confirmed"
        return "ambiguous"
    if status == "unresolved":
        if msg.startswith("no motion yet"):
            return "no motion yet: rotation and mirror free"
        return "unresolved: no candidate yet" if n == 0 else "unresolved"
    return str(status)


@dataclass(frozen=True)
class CycleEstimate:
    """The swarm configuration after one heartbeat cycle.

    Attributes
    ----------
    cycle : int
        Cycle index (0 = first cycle of the log).
    t : float
        Time the configuration refers to (s): the end of the cycle.
    status : str
        ``unique`` (committed), ``ambiguous`` (several candidates, or the motion
        cannot tell them apart; ``positions`` holds the best) or ``unresolved``.
    message : str
        Why: e.g. how many candidates passed, or why rotation is not observable.
    positions : ndarray, shape (n_robots, 2)
        (north, east) of every robot relative to the origin at ``t``, metres;
        NaN for robots not placed.
    robot_status : ndarray of str, shape (n_robots,)
        Per-robot status (a robot with too few ranges is ``unresolved`` even
        when the rest is ``unique``).
    depth : ndarray, shape (n_robots,)
        Measured depth at ``t``, metres (positive down).
    sigma : ndarray, shape (n_robots, 2)
        Standard deviation of ``positions`` (north, east), metres; NaN unknown.
    covariance : ndarray, shape (n_robots, 2, 2)
        Covariance of ``positions`` relative to the origin, m^2.
    candidates : tuple of ndarray, shape (n_robots, 2) each
        Every candidate configuration that passed, best first.
    n_candidates : int
        How many candidates fit the data (``len(candidates)``, or the number
        of distinct solutions found when the rotation is free).
    cost : float
        Chi-square of the best candidate (sum of squared normalised residuals).
    dof : int
        Its degrees of freedom.
    nfev : int
        Residual evaluations spent on this cycle.
    n_rejected : int
        Ranges flagged as outliers and excluded in the best candidate.
    rotation_std_deg : float
        Standard deviation of the configuration's rotation, degrees (inf: free).
    solve_time_s : float
        Wall-clock time spent on this cycle.
    robot_flip_risk : ndarray of bool, shape (n_robots,), optional
        Per robot: placed, but not braced by a robust quadrilateral of ranges
        (it could reflect across a line of its neighbours); such a robot is
        not ``unique``.  None when the method does not run the diagnostic.
    robot_reason : tuple of str
        Per robot, why it is not ``unique`` ("" when it is, or not reported;
        empty tuple when the method gives no per-robot reasons).
    robot_move : tuple of str
        Per robot, why its movement vectors (``Heartbeat.move``) were not used
        (:meth:`shoal.solve.epochs.Epochs.move_rejections`, over the heartbeats
        this cycle read); "" where they were or it sends none; empty tuple
        when no robot's was rejected.  The message names those robots too.
    range_scale : tuple of float
        The on-board (causal) range scale estimate after this cycle, when
        ``SpeedOptions.online_scale`` is on: ``(k, std, used)``, ``k = c_true /
        c_assumed`` from this and earlier cycles' ranges (NaN until a first block
        is measured), its std, and the scale this cycle's own ranges were
        multiplied by (an earlier cycle's ``k``; 1.0 until one's std is small
        enough); empty when off
        (:class:`shoal.solve.sound_speed.OnlineScale`).
    """

    cycle: int
    t: float
    status: str
    message: str
    positions: np.ndarray
    robot_status: np.ndarray
    depth: np.ndarray
    sigma: np.ndarray
    covariance: np.ndarray
    candidates: tuple[np.ndarray, ...]
    n_candidates: int
    cost: float
    dof: int
    nfev: int
    n_rejected: int
    rotation_std_deg: float
    solve_time_s: float = 0.0
    robot_flip_risk: np.ndarray | None = None
    robot_reason: tuple[str, ...] = ()
    range_scale: tuple[float, ...] = ()
    robot_move: tuple[str, ...] = ()

    @property
    def state(self) -> str:
        """This cycle's state in words (:func:`cycle_state`), e.g. ``ambiguous: 3 candidates``."""
        return cycle_state(self.status, self.n_candidates, self.message)


def with_move_report(est: CycleEstimate, ep) -> CycleEstimate:
    """``est`` with the robots whose movement vectors were rejected in ``ep`` (``robot_move``, message).

    ``ep``: the :class:`~shoal.solve.epochs.Epochs` the cycle was solved
    from, screened (:func:`~shoal.solve.epochs.screen_moves`); only its
    heartbeats emitted before the cycle's end count.
    """
    rej = ep.move_rejections(est.t) if ep.move_check is not None else {}
    if not rej:
        return est
    note = [""] * ep.n_robots
    for i, why in rej.items():
        note[i] = why
    names = "; ".join(f"robot {int(ep.ids[i])}: {why}" for i, why in sorted(rej.items()))
    msg = f"{est.message}; {names}" if est.message else names
    return replace(est, robot_move=tuple(note), message=msg)


@dataclass(frozen=True)
class Solution:
    """What :func:`shoal.solve.solve` found, cycle by cycle.

    Attributes
    ----------
    method : str
        Registered method name.
    ids : ndarray of int, shape (n_robots,)
        Robot ids; row ``k`` of every per-robot array is robot ``ids[k]``.
    origin : int
        Id of the origin robot.
    period_s : float
        Heartbeat cycle period used, seconds.
    cycles : tuple of CycleEstimate
        One per cycle of the log.
    options : dict
        The options the method ran with.
    estimate : {"smoothed", "live", "window"}
        Which estimate the cycles are (DESIGN.md, "Live and smoothed").
        ``"live"``: each cycle from the heartbeats emitted before its end, as
        the origin robot has it on board (``solve(..., estimate="live")``,
        :class:`~shoal.solve.tracker.Tracker`).  ``"smoothed"``: the window
        solution refitted over the whole log (:func:`shoal.solve.smoother.smooth`),
        each committed cycle from every cycle of its committed run; statuses are
        the window pass's.  ``"window"``: each cycle from its sliding window plus the
        heartbeats up to the first after its end (a little after the fact).
    live : Solution or None
        The live solution of the same log, when :func:`~shoal.solve.solve` ran
        it beside this one (``live=True``, the default).
    sound_speed_mps : float
        Sound speed the log's ranges were converted with (m/s), as given to
        :func:`~shoal.solve.solve`: what later steps (georeferencing, the
        sound-speed scale) rebuild the log's ping times with.
    resampled : tuple of CycleEstimate
        The estimate at the output times ``solve(..., at=...)`` asked for
        (``at="heartbeats"``: every heartbeat's emission time), one entry per
        time, ``t`` that time and ``cycle`` the cycle its status comes from
        (:mod:`shoal.solve._at`); empty for the cycles alone (the default).
        :meth:`to_estimate_table` writes these rows when there are any.
    """

    method: str
    ids: np.ndarray
    origin: int
    period_s: float
    cycles: tuple[CycleEstimate, ...]
    options: dict[str, Any] = field(default_factory=dict)
    estimate: str = "window"
    sound_speed_mps: float = 1500.0
    live: "Solution | None" = None
    resampled: tuple[CycleEstimate, ...] = ()

    # -- the fixed fields the style guide asks for, across cycles -------------------
    @property
    def times(self) -> np.ndarray:
        """Cycle times (s), shape (n_cycles,)."""
        return np.array([c.t for c in self.cycles])

    @property
    def configurations(self) -> np.ndarray:
        """Positions relative to the origin, shape (n_cycles, n_robots, 2), metres."""
        return np.array([c.positions for c in self.cycles]).reshape(len(self.cycles), len(self.ids), 2)

    @property
    def status(self) -> tuple[str, ...]:
        return tuple(c.status for c in self.cycles)

    @property
    def message(self) -> str:
        """The last cycle's message."""
        return self.cycles[-1].message if self.cycles else "no cycles"

    @property
    def candidates(self) -> tuple[tuple[np.ndarray, ...], ...]:
        return tuple(c.candidates for c in self.cycles)

    @property
    def n_candidates(self) -> np.ndarray:
        return np.array([c.n_candidates for c in self.cycles], dtype=np.int64)

    @property
    def cost(self) -> np.ndarray:
        return np.array([c.cost for c in self.cycles])

    @property
    def nfev(self) -> int:
        return int(sum(c.nfev for c in self.cycles))

    @property
    def covariance(self) -> np.ndarray:
        """Per cycle and robot, relative to the origin: shape (n_cycles, n_robots, 2, 2), m^2."""
        return np.array([c.covariance for c in self.cycles]).reshape(len(self.cycles), len(self.ids), 2, 2)

    @property
    def first_unique_cycle(self) -> int | None:
        """Index of the first cycle with status ``unique``, or None."""
        for c in self.cycles:
            if c.status == "unique":
                return c.cycle
        return None

    def to_estimate_table(self, *, cycles: bool = False) -> dict[str, np.ndarray]:
        """Columns of the estimate CSV (:func:`shoal.io.tables.write_estimate`).

        One row per output time and robot: ``t,id,north,east,down,status,
        candidates,sigma_north,sigma_east``; ``north, east`` relative to the
        origin robot at the same ``t`` (NaN where a robot is not placed).  The
        output times are the cycles', or those of :attr:`resampled` when
        there are any (``cycles=True``: the cycles' whatever).  With Method 2
        (cycles carrying a recovered ``speed_mps``) also ``speed_mps``: each
        robot's speed through water recovered by the solver (m/s; NaN where
        not committed).
        """
        rows = self.cycles if cycles or not self.resampled else self.resampled
        n = len(self.ids)
        t = np.repeat(np.array([c.t for c in rows], float), n)
        ids = np.tile(self.ids, len(rows))
        pos = np.array([c.positions for c in rows], float).reshape(-1, 2)
        table = {
            "t": t,
            "id": ids,
            "north": pos[:, 0],
            "east": pos[:, 1],
            "down": np.concatenate([c.depth for c in rows]) if rows else np.zeros(0),
            "status": np.concatenate([c.robot_status for c in rows]).astype(object)
            if rows else np.zeros(0, object),
            "candidates": np.repeat(np.array([c.n_candidates for c in rows], np.int64), n),
            "sigma_north": np.concatenate([c.sigma[:, 0] for c in rows]) if rows else np.zeros(0),
            "sigma_east": np.concatenate([c.sigma[:, 1] for c in rows]) if rows else np.zeros(0),
        }
        speeds = [getattr(c, "speed_mps", None) for c in rows]
        if speeds and all(v is not None for v in speeds):
            table["speed_mps"] = np.concatenate([np.asarray(v, float) for v in speeds])
        return table

    def candidate_records(self) -> list[dict[str, Any]]:
        """One JSON-ready dict per cycle with every candidate configuration.

        ``{"cycle", "t", "status", "n_candidates", "message", "ids",
        "candidates": [[[north, east] | null, ...], ...]}`` -- the data for
        ghost-robot figures.
        """
        out = []
        for c in self.cycles:
            cands = [[None if not np.all(np.isfinite(p)) else [round(float(p[0]), 4), round(float(p[1]), 4)]
                      for p in cand] for cand in c.candidates]
            out.append({"cycle": c.cycle, "t": round(float(c.t), 6), "status": c.status,
                        "n_candidates": c.n_candidates, "message": c.message,
                        "ids": [int(i) for i in self.ids], "candidates": cands})
        return out
