"""The journal of a ``shoal live`` run: every accepted heartbeat, every estimate, the checkpoints; SQLite.

One folder holds one run, resumed as often as it is restarted: ``journal.sqlite``
in WAL mode.  Each accepted heartbeat is committed in its own transaction
*before* the tracker sees it, so after ``kill -9`` at any moment every
heartbeat the service accepted is on disk; the estimates and checkpoints that followed it are committed after.  A
restart restores the last checkpoint and pushes the heartbeats journaled
after it again (:class:`shoal.live.service.LiveService`), so the estimates go
on exactly as an uninterrupted run's.

Tables::

    meta(key, value)                     the run's settings (JSON values): layout, method, origin, ...
    frames(seq, rx_wall, source, kind,   one row per accepted heartbeat, in acceptance order:
           now, sender, cycle, t,          kind 'frame' (raw = the wire frame, now = the receiver's
           raw, heartbeat)                 clock it was decoded with, cycle = its absolute cycle) or
                                           'json' (raw = the JSON line); heartbeat = the decoded
                                           heartbeat as a heartbeat-log line
    estimates(cycle, t, status, seq,     one row per solved cycle: seq = the last heartbeat pushed
              wall, record)                before it was made; record = its JSON (estimate and candidates)
    checkpoints(seq, cycle, wall, data)  the service's state after heartbeat seq: the tracker's checkpoint
                                           and the georeferencing window (the last few kept)

Rejected input never enters the journal: it is counted in the service's
health, not stored.  Times: ``rx_wall`` and ``wall`` are UNIX seconds (the
receiving computer's clock); ``t`` and ``now`` are on the swarm's clock (s).
"""

from __future__ import annotations

import json
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

__all__ = ["FrameRow", "Journal", "JOURNAL_FILE"]

#: The database file inside a journal folder.
JOURNAL_FILE = "journal.sqlite"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS frames (
    seq INTEGER PRIMARY KEY, rx_wall REAL NOT NULL, source TEXT NOT NULL, kind TEXT NOT NULL,
    now REAL, sender INTEGER NOT NULL, cycle INTEGER, t REAL NOT NULL, raw BLOB NOT NULL,
    heartbeat TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS estimates (
    cycle INTEGER PRIMARY KEY, t REAL NOT NULL, status TEXT NOT NULL, seq INTEGER NOT NULL,
    wall REAL NOT NULL, record TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS checkpoints (
    seq INTEGER PRIMARY KEY, cycle INTEGER NOT NULL, wall REAL NOT NULL, data BLOB NOT NULL);
"""


@dataclass(frozen=True, slots=True)
class FrameRow:
    """One accepted heartbeat as journaled (see the module docstring for the fields)."""

    seq: int
    rx_wall: float
    source: str
    kind: str
    now: float | None
    sender: int
    cycle: int | None
    t: float
    raw: bytes
    heartbeat: str


class Journal:
    """A ``shoal live`` run's SQLite journal (WAL mode), created or reopened in ``folder``.

    Parameters
    ----------
    folder : path-like
        The journal folder (created if missing).
    readonly : bool
        Open an existing journal for reading only (``shoal journal export``,
        the HTTP side's history); ``FileNotFoundError`` if there is none.

    Notes
    -----
    One connection per thread: the service's worker thread writes through
    one journal; readers open their own (WAL lets them read while it writes).
    """

    def __init__(self, folder: str | os.PathLike, *, readonly: bool = False):
        self.folder = Path(folder)
        self.path = self.folder / JOURNAL_FILE
        if readonly:
            if not self.path.is_file():
                raise FileNotFoundError(2, "no live journal here (expected journal.sqlite)", str(self.folder))
            self._db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, check_same_thread=False)
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            # NORMAL in WAL mode: a commit survives the process being killed (it is in the OS's
            # cache); only a power cut can lose the last transactions.
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_SCHEMA)
        self._db.execute("PRAGMA busy_timeout=5000")

    def close(self) -> None:
        """Close the connection (committed data is already on disk)."""
        self._db.close()

    def __enter__(self) -> "Journal":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ meta
    def meta(self) -> dict[str, Any]:
        """The run's settings, as stored (empty for a new journal)."""
        return {k: json.loads(v) for k, v in self._db.execute("SELECT key, value FROM meta")}

    def set_meta(self, **values: Any) -> None:
        """Store settings (JSON-ready values), in one transaction."""
        with self._tx():
            self._db.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                                 [(k, json.dumps(v, allow_nan=False)) for k, v in values.items()])

    # ------------------------------------------------------------------ frames
    def append_frame(self, *, rx_wall: float, source: str, kind: str, now: float | None, sender: int,
                     cycle: int | None, t: float, raw: bytes, heartbeat: str) -> int:
        """Journal one accepted heartbeat (committed on return); its sequence number."""
        with self._tx():
            cur = self._db.execute(
                "INSERT INTO frames (rx_wall, source, kind, now, sender, cycle, t, raw, heartbeat) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (rx_wall, source, kind, now, sender, cycle, t, bytes(raw), heartbeat))
        return int(cur.lastrowid)

    def frames(self, after_seq: int = 0) -> Iterator[FrameRow]:
        """Accepted heartbeats with ``seq > after_seq``, in acceptance order."""
        cur = self._db.execute("SELECT seq, rx_wall, source, kind, now, sender, cycle, t, raw, heartbeat "
                               "FROM frames WHERE seq > ? ORDER BY seq", (int(after_seq),))
        for row in cur:
            yield FrameRow(*row[:8], bytes(row[8]), row[9])

    def frame_count(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM frames").fetchone()[0])

    def last_frame(self) -> FrameRow | None:
        """The last accepted heartbeat, or None."""
        row = self._db.execute("SELECT seq, rx_wall, source, kind, now, sender, cycle, t, raw, heartbeat "
                               "FROM frames ORDER BY seq DESC LIMIT 1").fetchone()
        return None if row is None else FrameRow(*row[:8], bytes(row[8]), row[9])

    def recent_keys(self, per_sender: int) -> list[tuple[str, int, int | None, float]]:
        """``(kind, sender, cycle, t)`` of the last ``per_sender`` heartbeats of each sender, oldest first.

        What a restarted receiver needs to refuse a repeat of a heartbeat it
        already accepted (its replay guard and duplicate check).
        """
        cur = self._db.execute(
            "SELECT kind, sender, cycle, t FROM (SELECT kind, sender, cycle, t, seq, ROW_NUMBER() OVER "
            "(PARTITION BY sender ORDER BY seq DESC) AS k FROM frames) WHERE k <= ? ORDER BY seq",
            (int(per_sender),))
        return [(k, int(s), None if c is None else int(c), float(t)) for k, s, c, t in cur]

    # ------------------------------------------------------------------ estimates
    def put_estimates(self, rows: list[tuple[int, float, str, int, float, str]],
                      checkpoint: tuple[int, int, float, bytes] | None = None, keep_checkpoints: int = 2) -> None:
        """Journal estimates ``(cycle, t, status, seq, wall, record_json)`` and optionally a checkpoint.

        One transaction: an estimate and the checkpoint taken after it are on
        disk together or not at all.  Only the last ``keep_checkpoints``
        checkpoints are kept.
        """
        with self._tx():
            self._db.executemany("INSERT OR REPLACE INTO estimates (cycle, t, status, seq, wall, record) "
                                 "VALUES (?, ?, ?, ?, ?, ?)", rows)
            if checkpoint is not None:
                self._db.execute("INSERT OR REPLACE INTO checkpoints (seq, cycle, wall, data) VALUES (?, ?, ?, ?)",
                                 (checkpoint[0], checkpoint[1], checkpoint[2], bytes(checkpoint[3])))
                self._db.execute("DELETE FROM checkpoints WHERE seq NOT IN "
                                 "(SELECT seq FROM checkpoints ORDER BY seq DESC LIMIT ?)", (int(keep_checkpoints),))

    def estimate_record(self, cycle: int) -> str | None:
        """The journaled JSON record of ``cycle``, or None."""
        row = self._db.execute("SELECT record FROM estimates WHERE cycle = ?", (int(cycle),)).fetchone()
        return None if row is None else row[0]

    def last_estimate_record(self) -> str | None:
        row = self._db.execute("SELECT record FROM estimates ORDER BY cycle DESC LIMIT 1").fetchone()
        return None if row is None else row[0]

    def estimate_index(self) -> list[tuple[int, float, str]]:
        """``(cycle, t, status)`` of every journaled estimate, by cycle."""
        return [(int(c), float(t), s) for c, t, s in
                self._db.execute("SELECT cycle, t, status FROM estimates ORDER BY cycle")]

    def last_checkpoint(self) -> tuple[int, int, bytes] | None:
        """``(seq, cycle, data)`` of the newest checkpoint, or None."""
        row = self._db.execute("SELECT seq, cycle, data FROM checkpoints ORDER BY seq DESC LIMIT 1").fetchone()
        return None if row is None else (int(row[0]), int(row[1]), bytes(row[2]))

    # ------------------------------------------------------------------ export
    def export_log(self, path: str | os.PathLike) -> int:
        """Write the accepted heartbeats as a heartbeat log (JSON Lines), in acceptance order; how many."""
        n = 0
        with open(path, "w", encoding="utf-8", newline="\n") as fh:
            for (line,) in self._db.execute("SELECT heartbeat FROM frames ORDER BY seq"):
                fh.write(line + "\n")
                n += 1
        return n

    # ------------------------------------------------------------------ internals
    def _tx(self):
        return _Transaction(self._db)


class _Transaction:
    def __init__(self, db: sqlite3.Connection):
        self.db = db

    def __enter__(self):
        self.db.execute("BEGIN IMMEDIATE")
        return self.db

    def __exit__(self, exc_type, *_):
        self.db.execute("ROLLBACK" if exc_type else "COMMIT")
