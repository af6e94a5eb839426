"""The sensors' noise and the dead reckoning's error: one model for the simulator, the solver and the bounds.

:class:`SensorNoise` says how far each measurement a robot sends is off (range,
depth, compass, speed log, movement vector) and how far a dead reckoning from
them drifts between heartbeats and past the last one.  The solver normalises
its residuals with it (``SpeedOptions.noise``), the Cramér-Rao bounds take the
same one (:mod:`shoal.eval.crlb`), and :meth:`shoal.sim.Scenario.sensor_noise`
gives the one that matches a simulated swarm's sensors.  Units: metres,
degrees, seconds; a ``*_frac`` is a fraction of a distance or speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoal._checks import is_real

__all__ = ["SensorNoise", "extrapolation_covariance_m2"]


@dataclass(frozen=True)
class SensorNoise:
    """Sensor noise the residuals are normalised with (defaults: the paper's robots).

    Attributes
    ----------
    range_noise_m : float
        Range noise, std, metres.
    depth_noise_m : float
        Depth meter noise, std, metres (enters the slant-range sigma).
    speed_noise_frac : float
        Speed log noise, std as a fraction of the speed.
    compass_noise_deg : float
        Compass noise, std, degrees.
    odo_frac : float
        Odometry model error as a fraction of the displacement (heading and
        speed change between the once-per-cycle samples; about 5 % for the
        simulator's flocking robots).
    odo_floor_m : float
        Odometry model error per cycle, std, metres.

        These, ``speed_noise_frac`` and ``compass_noise_deg`` are the error of an
        interval between nodes that the robot sampled once (a heartbeat with
        heading and speed), as in a TDMA cycle.  An interval it sampled ``n``
        times has ``1/n`` of that variance: the samples' noise averages, and
        the motion between samples that the dead reckoning misses shrinks with
        their spacing.  On the radio preset (1 Hz heartbeats, 4 s nodes:
        ``n = 4``; ``python benchmarks/accept_irregular.py --seeds 20
        --presets radio``) it takes the first commit of the late seeds 3, 9,
        11, 17 from 27.0-37.1 s to 8.6-17.1 s, and the window RMSE from 0.242
        to 0.166 m.  ``n`` counts at most
        ``odo_samples_max``.
    odo_samples_max : int
        The most samples an interval's odometry variance is divided among (4:
        what was measured).  A compass's error is correlated over seconds and
        a speed log's scale error not at all, so ten samples a second of one
        vehicle's navigation are not ten independent measurements.
    sigma_common_heading_deg : float
        Prior std (deg) of a heading error common to every robot in one
        interval (the flock turns together between the once-per-cycle compass
        samples).  A common heading error rotates every displacement alike,
        exactly like a rotation of the configuration, so it must be modelled
        or the rotation is overconfident; 0 disables it.
    range_scale_frac : float
        Range error proportional to the range, std as a fraction (an assumed
        sound speed 0.3 % off, e.g. 1500 vs 1505 m/s, scales every range).
    extrapolation_sigma_m, extrapolation_horizon_s, extrapolation_exponent, extrapolation_correlation : float
        The motion a robot's dead reckoning misses past its last heartbeat
        (:func:`shoal.noise.extrapolation_covariance_m2`): per-axis std
        ``extrapolation_sigma_m`` (m) at ``extrapolation_horizon_s`` (s) past
        it, growing with exponent ``extrapolation_exponent``, correlated
        ``extrapolation_correlation`` between robots.  The live estimate's
        covariance is inflated by it (each robot relative to the origin, whose
        own last heartbeat counts too); 0 disables.  The defaults are for the
        simulator's default flock: ``shoal.eval.crlb.calibrate_extrapolation``
        finds 0.22 m at 4 s, exponent 1.8, correlation 0.26 there (medians over
        50 seeds, ``benchmarks/bound_live.py``); the window's odometry sigma of
        the last interval covers part of it, and 0.14 m (with
        ``extrapolation_gain``) gives a mean normalised squared error per axis
        of 0.76 there and 1.14 on sparse60 (calibrated: 1;
        ``benchmarks/bound_live.py``, 4 seeds and 1 seed).  Refit them for other
        vehicles with ``calibrate_extrapolation`` on a log with truth.
    extrapolation_gain : float
        A robot's std at the horizon is at least this times how far its own
        extrapolations have missed lately (each recent heartbeat extrapolated
        to the next against the dead reckoning through both,
        :func:`shoal.solve.extrapolation.extrapolation_misses_m`): the live
        covariance follows a robot that turns and accelerates more than the
        flock the fixed model was fitted on, from its navigation alone.  0.65
        is the fixed model's share of what those misses measure on the default
        flock (0.14 m of 0.19-0.24 m, seeds 1-2:
        ``python benchmarks/extrapolation_misses.py``); it takes sparse60's wandering robots
        from a normalised squared error of 1.68 to 1.14 per axis, and its rows
        beyond 3.5 sigma from 6.5 % to 1.2 % (seed 1, 20 cycles).  0 keeps the
        fixed model alone.
    move_frac, move_floor_m : float
        The movement vector a robot sends (``Heartbeat.move``, its own
        compass and speed log integrated on board): its error as a fraction
        of its length and a floor (m), in the odometry's form: per axis
        ``sigma^2 = (move_frac^2 |D|^2 + move_floor_m^2) / 2`` over an interval
        the vectors cover (``|D|`` its displacement), the samples' model over
        the part they do not (:func:`make_window`).  0.03 and 0.03 m: the
        simulator's vectors are 0.04 m off per axis over 1.6 m intervals
        (default scenario) and 0.05 m over 2.4 m (sparse60).
    move_split : float
        Where a node cuts a vector at fraction ``u`` of its interval, the
        split between the two sides follows the samples' dead reckoning:
        ``move_split * u (1 - u)`` times the samples' odometry variance is
        added to each interval it bounds (0.4: the odometry's normalised
        error with the vectors equals that without, 0.7-0.8 per axis on
        sparse60, seeds 1-2; :meth:`shoal.solve.epochs.Epochs.move_split`).
    sigma_move_heading_deg : float
        Std (deg) of a heading-only vector's mean heading (a robot without a
        speed log), in the gate of :func:`shoal.solve.epochs.screen_moves`.
    move_gate_chi2 : float
        A vector farther from the dead reckoning of the robot's own samples
        than this chi-square (2 dof; 13.8: p = 0.001 for a Gaussian) is not
        used (:func:`shoal.solve.epochs.screen_moves`).  The samples' own
        error has heavier tails (sharp turns, hard accelerations between
        samples): 3-4 % of the healthy vectors of sparse60 and sparse200
        (seed 1) fall outside it and fall back to the samples.
    """

    range_noise_m: float = 0.1
    depth_noise_m: float = 0.05
    speed_noise_frac: float = 0.03
    compass_noise_deg: float = 2.0
    odo_frac: float = 0.05
    odo_floor_m: float = 0.15
    odo_samples_max: int = 4
    range_scale_frac: float = 0.003
    sigma_common_heading_deg: float = 2.0
    extrapolation_sigma_m: float = 0.14
    extrapolation_horizon_s: float = 4.0
    extrapolation_exponent: float = 1.8
    extrapolation_correlation: float = 0.26
    extrapolation_gain: float = 0.65
    move_frac: float = 0.03
    move_floor_m: float = 0.03
    move_split: float = 0.4
    sigma_move_heading_deg: float = 1.0
    move_gate_chi2: float = 13.8

    def __post_init__(self):
        def bad(name, need):
            return ValueError(f"SensorNoise.{name} must be {need}; got {getattr(self, name)!r}")
        def real(v):
            return is_real(v) and math.isfinite(v)
        for name in ("range_noise_m", "extrapolation_horizon_s", "extrapolation_exponent", "move_gate_chi2"):
            v = getattr(self, name)
            if not (real(v) and v > 0):
                raise bad(name, "a finite number > 0")
        for name in ("depth_noise_m", "speed_noise_frac", "compass_noise_deg", "odo_frac", "odo_floor_m",
                     "range_scale_frac", "sigma_common_heading_deg", "extrapolation_sigma_m", "extrapolation_gain",
                     "move_frac", "move_floor_m", "move_split", "sigma_move_heading_deg"):
            v = getattr(self, name)
            if not (real(v) and v >= 0):
                raise bad(name, "a finite number >= 0 (0: left out)")
        if not (real(self.odo_samples_max) and float(self.odo_samples_max).is_integer() and self.odo_samples_max >= 1):
            raise bad("odo_samples_max", "a whole number >= 1")
        if not (real(self.extrapolation_correlation) and 0.0 <= self.extrapolation_correlation < 1.0):
            raise bad("extrapolation_correlation", "in [0, 1)")

    def odometry_variance_m2(self, distance_m, cycles=1.0):
        """Variance (m^2, both axes together) of a dead-reckoned displacement of ``distance_m`` metres.

        ``(speed_noise_frac^2 + sigma_heading^2 + odo_frac^2) |D|^2 + cycles odo_floor_m^2``
        (heading in radians; ``cycles``: the displacement's duration in cycle
        periods, for the per-cycle floor); half of it per axis.  The window's
        odometry residuals are normalised with it (:func:`make_window`).
        """
        d = np.asarray(distance_m, float)
        k2 = self.speed_noise_frac ** 2 + np.deg2rad(self.compass_noise_deg) ** 2 + self.odo_frac ** 2
        return k2 * d * d + np.asarray(cycles, float) * self.odo_floor_m ** 2

    def extrapolation_variance_m2(self, gap_s) -> np.ndarray:
        """Per-axis variance (m^2) of the motion a robot's dead reckoning misses ``gap_s`` seconds past its last sample.

        Zero without an extrapolation model (``extrapolation_sigma_m`` 0) or for ``gap_s <= 0``.

        Examples
        --------
        >>> SensorNoise(extrapolation_sigma_m=0.2, extrapolation_horizon_s=4.0,
        ...             extrapolation_exponent=1.5).extrapolation_variance_m2([0.0, 1.0, 4.0]).round(6)
        array([0.      , 0.000625, 0.04    ])
        """
        g = np.clip(np.asarray(gap_s, float), 0.0, None)
        return self.extrapolation_sigma_m ** 2 * (g / self.extrapolation_horizon_s) ** (2 * self.extrapolation_exponent)

    def extrapolation_covariance_m2(self, gap_s, origin: int | None = None) -> np.ndarray:
        """Per-axis covariance (m^2) of the robots' unpredicted motion, ``gap_s`` past their last samples.

        :func:`extrapolation_covariance_m2` with this model.

        Parameters
        ----------
        gap_s : ndarray, shape (..., n_robots)
            Each robot's time since its last sample, s.
        origin : int, optional
            With an origin index: the covariance of ``e_i - e_origin`` (the
            configuration's), zero in the origin's row and column.

        Returns
        -------
        ndarray, shape (..., n_robots, n_robots)
        """
        return extrapolation_covariance_m2(gap_s, sigma_m=self.extrapolation_sigma_m,
                                           horizon_s=self.extrapolation_horizon_s,
                                           exponent=self.extrapolation_exponent,
                                           correlation=self.extrapolation_correlation, origin=origin)


def extrapolation_covariance_m2(gap_s, *, sigma_m, horizon_s: float, exponent: float,
                                correlation: float = 0.0, origin: int | None = None) -> np.ndarray:
    """Covariance (m^2, per axis) of the motion a dead reckoning misses ``gap_s`` past each robot's last sample.

    The model of the live estimate's extrapolation (:meth:`Epochs.dead_reckon`
    past a robot's last heartbeat): per axis zero-mean with std
    ``sigma_m * (gap / horizon_s) ** exponent`` (0 for ``gap <= 0``), correlated
    ``correlation`` between two robots (a swarm turning together), independent
    of every measurement.  With ``origin``, the covariance of ``e_i - e_origin``
    (a configuration's), zero in the origin's row and column.  The solver
    inflates its live covariance by it (``SensorNoise.extrapolation_sigma_m``)
    and the filtering Cramér-Rao bound adds it (``shoal.eval.crlb``).

    Parameters
    ----------
    gap_s : ndarray, shape (..., n_robots)
        Each robot's time since its last sample, s.
    sigma_m : float or ndarray, shape (..., n_robots)
        The model's std (m) at a gap of ``horizon_s``: one for every robot, or each robot's.
    horizon_s, exponent, correlation : float
        The model: the horizon (s), its growth exponent, the correlation.
    origin : int, optional

    Returns
    -------
    ndarray, shape (..., n_robots, n_robots)

    Examples
    --------
    >>> E = extrapolation_covariance_m2([0.0, 4.0, 2.0], sigma_m=0.2, horizon_s=4.0, exponent=1.0, origin=0)
    >>> E.diagonal().round(4).tolist()
    [0.0, 0.04, 0.01]
    """
    g = np.clip(np.asarray(gap_s, float), 0.0, None)
    sd = np.asarray(sigma_m, float) * (g / float(horizon_s)) ** float(exponent)
    E = float(correlation) * sd[..., :, None] * sd[..., None, :]
    idx = np.arange(sd.shape[-1])
    E[..., idx, idx] = sd ** 2
    if origin is not None:
        eo = E[..., :, origin]
        E = E - eo[..., :, None] - eo[..., None, :] + E[..., origin, origin][..., None, None]
        E[..., origin, :] = 0.0
        E[..., :, origin] = 0.0
    return E
