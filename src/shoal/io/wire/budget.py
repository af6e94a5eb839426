"""The acoustic link's budget: cycle length and airtime for a given frame size and bitrate."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from typing import Sequence

from shoal.model import Heartbeat
from shoal.io.wire.encode import frame_size_bytes
from shoal.io.wire.frame import WireLayout


def cycle_length_s(frame_bytes: int, n_robots: int, bitrate_bps: float, *, guard_s: float = 0.0) -> float:
    """TDMA cycle length: every robot sends one frame, each slot padded with ``guard_s``.

    ``guard_s`` is usually the longest propagation time in the swarm
    (max range / sound speed), so a slot's last bit has arrived everywhere
    before the next slot starts.  Modem preambles and FEC are not counted.

    Examples
    --------
    >>> cycle_length_s(32, 20, 80.0, guard_s=50 / 1500)
    64.66...
    """
    if not bitrate_bps > 0:
        raise ValueError(f"bitrate must be > 0 bit/s; got {bitrate_bps!r}")
    return n_robots * (8 * frame_bytes / bitrate_bps + guard_s)


@dataclass(frozen=True, slots=True)
class LinkBudget:
    """What a heartbeat log costs on the acoustic link (:func:`link_budget`, ``shoal link``).

    Attributes
    ----------
    n_heartbeats, n_robots : int
        Heartbeats in the log; robots in the layout.
    wire_bytes_mean, wire_bytes_max : float, int
        Encoded frame size per heartbeat, bytes.
    json_bytes_mean, json_bytes_max : float, int
        The same heartbeat as one compact JSON log line (no newline), bytes.
    guard_m, guard_s : float
        Guard per slot: the longest range (m) and its propagation time (s).
    cycles : tuple of (float, float, float)
        ``(bit rate in bit/s, wire cycle length s, JSON cycle length s)``.
    n_moves : int
        Heartbeats that carry a ``move``.
    wire_bytes_mean_without_move, wire_bytes_max_without_move : float, int
        The wire sizes with every ``move`` left out (the speed then travels
        in its place); equal to the sizes above when no heartbeat has a move.
    json_bytes_mean_without_move, json_bytes_max_without_move : float, int
        The same for the JSON lines.
    """

    n_heartbeats: int
    n_robots: int
    wire_bytes_mean: float
    wire_bytes_max: int
    json_bytes_mean: float
    json_bytes_max: int
    guard_m: float
    guard_s: float
    cycles: tuple[tuple[float, float, float], ...]
    n_moves: int = 0
    wire_bytes_mean_without_move: float = 0.0
    wire_bytes_max_without_move: int = 0
    json_bytes_mean_without_move: float = 0.0
    json_bytes_max_without_move: int = 0

    @property
    def wire_bits_per_cycle_max(self) -> int:
        """Bits one TDMA cycle carries with every robot sending its largest frame."""
        return 8 * self.n_robots * self.wire_bytes_max

    @property
    def json_bits_per_cycle_max(self) -> int:
        return 8 * self.n_robots * self.json_bytes_max


def link_budget(heartbeats: Sequence[Heartbeat], layout: WireLayout, *, bitrates_bps: Sequence[float] = (80.0, 1000.0),
                key: bytes | None = None, guard_m: float | None = None) -> LinkBudget:
    """Bytes per heartbeat, wire and JSON, and the TDMA cycle length at each bit rate.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat
        The log (each must be encodable under ``layout``).
    layout : WireLayout
        The swarm and its schedule.
    bitrates_bps : sequence of float
        Link bit rates, bit/s.
    key : bytes, optional
        Size authenticated frames (only its presence matters).
    guard_m : float, optional
        Range (m) whose propagation time pads every slot; default: the longest
        range in the log.

    Raises
    ------
    ValueError
        An empty log, a bit rate <= 0, or a heartbeat the wire cannot carry.
    """
    hbs = list(heartbeats)
    if not hbs:
        raise ValueError("link_budget needs at least one heartbeat")
    def sizes(hbs: Sequence[Heartbeat]) -> tuple[list[int], list[int]]:
        return ([frame_size_bytes(hb, layout, key=key) for hb in hbs],
                [len(json.dumps(hb.to_dict(), separators=(",", ":"), allow_nan=False).encode("utf-8")) for hb in hbs])

    wire, js = sizes(hbs)
    n_moves = sum(hb.move is not None for hb in hbs)
    wire0, js0 = sizes([replace(hb, move=None) for hb in hbs]) if n_moves else (wire, js)
    if guard_m is None:
        guard_m = max((rg.r for hb in hbs for rg in hb.ranges), default=0.0)
    guard_s = guard_m / layout.sound_speed_mps
    n = layout.n_robots
    cycles = tuple((float(b), cycle_length_s(max(wire), n, b, guard_s=guard_s),
                    cycle_length_s(max(js), n, b, guard_s=guard_s)) for b in bitrates_bps)
    return LinkBudget(len(hbs), n, sum(wire) / len(wire), max(wire), sum(js) / len(js), max(js),
                      float(guard_m), guard_s, cycles, n_moves, sum(wire0) / len(wire0), max(wire0),
                      sum(js0) / len(js0), max(js0))
