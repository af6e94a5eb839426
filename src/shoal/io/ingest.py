"""One way in for heartbeats: a JSON Lines log or a binary frame file, validated and screened.

:func:`load_heartbeats` reads either format (a frame file is recognised by its
magic bytes), rejects what is malformed (bad lines; truncated, corrupted,
forged or replayed frames), screens the rest across heartbeats
(:mod:`shoal.io.screen`), and accounts for every rejected item by kind, so a
solver can run on what remains and the user can see exactly what was lost and
why.  With ``rejects=PATH`` every rejected line, frame or range is written
there, one JSON object a line.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Literal

from shoal.io.log import read_log
from shoal.io.screen import ScreenResult, screen_heartbeats
from shoal.model import Heartbeat

__all__ = ["Ingested", "is_frame_file", "load_heartbeats"]

_FRAME_MAGIC = b"SHOALWF"


def is_frame_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a binary frame file written by :func:`shoal.io.wire.write_frames`."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(_FRAME_MAGIC)) == _FRAME_MAGIC
    except OSError:
        return False


@dataclass(frozen=True)
class Ingested:
    """Heartbeats ready for a solver, and the account of everything rejected.

    Attributes
    ----------
    heartbeats : tuple of Heartbeat
        Accepted heartbeats, sorted by emission time.
    source : {"log", "frames"}
    n_read : int
        Lines (log) or frame records (frames) read.
    rejected : dict of str to int
        Items refused before screening, by kind: ``bad_line`` for log lines;
        for frames the decoder's kinds (``checksum``, ``authentication``,
        ``replay``, ``truncated``, ...).
    screen : ScreenResult
        The screening of the decoded heartbeats (its ``counts`` by kind).
    problems : tuple
        The decoder's / reader's problems, each with file and position.
    """

    heartbeats: tuple[Heartbeat, ...]
    source: str
    n_read: int
    rejected: dict[str, int]
    screen: ScreenResult
    problems: tuple = field(default=())

    def counts(self) -> dict[str, int]:
        """Every rejected or flagged item, by kind (decoding and screening together)."""
        out = Counter(self.rejected)
        out.update(self.screen.counts)
        return dict(out)

    def summary(self) -> str:
        what = "lines" if self.source == "log" else "frames"
        parts = [f"{len(self.heartbeats)} heartbeats from {self.n_read} {what}"]
        if self.rejected:
            parts.append("refused " + ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())))
        if self.screen.flags:
            parts.append(self.screen.summary().replace("screening: ", "screening "))
        return "; ".join(parts)


def load_heartbeats(path: str | os.PathLike, *, key: bytes | None = None,
                    on_error: Literal["raise", "skip"] = "skip", rejects: str | os.PathLike | None = None,
                    screen: bool = True, **screen_options: Any) -> Ingested:
    """Read a log or frame file, reject the malformed, screen the rest.

    Parameters
    ----------
    path : path-like
        JSON Lines heartbeat log, or a frame file (``shoal encode``).
    key : bytes, optional
        Swarm key, for authenticated frames.
    on_error : {"skip", "raise"}
        Skip malformed lines / frames (counted) or stop at the first.
    rejects : path-like, optional
        Write every rejected line, frame and screened-out item here.
    screen : bool
        Run :func:`~shoal.io.screen.screen_heartbeats` (default).
    **screen_options
        Passed to :func:`~shoal.io.screen.screen_heartbeats` (``max_range_m``, ...).

    Raises
    ------
    LogFormatError, DecodeError
        With ``on_error="raise"``, or when the file cannot be read at all.
    """
    fname = os.fspath(path)
    if is_frame_file(fname):
        from shoal.io.wire import read_frames

        res = read_frames(fname, key=key, on_error=on_error, rejects=rejects)
        rejected = dict(Counter(p.kind for p in res.problems))
        hbs, n_read, source, problems = res.heartbeats, res.n_frames, "frames", res.problems
    else:
        res = read_log(fname, on_error="raise" if on_error == "raise" else "skip", rejects=rejects)
        rejected = {"bad_line": res.n_rejected} if res.n_rejected else {}
        hbs, n_read, source, problems = res.heartbeats, res.n_lines, "log", res.problems
    if screen:
        scr = screen_heartbeats(hbs, **screen_options)
    else:
        scr = ScreenResult(tuple(sorted(hbs, key=lambda h: h.t)), (), None)
    if rejects is not None and scr.flags:
        with open(rejects, "a", encoding="utf-8") as fh:
            for f in scr.flags:
                fh.write(json.dumps({"source": "screening", **f.to_dict()}) + "\n")
    return Ingested(scr.heartbeats, source, n_read, rejected, scr, tuple(problems))
