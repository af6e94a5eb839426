"""The node bound (:func:`shoal.eval.crlb.crlb`) at every cycle of a heartbeat log.

Each cycle of the log is one time node at its centre, its ranges counted
there, the odometry between the nodes from the reported headings (and
speeds); the truth table gives the positions and depths.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from shoal.eval.crlb._nodes import MotionNoise, crlb

__all__ = ["LogBound", "crlb_for_log"]

#: An estimate time this close to a cycle boundary belongs to the cycle ending there (s).
BOUNDARY_ATOL_S = 1e-3


@dataclass(frozen=True)
class LogBound:
    """The Cramer-Rao bound at each cycle of a heartbeat log.

    Attributes
    ----------
    ids : ndarray of int, shape (n_robots,)
        Robot ids (columns of ``per_robot_m``).
    cycle_times_s : ndarray, shape (n_cycles,)
        Centre of each cycle, seconds.
    boundaries_s : ndarray, shape (n_cycles + 1,)
        Cycle ``k`` spans ``[boundaries_s[k], boundaries_s[k + 1])``.
    per_robot_m : ndarray, shape (n_cycles, n_robots)
        Bound on each robot's position relative to the origin at the cycle's
        centre, from the ranges of the ``window`` cycles ending there (and the
        odometry between them), metres; ``inf`` where unplaced.
    origin : int
        Origin robot id.
    window : int
        Cycles per bound (0: all cycles so far).
    motion : MotionNoise or None
        Odometry model used (None: ranges only).
    """

    ids: np.ndarray
    cycle_times_s: np.ndarray
    boundaries_s: np.ndarray
    per_robot_m: np.ndarray
    origin: int
    window: int
    motion: MotionNoise | None

    def at(self, t_s, ids) -> np.ndarray:
        """Bound (m) for robots ``ids`` at times ``t_s``: the cycle containing each time.

        Cycle ``k`` is taken as ``(boundaries_s[k], boundaries_s[k + 1]]`` (to
        within ``BOUNDARY_ATOL_S``), so an estimate stamped at the end of a
        cycle -- as the solver stamps them -- is bounded with that cycle's data.
        """
        t_s = np.asarray(t_s, float)
        k = np.clip(np.searchsorted(self.boundaries_s, t_s - BOUNDARY_ATOL_S, side="left") - 1,
                    0, len(self.cycle_times_s) - 1)
        col = np.searchsorted(self.ids, np.asarray(ids))
        col = np.clip(col, 0, len(self.ids) - 1)
        out = self.per_robot_m[k, col]
        return np.where(self.ids[col] == np.asarray(ids), out, np.inf)


def crlb_for_log(heartbeats, truth, *, range_noise_m: float, origin: int | None = None, window: int = 3,
                 motion: MotionNoise | None | Literal["auto"] = "auto",
                 gauge: Literal["pinv", "origin"] = "pinv", period_s: float | None = None) -> LogBound:
    """The bound at every cycle of a log, at the true positions.

    Heartbeats are cut into cycles by :func:`shoal.solve.epochs.build_epochs`.
    Each cycle is one time node at its centre; every range reported in it
    counts once, at the node (robots move ~1 m/s, so over a 4 s cycle this is
    an approximation of the same order as the solver's own).  The bound at
    cycle ``k`` uses the ranges of cycles ``k - window + 1 .. k`` and, where the
    robots report heading (and speed), the odometry between those nodes.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
    truth : Table
        Truth table (absolute NED, metres); depths are taken from it.
    range_noise_m : float
        Range noise standard deviation, metres.
    origin : int, optional
        Origin robot id (default: the smallest id).
    window : int
        Cycles per bound (>= 1); 0: every cycle from the first to this one
        (the bound of a solver that keeps its whole track).
    motion : MotionNoise, None or "auto"
        ``"auto"``: compass 2 deg, and speed 3 % where the log has speeds
        (heading only otherwise, none without headings).
    gauge : {"pinv", "origin"}
        See :func:`crlb`.
    period_s : float, optional
        Cycle (s); default the log's (:func:`shoal.solve.epochs.build_epochs`).

    Returns
    -------
    LogBound
    """
    from shoal.solve.epochs import build_epochs

    if int(window) < 0:
        raise ValueError(f"window must be >= 0 (0: every cycle so far); got {window!r}")
    ep = build_epochs(heartbeats, period_s=period_s)
    ids = np.asarray(ep.ids)
    o_id = int(ids[0]) if origin is None else int(origin)
    o = ep.index_of(o_id)
    if motion == "auto":
        has_h = np.isfinite(ep.heading_deg).any()
        has_s = np.isfinite(ep.speed_mps).any()
        motion = None if not has_h else MotionNoise(2.0, 0.03 if has_s else None)
    centres = 0.5 * (ep.boundaries[:-1] + ep.boundaries[1:])
    # truth at every cycle centre, absolute
    tt, tid = np.asarray(truth["t"], float), np.asarray(truth["id"])
    P = np.empty((len(centres), len(ids), 2))
    D = np.empty((len(centres), len(ids)))
    for j, rid in enumerate(ids):
        sel = tid == rid
        if not sel.any():
            raise ValueError(f"robot {int(rid)} has no rows in the truth table")
        order = np.argsort(tt[sel])
        ts = tt[sel][order]
        col = {c: np.interp(centres, ts, np.asarray(truth[c], float)[sel][order]) for c in ("north", "east", "down")}
        P[:, j, 0], P[:, j, 1], D[:, j] = col["north"], col["east"], col["down"]
    rg = ep.ranges
    per = np.full((len(centres), len(ids)), np.inf)
    for k in range(len(centres)):
        k0 = 0 if int(window) == 0 else max(0, k - int(window) + 1)
        sel = (rg.cycle >= k0) & (rg.cycle <= k) & (rg.rx != rg.tx)
        if not sel.any():
            continue
        pairs = np.column_stack([rg.cycle[sel] - k0, rg.rx[sel], rg.tx[sel]])
        b = crlb(P[k0:k + 1], D[k0:k + 1], pairs, range_noise_m=range_noise_m, motion=motion, origin=o, gauge=gauge)
        per[k] = b.per_robot_m[-1]
    return LogBound(ids=ids, cycle_times_s=centres, boundaries_s=np.asarray(ep.boundaries, float),
                    per_robot_m=per, origin=o_id, window=int(window), motion=motion)
