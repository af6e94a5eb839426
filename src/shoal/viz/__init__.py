"""Figures and the report of a run.

* :mod:`shoal.viz.figures` -- matplotlib figures (tracks, candidate ghosts,
  error with its Cramér–Rao bound, candidate count), each a function returning
  a Figure;
* :mod:`shoal.viz.interactive` -- the plotly view with a time slider;
* :func:`write_report` -- ``shoal report RUN_DIR``: PNGs and one
  self-contained HTML page (:mod:`shoal.viz.report`).

matplotlib and plotly are the optional ``shoal[viz]`` extra; they are imported
only inside the functions that draw.
"""

from shoal.viz.report import ReportError, write_report

__all__ = ["ReportError", "write_report"]
