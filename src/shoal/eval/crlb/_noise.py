"""What the sample-level bound (:mod:`shoal.eval.crlb._sensors`) treats as unknown, beyond the sensors' noise.

The sensors' noise itself is :class:`shoal.SensorNoise`, the solver's and the
simulator's one model; :class:`BoundUnknowns` says which of the quantities a
genie would know the bound leaves unknown, and with what prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from shoal.noise import SensorNoise

__all__ = ["BoundUnknowns"]


@dataclass(frozen=True)
class BoundUnknowns:
    """The unknowns of :func:`crlb_sensors` beyond the positions (defaults: a genie knows them).

    Parameters
    ----------
    speed : {"log", "free", "known"}
        ``"log"``: a speed log with noise ``SensorNoise.speed_noise_frac``
        (method 1); ``"free"``: no speed log, every sample's speed an unknown
        with no measurement (method 2 as the data stand); ``"known"``: speeds
        known exactly (a genie, in the estimator's favour).
    compass_bias_std_deg : float or None
        Per-robot compass bias: ``None`` known (in the estimator's favour);
        a std in degrees makes it an unknown with a Gaussian prior (the
        hybrid bound, valid for the MSE averaged over the bias).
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

    The motion past a robot's last sample is unknown as far as
    ``SensorNoise.extrapolation_sigma_m`` says (0: known, the genie); a
    movement vector measures the robot's displacement with
    ``SensorNoise.move_frac`` and ``move_floor_m``, rotated by the robot's
    compass bias where that is unknown (the same compass).
    """

    speed: Literal["log", "free", "known"] = "log"
    compass_bias_std_deg: float | None = None
    speed_change_sigma_mps: float | None = None
    process_sigma_m: float | None = None
    range_scale_sigma: float | None = None

    def __post_init__(self):
        if self.speed not in ("log", "free", "known"):
            raise ValueError(f"speed must be 'log', 'free' or 'known'; got {self.speed!r}")
        for name in ("compass_bias_std_deg", "speed_change_sigma_mps", "process_sigma_m", "range_scale_sigma"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be > 0 or None; got {v!r}")


def check_bound_noise(noise: SensorNoise, unknowns: BoundUnknowns) -> None:
    """Refuse a noise the bound cannot weigh: a measurement it uses with zero noise has infinite information."""
    need = ["range_noise_m", "compass_noise_deg", "move_floor_m"] + (["speed_noise_frac"] if unknowns.speed == "log"
                                                                     else [])
    for name in need:
        if not getattr(noise, name) > 0:
            raise ValueError(f"the bound needs SensorNoise.{name} > 0 (a measurement without noise pins its "
                             f"unknown exactly); got {getattr(noise, name)!r}")


def scenario_noise(sc) -> tuple[SensorNoise, BoundUnknowns]:
    """The scenario's compass, speed log and range noise (the last two floored at 1e-6), bias known, no extrapolation model."""
    nz = sc.sensor_noise()
    nz = replace(nz, speed_noise_frac=max(nz.speed_noise_frac, 1e-6), extrapolation_sigma_m=0.0)
    return nz, BoundUnknowns(speed="log" if sc.sensors.speed_log else "free")
