"""Method 2 (paper section 9): compass heading and depth, no speed.

The robots report heading and depth but not speed, so every displacement has
a known direction and an unknown length.  At every cycle ``k`` the solver
takes a window of the last ``window`` cycles and finds *every* configuration
of a constellation (origin + a few well-spread neighbours) compatible with the
ranges and the motion constraints, then keeps only those compatible with the
preceding cycle's candidates, and commits (``unique``) when one remains.

Unknowns (:class:`HeadingWindow`), per window: each robot's horizontal
position at the first node ``X_i`` (the origin's is fixed at 0; depths are
measured), and per robot and interval two motion unknowns ``U[i, m]``:

* ``model="along"`` (default, the stronger model): ``U = (s, e)``, the speed
  through water along the compass heading and a small cross-track speed
  ``e`` with a Gaussian prior, correlated over one robot's intervals as
  the compass noise and bias make it (:func:`cross_track_covariance`).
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
through water is recovered (:attr:`HeadingCycleEstimate.speed_mps`).
"""

from __future__ import annotations

import numbers
import time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sla
from scipy.stats import chi2 as _chi2

from shoal.geometry import classical_mds, multilaterate, reflect, rotation_matrix
from shoal.solve._fit import Fit, FitOptions, fit_window
from shoal.solve._kernels import accumulate_normal
from shoal.solve._result import CycleEstimate, Solution, with_move_report
from shoal.solve._speed import _pair_ranges, _placeable, choose_constellation
from shoal.solve._window import SensorNoise, _prior_root_eigh
from shoal.solve.epochs import Epochs
from shoal.solve.stepper import Stepper

__all__ = ["AutoOptions", "HeadingCycleEstimate", "HeadingOptions", "HeadingWindow", "cluster_configurations",
           "make_heading_window", "multistart", "solve_heading", "window_from_arrays"]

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
        softest deformation (:func:`soft_deformation`: the one the start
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
    sigma_range_m, sigma_depth_m, sigma_heading_deg : float
        Sensor noise (range, depth meter, compass), std.
    range_scale_frac : float
        Range error proportional to the range (sound speed), std fraction.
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
        (:func:`cross_track_covariance`); ``cross_sigma_mps`` is then the
        independent part.  False: independent ``cross_sigma_mps`` per interval.
    compass_bias_deg : float
        Std of a robot's constant compass bias (the simulator's 0.5 deg).
    nominal_speed_mps : float
        Speed at which a heading error becomes a cross-track speed in that prior.
    speed_change_sigma_mps : float
        ``"along"``: prior std of a robot's speed change from one interval to
        the next (the simulator's flocking robots: 0.095 m/s measured); 0
        disables the prior.  It keeps the speed of a robot with few ranges
        in an interval from wandering within its bounds.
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
        neighbours align their velocities, :func:`flocking_score`); ranking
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
        of the cycle leaving it as a prior (:func:`marginal_prior`), both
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
        ``unresolved`` and its ``robot_reason`` says why (inf: always placed,
        as Method 1 places it).  1 m: Method 2's carried speeds are poor (the
        fit's speed of a robot's last interval can be 0.3 m/s off), so a
        robot carried for long is metres off; its sigma says so, but a row
        reported ``unique`` that far off reads as a wrong commit (the
        intermittent preset, seeds 1-2: with no limit 82-86 carried rows at
        2-3.8 m per axis, 21 % of the committed robot-cycles more than 3 m
        off; at 1 m, 19-20 rows at 0.8-1.0 m and no cycle 3 m off from them).
    extrapolation : SensorNoise
        Only its ``extrapolation_*`` fields are read: the motion a robot's
        track misses, growing with the time since its last placement
        (:func:`~shoal.solve.epochs.extrapolation_covariance_m2`), for a robot
        not ranged lately and placed from its track (as Method 1 places it;
        :class:`HeadingStepper`).  The defaults are Method 1's.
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
    sigma_range_m: float = 0.1
    sigma_depth_m: float = 0.05
    sigma_heading_deg: float = 2.0
    range_scale_frac: float = 0.003
    cross_sigma_mps: float = 0.02
    correlated_cross_track: bool = True
    compass_bias_deg: float = 0.5
    nominal_speed_mps: float = 0.6
    speed_change_sigma_mps: float = 0.15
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
    carry_max_sigma_m: float = 1.0
    extrapolation: SensorNoise = field(default_factory=SensorNoise)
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
        positive = ("v_max_mps", "sigma_range_m", "sigma_depth_m", "sigma_heading_deg", "nominal_speed_mps",
                    "bound_tol_mps", "cluster_tol_m", "commit_extent_m", "consistency_tol_m")
        for name in positive + ("range_scale_frac", "cross_sigma_mps", "compass_bias_deg", "speed_change_sigma_mps",
                                "max_rotation_std_deg", "max_rotation_shift_m", "min_motion_m", "close_robots_m"):
            v = getattr(self, name)
            if not _is_real(v):
                raise TypeError(f"The {name!r} parameter of solve must be a number. Got {v!r} instead.")
            if not (np.isfinite(v) and (v > 0 if name in positive else v >= 0)):
                raise ValueError(f"The {name!r} parameter of solve must be a finite number "
                                 f"{'> 0' if name in positive else '>= 0'}. Got {v!r} instead.")
        if not (_is_real(self.carry_max_sigma_m) and self.carry_max_sigma_m >= 0):
            raise ValueError("The 'carry_max_sigma_m' parameter of solve must be a number >= 0 (inf: no limit). "
                             f"Got {self.carry_max_sigma_m!r} instead.")
        if not isinstance(self.extrapolation, SensorNoise):
            raise TypeError("The 'extrapolation' parameter of solve must be a SensorNoise. "
                            f"Got {self.extrapolation!r} instead.")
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


def _is_real(v) -> bool:
    """A real number (numpy scalars included), not a bool."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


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


# ---------------------------------------------------------------------------------------
# the window problem


@dataclass(frozen=True)
class HeadingWindow:
    """Arrays of one Method-2 window (local robot indices ``0..n-1``).

    Full parameter vector ``theta``: ``X`` (n, 2) then ``U`` (n, M, 2); the
    free entries (``free``) form ``x``.  Residual rows: ranges, then priors
    (cross-track, speed change), then hinge rows (inequality constraints,
    zero when satisfied).  ``Bf[i, m, c]`` is the displacement of unit ``U[i,
    m, c]`` over interval ``m``; ``Ba[r, c]`` / ``Bb[r, c]`` the same from the
    interval start to range ``r``'s time at its receiver / transmitter.
    """

    robots: np.ndarray
    origin: int
    nodes_t: np.ndarray
    cycles: tuple
    model: str
    gid: np.ndarray
    a: np.ndarray
    b: np.ndarray
    ma: np.ndarray
    mb: np.ndarray
    Ba: np.ndarray          # (R, 2, 2)
    Bb: np.ndarray          # (R, 2, 2)
    r: np.ndarray
    dz: np.ndarray
    sig_r: np.ndarray
    rcycle: np.ndarray
    Bf: np.ndarray          # (n, M, 2, 2)
    heading_rad: np.ndarray  # (n, M) interval-mean heading
    free: np.ndarray        # (n_theta,) bool
    prior_col: np.ndarray   # (Np,) full column of a Gaussian prior row on U (cross-track)
    prior_sig: np.ndarray
    sc_cols: np.ndarray     # (Ns, 2) full columns (a, b): prior on theta[b] - theta[a] (speed change)
    sc_sig: float
    hin_col: np.ndarray     # (Nh,) full columns of hinge rows
    hin_bound: np.ndarray
    hin_sign: np.ndarray    # +1: theta <= bound (upper), -1: theta >= bound (lower)
    hin_sig: float
    v_max: float
    xt_cols: np.ndarray = None      # (n M, M) cross-track prior rows, correlated within a robot: columns
    xt_vals: np.ndarray = None      # (n M, M) and values (rows of C_i^-1/2)
    xt_var0: np.ndarray = None      # (n,) prior variance of each robot's first cross-track speed (m^2/s^2)
    pr_cols: np.ndarray = None      # (Kp,) full columns of the fixed-lag prior (first-node X, first speed)
    pr_L: np.ndarray = None         # (Kr, Kp) square root of its information
    pr_mu: np.ndarray = None        # (Kp,) its mean

    # -- sizes -----------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.robots)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_t)

    @property
    def M(self) -> int:
        return len(self.nodes_t) - 1

    @property
    def n_ranges(self) -> int:
        return len(self.r)

    @property
    def n_theta(self) -> int:
        return 2 * self.n + 2 * self.n * self.M

    @property
    def n_x(self) -> int:
        return int(self.free.sum())

    @property
    def n_obs(self) -> int:
        """Rows that are observations (ranges, priors); hinge rows are inequalities."""
        return self.n_ranges + len(self.prior_col) + self.n_xt + len(self.sc_cols) + self.n_pr

    @property
    def n_xt(self) -> int:
        """Rows of the correlated cross-track prior (0 when none)."""
        return 0 if self.xt_cols is None else len(self.xt_cols)

    @property
    def n_pr(self) -> int:
        """Rows of the fixed-lag prior (0 when none)."""
        return 0 if self.pr_L is None else len(self.pr_L)

    def with_prior(self, cols: np.ndarray, L: np.ndarray, mu: np.ndarray) -> "HeadingWindow":
        """This window with the prior ``|L (theta[cols] - mu)|^2`` (see :func:`carry_prior`)."""
        return replace(self, pr_cols=np.asarray(cols, np.int64), pr_L=np.asarray(L, float),
                       pr_mu=np.asarray(mu, float))

    @property
    def n_res(self) -> int:
        return self.n_obs + len(self.hin_col)

    # -- parameters --------------------------------------------------------------------
    def colmap(self) -> np.ndarray:
        cm = np.full(self.n_theta, -1, np.int64)
        cm[self.free] = np.arange(self.n_x)
        return cm

    def theta(self, x: np.ndarray) -> np.ndarray:
        th = np.zeros(self.n_theta)
        th[self.free] = x
        return th

    def split(self, th: np.ndarray):
        n, M = self.n, self.M
        return th[:2 * n].reshape(n, 2), th[2 * n:].reshape(n, M, 2)

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float) - np.asarray(X, float)[self.origin]
        return np.concatenate([X.ravel(), np.asarray(U, float).ravel()])[self.free]

    def unpack(self, x: np.ndarray):
        """Node positions (n, n_nodes, 2) and motion unknowns U (n, M, 2) from ``x``."""
        X, U = self.split(self.theta(x))
        return self.node_positions(X, U), U

    def node_positions(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        step = np.einsum("imc,imcd->imd", U, self.Bf)                    # (n, M, 2)
        P = np.empty((self.n, self.n_nodes, 2))
        P[:, 0] = X
        P[:, 1:] = X[:, None, :] + np.cumsum(step, axis=1)
        return P

    def _ends(self, X, U):
        P = self.node_positions(X, U)
        pa = P[self.a, self.ma] + np.einsum("rc,rcd->rd", U[self.a, self.ma], self.Ba)
        pb = P[self.b, self.mb] + np.einsum("rc,rcd->rd", U[self.b, self.mb], self.Bb)
        return pa, pb

    def residuals(self, x: np.ndarray) -> np.ndarray:
        th = self.theta(x)
        X, U = self.split(th)
        pa, pb = self._ends(X, U)
        d = pa - pb
        rho = np.sqrt(np.sum(d * d, axis=1) + self.dz * self.dz)
        out = [(rho - self.r) / self.sig_r, th[self.prior_col] / self.prior_sig]
        if self.n_xt:
            out.append(np.sum(th[self.xt_cols] * self.xt_vals, axis=1))
        if len(self.sc_cols):
            out.append((th[self.sc_cols[:, 1]] - th[self.sc_cols[:, 0]]) / self.sc_sig)
        if self.n_pr:
            out.append(self.pr_L @ (th[self.pr_cols] - self.pr_mu))
        v = th[self.hin_col]
        out.append(np.maximum(0.0, self.hin_sign * (v - self.hin_bound)) / self.hin_sig)
        return np.concatenate(out)

    def _range_block(self, th: np.ndarray):
        X, U = self.split(th)
        pa, pb = self._ends(X, U)
        d = pa - pb
        rho = np.sqrt(np.sum(d * d, axis=1) + self.dz * self.dz)
        g = d / (np.maximum(rho, 1e-9) * self.sig_r)[:, None]          # (R, 2)
        R, M, n = self.n_ranges, self.M, self.n
        cols, vals = [], []
        mm = np.arange(M)
        for end, mend, Bend, sgn in ((self.a, self.ma, self.Ba, 1.0), (self.b, self.mb, self.Bb, -1.0)):
            cols.append(np.stack([2 * end, 2 * end + 1], axis=1))
            vals.append(sgn * g)
            # U[end, m', c]: full basis before the end's interval, partial in it, 0 after
            Bsel = self.Bf[end]                                              # (R, M, 2, 2)
            before = (mm[None, :] < mend[:, None])[:, :, None, None]
            at = (mm[None, :] == mend[:, None])[:, :, None, None]
            B = np.where(before, Bsel, 0.0) + np.where(at, Bend[:, None], 0.0)
            v = sgn * np.einsum("rmcd,rd->rmc", B, g)                        # (R, M, 2)
            c = 2 * n + (end[:, None, None] * M + mm[None, :, None]) * 2 + np.arange(2)[None, None, :]
            cols.append(c.reshape(R, -1))
            vals.append(v.reshape(R, -1))
        return np.concatenate(cols, axis=1), np.concatenate(vals, axis=1)

    def normal_equations(self, x: np.ndarray, e: np.ndarray, w: np.ndarray):
        """``(J^T W J, J^T W e)`` (dense, size n_x) from row blocks (numba kernel)."""
        th = self.theta(x)
        cm = self.colmap()
        H = np.zeros((self.n_x, self.n_x))
        g = np.zeros(self.n_x)
        R = self.n_ranges
        c, v = self._range_block(th)
        cc = cm[c]
        accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, v, 0.0), w[:R], e[:R])
        o = R
        npr = len(self.prior_col)
        if npr:
            cc = cm[self.prior_col][:, None]
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, 1.0 / self.prior_sig[:, None], 0.0),
                              w[o:o + npr], e[o:o + npr])
            o += npr
        if self.n_xt:
            cc = cm[self.xt_cols]
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, self.xt_vals, 0.0),
                              w[o:o + self.n_xt], e[o:o + self.n_xt])
            o += self.n_xt
        ns = len(self.sc_cols)
        if ns:
            cc = cm[self.sc_cols]
            vv = np.tile([-1.0 / self.sc_sig, 1.0 / self.sc_sig], (ns, 1))
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, vv, 0.0), w[o:o + ns], e[o:o + ns])
            o += ns
        if self.n_pr:
            cc = cm[self.pr_cols]
            f = cc >= 0
            L = self.pr_L[:, f]
            wr = w[o:o + self.n_pr]
            H[np.ix_(cc[f], cc[f])] += (L * wr[:, None]).T @ L
            g[cc[f]] += L.T @ (wr * e[o:o + self.n_pr])
            o += self.n_pr
        nh = len(self.hin_col)
        if nh:
            active = e[o:o + nh] > 0
            cc = cm[self.hin_col][:, None]
            vv = np.where(active, self.hin_sign / self.hin_sig, 0.0)[:, None]
            accumulate_normal(H, g, np.maximum(cc, 0), np.where(cc >= 0, vv, 0.0), w[o:o + nh], e[o:o + nh])
        return H, g

    def jacobian_dense(self, x: np.ndarray) -> np.ndarray:
        """Dense Jacobian of :meth:`residuals` (tests: checked against finite differences)."""
        th = self.theta(x)
        cm = self.colmap()
        e = self.residuals(x)
        J = np.zeros((self.n_res, self.n_x))
        c, v = self._range_block(th)
        for r in range(self.n_ranges):
            for cj, vj in zip(c[r], v[r]):
                if cm[cj] >= 0:
                    J[r, cm[cj]] += vj
        o = self.n_ranges
        for k, cj in enumerate(self.prior_col):
            if cm[cj] >= 0:
                J[o + k, cm[cj]] = 1.0 / self.prior_sig[k]
        o += len(self.prior_col)
        for k in range(self.n_xt):
            for cj, vj in zip(self.xt_cols[k], self.xt_vals[k]):
                if cm[cj] >= 0:
                    J[o + k, cm[cj]] += vj
        o += self.n_xt
        for k, (ca, cb) in enumerate(self.sc_cols):
            if cm[ca] >= 0:
                J[o + k, cm[ca]] -= 1.0 / self.sc_sig
            if cm[cb] >= 0:
                J[o + k, cm[cb]] += 1.0 / self.sc_sig
        o += len(self.sc_cols)
        for k in range(self.n_pr):
            for cj, vj in zip(self.pr_cols, self.pr_L[k]):
                if cm[cj] >= 0:
                    J[o + k, cm[cj]] += vj
        o += self.n_pr
        for k, cj in enumerate(self.hin_col):
            if e[o + k] > 0 and cm[cj] >= 0:
                J[o + k, cm[cj]] = self.hin_sign[k] / self.hin_sig
        return J

    def range_mask(self, keep_ranges: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(keep_ranges, bool), np.ones(self.n_res - self.n_ranges, bool)])

    # -- linear maps -------------------------------------------------------------------
    def last_node_map(self) -> np.ndarray:
        """A (2n, n_x): last-node positions ``P[:, -1].ravel() = A x`` (positions are linear in x)."""
        A = np.zeros((2 * self.n, self.n_theta))
        for i in range(self.n):
            for d in range(2):
                A[2 * i + d, 2 * i + d] = 1.0
                base = 2 * self.n + i * self.M * 2
                A[2 * i + d, base:base + 2 * self.M] = self.Bf[i, :, :, d].ravel()
        return A[:, self.free]

    def speeds(self, U: np.ndarray) -> np.ndarray:
        """Speed through water per robot and interval (m/s), shape (n, M)."""
        if self.model == "along":
            return np.sqrt(U[..., 0] ** 2 + U[..., 1] ** 2)
        return np.linalg.norm(U, axis=-1)


def _ucol(n: int, M: int) -> np.ndarray:
    """Full column of ``U[i, m, c]``, shape (n, M, 2)."""
    return 2 * n + (np.arange(n)[:, None, None] * M + np.arange(M)[None, :, None]) * 2 + np.arange(2)[None, None, :]


def marginal_prior(win: HeadingWindow, x: np.ndarray, keep: np.ndarray):
    """Information left on the second node (and the next speed) by dropping the window's first cycle.

    Fixed-lag smoothing, as Method 1's :func:`shoal.solve._window.marginal_prior`:
    the rows that touch only the first interval -- its cycle's ranges, its
    cross-track priors and active speed bounds, the speed-change prior
    between intervals 0 and 1, and this window's own prior -- are
    linearised at ``x`` and kept as a Gaussian prior on the second node's
    positions ``X'`` and (``along`` model) the second interval's speed ``s_1``,
    after the first interval's motion ``U[:, 0]`` is marginalised out (Schur
    complement).  So the rotation information and the speed continuity
    survive the window.  Computed without a gauge (invariant to a common
    translation).

    Returns
    -------
    robots : ndarray of int, shape (n,)
        Global robot indices.
    Lam : ndarray, shape (3n, 3n) or (2n, 2n)
        Information on ``(X'_i north, X'_i east)`` per robot, then ``s_1`` per
        robot when the model has a speed (1/m^2, s^2/m^2).
    mu : ndarray, same length
        The mean: ``X'`` relative to the origin (m), ``s_1`` (m/s).
    """
    n, M = win.n, win.M
    th = win.theta(x)
    X, U = win.split(th)
    full = replace(win, free=np.ones(win.n_theta, bool))
    uc = _ucol(n, M)
    u0 = uc[:, 0, :].ravel()
    rows = np.zeros(win.n_res, bool)
    R = win.n_ranges
    rows[:R] = (win.rcycle == win.cycles[0]) & (win.ma == 0) & (win.mb == 0) & np.asarray(keep, bool)
    o = R
    rows[o:o + len(win.prior_col)] = np.isin(win.prior_col, u0)
    o += len(win.prior_col) + win.n_xt        # correlated cross-track rows: e_0's marginal, below
    if len(win.sc_cols):
        rows[o:o + len(win.sc_cols)] = np.isin(win.sc_cols[:, 0], u0)
    o += len(win.sc_cols)
    rows[o:o + win.n_pr] = True
    o += win.n_pr
    rows[o:] = np.isin(win.hin_col, u0)
    H, _ = full.normal_equations(th, full.residuals(th), rows.astype(float))
    if win.n_xt:
        c0 = uc[:, 0, 1]
        H[c0, c0] += 1.0 / win.xt_var0
    speed = win.model == "along" and M > 1
    kx = np.arange(2 * n)
    ks = uc[:, 1, 0] if speed else np.zeros(0, np.int64)
    keepc = np.concatenate([kx, ks])
    sel = np.concatenate([keepc, u0])
    Hs = H[np.ix_(sel, sel)]
    # X = X' - sum_c U0[i, c] Bf[i, 0, c, :]: change of variables to (X', s_1, U0)
    T = np.eye(len(sel))
    nk = len(keepc)
    for i in range(n):
        for c in range(2):
            T[2 * i:2 * i + 2, nk + 2 * i + c] = -win.Bf[i, 0, c, :]
    Hs = T.T @ Hs @ T
    Hkk, Hku, Huu = Hs[:nk, :nk], Hs[:nk, nk:], Hs[nk:, nk:]
    reg = 1e-9 * max(float(np.trace(Huu)) / max(len(Huu), 1), 1e-12)
    Lam = Hkk - Hku @ np.linalg.solve(Huu + reg * np.eye(len(Huu)), Hku.T)
    P = win.node_positions(X, U)
    mu = np.concatenate([(P[:, 1] - P[win.origin, 1]).ravel(), U[:, 1, 0] if speed else np.zeros(0)])
    return win.robots.copy(), 0.5 * (Lam + Lam.T), mu


def prior_for(new: HeadingWindow, robots: np.ndarray, Lam: np.ndarray, mu: np.ndarray) -> HeadingWindow:
    """``new`` with a prior from :func:`marginal_prior` mapped onto its robots.

    Robots of the prior missing from ``new`` are marginalised out; robots of
    ``new`` without one get none.  The speed part is used only when both
    carry it.  The translation null space is dropped (the origin is fixed).
    """
    n_old = len(robots)
    has_s = len(mu) == 3 * n_old
    gl = {int(g): i for i, g in enumerate(new.robots)}
    common = [(j, gl[int(g)]) for j, g in enumerate(robots) if int(g) in gl]
    if len(common) < 2:
        return new
    old_i = np.array([j for j, _ in common])
    new_i = np.array([i for _, i in common])
    keep = [np.stack([2 * old_i, 2 * old_i + 1], axis=1).ravel()]
    cols = [np.stack([2 * new_i, 2 * new_i + 1], axis=1).ravel()]
    use_s = has_s and new.model == "along" and new.M >= 1
    if use_s:
        keep.append(2 * n_old + old_i)
        cols.append(_ucol(new.n, new.M)[new_i, 0, 0])
    keep = np.concatenate(keep)
    drop = np.setdiff1d(np.arange(len(mu)), keep)     # robots not in ``new`` (and unused speeds)
    A = Lam[np.ix_(keep, keep)]
    if drop.size:
        Ld = Lam[np.ix_(drop, drop)]
        reg = 1e-9 * max(float(np.trace(Ld)) / len(Ld), 1e-12)
        A = A - Lam[np.ix_(keep, drop)] @ np.linalg.solve(Ld + reg * np.eye(len(Ld)), Lam[np.ix_(drop, keep)])
    m = mu[keep].copy()
    o_old = {int(g): j for j, g in enumerate(robots)}.get(int(new.robots[new.origin]))
    if o_old is None:
        return new
    nx = 2 * len(old_i)
    m[:nx] = (mu[:2 * n_old].reshape(n_old, 2)[old_i] - mu[:2 * n_old].reshape(n_old, 2)[o_old]).ravel()
    L, _ = _prior_root_eigh(0.5 * (A + A.T))   # Method 1's general square root (eigenvalues above 1e-9 of the largest)
    return new.with_prior(np.concatenate(cols), L, m)


def carry(old: HeadingWindow, fit: "Fit", new: HeadingWindow) -> HeadingWindow:
    """``new`` with the information of ``old`` that it does not hold itself (fixed-lag smoothing).

    Same first cycle: ``old``'s own prior, if any, carries over unchanged;
    first cycle moved on by one: :func:`marginal_prior` of ``old``; else none.
    """
    if new.cycles[0] == old.cycles[0]:
        if old.n_pr and np.array_equal(old.robots, new.robots) and old.model == new.model:
            cols = old.pr_cols.copy()
            if old.M != new.M:   # speed columns move with the number of intervals
                nx = 2 * old.n
                isx = cols < nx
                i, r = np.divmod(cols[~isx] - nx, 2 * old.M)
                m, c = np.divmod(r, 2)
                cols[~isx] = _ucol(new.n, new.M)[i, m, c]
            return new.with_prior(cols, old.pr_L, old.pr_mu)
        return new
    if new.cycles[0] == old.cycles[0] + 1 and old.M >= 1:
        return prior_for(new, *marginal_prior(old, fit.x, fit.keep))
    return new


def _bases(model: str, psi_fn, robots_local, t_from: np.ndarray, t_to: np.ndarray, n_sub: int = 8):
    """Integrated unit vectors from ``t_from`` to ``t_to`` (per row), shape (R, 2 [c], 2 [axis]).

    ``psi_fn(i, t)``: heading (rad) of local robot ``i`` at times ``t``.
    """
    R = len(t_from)
    out = np.zeros((R, 2, 2))
    if model == "sign":
        dt = t_to - t_from
        out[:, 0, 0] = dt
        out[:, 1, 1] = dt
        return out
    s = (np.arange(n_sub) + 0.5) / n_sub
    for i in np.unique(robots_local):
        sel = robots_local == i
        tt = t_from[sel, None] + (t_to - t_from)[sel, None] * s[None, :]
        psi = psi_fn(int(i), tt)
        w = ((t_to - t_from)[sel] / n_sub)[:, None]
        c, sn = np.cos(psi), np.sin(psi)
        out[sel, 0, 0] = np.sum(c * w, axis=1)
        out[sel, 0, 1] = np.sum(sn * w, axis=1)
        out[sel, 1, 0] = np.sum(-sn * w, axis=1)
        out[sel, 1, 1] = np.sum(c * w, axis=1)
    return out


def window_from_arrays(*, nodes_t, a, b, t_a, t_b, r, dz, sig_r, psi_fn, origin: int = 0, n: int,
                       opts: HeadingOptions = HeadingOptions(), robots=None, gid=None, rcycle=None,
                       cycles=(0, 0), sample_t=None) -> HeadingWindow:
    """A :class:`HeadingWindow` from raw arrays (local robot indices ``0..n-1``).

    Parameters
    ----------
    nodes_t : ndarray, shape (M + 1,)
        Node times (s).
    a, b : ndarray of int, shape (R,)
        Receiver and transmitter of each range.
    t_a, t_b : ndarray, shape (R,)
        When each end was where the range measures it (s).
    r, dz, sig_r : ndarray, shape (R,)
        Slant range, depth difference ``z_a - z_b`` and range std (m).
    psi_fn : callable
        ``psi_fn(i, t) -> heading (rad)`` of robot ``i`` at times ``t`` (array).
    sample_t : list of ndarray, optional
        Times of each robot's heading samples (s), the points ``psi_fn``
        interpolates: with them the cross-track prior is correlated as the
        compass noise makes it (:func:`cross_track_covariance`); without, it
        is diagonal (``cross_sigma_mps``).
    """
    nodes = np.asarray(nodes_t, float)
    M = len(nodes) - 1
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    t_a, t_b = np.asarray(t_a, float), np.asarray(t_b, float)

    def seg(t):
        return np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, M - 1)

    ma, mb = seg(t_a), seg(t_b)
    Ba = _bases(opts.model, psi_fn, a, nodes[ma], t_a)
    Bb = _bases(opts.model, psi_fn, b, nodes[mb], t_b)
    ii = np.repeat(np.arange(n), M)
    mmi = np.tile(np.arange(M), n)
    Bf = _bases(opts.model, psi_fn, ii, nodes[mmi], nodes[mmi + 1]).reshape(n, M, 2, 2)
    mid = 0.5 * (nodes[:-1] + nodes[1:])
    heading = np.array([psi_fn(i, mid) for i in range(n)]).reshape(n, M)
    n_theta = 2 * n + 2 * n * M
    ucol = (2 * n + (np.arange(n)[:, None, None] * M + np.arange(M)[None, :, None]) * 2
            + np.arange(2)[None, None, :])                                      # (n, M, 2)
    free = np.ones(n_theta, bool)
    free[2 * origin:2 * origin + 2] = False
    dt = np.diff(nodes)
    tol_heading = np.sin(2.0 * np.deg2rad(opts.sigma_heading_deg))
    if opts.model == "along":
        xt = None
        if opts.cross_sigma_mps > 0 and sample_t is not None and opts.correlated_cross_track:
            prior_col, prior_sig = np.zeros(0, np.int64), np.zeros(0)
            xc, xv, v0 = [], [], []
            for i in range(n):
                C = cross_track_covariance(nodes, sample_t[i], opts)
                Lc = np.linalg.cholesky(C)
                xv.append(sla.solve_triangular(Lc, np.eye(M), lower=True))     # rows of C^-1/2
                xc.append(np.tile(ucol[i, :, 1], (M, 1)))
                v0.append(C[0, 0])
            xt = (np.concatenate(xc), np.concatenate(xv), np.array(v0))
        elif opts.cross_sigma_mps > 0:
            prior_col = ucol[:, :, 1].ravel()
            prior_sig = np.full(len(prior_col), opts.cross_sigma_mps)
        else:
            free[ucol[:, :, 1].ravel()] = False
            prior_col, prior_sig = np.zeros(0, np.int64), np.zeros(0)
        sc = np.zeros((0, 2), np.int64)
        if opts.speed_change_sigma_mps > 0 and M > 1:
            sc = np.stack([ucol[:, :-1, 0].ravel(), ucol[:, 1:, 0].ravel()], axis=1)
        s_cols = ucol[:, :, 0].ravel()
        hin_col = np.concatenate([s_cols, s_cols])
        hin_bound = np.concatenate([np.zeros(len(s_cols)), np.full(len(s_cols), opts.v_max_mps)])
        hin_sign = np.concatenate([-np.ones(len(s_cols)), np.ones(len(s_cols))])
    else:
        xt = None
        prior_col, prior_sig = np.zeros(0, np.int64), np.zeros(0)
        sc = np.zeros((0, 2), np.int64)
        cols, bounds, signs = [], [], []
        for ax, f in ((0, np.cos), (1, np.sin)):
            comp = f(heading)                                                   # (n, M)
            c = ucol[:, :, ax]
            pos, neg = comp > tol_heading, comp < -tol_heading
            cols += [c[pos], c[neg]]
            bounds += [np.zeros(pos.sum()), np.zeros(neg.sum())]
            signs += [-np.ones(pos.sum()), np.ones(neg.sum())]
            cols += [c.ravel(), c.ravel()]                                      # |v_axis| <= v_max
            bounds += [np.full(c.size, opts.v_max_mps), np.full(c.size, -opts.v_max_mps)]
            signs += [np.ones(c.size), -np.ones(c.size)]
        hin_col, hin_bound, hin_sign = np.concatenate(cols), np.concatenate(bounds), np.concatenate(signs)
    r = np.asarray(r, float)
    return HeadingWindow(
        robots=np.arange(n) if robots is None else np.asarray(robots, np.int64), origin=int(origin),
        nodes_t=nodes, cycles=tuple(cycles), model=opts.model,
        gid=np.arange(len(r)) if gid is None else np.asarray(gid), a=a, b=b, ma=ma, mb=mb, Ba=Ba, Bb=Bb,
        r=r, dz=np.asarray(dz, float), sig_r=np.asarray(sig_r, float),
        rcycle=np.zeros(len(r), np.int64) if rcycle is None else np.asarray(rcycle),
        Bf=Bf, heading_rad=heading, free=free, prior_col=np.asarray(prior_col, np.int64),
        prior_sig=np.asarray(prior_sig, float), sc_cols=np.asarray(sc, np.int64),
        sc_sig=float(opts.speed_change_sigma_mps), hin_col=np.asarray(hin_col, np.int64),
        hin_bound=np.asarray(hin_bound, float), hin_sign=np.asarray(hin_sign, float),
        hin_sig=float(opts.bound_tol_mps), v_max=float(opts.v_max_mps),
        **({} if xt is None else dict(xt_cols=xt[0], xt_vals=xt[1], xt_var0=xt[2])))


def cross_track_covariance(nodes_t: np.ndarray, sample_t: np.ndarray, opts: HeadingOptions,
                           n_sub: int = 16) -> np.ndarray:
    """Prior covariance (m^2/s^2) of one robot's mean cross-track speeds over the intervals, (M, M).

    The heading between nodes is interpolated between compass samples, so a
    sample's noise (``sigma_heading_deg``) enters every interval its
    interpolation weight reaches (adjacent intervals share samples), and the
    robot's compass bias (``compass_bias_deg``) enters all of them alike.  At
    the speed ``nominal_speed_mps`` a heading error ``d`` is a cross-track
    speed ``v d``.  Plus an independent ``cross_sigma_mps`` per interval
    (turns between samples, model error):
    ``C = (v s_psi)^2 W W^T + (v s_b)^2 1 1^T + s_x^2 I``, with ``W[m, j]`` the
    mean over interval ``m`` of sample ``j``'s interpolation weight.
    The same where a movement vector's mean heading bends the curve
    (:func:`heading_series`): shrinking it there by the vector's own noise
    committed earlier and overconfidently (NEES 1.3-1.9 per axis against
    0.94, ``benchmarks/accept_move.py --case heading --seeds 2``).
    """
    nodes = np.asarray(nodes_t, float)
    M = len(nodes) - 1
    ts = np.asarray(sample_t, float)
    v = opts.nominal_speed_mps
    C = np.eye(M) * opts.cross_sigma_mps ** 2 + (v * np.deg2rad(opts.compass_bias_deg)) ** 2
    if ts.size and opts.sigma_heading_deg > 0:
        lo, hi = np.searchsorted(ts, nodes[0], "right") - 1, np.searchsorted(ts, nodes[-1], "left") + 1
        idx = np.arange(max(lo, 0), min(hi, len(ts) - 1) + 1)
        fr = (np.arange(n_sub) + 0.5) / n_sub
        tt = nodes[:-1, None] + np.diff(nodes)[:, None] * fr[None, :]             # (M, n_sub)
        W = np.zeros((M, len(idx)))
        for q, j in enumerate(idx):
            e = np.zeros(len(ts))
            e[j] = 1.0
            W[:, q] = np.interp(tt, ts, e).mean(axis=1)
        C = C + (v * np.deg2rad(opts.sigma_heading_deg)) ** 2 * (W @ W.T)
    return C


#: Points per interval of the heading curve between two compass samples a movement vector shapes.
_MOVE_POINTS = 8


def heading_series(ep: Epochs, i: int):
    """Times and unwrapped headings (rad) of robot ``i`` (global index), to interpolate linearly; empty when none.

    The compass samples, and where the robot's movement vector over the
    interval between two of them was used (:func:`shoal.solve.epochs.screen_moves`:
    its mean heading, or the direction of its displacement), the curve
    between them bends to that mean: ``psi(u) = (1 - u) h0 + u h1 + 6 (m -
    (h0 + h1) / 2) u (1 - u)`` at ``_MOVE_POINTS - 1`` points inside (``u``
    the fraction of the interval, ``m`` the vector's mean heading), whose
    mean over the interval is ``m``: the conditional mean of a deviation
    from the chord pinned at both samples, given its mean.
    """
    key = (i, "heading_only")
    if key not in ep._cache:
        sel = (ep.hb_robot == i) & np.isfinite(ep.heading_deg)
        t = ep.hb_t[sel]
        o = np.argsort(t)
        t, h = t[o], np.unwrap(np.deg2rad(ep.heading_deg[sel][o]))
        ep._cache[key] = _bend_to_moves(ep, np.flatnonzero(sel)[o], t, h)
    return ep._cache[key]


def _bend_to_moves(ep: Epochs, rows: np.ndarray, t: np.ndarray, h: np.ndarray):
    """The heading curve of :func:`heading_series` through samples ``(t, h)`` (heartbeat rows ``rows``)."""
    if ep.move_check is None or t.size < 2:
        return t, h
    used = ep.move_check[rows[1:], 0] == 1.0
    mv = ep.move[rows[1:]]
    starts = t[1:] - mv[:, 2]
    used &= np.abs(starts - t[:-1]) <= 1e-6 * np.maximum(1.0, np.abs(t[:-1]))   # the whole interval
    if not used.any():
        return t, h
    mean = np.where(np.isfinite(mv[:, 3]), np.deg2rad(mv[:, 3]), np.arctan2(mv[:, 1], mv[:, 0]))
    chord = 0.5 * (h[:-1] + h[1:])
    bump = 6.0 * (np.mod(mean - chord + np.pi, 2 * np.pi) - np.pi)
    u = np.arange(1, _MOVE_POINTS) / _MOVE_POINTS
    ts, hs = [t[:1]], [h[:1]]
    for k in range(len(t) - 1):
        if used[k]:
            ts.append(t[k] + u * (t[k + 1] - t[k]))
            hs.append((1 - u) * h[k] + u * h[k + 1] + bump[k] * u * (1 - u))
        ts.append(t[k + 1:k + 2])
        hs.append(h[k + 1:k + 2])
    return np.concatenate(ts), np.concatenate(hs)


def make_heading_window(ep: Epochs, robots: np.ndarray, origin: int, k0: int, k1: int,
                        opts: HeadingOptions = HeadingOptions(), exclude: np.ndarray | None = None) -> HeadingWindow:
    """The window problem for cycles ``k0..k1`` and the given robots (global indices).

    Raises
    ------
    ValueError
        If a robot of the problem never reports a heading.
    """
    robots = np.asarray(robots, np.int64)
    loc = np.full(ep.n_robots, -1, np.int64)
    loc[robots] = np.arange(len(robots))
    nodes = ep.boundaries[k0:k1 + 2]
    R = ep.ranges
    sel = (R.cycle >= k0) & (R.cycle <= k1) & (loc[R.rx] >= 0) & (loc[R.tx] >= 0)
    if exclude is not None:
        sel &= ~exclude
    gid = np.flatnonzero(sel)
    series = [heading_series(ep, int(g)) for g in robots]
    bad = [int(ep.ids[g]) for g, (t, _) in zip(robots, series) if t.size == 0]
    if bad:
        raise ValueError(f"method 'heading' needs a compass heading from every robot; robot(s) "
                         f"{', '.join(map(str, bad))} report none")

    def psi_fn(i, t):
        ts, h = series[i]
        return np.interp(t, ts, h)

    r = R.r[gid]
    dz = ep.depth(R.rx[gid], R.t_rx[gid]) - ep.depth(R.tx[gid], R.t_tx[gid])
    frac = np.clip(np.abs(dz) / np.maximum(r, 1e-6), 0, 1)
    sig_r = np.sqrt(opts.sigma_range_m ** 2 + 2 * (frac * opts.sigma_depth_m) ** 2
                    + (opts.range_scale_frac * r) ** 2)
    return window_from_arrays(nodes_t=nodes, a=loc[R.rx[gid]], b=loc[R.tx[gid]], t_a=R.t_rx[gid],
                              t_b=R.t_tx[gid], r=r, dz=dz, sig_r=sig_r, psi_fn=psi_fn,
                              origin=int(loc[origin]), n=len(robots), opts=opts, robots=robots, gid=gid,
                              rcycle=R.cycle[gid], cycles=(k0, k1),
                              sample_t=[np.sort(ep.hb_t[(ep.hb_robot == g) & np.isfinite(ep.heading_deg)])
                                        for g in robots])   # the compass samples, not the curve's points


# ---------------------------------------------------------------------------------------
# fitting, clustering, multi-start


def fit_heading(win: HeadingWindow, x0: np.ndarray, fopts: FitOptions, **kw) -> Fit:
    """:func:`fit_window` with the degrees of freedom counted without the hinge rows.

    ``fit_window`` counts every residual row; hinge rows are inequalities
    (zero when satisfied), so they add to chi-square when violated but not to
    the degrees of freedom (adapter: see the report on refactoring ``_fit``).
    """
    f = fit_window(win, x0, fopts, **kw)
    dof = int(f.keep.sum() + win.n_obs - win.n_ranges - win.n_x)
    lim = float(_chi2.ppf(1 - fopts.chi2_alpha, max(dof, 1)))
    n_rej = f.n_rejected
    passed = bool(dof > 0 and f.chi2 <= lim and n_rej <= fopts.max_reject_frac * max(win.n_ranges, 1))
    why = "ok" if passed else (f"chi-square {f.chi2:.1f} > {lim:.1f} (dof {dof})" if f.chi2 > lim else
                               f"{n_rej} of {win.n_ranges} ranges rejected" if dof > 0 else f"dof {dof}")
    return replace(f, dof=dof, chi2_limit=lim, passed=passed, message=why)


def last_node_config(win: HeadingWindow, fit: Fit) -> np.ndarray:
    """(n, 2) last-node positions relative to the origin."""
    return fit.P[:, -1] - fit.P[win.origin, -1]


def cluster_configurations(Q: np.ndarray, link_m: float) -> np.ndarray:
    """Single-linkage clusters of configurations, labels 0..k-1.

    Two configurations (shape (n, 2) each, relative to the origin) are linked
    when their RMS distance over robots is at most ``link_m``; clusters are the
    connected components.  Large inputs are first binned on a lattice of
    ``link_m / 4`` (the global search returns up to millions of grid points).

    Parameters
    ----------
    Q : ndarray, shape (N, n, 2)
    link_m : float

    Returns
    -------
    ndarray of int, shape (N,)
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    Q = np.asarray(Q, float)
    N = len(Q)
    if N == 0:
        return np.zeros(0, np.int64)
    n = Q.shape[1]
    F = Q.reshape(N, -1)
    rad = link_m * np.sqrt(n)
    if N > 2000:
        cell = link_m / 4.0
        keys = np.floor(F / cell).astype(np.int64)
        uk, inv = np.unique(keys, axis=0, return_inverse=True)
        pts = (uk + 0.5) * cell
        rad = rad + cell * np.sqrt(F.shape[1])     # bins: a link may be up to a cell diagonal longer
    else:
        pts, inv = F, np.arange(N)
    tree = cKDTree(pts)
    pairs = tree.query_pairs(rad, output_type="ndarray")
    m = len(pts)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m)) if len(pairs) else \
        coo_matrix((m, m))
    _, lab = connected_components(g, directed=False)
    lab = lab[np.ravel(inv)]
    # relabel in order of first appearance
    _, first = np.unique(lab, return_index=True)
    order = np.argsort(first)
    remap = np.empty(len(order), np.int64)
    remap[order] = np.arange(len(order))
    return remap[lab]


@dataclass
class Candidate:
    """A cluster of converged solutions: the best fit plus the cluster's spread."""

    fit: Fit
    members: list
    extent_m: float
    rotation_std: float = float("inf")
    prior_score: float = 0.0
    win: "HeadingWindow" = None


def _radius(q: np.ndarray) -> float:
    """RMS distance (m) of a configuration's robots from its origin (``q`` relative to the origin)."""
    ok = np.all(np.isfinite(q), axis=1)
    return float(np.sqrt(np.mean(np.sum(q[ok] ** 2, axis=1)))) if ok.any() else float("inf")


def _rms(a, b):
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    return float(np.sqrt(np.mean(np.sum((a[ok] - b[ok]) ** 2, axis=1)))) if ok.any() else float("inf")


def group_fits(win: HeadingWindow, fits: list[Fit], link_m: float) -> list[Candidate]:
    """Cluster fits by last-node configuration; best (lowest chi-square) first, with extents."""
    if not fits:
        return []
    Q = np.array([last_node_config(win, f) for f in fits])
    lab = cluster_configurations(Q, link_m)
    out = []
    for k in range(lab.max() + 1):
        idx = np.flatnonzero(lab == k)
        best = min(idx, key=lambda i: fits[i].chi2)
        ext = max((_rms(Q[i], Q[best]) for i in idx), default=0.0)
        out.append(Candidate(fits[best], [fits[i] for i in idx], ext))
    out.sort(key=lambda c: c.fit.chi2)
    return out


def rotation_std(win: HeadingWindow, fit: Fit) -> float:
    """Std (rad) of the rotation of the last-node configuration, from ``(J^T J)^-1``."""
    m = win.range_mask(fit.keep).astype(float)
    e = win.residuals(fit.x)
    H, _ = win.normal_equations(fit.x, e, m)
    q = last_node_config(win, fit)
    S = float(np.sum(q * q))
    if S <= 0:
        return float("inf")
    ga = np.column_stack([-q[:, 1], q[:, 0]]) / S
    ga[win.origin] -= ga.sum(axis=0)
    a = win.last_node_map().T @ ga.ravel()
    try:
        c = sla.cho_factor(H + 1e-12 * np.eye(len(H)) * max(np.trace(H), 1.0), check_finite=False)
        var = float(a @ sla.cho_solve(c, a, check_finite=False))
    except (np.linalg.LinAlgError, ValueError):
        return float("inf")
    return float(np.sqrt(var)) if var > 0 else float("inf")


def relative_covariance(win: HeadingWindow, fit: Fit) -> np.ndarray:
    """Covariance (m^2) of each robot's last-node position relative to the origin, (n, 2, 2)."""
    m = win.range_mask(fit.keep).astype(float)
    H, _ = win.normal_equations(fit.x, win.residuals(fit.x), m)
    A = win.last_node_map()
    out = np.full((win.n, 2, 2), np.nan)
    try:
        c = sla.cho_factor(H, check_finite=False)
        C = A @ sla.cho_solve(c, A.T, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return out
    C = C.reshape(win.n, 2, win.n, 2)
    o = win.origin
    for i in range(win.n):
        out[i] = C[i, :, i, :] + C[o, :, o, :] - C[i, :, o, :] - C[o, :, i, :]
    out[o] = 0.0
    return out


def last_motion(win: HeadingWindow, fit: Fit) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's motion unknowns over the window's last interval and their covariance.

    Returns
    -------
    U : ndarray, shape (n, 2)
        ``model="along"``: speed along the compass heading and cross-track
        speed; ``"sign"``: velocity (north, east); m/s.
    cov : ndarray, shape (n, 2, 2)
        Their covariance (m^2/s^2) from ``(J^T J)^-1`` of the ranges the fit
        kept and the priors, not the speed bounds: a speed the ranges hardly
        see sits at a bound, and its active hinge row (``bound_tol_mps``)
        would claim it known to a few cm/s.  0 for an unknown held fixed, NaN
        when the normal matrix is singular.
    """
    m = win.range_mask(fit.keep).astype(float)
    m[win.n_obs:] = 0.0                                          # the hinge rows
    H, _ = win.normal_equations(fit.x, win.residuals(fit.x), m)
    U = win.split(win.theta(fit.x))[1][:, -1].copy()
    cols = win.colmap()[_ucol(win.n, win.M)[:, -1, :]]          # (n, 2) columns of x, -1 where fixed
    out = np.zeros((win.n, 2, 2))
    sel = cols[cols >= 0]
    try:
        c = sla.cho_factor(H, check_finite=False)
        S = sla.cho_solve(c, np.eye(len(H))[:, sel], check_finite=False)[sel]
    except (np.linalg.LinAlgError, ValueError):
        return U, np.full((win.n, 2, 2), np.nan)
    at = np.full(cols.shape, -1, np.int64)
    at[cols >= 0] = np.arange(len(sel))
    for i in range(win.n):
        for a in range(2):
            for b in range(2):
                if at[i, a] >= 0 and at[i, b] >= 0:
                    out[i, a, b] = S[at[i, a], at[i, b]]
    return U, out


def initial_shape(ep: Epochs, win: HeadingWindow) -> np.ndarray:
    """Ranges-only shape at the window's first cycle (classical MDS), relative to the origin."""
    k0 = win.cycles[0]
    m, _ = _pair_ranges(ep, k0, k0)
    sub = m[np.ix_(win.robots, win.robots)]
    if np.any(~np.isfinite(sub)):
        m2, _ = _pair_ranges(ep, *win.cycles)
        sub = np.where(np.isfinite(sub), sub, m2[np.ix_(win.robots, win.robots)])
    if np.any(~np.isfinite(sub)):
        from scipy.sparse.csgraph import shortest_path
        sub = shortest_path(np.where(np.isfinite(sub), sub, 0.0), directed=False)
        sub[~np.isfinite(sub)] = 10.0
    X = classical_mds(sub)
    return X - X[win.origin]


def speed_patterns(n: int, opts: HeadingOptions) -> list:
    """The multi-start's speed guesses for a window of ``n`` robots, ``(n_rotations, speeds)`` pairs.

    Every window: ``opts.n_rotations`` rotations with each of ``opts.start_speeds_mps``
    for all robots alike.  A window of at most ``opts.small_window_robots`` robots
    also: ``opts.small_window_rotations`` rotations with every per-robot combination
    of ``opts.small_window_speeds_mps``, and ``opts.n_rotations`` rotations with each
    of ``opts.small_window_uniform_mps`` for all alike (``speeds`` has shape (n,), m/s).
    """
    out = [(opts.n_rotations, np.full(n, float(s))) for s in opts.start_speeds_mps]
    if 0 < n <= opts.small_window_robots and opts.small_window_speeds_mps:
        lv = np.asarray(opts.small_window_speeds_mps, float)
        grid = np.stack(np.meshgrid(*([lv] * n), indexing="ij"), axis=-1).reshape(-1, n)
        out += [(opts.small_window_rotations, g) for g in grid]
        out += [(opts.n_rotations, np.full(n, float(s))) for s in opts.small_window_uniform_mps]
    return out


def soft_deformation(X: np.ndarray, sigma_m: float) -> np.ndarray:
    """The start shape's least determined deformation, per range sigma, shape (n, 2) (m).

    The rigidity matrix ``J`` of every pairwise range of ``X`` (rows ``u_ij^T / sigma_m``
    at robots ``i`` and ``-u_ij^T / sigma_m`` at ``j``, ``u_ij`` the unit vector from
    ``j`` to ``i``; horizontal, as the start shape) has the rigid motions in its null
    space; among the other deformations the right singular vector of the smallest
    nonzero singular value ``s`` changes the ranges least.  Returned is that vector
    over ``s``: the deformation that changes the ranges by one sigma (root sum of
    squares).  Its sign is arbitrary.  Zeros for fewer than 3 robots or coincident
    robots.
    """
    X = np.asarray(X, float)
    n = len(X)
    if n < 3:
        return np.zeros_like(X)
    i, j = np.triu_indices(n, 1)
    d = X[i] - X[j]
    L = np.linalg.norm(d, axis=1)
    if np.any(L <= 1e-9):
        return np.zeros_like(X)
    u = d / L[:, None] / float(sigma_m)
    J = np.zeros((len(i), n, 2))
    J[np.arange(len(i)), i] = u
    J[np.arange(len(i)), j] = -u
    _, sv, Vt = np.linalg.svd(J.reshape(len(i), 2 * n))
    k = min(len(i), 2 * n - 3) - 1          # the last of the 2n - 3 deformation modes
    if k < 0 or sv[k] <= 1e-12 * sv[0]:
        return np.zeros_like(X)
    return Vt[k].reshape(n, 2) / sv[k]


def _flex(X: np.ndarray, v: np.ndarray, target: float) -> np.ndarray:
    """``X + t v``, ``t = 1`` unless the pairwise ranges' actual change (root sum of squares, m) at
    ``t = 1`` exceeds ``target``; then the smallest ``t`` in (0, 1) where it reaches ``target``
    (bisection).  ``v`` changes the ranges by ``target`` to first order; a near-collinear shape
    changes them to second order along ``v`` as well, and the linear deformation of one sigma
    can then be tens of metres (measured: up to 62 m in the 100 cases)."""
    i, j = np.triu_indices(len(X), 1)
    L0 = np.linalg.norm(X[i] - X[j], axis=1)

    def miss(t):
        Y = X + t * v
        return float(np.sqrt(np.sum((np.linalg.norm(Y[i] - Y[j], axis=1) - L0) ** 2)))

    if miss(1.0) <= target:
        return X + v
    lo, hi = 0.0, 1.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if miss(mid) < target else (lo, mid)
    return X + hi * v


def start_shapes(win: HeadingWindow, X0: np.ndarray, opts: HeadingOptions) -> list:
    """The first-node shapes the multi-start starts from: ``X0``, and for a small window the
    shapes deformed by ``opts.small_window_flex_sigmas`` (see :class:`HeadingOptions`) at the
    window's median range sigma, either way along :func:`soft_deformation`: that many sigmas to
    first order, never more than that many in the actual ranges (:func:`_flex`).  Each relative
    to the origin (m)."""
    X0 = np.asarray(X0, float)
    out = [X0]
    c = float(opts.small_window_flex_sigmas)
    if 0 < win.n <= opts.small_window_robots and c > 0 and len(win.sig_r):
        sig = float(np.median(win.sig_r))
        v = c * soft_deformation(X0, sig)
        for sg in (1.0, -1.0):
            Y = _flex(X0, sg * v, c * sig)
            if float(np.max(np.linalg.norm(Y - X0, axis=1))) >= opts.small_window_flex_min_m:
                out.append(Y - Y[win.origin])
    return out


def starts(win: HeadingWindow, X0: np.ndarray, opts: HeadingOptions):
    """The covering set of starts: start shape x reflection x rotation grid x speed guesses (x vectors).

    The start shapes are :func:`start_shapes`' (``X0``, deformed too in small windows), the
    speed guesses and their rotation grids :func:`speed_patterns`'.
    """
    out = []
    for S in start_shapes(win, X0, opts):
        for refl in (False, True):
            Y = reflect(S) if refl else S
            for n_rot, sp in speed_patterns(win.n, opts):
                for th in 2 * np.pi * np.arange(n_rot) / n_rot:
                    X = Y @ rotation_matrix(th).T
                    U = np.zeros((win.n, win.M, 2))
                    if win.model == "along":
                        U[..., 0] = sp[:, None]
                    else:
                        U[..., 0] = sp[:, None] * np.cos(win.heading_rad)
                        U[..., 1] = sp[:, None] * np.sin(win.heading_rad)
                    out.append(win.pack(X, U))
    return out


def multistart(win: HeadingWindow, x_starts, opts: HeadingOptions):
    """Every candidate: screen each start briefly, refine one per basin, cluster, chi-square.

    Returns
    -------
    passed : list of Candidate
        Clusters of solutions passing the chi-square test, best first.
    n_distinct : int
        Distinct converged solutions (passed or not).
    nfev : int
    """
    nfev = 0
    screened = []
    for x0 in x_starts:
        f = fit_heading(win, x0, opts.fit, max_iter=10, max_rounds=1)
        nfev += f.nfev
        screened.append(f)
    # one refinement per basin (tight linkage so that separate basins are not merged)
    Q = np.array([last_node_config(win, f) for f in screened])
    lab = cluster_configurations(Q, 0.25 * opts.cluster_tol_m)
    reps = [min(np.flatnonzero(lab == k), key=lambda i: screened[i].chi2) for k in range(lab.max() + 1)]
    # a start still 10x above the acceptance limit after screening is not refined (measured: such
    # starts never passed after refinement; 4x above did)
    reps = [i for i in reps if screened[i].chi2 <= 10.0 * screened[i].chi2_limit]
    fits = []
    for i in reps:
        f = settle_fit(win, fit_heading(win, screened[i].x, opts.fit), opts.fit)
        nfev += f.nfev
        fits.append(f)
    # grouped only now, after every fit has settled: a fit continued off a slope may join another's cluster
    passed = [f for f in fits if f.passed]
    return group_fits(win, passed, opts.cluster_tol_m), len(fits), nfev


def gauss_newton_step(win: HeadingWindow, fit: Fit, fopts: FitOptions, *, direction: bool = False):
    """``(decrement, step)`` of one full Gauss-Newton step at ``fit``.

    ``decrement = g^T H^-1 g``: the decrease of the objective (chi-square
    units) the step predicts, with ``H = J^T W J``, ``g = J^T W e`` of the
    fit's own objective (kept ranges, Huber weights at ``fopts.huber_k``, hinge
    and prior rows); ``step = max |H^-1 g|`` over the unknowns (m, m/s).  Both
    are zero at a stationary point.  On the slope of a flat valley the damped
    steps of Levenberg-Marquardt are tiny and its cost test stops the fit
    part-way down, while the full step still reaches down the valley (metres)
    and promises a decrease (``docs/method2.md``, global search).  ``H`` is
    regularised by ``1e-9`` of its diagonal, so a direction the data leave
    open (an undetermined rotation), along which the gradient vanishes,
    contributes nothing.  ``(inf, inf)`` when ``H`` cannot be factorised.
    ``direction=True``: ``(decrement, step, dx)`` with the step itself (``x - dx`` is the
    Gauss-Newton point; None when ``H`` cannot be factorised).
    """
    from shoal.solve._lsq import huber_weights
    e = win.residuals(fit.x)
    m = win.range_mask(fit.keep)
    w = huber_weights(e, fopts.huber_k) * m
    H, g = win.normal_equations(fit.x, e, w)
    d = np.diag(H).copy()
    d[d <= 0] = 1.0
    try:
        c = sla.cho_factor(H + np.diag(1e-9 * d), check_finite=False)
        dx = sla.cho_solve(c, g, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return (float("inf"), float("inf"), None) if direction else (float("inf"), float("inf"))
    dec, step = float(g @ dx), float(np.max(np.abs(dx), initial=0.0))
    if not (np.isfinite(dec) and np.isfinite(step)):
        dec, step, dx = float("inf"), float("inf"), None
    return (dec, step, dx) if direction else (dec, step)


def newton_decrement(win: HeadingWindow, fit: Fit, fopts: FitOptions) -> float:
    """The chi-square decrease one full Gauss-Newton step predicts at ``fit`` (:func:`gauss_newton_step`)."""
    return gauss_newton_step(win, fit, fopts)[0]


SETTLE_REL = 1e-7        # fraction of its chi-square a Gauss-Newton step may still promise at a minimum ...
SETTLE_ABS = 1e-10       # ... plus this (chi-square units): exact solutions have chi-square ~1e-20
SETTLE_MOVE = 1e-3       # or: a continuation moved no unknown by more than this (m, m/s)
SETTLE_ROUNDS = 30       # continuations of one refinement at most (was 4: in flat valleys fits still sliding after
                         # 4 were counted, 3-robot cases 6 and 68; settling them took up to 16, docs/method2.md) ...
SETTLE_ITER = 200        # ... of at most this many iterations each
SETTLE_LINE = 2.0 ** -np.arange(0, 21)   # fractions of the Gauss-Newton step tried when Levenberg-Marquardt is stuck


def _line_search(win: HeadingWindow, f: Fit, fopts: FitOptions):
    """A point down the Gauss-Newton direction from ``f`` with a lower objective, or None.

    Tried at the fractions ``SETTLE_LINE`` of the full step (1 down to 1e-6), the
    first that lowers the fit's objective (kept ranges, Huber at ``fopts.huber_k``,
    hinge and prior rows) wins; None also when that point moves no unknown by more
    than ``SETTLE_MOVE`` and lowers the objective by no more than
    ``SETTLE_REL * chi2 + SETTLE_ABS`` (numerical noise at a minimum).  Used where Levenberg-Marquardt stopped although
    the full step still promises a decrease: in a valley so flat that the
    Gauss-Newton step is tens of metres long, the damping has grown until the
    steps are below its step stop (measured, ``docs/method2.md``: the 3-robot
    case 3 of the equivalence run, a point at chi-square 0.054 promising 0.050,
    with a 49 m step, reported as a candidate 2.7 m from the 0.029 minimum).
    """
    from shoal.solve._lsq import _rho
    dec, _, dx = gauss_newton_step(win, f, fopts, direction=True)
    if dx is None or not dec > 0:
        return None
    m = win.range_mask(f.keep)
    c0 = _rho(win.residuals(f.x), fopts.huber_k, m)
    for t in SETTLE_LINE:
        x = f.x - t * dx
        c = _rho(win.residuals(x), fopts.huber_k, m)
        if np.isfinite(c) and c < c0 - 1e-12 * max(1.0, c0):
            small = t * float(np.max(np.abs(dx))) <= SETTLE_MOVE
            # a tiny move that still lowers the objective by more than rounding is a slope, not a minimum
            # (equivalence case 68: a point at chi-square 0.016 whose whole chi-square was its Newton
            # decrement, 10.6 m from the exact solution it slides to when continued)
            return None if small and c0 - c <= SETTLE_REL * f.chi2 + SETTLE_ABS else x
    return None


def settle_fit(win: HeadingWindow, f: Fit, fopts: FitOptions, rounds: int | None = None) -> Fit:
    """Continue a refinement until it is a local minimum: converged and stationary.

    Stationary: the full Gauss-Newton step promises at most ``SETTLE_REL * chi2 +
    SETTLE_ABS`` (:func:`newton_decrement`; relative, because on the floor of
    a valley of near-exact fits, chi-square 1e-5, a slope point has a
    decrement of 1e-5 too, and tight, because in a very flat valley a slope
    point 1.2 m from the minimum promised only 4e-6 of its chi-square).  A fit
    that is not is continued from its own solution by Levenberg-Marquardt
    without the relative cost-decrease stop (``ftol=0``; a step below 1e-4, no
    further descent or ``SETTLE_ITER`` iterations end it), on the fit's kept
    ranges, then re-fitted by :func:`fit_heading` (outlier verdicts,
    chi-square test); when that continuation moved no unknown by more than
    ``SETTLE_MOVE`` the fit is settled too.  The cost-decrease stop is what
    ends fits part-way down a flat valley: damped steps there are tiny and
    decrease the cost by less than 1e-4 relative (``docs/method2.md``).
    ``nfev`` of the returned fit counts every continuation.  A fit not settled
    after ``rounds`` continuations (default ``SETTLE_ROUNDS``, read at the
    call) is returned with ``converged=False`` and its message saying so (the
    caller decides; the multi-start still counts it when it passes).
    """
    from shoal.solve._lsq import levenberg_marquardt
    rounds = SETTLE_ROUNDS if rounds is None else int(rounds)
    nfev = f.nfev
    for k in range(rounds + 1):
        if f.converged and newton_decrement(win, f, fopts) <= SETTLE_REL * f.chi2 + SETTLE_ABS:
            return replace(f, nfev=nfev)
        if k == rounds:
            break
        r = levenberg_marquardt(win.residuals, None, f.x, normal=win.normal_equations, mask=win.range_mask(f.keep),
                                huber_k=fopts.huber_k, max_iter=SETTLE_ITER, xtol=1e-4, ftol=0.0)
        moved = float(np.max(np.abs(r.x - f.x), initial=0.0))
        f = fit_heading(win, r.x, fopts, keep=f.keep)
        nfev += r.nfev + f.nfev
        if f.converged and moved <= SETTLE_MOVE:
            # stuck: settled only when the Gauss-Newton direction does not descend either
            x = _line_search(win, f, fopts)
            nfev += len(SETTLE_LINE)
            if x is None:
                return replace(f, nfev=nfev)
            f = fit_heading(win, x, fopts, keep=f.keep)
            nfev += f.nfev
    return replace(f, nfev=nfev, converged=False, message=f.message + "; not settled")


def flocking_score(win: HeadingWindow, q: np.ndarray, x: np.ndarray | None = None) -> float:
    """Flocking prior: how unlike near neighbours move in a candidate (lower = likelier).

    In a flock, near robots align their velocities (Reynolds' alignment
    rule).  Headings alone cannot rank the usual ghosts: a rotated or
    mirrored configuration keeps every pairwise distance, so "alike headings
    close together" scores it the same as the truth.  The recovered speeds
    differ between candidates, though (a ghost turned by 180 deg needs
    speeds ``c - s``), so with ``x`` the score is the distance-weighted mean
    of ``|v_i - v_j|^2`` over pairs, ``v`` the last interval's velocity
    through water (m^2/s^2); without ``x``, the mean ``1 - cos`` of heading
    differences.  Weights ``exp(-d / median d)``.  Used only to rank
    candidates, never to reject one.
    """
    psi = win.heading_rad[:, -1]
    d = np.linalg.norm(q[:, None] - q[None], axis=2)
    iu = np.triu_indices(len(q), 1)
    dd = d[iu]
    if dd.size == 0:
        return 0.0
    w = np.exp(-dd / max(np.median(dd), 1e-6))
    if x is None:
        c = 1 - np.cos(psi[iu[0]] - psi[iu[1]])
    else:
        _, U = win.split(win.theta(x))
        if win.model == "along":
            v = U[:, -1, 0, None] * np.column_stack([np.cos(psi), np.sin(psi)])
        else:
            v = U[:, -1]
        c = np.sum((v[iu[0]] - v[iu[1]]) ** 2, axis=1)
    return float(np.sum(w * c) / np.sum(w))


# ---------------------------------------------------------------------------------------
# whole swarm


def _extend(ep: Epochs, cwin: HeadingWindow, cfit: Fit, fwin: HeadingWindow, opts: HeadingOptions):
    """Initial x of ``fwin`` (more robots, possibly fewer cycles) from a constellation fit.

    Constellation robots keep their positions at ``fwin``'s nodes and their
    speeds; every other robot is multilaterated at each cycle of ``fwin``
    against robots already placed (their positions at the ranges' times),
    and its speed initialised from consecutive fixes projected on its heading.
    Returns None when some robot cannot be placed.
    """
    n, M = fwin.n, fwin.M
    off = int(np.searchsorted(cwin.nodes_t, fwin.nodes_t[0] - 1e-9))
    Pc, Uc = cwin.unpack(cfit.x)
    X = np.full((n, 2), np.nan)
    U = np.zeros((n, M, 2))
    gl = {int(g): i for i, g in enumerate(fwin.robots)}
    placed = np.zeros(n, bool)
    for ci, g in enumerate(cwin.robots):
        j = gl[int(g)]
        X[j] = Pc[ci, off]
        U[j] = Uc[ci, off:off + M]
        placed[j] = True
    U[~placed, :, 0] = float(np.median(Uc[..., 0])) if fwin.model == "along" else 0.0

    def pos(rows, end):   # positions of the placed ends of range rows at their times (current X, U)
        P = fwin.node_positions(np.nan_to_num(X), U)
        m = fwin.ma[rows] if end == "a" else fwin.mb[rows]
        B = fwin.Ba[rows] if end == "a" else fwin.Bb[rows]
        rr = fwin.a[rows] if end == "a" else fwin.b[rows]
        return P[rr, m] + np.einsum("rc,rcd->rd", U[rr, m], B)

    for _ in range(n):
        progress = False
        for j in np.flatnonzero(~placed):
            fixes = []
            for m in range(M):
                sa = np.flatnonzero((fwin.a == j) & placed[fwin.b] & (fwin.ma == m))
                sb = np.flatnonzero((fwin.b == j) & placed[fwin.a] & (fwin.mb == m))
                if len(np.unique(np.r_[fwin.b[sa], fwin.a[sb]])) < 3:
                    fixes.append(None)
                    continue
                A = np.concatenate([pos(sa, "b"), pos(sb, "a")])
                rr = np.concatenate([fwin.r[sa], fwin.r[sb]])
                dz = np.concatenate([fwin.dz[sa], -fwin.dz[sb]])
                res = multilaterate(A, rr, sigma_m=0.1, depth_diff_m=dz, loss="huber", f_scale=2.5)
                fixes.append(res.position if np.all(np.isfinite(res.position)) else None)
            ok = [m for m, f in enumerate(fixes) if f is not None]
            if not ok:
                continue
            # fixes are mid-cycle positions: X from the first, speeds from differences
            psi = fwin.heading_rad[j]
            s0 = U[j, 0, 0]
            fix0 = fixes[ok[0]]
            X[j] = fix0 - (ok[0] + 0.5) * np.diff(fwin.nodes_t).mean() * s0 * np.array(
                [np.cos(psi[0]), np.sin(psi[0])])
            for m0, m1 in zip(ok[:-1], ok[1:]):
                d = (fixes[m1] - fixes[m0]) / (fwin.nodes_t[m1] - fwin.nodes_t[m0])
                for m in range(m0, m1):
                    if fwin.model == "along":
                        U[j, m, 0] = float(np.clip(d @ [np.cos(psi[m]), np.sin(psi[m])], 0, opts.v_max_mps))
                    else:
                        U[j, m] = d
            placed[j] = True
            progress = True
        if placed.all() or not progress:
            break
    if not placed.all():
        return None
    return fwin.pack(X, U)


# ---------------------------------------------------------------------------------------
# driver


def _prev_match(win: HeadingWindow, cand: "Candidate", prev) -> bool:
    """Is the candidate (at its node for the previous cycle's end) near a previous candidate?"""
    robots, rel, t_prev, tol = prev
    k = np.flatnonzero(np.isclose(win.nodes_t, t_prev))
    if not k.size:
        return True
    P = cand.fit.P
    q = P[:, k[0]] - P[win.origin, k[0]]
    gl = {int(g): i for i, g in enumerate(robots)}
    common = [(i, gl[int(g)]) for i, g in enumerate(win.robots) if int(g) in gl]
    if len(common) < 3:
        return True
    a = np.array([q[i] for i, _ in common])
    b = np.array([rel[j] for _, j in common])
    return _rms(a, b) <= tol


def _search(ep: Epochs, origin: int, k0: int, k: int, opts: HeadingOptions, prev, has_heading):
    """Every candidate of cycles ``k0..k``: constellation multi-start, whole-swarm extension, pruning.

    Returns ``(candidates, n_found, message, nfev, history_dropped)``; each
    candidate carries its window (the whole swarm's when it extends to it).
    """
    const = choose_constellation(ep, origin, k0, k, opts.constellation_size, allowed=has_heading)
    if len(const) < 3:
        return [], 0, f"constellation incomplete: origin has full ranges to only {len(const) - 1} robot(s)", 0, False
    cwin = make_heading_window(ep, const, origin, k0, k, opts)
    X0 = initial_shape(ep, cwin)
    passed, n_dist, nfev = multistart(cwin, starts(cwin, X0, opts), opts)
    for c in passed:
        c.win = cwin
    msg = "" if passed else f"no candidate passes the chi-square test ({n_dist} distinct solutions)"
    others = np.array(_placeable(ep, const, np.flatnonzero(has_heading), k0, k), np.int64)
    if opts.close_robots_m > 0 and others.size:
        tied = _ties(ep, k, const, others, opts.close_robots_m, k0)
        others = np.array(_placeable(ep, const, np.setdiff1d(others, list(tied)), k0, k), np.int64)
    if others.size and passed:
        # staged extension: a big swarm first tests every candidate with the first
        # ``extend_stage`` other robots of the placement order; only survivors are extended to all
        stages = [others]
        if 0 < opts.extend_stage < len(others):
            stages = [others[:opts.extend_stage], others]
        todo = passed[:opts.max_extend]
        for st in stages:
            robots = np.concatenate([const, st])
            full, keep_c = [], []
            fwin, base = None, None
            for c in todo:
                fwin, f, nf, x0 = _fit_swarm(ep, cwin, c.fit, robots, origin, k, opts, fwin, base)
                if base is not None and not (f is not None and f.passed):     # a poor carried start: place afresh
                    nfev += nf
                    fwin, f, nf, x0 = _fit_swarm(ep, cwin, c.fit, robots, origin, k, opts, fwin, None)
                if base is None and x0 is not None:
                    base = (c.fit, x0)
                nfev += nf
                if f is not None and f.passed:
                    full.append(Candidate(f, [f], c.extent_m, win=fwin))
                    keep_c.append(c)
            todo = keep_c
        extra = passed[opts.max_extend:]
        if full:
            fwin = full[0].win
            groups = group_fits(fwin, [c.fit for c in full], opts.cluster_tol_m)
            ext = {id(c.fit): c.extent_m for c in full}
            for g in groups:
                g.win = fwin
                g.extent_m = max(g.extent_m, max(ext[id(m)] for m in g.members))
            passed = groups + extra
        else:
            msg = "no constellation candidate extends to the whole swarm"
            passed = []
    n_found = len(passed)
    dropped = False
    if prev is not None and passed:
        kept = [c for c in passed if any(_prev_match(c.win, c, p) for p in prev)]
        if not kept:    # the preceding set missed these: keep them all (not committed this cycle)
            msg = (f"{n_found} candidate(s) fit but none is compatible with the preceding configurations; "
                   "the preceding ones are dropped")
            dropped = True
        else:
            passed = kept
    for c in passed:
        c.rotation_std = rotation_std(c.win, c.fit)
        if opts.flocking_prior:
            c.prior_score = flocking_score(c.win, last_node_config(c.win, c.fit), c.fit.x)
    if opts.flocking_prior:
        passed.sort(key=lambda c: c.prior_score)
    return passed, n_found, msg, nfev, dropped


def _ties(ep: Epochs, k: int, placed: np.ndarray, pool: np.ndarray, close_m: float, k0: int | None = None) -> dict:
    """The close-robots approximation (paper section 9): robots of ``pool`` tied to a close placed robot.

    A robot whose mean horizontal range to a robot of ``placed`` over cycles
    ``k0..k`` (default: cycle ``k`` alone) is below ``close_m`` is not solved
    for: it is reported at that robot's position, with an error bounded by
    the range, which does not grow with time while they stay close.  Each
    robot ties to its closest such robot.  Returns ``{robot: (partner, range_m)}``.
    """
    m, _ = _pair_ranges(ep, k if k0 is None else k0, k)
    placed = np.asarray(placed, np.int64)
    out = {}
    if placed.size == 0:
        return out
    for j in np.asarray(pool, np.int64):
        d = m[j, placed]
        if np.any(np.isfinite(d)):
            q = int(np.nanargmin(d))
            if d[q] < close_m:
                out[int(j)] = (int(placed[q]), float(d[q]))
    return out


def _fit_swarm(ep, cwin, cfit, robots, origin, k, opts, fwin=None, base=None):
    """Whole-swarm fit of one constellation candidate; returns ``(fwin, fit or None, nfev, x0)``.

    The first candidate's other robots are multilaterated (:func:`_extend`);
    with ``base = (cfit0, x0_0)`` from it, they are instead carried to this
    candidate by the rigid map (rotation, reflection) between the two
    constellation candidates' shapes at ``fwin``'s first node, as Method 1 does
    (one multilateration per search instead of one per candidate).
    """
    if fwin is None:
        k0 = max(cwin.cycles[0], k - opts.swarm_window + 1)
        fwin = make_heading_window(ep, robots, origin, k0, k, opts)
    x0 = _extend(ep, cwin, cfit, fwin, opts) if base is None else _transfer(cwin, base[0], cfit, fwin, base[1])
    if x0 is None:
        return fwin, None, 0, None
    f = fit_heading(fwin, x0, opts.fit)
    return fwin, f, f.nfev, x0


def _transfer(cwin: HeadingWindow, cfit0: Fit, cfit: Fit, fwin: HeadingWindow, x0_0: np.ndarray) -> np.ndarray:
    """Initial x of ``fwin`` for ``cfit`` from the one built for ``cfit0`` (rigid map between them)."""
    from shoal.geometry import rigid_align
    off = int(np.searchsorted(cwin.nodes_t, fwin.nodes_t[0] - 1e-9))
    a = cfit0.P[:, off] - cfit0.P[cwin.origin, off]
    b = cfit.P[:, off] - cfit.P[cwin.origin, off]
    tf = rigid_align(a, b, allow_reflection=True)
    X0, U0 = fwin.split(fwin.theta(x0_0))
    X = X0 @ tf.rotation.T + tf.translation
    U = U0.copy()
    if fwin.model == "sign":       # velocity components turn with the configuration
        U = U0 @ tf.rotation.T
    elif tf.reflected:             # a mirror image turns left-of-heading into right-of-heading
        U[..., 1] = -U[..., 1]
    Pc, Uc = cwin.unpack(cfit.x)
    gl = {int(g): i for i, g in enumerate(fwin.robots)}
    for ci, g in enumerate(cwin.robots):
        j = gl[int(g)]
        X[j] = Pc[ci, off]
        U[j] = Uc[ci, off:off + fwin.M]
    return fwin.pack(X, U)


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
    it (its prior, :func:`carry`).  Returns ``((win, fit), nfev)`` when the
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
    g = fit_heading(pwin, _shift_track(ep, pwin0, pfit0, pwin), opts.fit)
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
    motion the fit estimated for it then (:func:`last_motion`: its speed along
    the heading and cross-track over the last interval), the origin along its
    own at its latest estimate.  Its covariance is the last placement's, plus
    the error of those speeds times the heading integrals since (each robot's
    speed error taken as constant over the gap; the speed's variance is the
    fit's plus ``speed_change_sigma_mps ** 2``, one interval's change: the
    fit's alone was measured 7 sigma off a robot's next intervals on the
    intermittent preset), plus the extrapolation model
    (``opts.extrapolation``) for the speed changes further on; its reason
    says ``dead-reckoned since t=...``.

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

    def _extrapolation_noise(self) -> SensorNoise:
        return self.opts.extrapolation

    def _carry_start(self, i: int):
        """Nothing carried yet: the square roots of the motion's covariance integrated so far (robot, origin)."""
        return np.zeros((2, 2)), np.zeros((2, 2))

    def _carry_motion(self, ep: Epochs, i: int, t_from: float, t_to: float, p_from: np.ndarray, state):
        """Robot ``i`` carried from ``p_from`` at ``t_from`` to ``t_to``: each end along its heading at its motion.

        Robot ``i`` moves at the motion of its last placement, the origin at
        its latest (:attr:`_motion`), along the basis the window uses
        (:func:`_bases`: the integrals of the interpolated heading);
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
            f = fit_heading(fwin, _shift_track(ep, twin, tfit, fwin), opts.fit)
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
                    if opts.model == "along":   # the next interval's speed: the last one's and a change
                        C_last[:, 0, 0] += opts.speed_change_sigma_mps ** 2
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
