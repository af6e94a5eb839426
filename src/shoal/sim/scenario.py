"""Scenario description for the simulator: every parameter, its unit, its default.

A scenario is a TOML file (``docs/scenario.md`` and ``examples/scenario.toml``
annotate every key).  Everything has a default, so an empty file is the
embedded default scenario: 20 robots 3-50 m apart, at most 4 km/h, depths
between 5 and 100 m, 4 s heartbeat cycles (the paper's numbers).

Validation happens once, here: :func:`load_scenario` turns every bad key or
value into one :class:`~shoal.errors.ConfigError` that lists each problem as
"``acoustics.range_noise_m = -1.0``: must be >= 0".
"""

from __future__ import annotations

import math
import os
import tomllib
from importlib import resources
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from shoal.errors import ConfigError, LogFormatError
from shoal.io._text import read_utf8
from shoal.noise import SensorNoise

__all__ = [
    "Acoustics",
    "Clocks",
    "Faults",
    "Motion",
    "Output",
    "Ranging",
    "Scenario",
    "Schedule",
    "Sensors",
    "Swarm",
    "available_presets",
    "default_scenario",
    "load_scenario",
    "preset_scenario",
    "scenario_from_dict",
    "scenario_reference_markdown",
    "scenario_to_toml",
]

KMH = 1000.0 / 3600.0


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class Swarm(_Model):
    """Who is in the swarm and where it starts."""

    n_robots: int = Field(20, ge=2, le=100_000, description="number of robots")
    first_id: int = Field(1, ge=0, description="robot ids are first_id, first_id+1, ...")
    formation: Literal["cluster", "grid", "line"] = Field(
        "cluster", description="initial layout: random cluster, planar patch (grid), line ('pipe')")
    spacing_m: float = Field(8.0, gt=0, le=1000, description="grid / line spacing (m)")
    cluster_radius_m: float = Field(20.0, gt=0, le=10_000, description="cluster: radius of the start disk (m)")
    min_separation_m: float = Field(3.0, ge=0, le=100, description="no two robots start closer than this (m)")
    line_bearing_deg: float = Field(90.0, ge=0, lt=360, description="line formation axis, deg clockwise from north")
    start_depth_m: float = Field(30.0, ge=0, le=11_000, description="mean starting depth (m)")
    start_depth_spread_m: float = Field(10.0, ge=0, le=11_000, description="starting depths uniform within +/- this (m)")
    heading_spread_deg: float = Field(30.0, ge=0, le=180, description="starting headings: migration heading +/- std (deg)")
    depth_min_m: float = Field(5.0, ge=0, le=11_000, description="shallowest operating depth (m)")
    depth_max_m: float = Field(100.0, gt=0, le=11_000, description="deepest operating depth (m)")

    @model_validator(mode="after")
    def _depths(self):
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError(f"depth_max_m ({self.depth_max_m}) must be > depth_min_m ({self.depth_min_m})")
        return self


class Waypoints(_Model):
    """A scripted track for one robot: points visited in order at cruise speed."""

    robot: int = Field(..., ge=0, description="robot id")
    points: list[tuple[float, float, float]] = Field(..., min_length=1,
                                                     description="[[north_m, east_m, down_m], ...]")


class Motion(_Model):
    """How the robots move (Reynolds flocking, formation keeping or waypoints)."""

    mode: Literal["flocking", "formation", "waypoints"] = Field("flocking", description="motion model")
    dt_s: float = Field(0.5, gt=0, le=10, description="integration step (s)")
    max_speed_mps: float = Field(4 * KMH, gt=0, le=10, description="speed limit through water (m/s); 4 km/h")
    cruise_speed_mps: float = Field(0.7, ge=0, le=10, description="mean cruise speed (m/s)")
    speed_spread: float = Field(0.25, ge=0, le=1, description="per-robot cruise speed spread (fraction, std)")
    speed_wander: float = Field(0.15, ge=0, le=1, description="speed random-walk amplitude (fraction of cruise)")
    max_turn_rate_dps: float = Field(15.0, gt=0, le=360, description="turn-rate limit (deg/s)")
    heading_gain: float = Field(0.25, gt=0, le=100, description="autopilot: turn rate per degree of heading error (1/s)")
    guidance_tau_s: float = Field(3.0, ge=0, le=1000, description="low-pass time constant of the steering command (s)")
    w_inertia: float = Field(0.5, ge=0, le=100, description="flocking weight: keep the current heading")
    max_accel_mps2: float = Field(0.2, gt=0, le=10, description="acceleration limit (m/s^2)")
    wander_dps: float = Field(0.5, ge=0, le=90, description="heading wander: std of a smooth random turn rate (deg/s)")
    migration_heading_deg: float = Field(45.0, ge=0, lt=360, description="migration goal direction, deg from north")
    migration_turn_dps: float = Field(0.5, ge=0, le=90, description="how fast the migration direction wanders (deg/s)")
    separation_m: float = Field(5.0, ge=0, le=1000, description="flocking: keep at least this from neighbours (m)")
    alignment_radius_m: float = Field(12.0, gt=0, le=10_000, description="flocking: align with neighbours closer than this (m)")
    neighbour_radius_m: float = Field(30.0, gt=0, le=10_000, description="flocking: attraction to neighbours closer than this (m)")
    speed_matching_gain: float = Field(0.04, ge=0, le=10, description="flocking: speed change per m ahead of the neighbours (1/s)")
    swarm_radius_m: float | None = Field(
        None, gt=0, le=100_000,
        description="flocking: robots farther than this from the centroid steer back (m); default: the start radius")
    w_separation: float = Field(2.0, ge=0, le=100, description="flocking weight: separation")
    w_alignment: float = Field(0.5, ge=0, le=100, description="flocking weight: alignment")
    w_cohesion: float = Field(0.6, ge=0, le=100, description="flocking weight: cohesion")
    w_migration: float = Field(0.5, ge=0, le=100, description="flocking weight: migration goal")
    formation_gain: float = Field(0.05, gt=0, le=10, description="formation: slot-keeping gain (1/s)")
    vertical: bool = Field(True, description="robots change depth within the depth limits")
    max_vertical_speed_mps: float = Field(0.1, ge=0, le=5, description="vertical speed limit (m/s)")
    depth_change_period_s: float = Field(90.0, gt=0, description="mean time between new target depths (s)")
    depth_step_m: float = Field(10.0, ge=0, le=1000, description="a new target depth is within +/- this of the current (m)")
    current_north_mps: float = Field(0.0, ge=-5, le=5, description="water current, north component (m/s)")
    current_east_mps: float = Field(0.0, ge=-5, le=5, description="water current, east component (m/s)")
    waypoints: list[Waypoints] = Field(default_factory=list, description="waypoint tracks (mode = 'waypoints')")

    @model_validator(mode="after")
    def _speeds(self):
        if self.cruise_speed_mps > self.max_speed_mps:
            raise ValueError(f"cruise_speed_mps ({self.cruise_speed_mps}) must be <= max_speed_mps "
                             f"({self.max_speed_mps})")
        return self


class Acoustics(_Model):
    """One-way travel-time ranging: sound speed, noise, multipath, loss."""

    sound_speed_model: Literal["mackenzie", "teos10", "constant"] = Field(
        "mackenzie", description="true sound speed: Mackenzie (1981), TEOS-10 (gsw) or constant")
    sound_speed_mps: float = Field(1500.0, ge=1300, le=1700, description="true sound speed for 'constant' (m/s)")
    temperature_c: float = Field(13.5, ge=-2, le=40, description="water temperature at the surface (deg C)")
    temperature_gradient_c_per_m: float = Field(-0.02, ge=-1, le=1, description="temperature change per m of depth")
    salinity_psu: float = Field(38.0, ge=0, le=42, description="practical salinity (PSU)")
    latitude_deg: float = Field(42.14, ge=-90, le=90, description="latitude for TEOS-10 pressure (deg)")
    assumed_sound_speed_mps: float = Field(1500.0, ge=1300, le=1700,
                                           description="speed the robots convert time of flight with (m/s)")
    range_noise_m: float = Field(0.1, ge=0, le=100, description="Gaussian range noise, std (m)")
    outlier_rate: float = Field(0.02, ge=0, le=1, description="fraction of ranges that are late multipath arrivals")
    outlier_extra_m: float = Field(3.0, ge=0, le=1000, description="mean extra path of a late arrival (m), exponential")
    max_range_m: float = Field(150.0, gt=0, le=100_000, description="no ping is heard beyond this (m)")
    loss_base: float = Field(0.02, ge=0, le=1, description="packet loss probability at zero range")
    loss_exponent: float = Field(4.0, gt=0, le=100, description="loss grows as (range / max_range)^exponent")


class Clocks(_Model):
    """Each robot's clock: offset and drift against true time."""

    offset_std_s: float = Field(1e-5, ge=0, le=10, description="clock offset per robot, std (s); 1e-5 s is 1.5 cm")
    drift_std_ppm: float = Field(0.01, ge=0, le=1000, description="clock drift per robot, std (parts per million)")


class Schedule(_Model):
    """Heartbeat schedule: TDMA (one slot per robot, in id order, every cycle) or no cycle at all."""

    mode: Literal["fixed", "tdma", "random", "rates"] = Field(
        "fixed", description="'fixed': cycle_period_s; 'tdma': slot from heartbeat size and bit rate; 'random': "
        "round robin in id order, each gap cycle_period_s / n_robots times 1 +/- interval_jitter; 'rates': each "
        "robot at its own period (robot_periods_s, period_spread), no common cycle")
    cycle_period_s: float = Field(4.0, gt=0, le=100_000,
                                  description="heartbeat cycle (s), mode 'fixed'; the nominal one of 'random' and 'rates'")
    period_spread: float = Field(0.0, ge=0, le=0.9, description="'rates': each robot's period is uniform within "
                                 "cycle_period_s * (1 +/- this)")
    robot_periods_s: list[float] = Field(default_factory=list, description="'rates': each robot's heartbeat period "
                                         "(s), in id order, repeated over the swarm; replaces period_spread")
    interval_jitter: float = Field(0.0, ge=0, le=0.9, description="'random' and 'rates': every interval between "
                                   "heartbeats is its nominal length times 1 +/- this (uniform)")
    bit_rate_bps: float = Field(10_000.0, gt=0, le=1e7,
                                description="acoustic link bit rate (bit/s): sizes 'tdma' slots, checks 'fixed' ones")
    heartbeat_bytes: int = Field(32, ge=1, le=65_536, description="heartbeat frame size (bytes), mode 'tdma'")
    guard_s: float = Field(0.1, ge=0, le=100, description="guard time per slot (s), mode 'tdma'")
    wire_codec: bool = Field(False, description="route every heartbeat through the binary codec (docs/wire.md): the log "
                             "holds what receivers decode; in 'tdma' mode the slot fits the largest frame")
    jitter_std_s: float = Field(0.005, ge=0, le=10, description="emission time jitter, std (s)")
    start_s: float = Field(0.0, ge=0, description="time of the first slot (s)")

    @model_validator(mode="after")
    def _periods(self):
        bad = [p for p in self.robot_periods_s if not (0 < p <= 100_000)]
        if bad:
            raise ValueError(f"robot_periods_s = {bad[0]!r}: every period must be in (0, 100000] s")
        return self


class Ranging(_Model):
    """How pairs get ranged: by every heartbeat (acoustic one-way travel time) or by a separate two-way link."""

    mode: Literal["heartbeat", "pairs"] = Field(
        "heartbeat", description="'heartbeat': every heartbeat is a ping its neighbours range (one-way travel "
        "time); 'pairs': every pair is ranged two-way at pair_rate_hz, apart from the heartbeats (a radio)")
    pair_rate_hz: float = Field(10.0, gt=0, le=1000, description="'pairs': rangings per second of each pair")
    report: Literal["latest", "all"] = Field(
        "latest", description="a heartbeat carries the latest range to each neighbour since the previous one, or all")
    occlusion_mean_s: float = Field(0.0, ge=0, le=86_400, description="line of sight: mean length of a pair's "
                                    "occlusion (s; nothing heard across it); 0: never occluded")
    visible_mean_s: float = Field(60.0, gt=0, le=86_400, description="line of sight: mean time a pair stays in "
                                  "view between occlusions (s)")


class Sensors(_Model):
    """Compass, depth meter, speed log, GPS."""

    compass_noise_deg: float = Field(2.0, ge=0, le=180, description="compass noise, std (deg)")
    compass_bias_std_deg: float = Field(0.5, ge=0, le=180, description="per-robot compass bias, std (deg)")
    depth_noise_m: float = Field(0.05, ge=0, le=100, description="depth meter noise, std (m)")
    depth_bias_std_m: float = Field(0.02, ge=0, le=100, description="per-robot depth bias, std (m)")
    speed_log: bool = Field(True, description="robots carry a speed log (speed through water)")
    speed_noise_frac: float = Field(0.03, ge=0, le=1, description="speed log noise, std as a fraction of speed")
    gps_noise_m: float = Field(2.0, ge=0, le=1000, description="GPS noise per horizontal axis, std (m)")
    surface_depth_m: float = Field(0.5, ge=0, le=10, description="a robot shallower than this gets GPS fixes (m)")
    move: Literal["off", "all", "listed"] = Field(
        "off", description="which robots send their movement vector (heartbeat 'move'): none, all, or move_robots")
    move_robots: list[int] = Field(default_factory=list, description="robot ids that send it, with move = 'listed'")
    sample_rate_hz: float = Field(10.0, gt=0, le=1000,
                                  description="on-board compass and speed log rate the movement vector integrates (Hz)")
    compass_noise_tau_s: float = Field(1.0, ge=0, le=3600,
                                       description="correlation time of the compass noise between samples (s); 0: white")
    speed_noise_tau_s: float = Field(1.0, ge=0, le=3600,
                                     description="correlation time of the speed log noise between samples (s); 0: white")
    speed_scale_std_frac: float = Field(0.0, ge=0, le=1,
                                        description="per-robot speed log scale error, std as a fraction of speed")

    @model_validator(mode="after")
    def _move(self):
        if self.move == "listed" and not self.move_robots:
            raise ValueError("move = 'listed' needs move_robots (robot ids)")
        if self.move != "listed" and self.move_robots:
            raise ValueError(f"move_robots is given but move = {self.move!r}; set move = 'listed'")
        return self

    def sends_move(self, ids) -> list[bool]:
        """Per robot id in ``ids``: whether it sends its movement vector."""
        if self.move == "off":
            return [False for _ in ids]
        if self.move == "all":
            return [True for _ in ids]
        listed = set(self.move_robots)
        return [int(i) in listed for i in ids]
    no_depth: list[int] = Field(default_factory=list, description="robot ids without a depth meter: surface craft, "
                                "held at depth 0; their heartbeats carry no depth")


class RobotWindow(_Model):
    robot: int = Field(..., ge=0, description="robot id")
    start_s: float = Field(..., ge=0, description="start (s)")
    end_s: float = Field(math.inf, description="end (s); omitted: until the end of the run")

    @model_validator(mode="after")
    def _order(self):
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be > start_s ({self.start_s})")
        return self


class LossBurst(_Model):
    start_s: float = Field(..., ge=0, description="start (s)")
    end_s: float = Field(..., description="end (s)")
    loss: float = Field(0.8, ge=0, le=1, description="packet loss probability during the burst")

    @model_validator(mode="after")
    def _order(self):
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be > start_s ({self.start_s})")
        return self


class Faults(_Model):
    """Things that go wrong, and scripted surfacing of a scout."""

    lost: list[RobotWindow] = Field(default_factory=list,
                                    description="robot lost from start_s on: never heard again")
    silent: list[RobotWindow] = Field(default_factory=list,
                                      description="robot does not transmit between start_s and end_s")
    loss_bursts: list[LossBurst] = Field(default_factory=list, description="bursts of packet loss")
    surface: list[RobotWindow] = Field(default_factory=list,
                                       description="robot goes to the surface (GPS fixes) between start_s and end_s")


class Output(_Model):
    """What the simulator writes."""

    truth_period_s: float = Field(1.0, gt=0, le=3600, description="truth table sampling period (s)")
    log_receiver: int | None = Field(None, ge=0, description="log only what this robot heard (default: everything)")
    own_navigation_hz: float = Field(0.0, ge=0, le=50,
                                     description="the log robot's own navigation records (Hz): its heading, speed "
                                                 "and depth, no ranges, not sent; 0: none")


class Scenario(_Model):
    """A complete, reproducible simulation: write it back with :func:`scenario_to_toml`."""

    name: str = Field("default", description="label")
    seed: int | None = Field(None, ge=0, description="random seed; written into every output")
    duration_s: float = Field(120.0, gt=0, le=10 * 86_400, description="mission length (s)")
    origin_lat_deg: float = Field(42.14, ge=-90, le=90, description="latitude of the NED origin (deg)")
    origin_lon_deg: float = Field(12.24, ge=-180, le=180, description="longitude of the NED origin (deg)")
    swarm: Swarm = Field(default_factory=Swarm)
    motion: Motion = Field(default_factory=Motion)
    acoustics: Acoustics = Field(default_factory=Acoustics)
    clocks: Clocks = Field(default_factory=Clocks)
    schedule: Schedule = Field(default_factory=Schedule)
    ranging: Ranging = Field(default_factory=Ranging)
    sensors: Sensors = Field(default_factory=Sensors)
    faults: Faults = Field(default_factory=Faults)
    output: Output = Field(default_factory=Output)

    @property
    def ids(self) -> list[int]:
        """Robot ids, in TDMA slot order."""
        return list(range(self.swarm.first_id, self.swarm.first_id + self.swarm.n_robots))

    @model_validator(mode="after")
    def _robot_refs(self):
        ids = set(self.ids)
        refs = [("motion.waypoints", w.robot) for w in self.motion.waypoints]
        refs += [("sensors.no_depth", r) for r in self.sensors.no_depth]
        for kind in ("lost", "silent", "surface"):
            refs += [(f"faults.{kind}", w.robot) for w in getattr(self.faults, kind)]
        refs += [("sensors.move_robots", r) for r in self.sensors.move_robots]
        if self.output.log_receiver is not None:
            refs.append(("output.log_receiver", self.output.log_receiver))
        for where, rid in refs:
            if rid not in ids:
                raise ValueError(f"{where} names robot {rid}, which is not in the swarm "
                                 f"(ids {min(ids)}..{max(ids)})")
        if self.motion.mode == "waypoints":
            missing = ids - {w.robot for w in self.motion.waypoints}
            if missing:
                raise ValueError(f"motion.mode = 'waypoints' but robots {sorted(missing)[:5]} have no waypoints")
        return self

    def with_updates(self, **sections: dict[str, Any] | Any) -> "Scenario":
        """A validated copy with some values changed.

        Examples
        --------
        >>> s = default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=30.0)
        >>> s.swarm.n_robots, s.duration_s
        (4, 30.0)
        """
        data = self.model_dump()
        for key, val in sections.items():
            if isinstance(val, dict) and isinstance(data.get(key), dict):
                data[key] = {**data[key], **val}
            else:
                data[key] = val
        return scenario_from_dict(data)

    def sensor_noise(self, *, range_floor_m: float = 1e-6) -> SensorNoise:
        """The :class:`shoal.SensorNoise` of this swarm's sensors: range, depth, compass and speed-log noise.

        What the solver assumes when told the simulated sensors exactly (and
        the sample-level bound's sensors).  Everything else (the dead
        reckoning's model error, the extrapolation model) is the default's.
        A range noise below ``range_floor_m`` (m; a noiseless simulation) is
        given as that floor: a residual's sigma must be > 0.

        Examples
        --------
        >>> nz = default_scenario().with_updates(acoustics={"range_noise_m": 0.05}).sensor_noise()
        >>> nz.range_noise_m, nz.compass_noise_deg
        (0.05, 2.0)
        """
        s = self.sensors
        return SensorNoise(range_noise_m=max(self.acoustics.range_noise_m, range_floor_m), depth_noise_m=s.depth_noise_m,
                           compass_noise_deg=s.compass_noise_deg, speed_noise_frac=s.speed_noise_frac)


def _field_info(loc: tuple) -> tuple[str, str]:
    """(description, allowed range) of the scenario field at ``loc``, if known."""
    model: Any = Scenario
    info = None
    model_of_last, last_key = Scenario, ""
    for part in loc:
        if isinstance(part, int):
            continue
        fields = getattr(model, "model_fields", None)
        if not fields or part not in fields:
            return "", ""
        info = fields[part]
        model_of_last, last_key = model, part
        ann = info.annotation
        args = getattr(ann, "__args__", ())
        model = next((a for a in (ann, *args) if isinstance(a, type) and issubclass(a, BaseModel)), None)
        if model is None:
            break
    if info is None:
        return "", ""
    parent = model_of_last
    return _field_info_for(parent, last_key)


def _format_errors(exc: ValidationError) -> list[tuple[str, str]]:
    out = []
    for err in exc.errors():
        loc_t = tuple(err["loc"])
        loc = ".".join(str(x) for x in loc_t) or "scenario"
        typ = err["type"]
        ctx = err.get("ctx") or {}
        if typ == "extra_forbidden":
            out.append((loc, "unknown parameter (see docs/scenario.md for the keys)"))
            continue
        if typ == "missing":
            out.append((loc, "required parameter is missing"))
            continue
        if typ == "value_error":
            out.append((loc, str(ctx.get("error", err["msg"]))))
            continue
        desc, rng = _field_info(loc_t)
        val = err.get("input")
        what = f" ({desc})" if desc else ""
        allowed = f"; allowed range {rng}" if rng else ""
        out.append((loc, f"= {val!r}: {err['msg'].lower()}{allowed}{what}"))
    return out


def scenario_from_dict(data: dict[str, Any], *, file: str | None = None) -> Scenario:
    """Validate a scenario given as nested dictionaries (as read from TOML).

    Examples
    --------
    >>> scenario_from_dict({"acoustics": {"range_noise_m": -1.0}})
    Traceback (most recent call last):
    ...
    shoal.errors.ConfigError: invalid scenario:
      acoustics.range_noise_m = -1.0: input should be greater than or equal to 0; allowed range [0, 100] (Gaussian range noise, std (m))
    """
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        probs = _format_errors(exc)
        where = f"{file}: " if file else ""
        lines = [f"{where}{loc} {msg}" if msg.startswith("=") else f"{where}{loc}: {msg}" for loc, msg in probs]
        raise ConfigError("invalid scenario:\n  " + "\n  ".join(lines), file=file, problems=probs) from None


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario TOML file.

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML (with line), unknown keys, out-of-range values;
        the message names every bad parameter, its value and the allowed range.
    """
    fname = os.fspath(path)
    return scenario_from_dict(read_toml(fname), file=fname)


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Read a TOML configuration file; any failure is a :class:`ConfigError` naming the file."""
    fname = os.fspath(path)
    try:
        text = read_utf8(fname)        # a byte-order mark (as some editors save TOML) dropped
    except LogFormatError as exc:
        raise ConfigError(str(exc), file=fname) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{fname}: bad TOML: {exc}", file=fname) from None


def default_scenario() -> Scenario:
    """The embedded default scenario (``shoal/data/default.toml``)."""
    text = resources.files("shoal").joinpath("data/default.toml").read_text(encoding="utf-8")
    return scenario_from_dict(tomllib.loads(text), file="<default scenario>")


def available_presets() -> tuple[str, ...]:
    """Names of the embedded scenario presets (``shoal/data/presets/NAME.toml``), sorted.

    Examples
    --------
    >>> "radio" in available_presets()
    True
    """
    folder = resources.files("shoal").joinpath("data/presets")
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def preset_scenario(name: str) -> Scenario:
    """The embedded scenario preset ``name`` (:func:`available_presets`; ``docs/scenario.md``, "Presets").

    Raises
    ------
    ConfigError
        If there is no preset of that name.
    """
    names = available_presets()
    if name not in names:
        raise ConfigError(f"unknown scenario preset {name!r}; presets: {', '.join(names)}")
    text = resources.files("shoal").joinpath(f"data/presets/{name}.toml").read_text(encoding="utf-8")
    return scenario_from_dict(tomllib.loads(text), file=f"<preset {name}>")


def _strip(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_strip(v) for v in obj]
    if isinstance(obj, float) and math.isinf(obj):
        return 1e300  # TOML has inf, but keep files readable by strict readers
    return obj


def scenario_to_toml(scenario: Scenario) -> str:
    """The fully resolved scenario as TOML text (every parameter, the seed included)."""
    import tomli_w

    return tomli_w.dumps(_strip(scenario.model_dump()))


def scenario_reference_markdown() -> str:
    """Markdown tables of every scenario parameter: key, default, allowed range, meaning.

    ``docs/scenario.md`` embeds this text; a test keeps the two in step.
    """
    sections: list[tuple[str, type[BaseModel]]] = [("(top level)", Scenario)]
    for name, info in Scenario.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            sections.append((f"[{name}]", ann))
    extra = [("[[motion.waypoints]]", Waypoints), ("[[faults.lost]], [[faults.silent]], [[faults.surface]]",
                                                   RobotWindow), ("[[faults.loss_bursts]]", LossBurst)]
    out = []
    for title, model in sections + extra:
        out.append(f"### {title}\n")
        out.append("| key | default | allowed | meaning |")
        out.append("|---|---|---|---|")
        for key, info in model.model_fields.items():
            ann = info.annotation
            if isinstance(ann, type) and issubclass(ann, BaseModel):
                continue
            if info.is_required():
                default = "(required)"
            elif info.default_factory is not None:
                default = "[]"
            else:
                default = repr(info.default).replace("inf", "end of run")
            _, rng = _field_info_for(model, key)
            if getattr(ann, "__origin__", None) is Literal or str(ann).startswith("typing.Literal"):
                rng = " / ".join(repr(a) for a in ann.__args__)
            out.append(f"| `{key}` | `{default}` | {rng or '-'} | {info.description or ''} |")
        out.append("")
    return "\n".join(out)


def _field_info_for(model: type[BaseModel], key: str) -> tuple[str, str]:
    info = model.model_fields[key]
    lo = hi = None
    lo_op, hi_op = "[", "]"
    for m in info.metadata:
        for attr, op in (("ge", "["), ("gt", "(")):
            if getattr(m, attr, None) is not None:
                lo, lo_op = getattr(m, attr), op
        for attr, op in (("le", "]"), ("lt", ")")):
            if getattr(m, attr, None) is not None:
                hi, hi_op = getattr(m, attr), op
    if lo is None and hi is None:
        return info.description or "", ""
    return info.description or "", f"{lo_op}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{hi_op}"


if __name__ == "__main__":  # python -m shoal.sim.scenario > reference (docs/scenario.md embeds it)
    print(scenario_reference_markdown())
