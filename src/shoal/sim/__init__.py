"""The realistic swarm simulator: scenario → motion → TDMA heartbeats → ranges.

>>> from shoal.sim import default_scenario, simulate
>>> res = simulate(default_scenario().with_updates(duration_s=12.0), rng=7)
>>> res.scenario.swarm.n_robots, len(res.heartbeats)
(20, 61)
"""

from shoal.sim.acoustics import detection_loss_probability, mackenzie_sound_speed, sound_speed
from shoal.sim.motion import Trajectory
from shoal.sim.scenario import (
    Scenario,
    available_presets,
    default_scenario,
    load_scenario,
    preset_scenario,
    scenario_from_dict,
    scenario_to_toml,
)
from shoal.sim.simulate import SimResult, cycle_period, simulate

__all__ = [
    "Scenario",
    "SimResult",
    "Trajectory",
    "available_presets",
    "cycle_period",
    "default_scenario",
    "detection_loss_probability",
    "load_scenario",
    "mackenzie_sound_speed",
    "preset_scenario",
    "scenario_from_dict",
    "scenario_to_toml",
    "simulate",
    "sound_speed",
]
