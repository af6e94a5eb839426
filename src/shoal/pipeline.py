"""The whole job on a log, in one call: screened -> solved -> scaled -> georeferenced -> table.

:func:`run` is what ``shoal solve`` does, and what every command that needs an
estimate of a log (``demo``, ``report``, ``study``, ``compare``) calls, so
that they all screen, choose the method, solve, estimate the sound speed and
georeference the same way:

1. screen the heartbeats across the log (duplicates, clock jumps, impossible
   ranges: :func:`shoal.screen_heartbeats`), unless told not to;
2. solve with the chosen method (``"auto"``: Method 1 when every robot logs
   speed, else Method 2), ``estimate="live"`` for the causal estimate;
3. the range scale (true / assumed sound speed): estimated post hoc from the
   committed cycles (Method 1), and with ``sound_speed="correct"`` the log
   re-solved with it;
4. with GPS fixes in the log, latitude and longitude of every committed robot;
5. the estimate table (the estimate CSV's columns).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

from shoal.model import Heartbeat

__all__ = ["Run", "run"]

_SOUND = ("estimate", "correct", "off")
_ESTIMATES = ("smoothed", "live", "window")


@dataclass(frozen=True)
class Run:
    """What :func:`run` made of a log.

    Attributes
    ----------
    solution : Solution
        The configuration per cycle; ``solution.estimate`` says which estimate it is.
    table : dict of str to ndarray
        The estimate CSV's columns (:func:`shoal.write_estimate`), with
        ``lat, lon, sigma_lat_m, sigma_lon_m`` when georeferenced.
    heartbeats : tuple of Heartbeat
        The heartbeats solved (screened; ranges rescaled when the sound speed was corrected).
    screen : ScreenResult or None
        The screening's account (None when not screened).
    range_scale : RangeScale or None
        The post-hoc sound-speed estimate (None when off).
    corrected : bool
        Whether the log was re-solved with the estimated scale.
    georeference : Georeference or None
        None when the log has no GPS fix or georeferencing was off.
    options : dict
        The arguments the run used, for the record.
    """

    solution: Any
    table: dict
    heartbeats: tuple[Heartbeat, ...]
    screen: Any = None
    range_scale: Any = None
    corrected: bool = False
    georeference: Any = None
    options: dict = field(default_factory=dict)

    @property
    def method_ran(self) -> str:
        """The method that ran (``"speed"`` or ``"heading"``; what ``"auto"`` picked)."""
        sol = self.solution
        return str(sol.options.get("picked", sol.method)) if sol.method == "auto" else str(sol.method)


def run(heartbeats: Sequence[Heartbeat], *, method: str = "auto", origin: int | None = None,
        estimate: str = "smoothed", screen: bool = True, window: int | None = None,
        online_scale: bool | None = None, sound_speed: str = "estimate",
        assumed_sound_speed_mps: float = 1500.0, georef: bool = True, gps_noise_m: float = 2.0,
        current_std_mps: float = 0.0, live: bool = False, at: Any = "cycles", **options: Any) -> Run:
    """Screen, solve, scale and georeference a heartbeat log; the estimate table.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
        The log, in any order (e.g. ``shoal.read_log(path).heartbeats``).
    method : str
        ``"auto"`` (Method 1 when every robot logs speed, else Method 2),
        ``"speed"`` or ``"heading"``.
    origin : int, optional
        Origin robot id (default: the smallest id).
    estimate : {"smoothed", "live", "window"}
        ``"smoothed"`` (default): the window pass refitted over the whole log
        (Method 1 and the merged swarm; Method 2's is the window estimate);
        ``"live"``: every cycle from the heartbeats emitted before its end (the
        origin robot's on-board estimate); ``"window"``: each cycle from its
        sliding window and the heartbeats just after it.  See :func:`shoal.solve`.
    screen : bool
        Screen the log across heartbeats first (:func:`shoal.screen_heartbeats`).
    window : int, optional
        Cycles in the sliding window (default: the method's).
    online_scale : bool, optional
        Method 1's on-board sound-speed scale (default: on).
    sound_speed : {"estimate", "correct", "off"}
        The post-hoc range scale from the committed cycles: estimate it,
        estimate it and re-solve with it, or neither.
    assumed_sound_speed_mps : float
        Sound speed the ranges were converted with (m/s).
    georef : bool
        Georeference from the log's GPS fixes, when it has any.
    gps_noise_m : float
        GPS error, std per horizontal axis (m).
    current_std_mps : float
        Unknown water current to allow for in the lat/lon uncertainty, std per axis (m/s).
    live : bool
        Also run the live pass beside a smoothed or window estimate
        (``solution.live``; a second solve).
    at : {"cycles", "heartbeats"} or sequence of float
        The table's times: the cycle ends (default), every heartbeat's time
        (every robot at each), or the given times (s); see :func:`shoal.solve`.
        The lat/lon columns are the cycles' only: not added to other times.
    **options
        Further method options (:class:`shoal.SpeedOptions`, ``HeadingOptions``).

    Returns
    -------
    Run

    Raises
    ------
    ValueError
        A bad ``estimate`` or ``sound_speed``, an empty log, or one the method
        cannot solve (no speed for ``"speed"``).

    Examples
    --------
    >>> import shoal
    >>> res = shoal.simulate(shoal.default_scenario().with_updates(swarm={"n_robots": 6},
    ...                      duration_s=24.0), rng=2)
    >>> r = shoal.run(res.heartbeats, estimate="live")
    >>> r.solution.estimate, r.method_ran, sorted(r.table)[:3]
    ('live', 'speed', ['candidates', 'down', 'east'])
    """
    if estimate not in _ESTIMATES:
        raise ValueError(f"The 'estimate' parameter of run must be one of {', '.join(map(repr, _ESTIMATES))}. "
                         f"Got {estimate!r} instead.")
    if sound_speed not in _SOUND:
        raise ValueError(f"The 'sound_speed' parameter of run must be one of {', '.join(map(repr, _SOUND))}. "
                         f"Got {sound_speed!r} instead.")
    from shoal.io.screen import screen_heartbeats
    from shoal.solve import solve

    hbs = tuple(heartbeats)
    if not hbs:
        raise ValueError("no heartbeats")
    scr = None
    if screen:
        scr = screen_heartbeats(hbs)
        hbs = tuple(scr.heartbeats)
    opts = dict(options)
    if window is not None:
        opts["window"] = window
    if method in ("speed", "auto") and online_scale is not None:   # Method 1's, also when auto picks it
        opts["online_scale"] = bool(online_scale)
    opts["at"] = at
    sol = solve(hbs, method=method, origin=origin, estimate=estimate, live=live,
                sound_speed_mps=assumed_sound_speed_mps, **opts)
    scale, corrected = None, False
    if sound_speed == "correct":
        from shoal.solve.sound_speed import correct_sound_speed

        sol, scale, hbs = correct_sound_speed(hbs, method=method, origin=origin, estimate=estimate, live=False,
                                              assumed_sound_speed_mps=assumed_sound_speed_mps, solution=sol, **opts)
        corrected = scale.status == "estimated"
    elif sound_speed == "estimate":
        from shoal.solve.sound_speed import estimate_range_scale

        scale = estimate_range_scale(sol, hbs, assumed_sound_speed_mps=assumed_sound_speed_mps)
    table = sol.to_estimate_table()
    geo = None
    if georef and any(hb.gps is not None for hb in hbs):
        from shoal.solve.georef import georeference

        geo = georeference(sol, hbs, gps_noise_m=gps_noise_m, current_std_mps=current_std_mps)
        if geo.known.any() and not sol.resampled:   # per (cycle, robot)
            table.update(geo.to_columns())
    record = {"method": method, "origin": origin, "estimate": estimate, "screen": screen, "window": window,
              "online_scale": online_scale, "sound_speed": sound_speed,
              "assumed_sound_speed_mps": assumed_sound_speed_mps, "georef": georef, "gps_noise_m": gps_noise_m,
              "current_std_mps": current_std_mps, "live": live, "at": at, **options}
    return Run(sol, table, tuple(hbs), scr, scale, corrected, geo, record)
