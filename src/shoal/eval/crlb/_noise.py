"""The sensors as the simulator makes them, for the sample-level bound (:mod:`shoal.eval.crlb._sensors`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["SensorNoise"]


@dataclass(frozen=True)
class SensorNoise:
    """The sensors as the simulator makes them, for :func:`crlb_sensors`.

    Parameters
    ----------
    compass_noise_deg : float
        Compass noise per heartbeat sample, degrees.
    speed : {"log", "free", "known"}
        ``"log"``: a speed log with noise ``speed_noise_frac`` (method 1);
        ``"free"``: no speed log, every sample's speed an unknown with no
        measurement (method 2 as the data stand); ``"known"``: speeds known
        exactly (a genie, in the estimator's favour).
    speed_noise_frac : float
        Speed log noise, std as a fraction of the speed.
    bias_sigma_deg : float or None
        Per-robot compass bias: ``None`` known (in the estimator's favour);
        a std in degrees makes it an unknown with a Gaussian prior (the
        hybrid bound, valid for the MSE averaged over the bias).
    range_noise_m : float
        Range noise std, metres.
    speed_change_sigma_mps : float or None
        A prior on each robot's speed change between consecutive samples
        (zero mean, this std, m/s): what a solver's speed-smoothness prior can
        bring at best if it were exactly right (hybrid bound).  ``None``: no
        prior.  Ignored with ``speed="known"``.
    process_sigma_m : float or None
        ``None`` (default): the motion beyond the dead reckoning is known
        (genie).  A std in metres: it is unknown, a random walk in position
        with independent zero-mean Gaussian steps of this std per axis per
        interval between samples (linear within it) -- an indicative bound,
        not a strict one (the real steps are neither Gaussian nor independent).
    range_scale_sigma : float or None
        ``None`` (default): the range scale is known (the sound speed exact).
        A std (a fraction, e.g. ``0.01``): every range is ``(1 + kappa)`` times
        the true one, with ``kappa`` one unknown common to the whole log and a
        zero-mean Gaussian prior of this std (hybrid bound) -- a wrong assumed
        sound speed, which the dead reckoning alone can measure against the ranges.
    extrapolation_sigma_m : float or None
        ``None`` (default): the motion after a robot's last sample is known
        (the genie, as between samples).  A std in metres: what the dead
        reckoning does not predict of it is unknown, independent of every
        measurement, zero-mean with per-axis std
        ``extrapolation_sigma_m * (gap / extrapolation_horizon_s) ** extrapolation_exponent``
        at ``gap`` seconds past the last sample (0 at or before it); it is
        added to the bound at query times past the last sample (a filtering
        bound; see ``docs/benchmarks/bounds.md``).  Exact for that model; indicative as a
        model of the real motion (:func:`calibrate_extrapolation`).
    extrapolation_horizon_s : float
        Gap (s) at which the extrapolation std is ``extrapolation_sigma_m``.
    extrapolation_exponent : float
        Growth of the extrapolation std with the gap (1.5: a velocity random
        walk, i.e. white acceleration; 1: a position random walk).
    extrapolation_correlation : float
        Correlation, in [0, 1), of two robots' unpredicted motion on one axis
        (a swarm turns and speeds up together): the covariance of robots
        ``i`` and ``j`` is this times the product of their stds.  The
        configuration is relative to the origin, so a common part cancels
        where the gaps are alike.
    move_frac, move_floor_m : float
        A heartbeat's movement vector (``Heartbeat.move``: the sender's own
        displacement over ``dt``, integrated on board) measures the robot's
        displacement over its interval with per-axis variance
        ``(move_frac^2 |D|^2 + move_floor_m^2) / 2``, rotated by the
        robot's compass bias where that is modelled (the same compass).  The
        solver's model (``shoal.solve.SensorNoise.move_frac``,
        ``move_floor_m``): the simulator's vectors are 0.04-0.05 m off per
        axis over 1.6-2.4 m.
    """

    compass_noise_deg: float = 2.0
    speed: Literal["log", "free", "known"] = "log"
    speed_noise_frac: float = 0.03
    bias_sigma_deg: float | None = None
    range_noise_m: float = 0.1
    speed_change_sigma_mps: float | None = None
    process_sigma_m: float | None = None
    range_scale_sigma: float | None = None
    extrapolation_sigma_m: float | None = None
    extrapolation_horizon_s: float = 4.0
    extrapolation_exponent: float = 1.5
    extrapolation_correlation: float = 0.0
    move_frac: float = 0.03
    move_floor_m: float = 0.03

    def __post_init__(self):
        if not (self.compass_noise_deg > 0 and math.isfinite(self.compass_noise_deg)):
            raise ValueError(f"compass_noise_deg must be > 0; got {self.compass_noise_deg!r}")
        if self.speed not in ("log", "free", "known"):
            raise ValueError(f"speed must be 'log', 'free' or 'known'; got {self.speed!r}")
        if not (self.speed_noise_frac > 0 and math.isfinite(self.speed_noise_frac)):
            raise ValueError(f"speed_noise_frac must be > 0; got {self.speed_noise_frac!r}")
        if self.bias_sigma_deg is not None and not (self.bias_sigma_deg > 0):
            raise ValueError(f"bias_sigma_deg must be > 0 or None; got {self.bias_sigma_deg!r}")
        if not (self.range_noise_m > 0 and math.isfinite(self.range_noise_m)):
            raise ValueError(f"range_noise_m must be > 0; got {self.range_noise_m!r}")
        if self.process_sigma_m is not None and not (self.process_sigma_m > 0):
            raise ValueError(f"process_sigma_m must be > 0 or None; got {self.process_sigma_m!r}")
        if self.range_scale_sigma is not None and not (self.range_scale_sigma > 0):
            raise ValueError(f"range_scale_sigma must be > 0 or None; got {self.range_scale_sigma!r}")
        if self.speed_change_sigma_mps is not None and not (self.speed_change_sigma_mps > 0):
            raise ValueError(f"speed_change_sigma_mps must be > 0 or None; got {self.speed_change_sigma_mps!r}")
        if self.extrapolation_sigma_m is not None and not (self.extrapolation_sigma_m > 0
                                                           and math.isfinite(self.extrapolation_sigma_m)):
            raise ValueError(f"extrapolation_sigma_m must be > 0 or None; got {self.extrapolation_sigma_m!r}")
        if not (self.extrapolation_horizon_s > 0 and math.isfinite(self.extrapolation_horizon_s)):
            raise ValueError(f"extrapolation_horizon_s must be > 0; got {self.extrapolation_horizon_s!r}")
        if not (self.extrapolation_exponent > 0 and math.isfinite(self.extrapolation_exponent)):
            raise ValueError(f"extrapolation_exponent must be > 0; got {self.extrapolation_exponent!r}")
        if not (0.0 <= self.extrapolation_correlation < 1.0):
            raise ValueError(f"extrapolation_correlation must be in [0, 1); got {self.extrapolation_correlation!r}")
        if not (self.move_frac >= 0 and self.move_floor_m > 0 and math.isfinite(self.move_frac)
                and math.isfinite(self.move_floor_m)):
            raise ValueError(f"move_frac must be >= 0 and move_floor_m > 0; got {self.move_frac!r}, "
                             f"{self.move_floor_m!r}")

    def extrapolation_variance_m2(self, gap_s) -> np.ndarray:
        """Per-axis variance (m^2) of the unpredicted motion ``gap_s`` seconds past the last sample.

        Zero without an extrapolation model or for ``gap_s <= 0``.

        Examples
        --------
        >>> SensorNoise(extrapolation_sigma_m=0.2, extrapolation_horizon_s=4.0,
        ...             extrapolation_exponent=1.5).extrapolation_variance_m2([0.0, 1.0, 4.0]).round(6)
        array([0.      , 0.000625, 0.04    ])
        """
        g = np.clip(np.asarray(gap_s, float), 0.0, None)
        if self.extrapolation_sigma_m is None:
            return np.zeros_like(g)
        return self.extrapolation_sigma_m ** 2 * (g / self.extrapolation_horizon_s) ** (2 * self.extrapolation_exponent)

    def extrapolation_covariance_m2(self, gap_s, origin: int | None = None) -> np.ndarray:
        """Per-axis covariance (m^2) of the robots' unpredicted motion, ``gap_s`` past their last samples.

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
        from shoal.solve.epochs import extrapolation_covariance_m2

        g = np.asarray(gap_s, float)
        if self.extrapolation_sigma_m is None:
            return np.zeros(g.shape + g.shape[-1:])
        return extrapolation_covariance_m2(g, sigma_m=self.extrapolation_sigma_m,
                                           horizon_s=self.extrapolation_horizon_s,
                                           exponent=self.extrapolation_exponent,
                                           correlation=self.extrapolation_correlation, origin=origin)


def _scenario_noise(sc) -> SensorNoise:
    """The scenario's compass, speed log and range noise, bias known."""
    return SensorNoise(compass_noise_deg=sc.sensors.compass_noise_deg,
                       speed="log" if sc.sensors.speed_log else "free",
                       speed_noise_frac=max(sc.sensors.speed_noise_frac, 1e-6),
                       range_noise_m=max(sc.acoustics.range_noise_m, 1e-6))
