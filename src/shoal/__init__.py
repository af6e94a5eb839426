"""shoal: an underwater robot swarm determines its own shape from the little data
its members exchange (acoustic ranges, compass headings, depths, speeds).

Conventions, everywhere in the package:

* frame: local NED, metres -- ``north`` = x, ``east`` = y, ``down`` = depth
  (positive down);
* heading: degrees clockwise from north, [0, 360); displacement direction
  ``(cos psi, sin psi)`` in (north, east);
* time: seconds on the swarm's common clock;
* a configuration at time t: each robot's (north, east) minus the origin
  robot's at the same t; ``down`` stays absolute depth.

Reference: R. dell'Erba, "Determination of spatial configuration of an
underwater swarm with minimum data" (HARNESS project).
"""

from shoal.errors import (
    AuthenticationError,
    ChecksumError,
    ConfigError,
    DecodeError,
    LogFormatError,
    ShoalError,
)
from shoal.io.log import read_log, validate_log, write_log
from shoal.io.screen import screen_heartbeats
from shoal.io.tables import read_estimate, read_truth, write_estimate, write_truth
from shoal.io.wire import ReplayGuard, WireLayout
from shoal.model import GpsFix, Heartbeat, Range
from shoal.sim import Scenario, SimResult, default_scenario, load_scenario, simulate

__version__ = "0.1.0"

__all__ = [
    "AuthenticationError",
    "ChecksumError",
    "ConfigError",
    "DecodeError",
    "GpsFix",
    "Heartbeat",
    "LogFormatError",
    "Range",
    "ReplayGuard",
    "Scenario",
    "ShoalError",
    "SimResult",
    "WireLayout",
    "default_scenario",
    "load_scenario",
    "read_estimate",
    "read_log",
    "read_truth",
    "screen_heartbeats",
    "simulate",
    "validate_log",
    "write_estimate",
    "write_log",
    "write_truth",
]
