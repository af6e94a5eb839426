"""Files of frames: a header holding the layout, then length-prefixed, CRC-checked records."""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Literal

from shoal.errors import AuthenticationError, ChecksumError, DecodeError, KeyRequiredError
from shoal.io.log import write_rejects
from shoal.model import Heartbeat
from shoal.io.wire.bits import crc16
from shoal.io.wire.decode import ReplayGuard, decode
from shoal.io.wire.frame import WireLayout


_MAGIC = b"SHOALWF\x01"
_SYNC = b"\xa5\x5a"
_REC = struct.Struct("<Bd")  # frame length, receive time (s)
_REC_HEAD = len(_SYNC) + _REC.size + 2


@dataclass(frozen=True, slots=True)
class FrameProblem:
    """A frame (or a stretch of a frame file) that could not be decoded."""

    file: str
    frame: int | None
    offset: int
    kind: str
    message: str
    data: bytes = b""

    def __str__(self) -> str:
        where = f"frame {self.frame}" if self.frame is not None else "record"
        return f"{self.file} {where} (byte {self.offset}): {self.message}"

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.file, "frame": self.frame, "offset": self.offset, "kind": self.kind,
                "error": self.message, "hex": self.data.hex()}


@dataclass(frozen=True, slots=True)
class WireReadResult:
    """What :func:`read_frames` read.

    Attributes
    ----------
    layout : WireLayout
        The layout from the file header.
    heartbeats : tuple of Heartbeat
        Decoded heartbeats, in file order.
    problems : tuple of FrameProblem
        Every frame or stretch refused.
    n_frames : int
        Records found (decoded + refused frames).
    rejects_path : str or None
        Where refused frames were written.
    """

    layout: WireLayout
    heartbeats: tuple[Heartbeat, ...]
    problems: tuple[FrameProblem, ...]
    n_frames: int
    rejects_path: str | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def counts(self) -> dict[str, int]:
        """Refusals by kind (``checksum``, ``authentication``, ``decode``, ``record``)."""
        out: dict[str, int] = {}
        for p in self.problems:
            out[p.kind] = out.get(p.kind, 0) + 1
        return out


def write_frames(path: str | os.PathLike, layout: WireLayout, frames: Iterable[tuple[float, bytes]]) -> int:
    """Write frames to a file; return how many.

    Format (all integers little-endian)::

        "SHOALWF\\x01"   magic, 8 bytes (last byte: file format version)
        u32 L           length of the layout JSON
        L bytes         WireLayout.to_dict() as UTF-8 JSON
        u16             CRC-16 of the JSON
        then per frame:
        A5 5A           sync word
        u8 n            frame length
        f64             receive time, s (resolves the cycle counter)
        u16             CRC-16 of (n, receive time)
        n bytes         the frame

    A reader that meets a corrupted record header scans for the next sync word,
    so one damaged frame loses only itself.

    Parameters
    ----------
    frames : iterable of (float, bytes)
        ``(receive_time_s, frame)``; ``shoal encode`` uses the emission time.
    """
    head = json.dumps(layout.to_dict(), separators=(",", ":")).encode("utf-8")
    n = 0
    with open(path, "wb") as fh:
        fh.write(_MAGIC + struct.pack("<I", len(head)) + head + struct.pack("<H", crc16(head)))
        for rx, fr in frames:
            if not 0 < len(fr) < 256:
                raise ValueError(f"frame {n} is {len(fr)} bytes; a record holds 1 to 255")
            rec = _REC.pack(len(fr), float(rx))
            fh.write(_SYNC + rec + struct.pack("<H", crc16(rec)) + fr)
            n += 1
    return n


def _read_header(data: bytes, fname: str) -> tuple[WireLayout, int]:
    if data[:8] != _MAGIC:
        raise DecodeError(f"{fname}: not a shoal frame file (magic {data[:8]!r}, expected {_MAGIC!r})")
    if len(data) < 12:
        raise DecodeError(f"{fname}: file header truncated")
    (L,) = struct.unpack_from("<I", data, 8)
    if len(data) < 14 + L:
        raise DecodeError(f"{fname}: file header truncated (layout of {L} bytes announced, file has {len(data)})")
    head = data[12: 12 + L]
    (crc,) = struct.unpack_from("<H", data, 12 + L)
    if crc16(head) != crc:
        raise ChecksumError(f"{fname}: file header (the layout) is corrupted: CRC mismatch")
    try:
        layout = WireLayout.from_dict(json.loads(head.decode("utf-8")))
    except (ValueError, TypeError, UnicodeDecodeError) as exc:
        raise DecodeError(f"{fname}: file header has a bad layout: {exc}") from None
    return layout, 14 + L


def _open_frame_file(path: str | os.PathLike) -> tuple[str, bytes, WireLayout, int]:
    """``(file name, its bytes, the layout of its header, where the records start)``; DecodeError if unreadable."""
    fname = os.fspath(path)
    try:
        data = Path(fname).read_bytes()
    except OSError as exc:
        raise DecodeError(f"{fname}: cannot open: {exc.strerror}") from None
    layout, start = _read_header(data, fname)
    return fname, data, layout, start


def _records(data: bytes, start: int, fname: str) -> Iterator[tuple[int, float, bytes] | FrameProblem]:
    """Yield (offset, rx time, frame) for each sound record, FrameProblem for damage."""
    p = start
    n = len(data)
    while p < n:
        if data[p:p + 2] != _SYNC:
            q = data.find(_SYNC, p + 1)
            q = n if q < 0 else q
            yield FrameProblem(fname, None, p, "record", f"{q - p} bytes without a record sync word skipped",
                               data[p:q])
            p = q
            continue
        if p + _REC_HEAD > n:
            yield FrameProblem(fname, None, p, "record", "record header truncated at end of file", data[p:])
            return
        rec = data[p + 2: p + 2 + _REC.size]
        (crc,) = struct.unpack_from("<H", data, p + 2 + _REC.size)
        if crc16(rec) != crc:
            q = data.find(_SYNC, p + 1)
            q = n if q < 0 else q
            yield FrameProblem(fname, None, p, "record", "record header corrupted (CRC mismatch); "
                               f"{q - p} bytes skipped to the next sync word", data[p:q])
            p = q
            continue
        length, rx = _REC.unpack(rec)
        body = data[p + _REC_HEAD: p + _REC_HEAD + length]
        if len(body) < length:
            yield FrameProblem(fname, None, p, "record", f"frame truncated at end of file "
                               f"({len(body)} of {length} bytes)", data[p:])
            return
        yield p, rx, body
        p += _REC_HEAD + length


def read_frames(path: str | os.PathLike, *, key: bytes | None = None, on_error: Literal["raise", "skip"] = "skip",
                rejects: str | os.PathLike | None = None, replay_guard: ReplayGuard | None = None) -> WireReadResult:
    """Read and decode a file written by :func:`write_frames`.

    Parameters
    ----------
    key : bytes, optional
        Swarm key for tagged frames.
    on_error : {"skip", "raise"}
        ``"skip"``: refuse bad frames, count them and carry on; ``"raise"``:
        stop at the first with its :class:`~shoal.errors.DecodeError`
        (message: file, frame index, byte offset, reason).
    rejects : path-like, optional
        Write each refused frame or stretch here, one JSON object a line
        (``file, frame, offset, kind, error, hex``).
    replay_guard : ReplayGuard, optional
        Defaults to a fresh guard when a key is given (a repeated frame is a
        replay), none otherwise.

    Raises
    ------
    DecodeError
        The file is not a frame file or its header is damaged (nothing can
        be decoded); with ``on_error="raise"``, the first bad frame.
    KeyRequiredError
        Without ``key``, frames carry authentication tags and either
        ``on_error="raise"`` or no frame decoded: one error for the file,
        with how many frames are tagged (not one per frame).
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip'; got {on_error!r}")
    fname, data, layout, start = _open_frame_file(path)
    if replay_guard is None and key is not None:
        replay_guard = ReplayGuard()
    hbs: list[Heartbeat] = []
    problems: list[FrameProblem] = []
    k = 0
    n_keyless = 0     # tagged frames refused for want of a key: judged once the whole file is read
    for rec in _records(data, start, fname):
        if isinstance(rec, FrameProblem):
            prob = rec
        else:
            off, rx, body = rec
            try:
                hbs.append(decode(body, layout, key=key, now=rx, replay_guard=replay_guard))
                k += 1
                continue
            except DecodeError as exc:
                kind = ("checksum" if isinstance(exc, ChecksumError) else
                        "authentication" if isinstance(exc, AuthenticationError) else "decode")
                prob = FrameProblem(fname, k, off, kind, str(exc), body)
                k += 1
                if isinstance(exc, KeyRequiredError):
                    n_keyless += 1
                    problems.append(prob)
                    continue
        if on_error == "raise":
            err = {"checksum": ChecksumError, "authentication": AuthenticationError}.get(prob.kind, DecodeError)
            raise err(str(prob))
        problems.append(prob)
    if n_keyless and (on_error == "raise" or not hbs):
        raise KeyRequiredError(f"{fname}: frames are authenticated (a tag on {n_keyless} of {k} frames) "
                               "and no key was given")
    rej = write_rejects(rejects, (p.to_dict() for p in problems)) if rejects is not None and problems else None
    return WireReadResult(layout, tuple(hbs), tuple(problems), k, rej)


def read_raw_frames(path: str | os.PathLike) -> tuple[WireLayout, list[tuple[float, bytes]], int]:
    """The layout and the undecoded frames of a frame file: what a sender puts on the link again.

    Returns ``(layout, [(receive_time_s, frame), ...], n_damaged)``: every
    sound record in file order, and how many damaged stretches were skipped.

    Raises
    ------
    DecodeError
        The file is not a frame file or its header is damaged.
    """
    fname, data, layout, start = _open_frame_file(path)
    out, bad = [], 0
    for rec in _records(data, start, fname):
        if isinstance(rec, FrameProblem):
            bad += 1
        else:
            out.append((rec[1], rec[2]))
    return layout, out, bad
