"""The flip-risk diagnostic: a placed robot not braced by a robust quadrilateral of ranges is not unique.

Ranges fix a robot only up to a flip across the line of two neighbours unless
a quadrilateral of ranges braces it, robustly (each triangle far enough from
degenerate for the range noise, :func:`shoal.geometry.rigidity.flip_risk`).
Every method's estimate goes through it (:func:`annotate_flip_risk` for a
solved log, :func:`flip_risk_cycle` for one cycle, as the tracker does): such
a robot is ``ambiguous``, never ``unique``, and its ``robot_reason`` says why.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from shoal.geometry.rigidity import flip_risk
from shoal.solve._result import Solution
from shoal.solve.epochs import Epochs

__all__ = ["FLIP_D_MIN_SIGMAS", "annotate_flip_risk", "flip_d_min_m", "flip_risk_cycle", "motion_observed"]


#: The flip-risk threshold in range sigmas: ``d_min = FLIP_D_MIN_SIGMAS * sigma_range`` (0.5 m for 0.1 m ranges).
FLIP_D_MIN_SIGMAS = 5.0


def flip_d_min_m(opts) -> float:
    """The robust-quadrilateral threshold (m) for a method's options: 5 range sigmas.

    ``opts.noise.range_noise_m`` (either method's options); 0.5 m without
    one.  A quadrilateral whose triangles are this far
    from degenerate cannot flip under range noise of that sigma.

    Examples
    --------
    >>> from shoal.solve import SensorNoise, SpeedOptions
    >>> flip_d_min_m(SpeedOptions()), flip_d_min_m(SpeedOptions(noise=SensorNoise(range_noise_m=0.05)))
    (0.5, 0.25)
    """
    sig = getattr(getattr(opts, "noise", None), "range_noise_m", None)
    return 0.5 if sig is None else round(FLIP_D_MIN_SIGMAS * float(sig), 12)


def annotate_flip_risk(sol: Solution, ep: Epochs, *, window: int = 4, d_min_m: float = 0.5,
                       causal: bool = False) -> Solution:
    """Add the per-robot flip-risk diagnostic to a solution (any method).

    For every cycle with placed robots, :func:`shoal.geometry.rigidity.flip_risk`
    runs on the placed positions and the pairs ranged in the last ``window``
    cycles; a ``unique`` robot that is not braced by a robust quadrilateral
    becomes ``ambiguous`` (the origin excepted: it is the frame), with the
    reason in ``robot_reason`` and in the cycle message.  Cycles that already
    carry the diagnostic (``robot_flip_risk`` set) are kept as they are.
    ``causal``: the pairs as known at each cycle's end
    (``ep.until(ep.boundaries[cycle + 1])``), for a live solution; else the
    whole log's, whose ranges of a cycle include those reported in the next one.
    """
    oi = int(np.searchsorted(sol.ids, sol.origin))
    # solution rows are the epochs' robots (same sorted ids)
    if not np.array_equal(sol.ids, ep.ids):
        return sol
    out = [flip_risk_cycle(c, (ep.until(ep.boundaries[c.cycle + 1]) if causal else ep), oi,
                           window=window, d_min_m=d_min_m) for c in sol.cycles]
    return replace(sol, cycles=tuple(out))


def motion_observed(ep: Epochs, t_s: float) -> np.ndarray:
    """Whether each robot's own motion is observed up to ``t_s`` (s), shape (n_robots,) bool.

    A robot's dead reckoning past its last heading sample is a guess
    (:meth:`~shoal.solve.epochs.Epochs.dead_reckon` holds its speed and turn
    rate); its motion counts as observed while its last sample at or before
    ``t_s + ep.period_s`` (the heartbeats a cycle reads) is at most
    ``max(ep.period_s, 2 x its median sample interval)`` before ``t_s``.
    """
    out = np.zeros(ep.n_robots, bool)
    ok = np.isfinite(ep.heading_deg) & (ep.hb_t <= t_s + ep.period_s)
    for i in range(ep.n_robots):
        ts = np.sort(ep.hb_t[ok & (ep.hb_robot == i)])
        if not ts.size:
            continue
        step = float(np.median(np.diff(ts))) if ts.size >= 2 else float(ep.period_s)
        out[i] = t_s - ts[-1] <= max(float(ep.period_s), 2.0 * step)
    return out


def flip_risk_cycle(c, ep: Epochs, origin: int, *, window: int = 4, d_min_m: float = 0.5):
    """One cycle's estimate ``c`` with the flip-risk diagnostic (see :func:`annotate_flip_risk`).

    ``ep``: the log (or its view) whose ranges of cycles ``c.cycle - window + 1 .. c.cycle`` brace
    the placed robots; rows of ``c`` are ``ep``'s robots; ``origin``: the origin's index.
    """
    placed = np.all(np.isfinite(c.positions), axis=1)
    if c.robot_flip_risk is not None or placed.sum() < 3:
        return c
    # a robot dead-reckoned from its last placement (Method 1) has no ranges in the window to brace it
    # or others with: it is left out of the test and keeps its reason
    dr = np.array([r.startswith("dead-reckoned") for r in c.robot_reason], bool) \
        if len(c.robot_reason) == len(placed) else np.zeros(len(placed), bool)
    R = ep.ranges
    sel = (R.cycle >= c.cycle - window + 1) & (R.cycle <= c.cycle)
    pos = np.where(dr[:, None], np.nan, c.positions) if dr.any() else c.positions
    fr = flip_risk(pos, np.stack([R.rx[sel], R.tx[sel]], axis=1), d_min_m=d_min_m,
                   motion_known=motion_observed(ep, float(c.t)))
    risk = fr.at_risk & placed & ~dr
    risk[origin] = False
    status = np.array(c.robot_status, dtype=object).copy()
    down = risk & (status == "unique")
    status[down] = "ambiguous"
    own = c.robot_reason if len(c.robot_reason) == len(placed) else ("",) * len(placed)
    reason = [fr.reason[k] if risk[k] else (own[k] if dr[k] or not placed[k] else "")
              for k in range(len(status))]   # an unplaced robot keeps its method's reason
    msg = c.message
    if down.any():
        ids_r = ep.ids[down]
        msg += (f"; {int(down.sum())} robot(s) not placed uniquely (flip risk): "
                + ", ".join(f"{int(i)}: {reason[k]}" for i, k in zip(ids_r[:5], np.flatnonzero(down)[:5]))
                + (" ..." if down.sum() > 5 else ""))
    return replace(c, robot_status=status, robot_flip_risk=risk, robot_reason=tuple(reason), message=msg)
