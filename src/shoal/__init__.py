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
    KeyRequiredError,
    LogFormatError,
    ShoalError,
)
from shoal.io.csvlog import read_csv_log, write_csv_log
from shoal.io.log import read_log, validate_log, write_log
from shoal.io.pyfg import read_pyfg, write_pyfg
from shoal.io.screen import screen_heartbeats
from shoal.io.tables import read_estimate, read_truth, write_estimate, write_truth
from shoal.io.wire import ReplayGuard, WireLayout
from shoal.model import GpsFix, Heartbeat, Move, Range
from shoal.noise import SensorNoise
from shoal.sim import Scenario, SimResult, default_scenario, load_scenario, simulate

__version__ = "0.1.0"

# The solver and the evaluation pull in compiled kernels (numba, when installed):
# they load on first use, so that `import shoal` and the CLI stay quick.
_LAZY = {
    "CycleEstimate": "shoal.solve", "Solution": "shoal.solve", "SpeedOptions": "shoal.solve",
    "HeadingOptions": "shoal.solve", "SwarmOptions": "shoal.solve",
    "GlobalSearchResult": "shoal.solve.global_search", "RouteComparison": "shoal.solve.global_search",
    "compare_routes": "shoal.solve.global_search", "global_search": "shoal.solve.global_search",
    "sync_case": "shoal.solve.global_search",
    "Run": "shoal.pipeline", "run": "shoal.pipeline",
    "Tracker": "shoal.solve", "TrackerStats": "shoal.solve", "available_methods": "shoal.solve", "register_method": "shoal.solve", "solve": "shoal.solve",
    "Evaluation": "shoal.eval", "compare": "shoal.eval", "crlb": "shoal.eval", "crlb_for_log": "shoal.eval",
    "evaluate": "shoal.eval", "RowErrors": "shoal.eval", "row_errors": "shoal.eval",
    "Georeference": "shoal.solve.georef", "georeference": "shoal.solve.georef",
    "RangeScale": "shoal.solve.sound_speed", "correct_sound_speed": "shoal.solve.sound_speed",
    "estimate_range_scale": "shoal.solve.sound_speed",
}


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'shoal' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "AuthenticationError",
    "ChecksumError",
    "ConfigError",
    "CycleEstimate",
    "DecodeError",
    "Evaluation",
    "Georeference",
    "GlobalSearchResult",
    "GpsFix",
    "HeadingOptions",
    "Heartbeat",
    "KeyRequiredError",
    "LogFormatError",
    "Move",
    "Range",
    "RangeScale",
    "ReplayGuard",
    "RouteComparison",
    "RowErrors",
    "Run",
    "Scenario",
    "SensorNoise",
    "ShoalError",
    "SimResult",
    "Solution",
    "SpeedOptions",
    "SwarmOptions",
    "Tracker",
    "TrackerStats",
    "WireLayout",
    "available_methods",
    "compare",
    "compare_routes",
    "correct_sound_speed",
    "crlb",
    "crlb_for_log",
    "default_scenario",
    "estimate_range_scale",
    "evaluate",
    "georeference",
    "global_search",
    "load_scenario",
    "read_csv_log",
    "read_estimate",
    "read_log",
    "read_pyfg",
    "read_truth",
    "register_method",
    "row_errors",
    "run",
    "screen_heartbeats",
    "simulate",
    "solve",
    "sync_case",
    "validate_log",
    "write_csv_log",
    "write_estimate",
    "write_log",
    "write_pyfg",
    "write_truth",
]
