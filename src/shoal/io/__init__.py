"""File formats: the heartbeat log (JSON Lines) and the truth / estimate tables (CSV),
cross-heartbeat screening of logs, the binary wire codec (``shoal.io.wire``), and
other tools' logs: two CSV tables (``shoal.io.csvlog``) and PyFactorGraph ``.pyfg``
files (``shoal.io.pyfg``).

The formats are documented in ``docs/formats.md``; every reader validates at
the boundary and reports problems with file, line and field.
"""

from shoal.io.log import LogReadResult, Problem, read_log, validate_log, write_log
from shoal.io.screen import Flag, ScreenResult, screen_heartbeats, write_flags
from shoal.io.tables import (
    ESTIMATE_COLUMNS,
    TRUTH_COLUMNS,
    Table,
    read_estimate,
    read_truth,
    write_estimate,
    write_truth,
)

__all__ = [
    "ESTIMATE_COLUMNS",
    "Flag",
    "ScreenResult",
    "screen_heartbeats",
    "write_flags",
    "LogReadResult",
    "Problem",
    "TRUTH_COLUMNS",
    "Table",
    "read_estimate",
    "read_log",
    "read_truth",
    "validate_log",
    "write_estimate",
    "write_log",
    "write_truth",
]
