"""Method 1's options: :class:`SpeedOptions`, checked once at construction.

The method itself: :mod:`shoal.solve._speed`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shoal.solve._fit import FitOptions
from shoal.noise import SensorNoise

__all__ = ["SpeedOptions"]


@dataclass(frozen=True)
class SpeedOptions:
    """Parameters of Method 1 (all have defaults matching the paper's robots).

    Attributes
    ----------
    window : int
        Cycles in the sliding window.
    constellation_size : int
        Robots in the constellation, origin included (at least 3).
    n_rotations : int
        Rotation grid of the multi-start (per reflection); 24 is every 15 deg.
    cluster_tol_m : float
        Two solutions closer than this (RMS over robots and nodes, relative to
        the origin) are the same candidate.
    max_rotation_std_deg : float
        Commit only when the rotation's standard deviation is below this.
        It guards precision, not identity (ghosts and mirrors are excluded by
        the chi-square test): 2 deg commits the simulator's 20-robot swarms by
        the 2nd-3rd cycle; 1.5 deg waits longer (median 4th cycle) for a lower
        early error (``benchmarks/accept_speed.py --opt max_rotation_std_deg=1.5``).
    consistency_tol_m : float
        A new unique solution must lie this close (RMS) to one of the previous
        cycle's candidates.
    min_motion_m : float
        Below this dead-reckoned displacement in the window nobody has moved
        (``unresolved``); above it an undetermined rotation is ``ambiguous``.
    max_extend : int
        At most this many constellation candidates are extended to the whole
        swarm per cycle (best first); when more pass, the cycle is ambiguous.
    carry_prior : bool
        While tracking a committed solution, keep the information of the
        cycle leaving the window as a prior (fixed-lag smoothing), so the
        rotation keeps improving over the whole track.
    online_scale : bool
        Estimate the range scale (sound speed) on board, causally: after each
        committed cycle, a Gauss-Newton step in the scale on the last
        ``online_scale_block`` cycles' ranges (disjoint blocks), pooled over
        blocks; later windows' ranges are multiplied by it once its std is
        below ``online_scale_max_std`` (:class:`~shoal.solve.sound_speed.OnlineScale`,
        reported per cycle in ``CycleEstimate.range_scale``).  On by default: it
        lowers the RMSE on every acceptance benchmark and commits nothing wrong
        (figures: ``docs/georef.md``, "The on-board estimate");
        ``False``: the assumed sound speed throughout.
    online_scale_block : int
        Cycles per block of the online scale estimate.
    online_scale_max_std : float
        The running scale is applied only once its std is below this (fraction).
    online_scale_min_blocks : int
        ... and once this many blocks are pooled.  1 (the default): the first block
        already, when its std is small enough -- it has no scatter yet to check that std
        with, but the next block follows two cycles later; 2 waits for it (sparse200
        RMSE 0.406 m with 1, 0.428 m with 2: ``docs/georef.md``).
    causal : bool
        Solve each cycle from what was known at its end only (the heartbeats
        emitted before it, :meth:`~shoal.solve.epochs.Epochs.until`): the live
        estimate, as the origin robot has it on board.  ``False``: each cycle
        also reads the heartbeats up to the first one after its end, whose
        speed and heading samples bound the dead reckoning of its last node.
    noise : SensorNoise
    fit : FitOptions
    """

    window: int = 4
    constellation_size: int = 5
    n_rotations: int = 24
    cluster_tol_m: float = 0.5
    max_rotation_std_deg: float = 2.0
    consistency_tol_m: float = 1.0
    min_motion_m: float = 0.5
    max_extend: int = 16
    carry_prior: bool = True
    online_scale: bool = True
    online_scale_block: int = 2
    online_scale_max_std: float = 0.001
    online_scale_min_blocks: int = 1
    causal: bool = False
    noise: SensorNoise = field(default_factory=SensorNoise)
    fit: FitOptions = field(default_factory=FitOptions)

    def __post_init__(self):
        if not (isinstance(self.window, int) and self.window >= 1):
            raise ValueError(f"The 'window' parameter of solve must be an int >= 1. Got {self.window!r} instead.")
        if not (isinstance(self.constellation_size, int) and self.constellation_size >= 3):
            raise ValueError("The 'constellation_size' parameter of solve must be an int >= 3. "
                             f"Got {self.constellation_size!r} instead.")
        if not (isinstance(self.online_scale_block, int) and self.online_scale_block >= 1):
            raise ValueError(f"The 'online_scale_block' parameter of solve must be an int >= 1. "
                             f"Got {self.online_scale_block!r} instead.")
        if not (isinstance(self.online_scale_min_blocks, int) and self.online_scale_min_blocks >= 1):
            raise ValueError(f"The 'online_scale_min_blocks' parameter of solve must be an int >= 1. "
                             f"Got {self.online_scale_min_blocks!r} instead.")
        if not (isinstance(self.n_rotations, int) and self.n_rotations >= 1):
            raise ValueError(f"The 'n_rotations' parameter of solve must be an int >= 1. "
                             f"Got {self.n_rotations!r} instead.")
