"""Evaluation: scores against truth, the Cramer-Rao bound, peers side by side.

* :func:`evaluate` -- RMSE, 95th percentile, wrong commits, time to a unique
  configuration, of an estimate table against a truth table; :func:`row_errors`,
  each committed row of a solution against its simulation's truth
  (:mod:`shoal.eval.metrics`);
* :func:`crlb`, :func:`crlb_for_log` -- the Cramer-Rao bound on the
  configuration for ranges, known depths and (optionally) compass + speed
  odometry, with the gauge fixed explicitly (:mod:`shoal.eval.crlb`);
* :func:`compare` -- classical MDS, SMACOF, an SDP relaxation, a GTSAM factor
  graph and the shoal solver on the same log (:mod:`shoal.eval.peers`).  The
  peers' packages are optional extras (``shoal[peers]``), imported only when
  a peer runs.
"""

from shoal.eval.crlb import Crlb, LogBound, MotionNoise, crlb, crlb_for_log
from shoal.eval.metrics import Evaluation, RowErrors, evaluate, row_errors
from shoal.eval.peers import PeerResult, compare, format_table

__all__ = [
    "Crlb",
    "Evaluation",
    "LogBound",
    "MotionNoise",
    "PeerResult",
    "RowErrors",
    "compare",
    "crlb",
    "crlb_for_log",
    "evaluate",
    "format_table",
    "row_errors",
]
