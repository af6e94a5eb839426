"""Putting a log's heartbeats back on a link, as a modem gateway would: one frame per datagram.

:func:`replay` sends ``(t, frame)`` pairs at their times, real or accelerated,
optionally dropping some (lost on the acoustic link) or flipping one bit of
some (damaged, and then refused by the receiver's CRC or tag), so that a
mission can be rehearsed end to end against ``shoal live``.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

__all__ = ["ReplayStats", "replay"]


@dataclass(frozen=True)
class ReplayStats:
    """What :func:`replay` did.

    Attributes
    ----------
    frames : int
        Frames in the input.
    sent : int
        Datagrams sent (corrupted ones included).
    dropped : int
        Frames left out (``loss``).
    corrupted : int
        Frames sent with one bit flipped (``corrupt``).
    wall_s : float
        Wall-clock seconds the replay took.
    """

    frames: int
    sent: int
    dropped: int
    corrupted: int
    wall_s: float


def replay(frames: Sequence[tuple[float, bytes]], address: tuple[str, int], *, speed: float = 1.0,
           loss: float = 0.0, corrupt: float = 0.0, rng: np.random.Generator | int | None = None,
           send: Callable[[bytes], None] | None = None, sleep: Callable[[float], None] = time.sleep) -> ReplayStats:
    """Send ``frames`` to ``address`` over UDP, each at its time divided by ``speed``.

    Parameters
    ----------
    frames : sequence of (float, bytes)
        ``(t_s, frame)``: swarm time (s) and the frame; sent in time order,
        the first at once.
    address : (str, int)
        Host and UDP port of the receiver.
    speed : float
        Time acceleration: 10 sends a 10-minute mission in one minute (> 0;
        ``inf``: as fast as possible).
    loss, corrupt : float
        Probability that a frame is dropped, or sent with one random bit
        flipped (each in [0, 1]).
    rng : numpy.random.Generator, int or None
        Randomness for ``loss`` and ``corrupt``.
    send : callable, optional
        ``send(datagram)`` instead of a UDP socket (a test seam).
    sleep : callable
        How to wait (s).

    Returns
    -------
    ReplayStats

    Raises
    ------
    ValueError
        A bad ``speed``, ``loss`` or ``corrupt``.
    """
    if not (isinstance(speed, (int, float)) and speed > 0):
        raise ValueError(f"The 'speed' parameter of replay must be a number > 0. Got {speed!r} instead.")
    for name, p in (("loss", loss), ("corrupt", corrupt)):
        if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
            raise ValueError(f"The '{name}' parameter of replay must be a probability in [0, 1]. Got {p!r} instead.")
    gen = np.random.default_rng(rng)
    items = sorted(frames, key=lambda x: x[0])
    sock = None
    if send is None:
        fam = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        sock = socket.socket(fam, socket.SOCK_DGRAM)

        def send(data: bytes) -> None:
            sock.sendto(data, address)

    sent = dropped = corrupted = 0
    w0 = time.monotonic()
    t_first = items[0][0] if items else 0.0
    try:
        for t, fr in items:
            due = w0 + (t - t_first) / speed
            wait = due - time.monotonic()
            if wait > 0:
                sleep(wait)
            if loss and gen.random() < loss:
                dropped += 1
                continue
            data = bytes(fr)
            if corrupt and gen.random() < corrupt and data:
                bit = int(gen.integers(8 * len(data)))
                buf = bytearray(data)
                buf[bit // 8] ^= 0x80 >> (bit % 8)
                data = bytes(buf)
                corrupted += 1
            send(data)
            sent += 1
    finally:
        if sock is not None:
            sock.close()
    return ReplayStats(len(items), sent, dropped, corrupted, time.monotonic() - w0)
