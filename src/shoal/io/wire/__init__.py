"""The heartbeat on the wire: a bit-packed binary frame for slow acoustic modems.

A heartbeat travels as one small frame, declared field by field in
:data:`FIELDS` (name, width in bits, unit, resolution, range, when present).
The encoder and the decoder both walk that one table; ``docs/wire.md`` shows it
bit by bit and a test checks the document against the code.

What makes the frame small:

* **emission time** is not sent as a number: in the TDMA schedule robot ``i``
  emits at ``t0_s + c * cycle_period_s + slot_offsets_s[i]``; the frame carries
  only ``c mod 2**counter_bits`` (3 bits) and the receiver resolves the wrap
  from its own clock (``now``);
* **neighbour ids** are a bitmap, one bit per other robot of the swarm, in
  layout order; the ranges follow in that order;
* **ranges** are 9-bit codes of 0.1 m (0 to 51.0 m); code 511 is an escape
  followed by a 14-bit extension for longer ranges (51.1 to 1689.4 m), so the
  usual swarm (at most 50 m apart, the paper's figure) pays nothing for the
  rare long range;
* **range times** are not sent: the receiver puts each range at the arrival of
  the neighbour's latest ping before the heartbeat, ``emission_j + r / c``
  (``c`` = the layout's assumed sound speed, the same one that turned time of
  flight into ``r``); a range from an older ping carries a 2-bit age in cycles;
* **optional fields** (depth, heading, speed, GPS) have presence bits;
* the sender's **move** (:class:`~shoal.model.Move`) is told by the version
  field, which has the room: version 2 is a displacement over one cycle, its
  ``dt`` implied by the schedule (the interval since the sender's previous
  slot) and its value sent as a mean velocity, 7 bits a component in steps of
  0.02 m/s, *in place of the speed* (``|displacement| / dt`` is the mean
  speed, which the decoder puts in ``speed``); version 3 is any other move, with
  its form (displacement or mean heading) and its length in cycles (1 to 8).
  Frames without a move are version 1, unchanged.

A 20-robot heartbeat with all 19 ranges, depth, heading and speed is 29 bytes
plus a 2-byte CRC-16: **31 bytes**, one WHOI Micro-Modem 32-byte frame.  With
a movement vector in place of the speed it is **32 bytes**.  With
the default 4-byte authentication tag it is 35 bytes; with a 3-byte tag that
replaces the CRC (``WireLayout(tag_bytes=3, crc_with_tag=False)``) it is 32.

Integrity: CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, as
:func:`binascii.crc_hqx`): Hamming distance 4 for frames this short, so every
1-, 2- and 3-bit error and every burst of up to 16 bits is detected.
Authentication: truncated HMAC-SHA256 over the frame and the *absolute* cycle
number, with a :class:`ReplayGuard` keyed on (sender, cycle).

Files of frames (:func:`write_frames`, :func:`read_frames`) are a header that
holds the layout, then length-prefixed records with a sync word and their own
CRC, so a corrupted frame costs only itself.
"""

from __future__ import annotations

from shoal.io.wire.frame import FIELDS, Field, WIRE_VERSION, WireLayout
from shoal.io.wire.bits import crc16
from shoal.io.wire.encode import encode, frame_size_bytes, max_frame_size_bytes
from shoal.io.wire.decode import ReplayGuard, decode, quantise, rejection_reason
from shoal.io.wire.budget import LinkBudget, cycle_length_s, link_budget
from shoal.io.wire.files import FrameProblem, WireReadResult, read_frames, read_raw_frames, write_frames
from shoal.io.wire.table import field_table_markdown


__all__ = [
    "FIELDS",
    "WIRE_VERSION",
    "Field",
    "FrameProblem",
    "LinkBudget",
    "ReplayGuard",
    "WireReadResult",
    "WireLayout",
    "crc16",
    "cycle_length_s",
    "decode",
    "encode",
    "field_table_markdown",
    "frame_size_bytes",
    "link_budget",
    "max_frame_size_bytes",
    "quantise",
    "read_frames",
    "read_raw_frames",
    "rejection_reason",
    "write_frames",
]
