"""Method 2's options: :class:`HeadingOptions`, :class:`AutoOptions` and the per-cycle estimate.

:class:`HeadingOptions` holds every setting of the heading-only solver (noise,
motion model, window lengths, multi-start, commit rules), checked once at
construction; :class:`AutoOptions` those of ``method="auto"``;
:class:`HeadingCycleEstimate` is one cycle's result with each robot's speed
through water.  The method itself: :mod:`shoal.solve._heading`.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field

import numpy as np

from shoal.solve._fit import FitOptions
from shoal.solve._result import CycleEstimate
from shoal._checks import is_real as _is_real
from shoal.noise import SensorNoise

__all__ = ["AutoOptions", "HeadingCycleEstimate", "HeadingOptions"]


KMH = 1.0 / 3.6


@dataclass(frozen=True)
class HeadingOptions:
    """Parameters of Method 2 (defaults: the paper's robots, ``docs/method2.md``).

    Attributes
    ----------
    model : {"along", "sign"}
        ``"along"``: displacement along the compass heading with unknown
        non-negative speed (default: fewer unknowns, measured faster to a
        unique answer); ``"sign"``: the paper's heading-sign constraints.
    window : int
        Cycles in the window of the candidate search (the paper needed up to
        7 motion steps for 3 robots).
    swarm_window : int
        Cycles in the whole-swarm refinement and tracking window.
    constellation_size : int
        Robots in the constellation, origin included (>= 3).
    n_rotations : int
        Rotation grid of the multi-start, per reflection.
    start_speeds_mps : tuple of float
        Initial speed guesses of the multi-start (all robots alike).
    small_window_robots : int
        Windows with at most this many robots also get per-robot speed
        patterns (0: never): every combination of ``small_window_speeds_mps``
        over the robots (2^n patterns), at ``small_window_rotations`` rotations
        per reflection.  In a window of 3 robots the multi-start with one speed
        guess for everyone misses minima in which some robots hardly move (at
        the speed bound) while others move fast; the global search finds them
        (``docs/method2.md``, global search vs multi-start).
    small_window_speeds_mps : tuple of float
        The per-robot speed levels of those patterns.
    small_window_rotations : int
        Rotation grid of the per-robot patterns, per reflection (coarser than
        ``n_rotations``: with the right speeds a minimum's basin was measured
        40-70 deg wide in rotation; 18 is a 20 deg spacing).
    small_window_uniform_mps : tuple of float
        Small windows only: further speed guesses for all robots alike, at
        ``n_rotations`` rotations (0.2 m/s: a minimum with one robot stopped
        and the others slow was reached from it, not from the patterns).
    small_window_flex_sigmas : float
        Small windows only: the start shape is also deformed along its
        softest deformation (:func:`~shoal.solve._heading_search.soft_deformation`: the one the start
        shape's pairwise ranges determine least) by this many range sigmas,
        either way, and both deformed shapes get every start the start shape
        gets (0: never); that many sigmas to first order, and never more in
        the actual ranges.  In a near-collinear triangle a deformation that
        changes the ranges by one sigma moves a robot by metres, and minima
        at such flexed first nodes were reached from no start of the rigid
        start shape (3-robot case 86 of the equivalence run,
        ``docs/method2.md``).
    small_window_flex_min_m : float
        ...only when that deformation moves some robot by at least this
        (m); a well-conditioned shape, whose ranges hold it to a fraction of
        a metre, gets no deformed starts.
    v_max_mps : float
        Maximum speed through water (the paper: 4 km/h).
    noise : SensorNoise
        The sensors' noise (as Method 1's ``SpeedOptions.noise``): Method 2
        reads its range, depth-meter and compass noise, its range error
        proportional to the range (``range_scale_frac``) and its
        ``extrapolation_*`` model, the motion a robot's track misses, growing
        with the time since its last heartbeat (the live estimate's
        covariance, as Method 1's;
        :func:`~shoal.noise.extrapolation_covariance_m2`); a robot placed
        from its track grows by ``carry_speed_sigma_mps`` instead.  Without
        speed samples a robot's own misses are unknown and the fixed model
        holds.
    cross_sigma_mps : float
        ``"along"``: prior std of the cross-track speed per interval, the
        part independent between intervals (turns between heading samples,
        model error) when ``correlated_cross_track`` adds the compass noise
        and bias, else all of it; 0 forces motion exactly along the heading
        (and no cross-track unknowns at all).
    correlated_cross_track : bool
        ``"along"``: the cross-track prior propagates the compass noise as it
        enters the interpolated heading (adjacent intervals share samples) and
        a per-robot compass bias common to all intervals
        (:func:`~shoal.solve._heading_build.cross_track_covariance`); ``cross_sigma_mps`` is then the
        independent part.  False: independent ``cross_sigma_mps`` per interval.
    compass_bias_std_deg : float
        Std of a robot's constant compass bias (the simulator's 0.5 deg).
    nominal_speed_mps : float
        Speed at which a heading error becomes a cross-track speed in that prior.
    speed_change_sigma_mps : float
        ``"along"``: prior std of a robot's speed change from one interval to
        the next (the simulator's flocking robots: 0.095 m/s measured); 0
        disables the prior.  It keeps the speed of a robot with few ranges
        in an interval from wandering within its bounds.
    carry_speed_sigma_mps : float
        A robot placed from its track is carried at the motion the fit
        estimated for its last interval (:class:`~shoal.solve._heading.HeadingStepper`);
        this is the std (m/s) of how far its speed along the heading over
        the gap is from that, beyond the fit's own error.  Its sigma grows by
        it times the distance carried, about linearly with the gap, as the
        carried robots' errors do on the intermittent preset (the
        extrapolation model's power law, fitted to the seconds past a
        heartbeat, overstates them 10-100 times once 20 s past, and is not
        added).  Measured at 0.3 (``python benchmarks/carried_calibration.py
        --seeds 20 --jobs 2``, 1472 carried rows): mean normalised squared
        error per axis 0.80, 0.6 % of rows beyond 3.5 sigma; 0.47-0.71 by
        gap under 20 s, 1.12-1.38 beyond.  At 0.25: 1.07 and 1.0 %, but 1.87
        at 20-40 s.  The one interval's ``speed_change_sigma_mps`` (0.15)
        in its place, with the extrapolation model added, left the first
        4.5 s at 1.49 (4.9 % beyond 3.5 sigma) and the gaps past 40 s at
        0.09-0.17 (seeds 1-10).
    bound_tol_mps : float
        Tolerance of the inequality constraints (hinge penalty scale), m/s.
    cluster_tol_m : float
        Converged solutions whose last-node configurations are within this
        RMS distance (single linkage) are one candidate.
    commit_extent_m : float
        A candidate is compact when its solutions span at most this (RMS);
        only a compact candidate can be committed.
    max_rotation_std_deg : float
        Commit when the rotation's standard deviation is below this, or (below)
        when the position error that it implies is small enough.
    max_rotation_shift_m : float
        Commit also when the rotation std times the configuration's RMS radius
        (the RMS position error of a rotation by one std) is at most this (m;
        0, the default: off).  What makes a commit wrong is a position error (a
        configuration more than 3 m RMS off), not an angle, and a small swarm
        has a small radius.  Off because measured unsafe: at 0.5 m, 4 robots
        committed in 7/50 seeds (1 by the 5th cycle) but with errors up to
        2.2 m at a 0.39 m shift (a lone near-ghost, not a rotation within the
        truth's basin), and 3 robots at 2.0 m (``docs/benchmarks/method2.md``, small swarms).
    min_commit_dof : int
        Commit only a fit with at least this many degrees of freedom.  With
        few, one rejected range leaves a chi-square test that cannot tell a
        ghost, and a rotation std that means nothing (measured: 3 robots, 5 %
        outliers, seed 39, cycle 1: dof 4, one range rejected, chi-square 16.4
        < 18.5, rotation std 2.4 deg -- and 12 m off; the next cycle's rotation
        std was 21 deg).  A 20-robot window has hundreds.
    commit_requires_unpruned : bool
        Commit only when the search found one candidate *before* the pruning
        by the preceding cycles (the window's chi-square already tests every
        candidate against the window's earlier cycles).  Pruning stays
        monotone and sets the reported count; but when an earlier cycle missed
        the truth (no fit of it passed), pruning against that earlier set
        removes the truth and can leave a lone ghost (measured: 4 robots, seed
        4, a lone candidate 21 m off from cycle 2 on).
    consistency_tol_m : float
        A candidate must lie this close (RMS) to one of the previous cycle's
        candidates, else it is pruned (and never returns).
    min_motion_m : float
        Below this largest displacement nobody has moved (``unresolved``).
    max_extend : int
        At most this many candidates are extended to the whole swarm.
    flocking_prior : bool
        Rank candidates by how alike near neighbours move in each (flocking:
        neighbours align their velocities, :func:`~shoal.solve._heading_fit.flocking_score`); ranking
        only, never a rejection.
    close_robots_m : float
        Fast mode, the paper's close-robots approximation (off at 0): a
        robot outside the constellation whose horizontal range to a placed
        robot is below this is not an unknown of the whole-swarm fit; it is
        reported at that robot's position (error bounded by the range, the
        covariance widened by it).  See ``docs/method2.md`` for what it costs.
    extend_stage : int
        Swarms with more than this many robots outside the constellation
        test each constellation candidate first with the first this many
        (the first of the placement order); only the candidates passing
        that are extended to everyone (0: always everyone at once).
    carry_prior : bool
        Fixed-lag smoothing: when the window moves on, keep the information
        of the cycle leaving it as a prior (:func:`~shoal.solve._heading_window.marginal_prior`), both
        while tracking a committed solution and while following a lone
        candidate that is not yet committed ("provisional tracking", as
        Method 1): its rotation uncertainty then keeps shrinking, and it is
        committed once the followed fit agrees with the fresh search's one
        candidate and its rotation std is below ``max_rotation_std_deg``.
    causal : bool
        Solve each cycle from what was known at its end only (the heartbeats
        emitted before it, :meth:`~shoal.solve.epochs.Epochs.until`): the live
        estimate, as the origin robot has it on board.  ``False``: each cycle
        also reads the heartbeats up to the first one after its end, whose
        heading and depth samples are interpolated to its last node, and
        takes the robots that report a heading anywhere in the log.
    carry_max_sigma_m : float
        A robot placed from its track (not ranged lately) is placed only while
        its sigma (the larger axis's, m) is at most this; beyond, it is
        ``unresolved`` and its ``robot_reason`` says why.  inf, the default:
        always placed, as Method 1 places it, its sigma growing with the gap
        (``carry_speed_sigma_mps``); 0: never carried.
    fit : FitOptions
        Robust loss, outlier rejection and chi-square acceptance.
    """

    model: str = "along"
    window: int = 8
    swarm_window: int = 4
    constellation_size: int = 5
    n_rotations: int = 36
    start_speeds_mps: tuple = (0.6,)
    small_window_robots: int = 3
    small_window_speeds_mps: tuple = (0.3, 0.9)
    small_window_rotations: int = 18
    small_window_uniform_mps: tuple = (0.2,)
    small_window_flex_sigmas: float = 1.0
    small_window_flex_min_m: float = 0.5
    v_max_mps: float = 4.0 * KMH
    noise: SensorNoise = SensorNoise()
    cross_sigma_mps: float = 0.02
    correlated_cross_track: bool = True
    compass_bias_std_deg: float = 0.5
    nominal_speed_mps: float = 0.6
    speed_change_sigma_mps: float = 0.15
    carry_speed_sigma_mps: float = 0.3
    bound_tol_mps: float = 0.03
    cluster_tol_m: float = 1.0
    commit_extent_m: float = 1.0
    max_rotation_std_deg: float = 2.5
    max_rotation_shift_m: float = 0.0
    commit_requires_unpruned: bool = True
    min_commit_dof: int = 20
    consistency_tol_m: float = 1.5
    min_motion_m: float = 0.5
    max_extend: int = 8
    flocking_prior: bool = False
    carry_prior: bool = True
    close_robots_m: float = 0.0
    extend_stage: int = 24
    causal: bool = False
    carry_max_sigma_m: float = float("inf")
    fit: FitOptions = field(default_factory=FitOptions)

    def __post_init__(self):
        if self.model not in ("along", "sign"):
            raise ValueError(f"The 'model' parameter of solve must be 'along' or 'sign'. Got {self.model!r} instead.")
        for name, lo in (("window", 1), ("swarm_window", 1), ("constellation_size", 3), ("n_rotations", 1),
                         ("max_extend", 1), ("small_window_robots", 0), ("small_window_rotations", 1)):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= lo):
                raise ValueError(f"The {name!r} parameter of solve must be an int >= {lo}. Got {v!r} instead.")
        if not isinstance(self.causal, (bool, np.bool_)):
            raise TypeError(f"The 'causal' parameter of solve must be a bool. Got {self.causal!r} instead.")
        for name in ("min_commit_dof", "extend_stage"):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Integral) and not isinstance(v, bool)):
                raise TypeError(f"The {name!r} parameter of solve must be an int. Got {v!r} instead.")
            if v < 0:
                raise ValueError(f"The {name!r} parameter of solve must be an int >= 0. Got {v!r} instead.")
        positive = ("v_max_mps", "nominal_speed_mps",
                    "bound_tol_mps", "cluster_tol_m", "commit_extent_m", "consistency_tol_m")
        for name in positive + ("cross_sigma_mps", "compass_bias_std_deg", "speed_change_sigma_mps",
                                "carry_speed_sigma_mps", "max_rotation_std_deg", "max_rotation_shift_m", "min_motion_m", "close_robots_m"):
            v = getattr(self, name)
            if not _is_real(v):
                raise TypeError(f"The {name!r} parameter of solve must be a number. Got {v!r} instead.")
            if not (np.isfinite(v) and (v > 0 if name in positive else v >= 0)):
                raise ValueError(f"The {name!r} parameter of solve must be a finite number "
                                 f"{'> 0' if name in positive else '>= 0'}. Got {v!r} instead.")
        if not (_is_real(self.carry_max_sigma_m) and self.carry_max_sigma_m >= 0):
            raise ValueError("The 'carry_max_sigma_m' parameter of solve must be a number >= 0 (inf: no limit). "
                             f"Got {self.carry_max_sigma_m!r} instead.")
        if not isinstance(self.noise, SensorNoise):
            raise TypeError("The 'noise' parameter of solve must be a SensorNoise. "
                            f"Got {self.noise!r} instead.")
        # the per-robot patterns' speeds matter only where the patterns are on (small_window_robots > 0)
        for name, may_be_empty in (("start_speeds_mps", False),
                                   ("small_window_speeds_mps", self.small_window_robots == 0),
                                   ("small_window_uniform_mps", True)):
            v = getattr(self, name)
            ok = isinstance(v, (tuple, list)) and (may_be_empty or len(v) > 0) and all(
                _is_real(s) and np.isfinite(s) and 0 < s <= self.v_max_mps for s in v)
            if not ok:
                raise ValueError(f"The {name!r} parameter of solve must be a {'' if may_be_empty else 'non-empty '}"
                                 f"tuple of speeds in (0, v_max_mps = {self.v_max_mps:g}] m/s. Got {v!r} instead.")


@dataclass(frozen=True)
class AutoOptions:
    """Options of ``method="auto"``: Method 1 when every robot reports speed, else Method 2.

    Attributes
    ----------
    window : int, optional
        Cycles in the window of whichever method runs (None: its default).
    online_scale : bool
        When Method 1 runs: estimate the sound-speed range scale on board and
        apply it (:attr:`SpeedOptions.online_scale`); Method 2 ignores it (it
        cannot observe the scale).
    causal : bool
        Solve each cycle from what was known at its end only (the live
        estimate; :attr:`SpeedOptions.causal`), whichever method runs.
    """

    window: int | None = None
    online_scale: bool = True
    causal: bool = False


@dataclass(frozen=True)
class HeadingCycleEstimate(CycleEstimate):
    """A :class:`CycleEstimate` plus what Method 2 recovers once unique.

    Attributes
    ----------
    speed_mps : ndarray, shape (n_robots,)
        Each robot's mean speed through water over the window of the
        committed solution (m/s; the last interval alone is weakly observed),
        NaN where not committed (the paper: speed is recovered, not measured).
    """

    speed_mps: np.ndarray = None
