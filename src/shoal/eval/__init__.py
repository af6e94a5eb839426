"""Evaluation: scores against truth, the Cramer-Rao bound, peers side by side.

* :func:`evaluate` -- RMSE, 95th percentile, wrong commits, time to a unique
  configuration, of an estimate table against a truth table;
* :func:`crlb` -- the Cramer-Rao bound on the configuration for ranges, known
  depths and (optionally) compass + speed odometry;
* :func:`compare` (in :mod:`shoal.eval.peers`) -- classical MDS, SMACOF, an SDP
  relaxation and a factor graph on the same log.  The peers' packages are
  optional extras, imported only when a peer runs.
"""

from shoal.eval.metrics import Evaluation, evaluate

__all__ = ["Evaluation", "evaluate"]
