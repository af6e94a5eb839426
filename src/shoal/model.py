"""Value types shared by every part of shoal.

Conventions (the whole package follows them):

* frame: local NED, metres; ``north`` = x, ``east`` = y, ``down`` = depth,
  positive down;
* heading: degrees clockwise from north, in [0, 360); a robot moving on heading
  ``psi`` moves along ``(cos psi, sin psi)`` in (north, east);
* time: seconds on the swarm's common clock.

All types are frozen dataclasses: use :func:`dataclasses.replace` for variants.
Validation of untrusted input happens in :mod:`shoal.io.log`; constructing these
directly trusts the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = ["GpsFix", "Heartbeat", "Move", "Range"]


@dataclass(frozen=True, slots=True)
class Range:
    """One acoustic range a robot measured to a neighbour.

    Parameters
    ----------
    id : int
        The neighbour's robot id.
    r : float
        Range in metres (time of flight times the *assumed* sound speed).
    t : float or None
        When it was measured (seconds, common clock): the arrival time of the
        neighbour's ping.  ``None`` means "at the heartbeat's emission time".
    """

    id: int
    r: float
    t: float | None = None


@dataclass(frozen=True, slots=True)
class GpsFix:
    """A GPS fix of a surfaced robot: WGS84 latitude and longitude in degrees."""

    lat: float
    lon: float


@dataclass(frozen=True, slots=True)
class Move:
    """The sender's own estimate of its horizontal movement over the ``dt`` seconds that end at the heartbeat.

    The robot integrates its compass and speed log on board at their own rate
    (the paper's "last estimated movement vector").  A robot with a speed log
    sends the displacement (``north``, ``east``); one without sends only the
    direction, the circular mean of its compass over the interval (``heading``).

    Parameters
    ----------
    dt : float
        Length of the interval, seconds, ending at the heartbeat's ``t``.
    north, east : float or None
        Displacement over the interval, metres (NED); both or neither.
    heading : float or None
        Circular mean of the compass over the interval, degrees clockwise from
        north, [0, 360); set when the displacement is not.

    Examples
    --------
    >>> Move(dt=4.0, north=1.52, east=-0.31).has_vector
    True
    >>> Move(dt=4.0, heading=47.5).has_vector
    False
    """

    dt: float
    north: float | None = None
    east: float | None = None
    heading: float | None = None

    @property
    def has_vector(self) -> bool:
        """Whether the displacement itself (not only its direction) is known."""
        return self.north is not None and self.east is not None

    def to_dict(self) -> dict[str, float]:
        """The JSON-ready form of ``docs/formats.md``."""
        out: dict[str, float] = {}
        if self.has_vector:
            out["north"] = _num(self.north)
            out["east"] = _num(self.east)
        if self.heading is not None:
            out["heading"] = _num(self.heading)
        out["dt"] = _num(self.dt)
        return out


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """One heartbeat, as broadcast by robot ``id`` at time ``t``.

    Parameters
    ----------
    id : int
        Sender's robot id.
    t : float
        Emission time, seconds on the common clock.
    depth : float or None
        Depth in metres, positive down.
    heading : float or None
        Compass heading, degrees clockwise from north, [0, 360).
    speed : float or None
        Speed through water in m/s, where a speed log is fitted.
    ranges : tuple of Range
        The sender's latest ranges to its neighbours.
    gps : GpsFix or None
        A GPS fix, when the sender is at the surface.
    extra : mapping
        Any other key found in the log line, kept and ignored.
    move : Move or None
        The sender's own estimate of its movement over the interval ending at ``t``.

    Examples
    --------
    >>> hb = Heartbeat(id=3, t=12.5, depth=21.3, heading=47.0,
    ...                ranges=(Range(1, 12.31, 12.29), Range(4, 33.05)))
    >>> hb.range_times()
    (12.29, 12.5)
    """

    id: int
    t: float
    depth: float | None = None
    heading: float | None = None
    speed: float | None = None
    ranges: tuple[Range, ...] = ()
    gps: GpsFix | None = None
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False)
    move: Move | None = None

    def range_times(self) -> tuple[float, ...]:
        """Measurement time of each range, defaulting to the emission time."""
        return tuple(self.t if rg.t is None else rg.t for rg in self.ranges)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready form documented in ``docs/formats.md``."""
        out: dict[str, Any] = {"id": self.id, "t": _num(self.t)}
        if self.depth is not None:
            out["depth"] = _num(self.depth)
        if self.heading is not None:
            out["heading"] = _num(self.heading)
        if self.speed is not None:
            out["speed"] = _num(self.speed)
        rs = []
        for rg in self.ranges:
            d: dict[str, Any] = {"id": rg.id, "r": _num(rg.r)}
            if rg.t is not None:
                d["t"] = _num(rg.t)
            rs.append(d)
        out["ranges"] = rs
        if self.gps is not None:
            out["gps"] = {"lat": self.gps.lat, "lon": self.gps.lon}
        if self.move is not None:
            out["move"] = self.move.to_dict()
        for k, v in self.extra.items():
            out.setdefault(k, v)
        return out


def _num(x: float) -> float:
    """Round for the text log: 1e-6 (a micrometre, a microsecond) is far below any sensor."""
    x = float(x)
    return round(x, 6) if math.isfinite(x) else x
