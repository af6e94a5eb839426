"""Cramer-Rao bounds on the swarm configuration.

Two measurement models, each bounding the configuration (every robot
relative to the origin robot at the same time, north-frame, metres):

* the node model (:mod:`shoal.eval.crlb._nodes`): horizontal positions at
  time nodes, 3-D ranges with known depths, optional compass (+ speed)
  odometry between nodes, the gauge fixed explicitly -- :func:`crlb`, and
  :func:`crlb_for_log` at every cycle of a heartbeat log against its truth
  table (:mod:`shoal.eval.crlb._log`);
* the sample model (:mod:`shoal.eval.crlb._sensors`): the simulator's own
  sensors, one compass heading (and speed) per heartbeat entering the dead
  reckoning (:func:`dead_reckon_track`) of both intervals it touches, ranges
  at their own times, optional compass bias -- :func:`crlb_sensors` with the
  noise of :class:`shoal.SensorNoise` and the unknowns of :class:`BoundUnknowns`
  (:mod:`shoal.eval.crlb._noise`), and
  :func:`crlb_for_sim` at every cycle of a simulation
  (:mod:`shoal.eval.crlb._sim`), as the smoothing bound (data up to the next
  cycle, or the whole log) or the filtering bound on the live estimate (the
  data emitted before the cycle's end, the motion since each robot's last
  heartbeat unknown beyond what the dead reckoning predicts:
  :attr:`shoal.SensorNoise.extrapolation_sigma_m`, fitted by
  :func:`calibrate_extrapolation` in :mod:`shoal.eval.crlb._extrapolation`).

See ``docs/benchmarks/bounds.md``.  The tolerances (``EIG_RTOL``, ``NULL_RTOL``,
``BOUNDARY_ATOL_S``, ``MIN_SPEED_MPS``) and :func:`range_jacobian` are importable
from here too.
"""

from shoal.eval.crlb._dead_reckoning import dead_reckon_track
from shoal.eval.crlb._extrapolation import (calibrate_extrapolation, extrapolation_errors_m,
                                            extrapolation_residual_sigma_m, motion_residual_sigma_m)
from shoal.eval.crlb._log import BOUNDARY_ATOL_S, LogBound, crlb_for_log  # noqa: F401
from shoal.eval.crlb._nodes import (EIG_RTOL, NULL_RTOL, Crlb, MotionNoise, crlb,  # noqa: F401
                                    range_jacobian)
from shoal.eval.crlb._noise import BoundUnknowns
from shoal.eval.crlb._sensors import MIN_SPEED_MPS, SensorBound, crlb_sensors  # noqa: F401
from shoal.eval.crlb._sim import SimBound, crlb_for_sim

__all__ = ["BoundUnknowns", "Crlb", "LogBound", "MotionNoise", "SensorBound", "SimBound", "calibrate_extrapolation",
           "crlb", "crlb_for_log", "crlb_for_sim", "crlb_sensors", "dead_reckon_track",
           "extrapolation_errors_m", "extrapolation_residual_sigma_m", "motion_residual_sigma_m"]
