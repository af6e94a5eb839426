"""The live service's core: received bytes in, journaled heartbeats and live estimates out.

:class:`LiveService` owns everything that has state -- the wire layout and
key, the :class:`~shoal.io.wire.ReplayGuard`, the receiver's swarm clock, the
:class:`~shoal.solve.tracker.Tracker` and the :class:`~shoal.live.journal.Journal`
-- and one worker thread that does all the work in arrival order:

1. **screen** (in the caller's thread, :meth:`LiveService.submit`): an item
   longer than a frame (or a line) can be is refused at once (``oversized``);
   the rest wait in a bounded queue (full: ``overload``), so a flood costs
   bounded memory;
2. **decode and authenticate**: a frame goes through
   :func:`shoal.io.wire.decode` with the key and the replay guard; a JSON line
   through :func:`shoal.io.log.parse_heartbeat`, then a duplicate check
   (same robot and emission time) and a clock check (a heartbeat far ahead
   of the newest is refused, ``clock_jump``).  Refusals are counted by reason
   (:data:`REASONS`), the last few kept with their message; none enters the
   journal;
3. **journal**: the accepted item (the frame's bytes and the clock reading it
   was decoded with, or the JSON line) and its heartbeat-log line are
   committed before anything else happens to it.  A restart decodes (or
   parses) the journaled items again, so it pushes exactly the heartbeats
   the first run pushed;
4. **track**: :meth:`Tracker.push`; each estimate it returns is journaled
   (with a checkpoint every few cycles) and published to the HTTP side.

The estimates are a function of the accepted heartbeats and their order only:
the tracker runs on the heartbeats' own times (the swarm's clock); the wall
clock is used for health figures (last heard, update latency) and to turn the
3-bit cycle counter of a frame into an absolute cycle (:class:`SwarmClock`).
"""

from __future__ import annotations

import json
import math
import pickle
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from shoal.errors import DecodeError, ShoalError
from shoal.live.journal import Journal
from shoal.model import Heartbeat

__all__ = ["REASONS", "LiveError", "LiveService", "SwarmClock"]

#: Why an item was refused (the keys of ``health["rejected_by_reason"]``).
REASONS = ("oversized", "overload", "truncated", "checksum", "authentication", "key_required", "replay",
           "malformed", "no_layout", "bad_line", "duplicate", "clock_jump", "unknown_robot", "tracker")

_SOURCES = ("udp", "tcp", "stdin", "local")
_RECENT_REJECTS = 50
_GUARD_CYCLES = 64           # the replay guard's window, cycles
_JUMP_CYCLES = 16            # a JSON heartbeat more than this many cycles ahead of the newest is refused
_JUMP_S_NO_PERIOD = 120.0    # the same before the cycle period is known, seconds
_SILENT_CYCLES = 3           # a robot not heard for this many cycles is flagged silent


class LiveError(ShoalError):
    """The live service cannot start: a journal made with other settings, a method the tracker refuses, ..."""


class SwarmClock:
    """The receiver's estimate of the swarm's clock (s), from the wall clock.

    Before any heartbeat is accepted it stands at ``start_s``; each accepted
    heartbeat later than the last re-anchors it at its emission time, and it
    then runs at ``rate`` swarm seconds per wall second (1 in the field; the
    replay's ``--speed`` in a rehearsal).  Only the frame's cycle counter is
    resolved with it, so it must be within a few cycles of the truth.

    Parameters
    ----------
    rate : float
        Swarm seconds per wall second (> 0).
    start_s : float
        Swarm time before the first anchor (s).
    """

    def __init__(self, rate: float = 1.0, start_s: float = 0.0):
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise ValueError(f"The 'rate' parameter of SwarmClock must be a finite number > 0. Got {rate!r} instead.")
        self.rate = float(rate)
        self.start_s = float(start_s)
        self.anchor: tuple[float, float] | None = None     # (swarm t, wall time)

    def now(self, wall: float) -> float:
        """Swarm time (s) at wall time ``wall`` (UNIX s)."""
        if self.anchor is None:
            return self.start_s
        t, w = self.anchor
        return t + max(0.0, wall - w) * self.rate

    def observe(self, t_s: float, wall: float) -> None:
        """An accepted heartbeat emitted at ``t_s`` arrived at ``wall``: re-anchor if it is the latest."""
        if self.anchor is None or t_s > self.anchor[0]:
            self.anchor = (float(t_s), float(wall))


@dataclass
class _Health:
    started_wall: float = field(default_factory=time.time)
    received: dict = field(default_factory=lambda: {s: 0 for s in _SOURCES})
    accepted: int = 0
    rejected: dict = field(default_factory=lambda: {r: 0 for r in REASONS})
    recent: deque = field(default_factory=lambda: deque(maxlen=_RECENT_REJECTS))
    last_heard: dict = field(default_factory=dict)      # id -> [wall, swarm t, count]
    latency_last: float = math.nan
    latency_sum: float = 0.0
    latency_max: float = 0.0
    latency_n: int = 0
    solver_errors: int = 0
    resumed_frames: int = 0
    resumed_from_cycle: int | None = None
    restart_mismatch: int = 0


class LiveService:
    """Receive, authenticate, journal and track heartbeats; the latest estimate for the HTTP side.

    Parameters
    ----------
    journal_dir : path-like
        The journal folder (:class:`~shoal.live.journal.Journal`);
        an existing journal is resumed.
    layout : WireLayout, optional
        The swarm's wire layout, needed to decode frames (a resumed journal
        holds its own).  With a layout the roster is fixed to its ids.
    key : bytes, optional
        Swarm key: frames must then carry a valid tag, and JSON lines (bench
        input, which carry none) are refused.
    method : str
        The tracker's method (:class:`~shoal.solve.tracker.Tracker`).
    origin : int, optional
        Origin robot id (default: the tracker's choice, the smallest id).
    clock_rate, clock_start_s : float
        :class:`SwarmClock` parameters.  Default start: the layout's ``t0_s``
        for a new journal; a resumed one anchors the clock at its last
        journaled heartbeat and its arrival, and lets it run since.  A
        ``clock_start_s`` given says what the swarm clock reads now, and
        wins over the journal's anchor.
    checkpoint_every : int
        Journal the tracker's checkpoint every this many cycles.
    queue_max : int
        Items waiting for the worker at most; more are refused (``overload``).
    max_line_bytes : int
        Longest JSON line accepted, bytes.
    tracker_options : dict, optional
        Further options for the tracker (e.g. ``{"window": 4}``).
    geo_window : int
        Latitude and longitude (:func:`shoal.solve.georef.georeference`,
        causal) come from the GPS fixes of the last this many cycles: a
        member that surfaced longer ago no longer anchors the swarm.
    gps_noise_m : float
        GPS error, std per horizontal axis (m).

    Raises
    ------
    LiveError
        The journal was made with another layout, method or origin, or the
        tracker refuses the method or an option.
    """

    def __init__(self, journal_dir, *, layout=None, key: bytes | None = None, method: str = "speed",
                 origin: int | None = None, clock_rate: float = 1.0, clock_start_s: float | None = None,
                 checkpoint_every: int = 5, queue_max: int = 4096, max_line_bytes: int = 65536,
                 tracker_options: dict | None = None, geo_window: int = 100, gps_noise_m: float = 2.0):
        from shoal.io.wire import WireLayout, max_frame_size_bytes

        self.journal = Journal(journal_dir)
        self.key = key
        self.checkpoint_every = max(1, int(checkpoint_every))
        self.geo_window = max(2, int(geo_window))
        self.gps_noise_m = float(gps_noise_m)
        self._geo_cycles: deque = deque(maxlen=self.geo_window)   # recent estimates (candidates stripped)
        self._geo_hbs: deque = deque(maxlen=256 * self.geo_window)  # the heartbeats they were made from
        self.max_line_bytes = int(max_line_bytes)
        self._lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue(maxsize=int(queue_max))
        self._health = _Health()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self.on_update: Callable[[dict], None] | None = None
        self._estimate: dict | None = None
        self._candidates: dict | None = None
        self.version = 0

        meta = self.journal.meta()
        opts = dict(tracker_options or {})
        want = {"method": method, "origin": origin, "tracker_options": opts,
                "layout": None if layout is None else layout.to_dict()}
        if meta:
            self._check_same_settings(meta, want, layout_given=layout is not None)
            method, origin, opts = meta["method"], meta["origin"], meta["tracker_options"]
            layout = None if meta["layout"] is None else WireLayout.from_dict(meta["layout"])
        self.layout = layout
        self.method, self.origin_arg, self.tracker_options = method, origin, opts
        self.max_frame_bytes = (max_frame_size_bytes(layout, key=key, gps=True) if layout is not None else 255)
        self.guard = _new_guard()
        self._clock_given = clock_start_s is not None
        self.clock = SwarmClock(clock_rate, layout.t0_s if clock_start_s is None and layout is not None
                                else (clock_start_s or 0.0))
        self._seen_t: dict[int, deque] = {}
        self._t_newest = -math.inf
        self.tracker = self._new_tracker()
        if not meta:
            self.journal.set_meta(**want, created_wall=time.time())
        else:
            self._resume()

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_same_settings(meta: dict, want: dict, *, layout_given: bool) -> None:
        for k in ("method", "origin", "tracker_options"):
            if k in meta and meta[k] != want[k]:
                raise LiveError(f"the journal was started with {k} {meta[k]!r}, not {want[k]!r}: resume it with "
                                "the same settings, or give another --journal folder")
        if layout_given and meta.get("layout") is not None and meta["layout"] != want["layout"]:
            raise LiveError("the journal was started with another wire layout: resume it without --layout "
                            "(it keeps its own), or give another --journal folder")

    def _new_tracker(self):
        from shoal.solve.tracker import Tracker

        ids = None if self.layout is None else self.layout.ids
        try:
            return Tracker(self.method, origin=self.origin_arg, ids=ids, **self.tracker_options)
        except (ValueError, TypeError) as exc:
            raise LiveError(f"the tracker refuses: {exc}") from None

    def _resume(self) -> None:
        """Restore the last checkpoint, push the heartbeats journaled after it, rebuild the guards."""
        from shoal.solve.tracker import Tracker

        ck = self.journal.last_checkpoint()
        after = 0
        if ck is not None:
            after, cycle, data = ck
            state = pickle.loads(data)
            self.tracker = Tracker.restore(state["tracker"])
            self._geo_cycles.extend(state["geo_cycles"])
            self._geo_hbs.extend(state["geo_heartbeats"])
            self._health.resumed_from_cycle = cycle
        for kind, sender, cycle, t in self.journal.recent_keys(2 * _GUARD_CYCLES):
            if kind == "frame" and cycle is not None:
                self.guard.record(sender, cycle)
            else:
                self._remember_t(sender, t)
            self._t_newest = max(self._t_newest, t)
        n = 0
        for row in list(self.journal.frames(after)):     # read first: pushing writes estimates
            self._track(self._replayed(row), row.seq, row.rx_wall, resumed=True)
            n += 1
        last = self.journal.last_frame()
        if last is not None and not self._clock_given:   # the swarm clock went on while the service was down
            self.clock.observe(last.t, last.rx_wall)
        self._health.resumed_frames = n
        self._health.accepted = self.journal.frame_count()
        rec = self.journal.last_estimate_record()
        if rec is not None and self._estimate is None:
            self._publish(json.loads(rec), notify=False)

    # ------------------------------------------------------------------ running
    def start(self) -> None:
        """Start the worker thread."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="shoal-live-worker", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Finish the queued items, stop the worker thread, close the journal."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        self.journal.close()

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until every submitted item has been handled (tests, benchmarks)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._queue.unfinished_tasks == 0:
                return True
            time.sleep(0.005)
        return False

    def submit(self, data: bytes, *, kind: str = "frame", source: str = "udp", wall: float | None = None) -> bool:
        """Hand one received item to the worker: a frame (one datagram) or a JSON line.

        Cheap and thread-safe, for the receivers' callbacks: an oversized
        item is refused here, the rest queued.  Returns whether it was queued.
        """
        wall = time.time() if wall is None else wall
        src = source if source in _SOURCES else "local"
        limit = self.max_frame_bytes if kind == "frame" else self.max_line_bytes
        with self._lock:
            self._health.received[src] += 1
        if len(data) > limit:
            self._reject(src, "oversized", f"{len(data)} bytes; a {'frame' if kind == 'frame' else 'line'} "
                                           f"is at most {limit}", len(data), wall)
            return False
        try:
            self._queue.put_nowait((kind, bytes(data), src, wall))
        except queue.Full:
            self._reject(src, "overload", f"receive queue full ({self._queue.maxsize} items waiting)", len(data), wall)
            return False
        return True

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            try:
                self._handle(*item)
            except Exception as exc:   # the service must outlive any one item
                with self._lock:
                    self._health.solver_errors += 1
                self._reject(item[2], "tracker", f"{type(exc).__name__}: {exc}", len(item[1]), item[3])
            finally:
                self._queue.task_done()

    # ------------------------------------------------------------------ one item
    def _handle(self, kind: str, data: bytes, source: str, wall: float) -> None:
        if kind == "frame":
            hb, now, cycle = self._decode_frame(data, source, wall)
        else:
            hb, now, cycle = self._decode_line(data, source, wall), None, None
        if hb is None:
            return
        line = json.dumps(hb.to_dict(), separators=(",", ":"), allow_nan=False)
        seq = self.journal.append_frame(rx_wall=wall, source=source, kind=kind, now=now, sender=hb.id,
                                        cycle=cycle, t=hb.t, raw=data, heartbeat=line)
        if cycle is not None:
            self.guard.record(hb.id, cycle)
        else:
            self._remember_t(hb.id, hb.t)
        self._t_newest = max(self._t_newest, hb.t)
        self.clock.observe(hb.t, wall)
        with self._lock:
            self._health.accepted += 1
            lh = self._health.last_heard.setdefault(hb.id, [wall, hb.t, 0])
            lh[0], lh[1], lh[2] = wall, max(lh[1], hb.t), lh[2] + 1
        self._track(hb, seq, wall)

    def _decode_frame(self, data: bytes, source: str, wall: float):
        from shoal.io.wire import decode, rejection_reason

        if self.layout is None:
            self._reject(source, "no_layout", "a frame arrived, and no wire layout was given to decode it",
                         len(data), wall)
            return None, None, None
        now = self.clock.now(wall)
        try:
            probe = _CycleProbe(self.guard)
            hb = decode(data, self.layout, key=self.key, now=now, replay_guard=probe)
        except DecodeError as exc:
            self._reject(source, rejection_reason(exc), str(exc), len(data), wall, data)
            return None, None, None
        except (ValueError, TypeError) as exc:
            self._reject(source, "malformed", str(exc), len(data), wall, data)
            return None, None, None
        return hb, now, probe.cycle

    def _decode_line(self, data: bytes, source: str, wall: float) -> Heartbeat | None:
        from shoal.io.log import parse_heartbeat

        if self.key is not None:
            self._reject(source, "authentication", "a JSON line carries no tag: with a swarm key only "
                                                   "authenticated frames are accepted", len(data), wall, data)
            return None
        try:
            obj = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            self._reject(source, "bad_line", f"not a JSON line: {exc}", len(data), wall, data)
            return None
        hb, probs = parse_heartbeat(obj, file=source, line=0)
        if hb is None:
            self._reject(source, "bad_line", "; ".join(p.message if not p.field else f"{p.field}: {p.message}"
                                                       for p in probs), len(data), wall, data)
            return None
        if self.layout is not None:
            unknown = sorted({hb.id, *(r.id for r in hb.ranges)} - set(self.layout.ids))
            if unknown:
                self._reject(source, "unknown_robot", f"names robot(s) {', '.join(map(str, unknown))}, not in "
                                                      "the wire layout's swarm", len(data), wall, data)
                return None
        if hb.t in self._seen_t.get(hb.id, ()):
            self._reject(source, "duplicate", f"robot {hb.id} at t={hb.t:g} s was already accepted", len(data),
                         wall, data)
            return None
        period = self.tracker.period_s
        jump = _JUMP_S_NO_PERIOD if period is None else _JUMP_CYCLES * period
        if math.isfinite(self._t_newest) and hb.t > self._t_newest + jump:
            self._reject(source, "clock_jump", f"robot {hb.id} at t={hb.t:g} s is {hb.t - self._t_newest:g} s "
                                               f"ahead of the newest heartbeat (at most {jump:g} s)",
                         len(data), wall, data)
            return None
        return hb

    def _replayed(self, row) -> Heartbeat:
        """The heartbeat of a journaled row, exactly as it was first pushed (decoded or parsed again)."""
        from shoal.errors import KeyRequiredError
        from shoal.io.log import parse_heartbeat
        from shoal.io.wire import decode

        if row.kind == "frame":
            try:
                return decode(row.raw, self.layout, key=self.key, now=row.now)
            except KeyRequiredError:
                raise LiveError("the journal holds authenticated frames: resume it with the same --key") from None
            except DecodeError as exc:
                raise LiveError(f"journaled frame {row.seq} does not decode with this key: {exc}") from None
        hb, probs = parse_heartbeat(json.loads(row.raw.decode("utf-8")), file="journal", line=row.seq)
        if hb is None:   # the journal only holds lines accepted once
            raise LiveError(f"journaled line {row.seq} is not a valid heartbeat: {probs[0]}")
        return hb

    def _remember_t(self, rid: int, t: float) -> None:
        self._seen_t.setdefault(rid, deque(maxlen=2 * _GUARD_CYCLES)).append(t)

    def _track(self, hb: Heartbeat, seq: int, wall: float, resumed: bool = False) -> None:
        ests = self.tracker.push(hb)
        self._geo_hbs.append(hb)
        if not ests:
            return
        done = time.time()
        rows, recs = [], []
        for est in ests:
            self._geo_cycles.append(replace(est, candidates=()))
            rec = self._record(est, self._georef())
            text = json.dumps(rec, allow_nan=False, separators=(",", ":"))
            if resumed:
                old = self.journal.estimate_record(est.cycle)
                if old is not None and old != text:
                    self._health.restart_mismatch += 1
            rows.append((est.cycle, float(est.t), est.status, seq, done, text))
            recs.append(rec)
        ck = None
        self._trim_geo()
        if self.tracker.next_cycle % self.checkpoint_every == 0:
            ck = (seq, self.tracker.next_cycle, done, self._checkpoint())
        self.journal.put_estimates(rows, ck)
        if not resumed:
            lat = done - wall
            with self._lock:
                h = self._health
                h.latency_last, h.latency_sum, h.latency_n = lat, h.latency_sum + lat, h.latency_n + 1
                h.latency_max = max(h.latency_max, lat)
        self._publish(recs[-1], notify=not resumed)

    def _checkpoint(self) -> bytes:
        """The tracker's checkpoint and the georeferencing window: all the state the estimates depend on."""
        return pickle.dumps({"tracker": self.tracker.checkpoint(), "geo_cycles": list(self._geo_cycles),
                             "geo_heartbeats": list(self._geo_hbs)}, protocol=pickle.HIGHEST_PROTOCOL)

    def _trim_geo(self) -> None:
        """Keep the heartbeats the georeferencing window reads (from a cycle before its first on)."""
        if self._geo_cycles and self.tracker.period_s:
            t0 = self._geo_cycles[0].t - 2.0 * self.tracker.period_s
            while self._geo_hbs and self._geo_hbs[0].t < t0:
                self._geo_hbs.popleft()

    def _georef(self) -> dict | None:
        """lat/lon columns of the latest cycle from the window's GPS fixes (causal), or None without a fix."""
        if not any(h.gps is not None for h in self._geo_hbs):
            return None
        from shoal.solve._result import Solution
        from shoal.solve.georef import georeference

        from shoal.solve.epochs import build_epochs

        tr = self.tracker
        n = len(tr.ids)
        cycles = []
        for c in reversed(self._geo_cycles):     # the latest cycles on the current roster
            if len(c.positions) != n:
                break
            cycles.append(c)
        sol = Solution(self.method, tr.ids, int(tr.origin), float(tr.period_s), tuple(reversed(cycles)),
                       estimate="live", sound_speed_mps=tr.sound_speed_mps)
        hbs = sorted((h for h in self._geo_hbs if h.t < cycles[0].t), key=lambda h: h.t)
        try:
            ep = build_epochs(hbs, period_s=tr.period_s, sound_speed_mps=tr.sound_speed_mps, ids=tr.ids)
            geo = georeference(sol, hbs, gps_noise_m=self.gps_noise_m, smooth=False, epochs=ep)
        except ValueError:
            return None
        if not geo.known[-1].any():
            return None
        return {k: v[-n:] for k, v in geo.to_columns().items()}

    def _record(self, est, geo: dict | None = None) -> dict:
        """The JSON of one estimate: the API's estimate and candidates together (no wall-clock field)."""
        from shoal.io.tables import estimate_rows
        from shoal.solve._result import Solution

        tr = self.tracker
        sol = Solution(self.method, tr.ids, int(tr.origin), float(tr.period_s), (est,), estimate="live")
        cand = sol.candidate_records()[0]
        table = sol.to_estimate_table()
        if geo is not None:
            table.update(geo)
        cov = [None if not np.all(np.isfinite(c)) else [float(c[0, 0]), float(c[0, 1]), float(c[1, 1])]
               for c in est.covariance]
        return {"cycle": int(est.cycle), "t": float(est.t), "status": est.status, "state": est.state,
                "message": est.message, "origin": int(tr.origin), "method": self.method, "estimate": "live",
                "n_candidates": int(est.n_candidates), "ids": [int(i) for i in tr.ids],
                "rows": estimate_rows(table), "covariance": cov,
                "robot_reason": list(est.robot_reason), "candidates": cand["candidates"]}

    def _publish(self, rec: dict, *, notify: bool) -> None:
        est = {k: v for k, v in rec.items() if k != "candidates"}
        cand = {k: rec[k] for k in ("cycle", "t", "status", "state", "message", "n_candidates", "ids", "candidates")}
        with self._lock:
            self._estimate, self._candidates = est, cand
            self.version += 1
        cb = self.on_update
        if notify and cb is not None:
            cb(est)

    def _reject(self, source: str, reason: str, message: str, size: int, wall: float, data: bytes = b"") -> None:
        with self._lock:
            self._health.rejected[reason] += 1
            self._health.recent.append({"wall": wall, "source": source, "reason": reason,
                                        "message": message[:300], "bytes": int(size), "hex": data[:48].hex()})

    # ------------------------------------------------------------------ what the HTTP side reads
    def estimate(self) -> dict | None:
        """The latest estimate (the ``/api/estimate`` body), or None before the first cycle."""
        with self._lock:
            return self._estimate

    def candidates(self) -> dict | None:
        """Every candidate configuration of the latest cycle (``/api/candidates``), or None."""
        with self._lock:
            return self._candidates

    def health(self) -> dict:
        """Link and service figures (``/api/health``)."""
        wall = time.time()
        tr = self.tracker
        period = tr.period_s or (self.layout.cycle_period_s if self.layout is not None else None)
        with self._lock:
            h = self._health
            ids = sorted(set(h.last_heard) | set(self.layout.ids if self.layout is not None else ()))
            robots = []
            for rid in ids:
                lh = h.last_heard.get(rid)
                age = None if lh is None else wall - lh[0]
                silent = lh is None or (period is not None and age * self.clock.rate > _SILENT_CYCLES * period)
                robots.append({"id": int(rid), "heard": 0 if lh is None else lh[2],
                               "last_heard_wall": None if lh is None else lh[0],
                               "age_s": None if age is None else round(age, 3),
                               "last_t": None if lh is None else lh[1], "silent": bool(silent)})
            received = sum(h.received.values())
            out = {
                "wall": wall, "started_wall": h.started_wall,
                "frames": {"received": received, "accepted": h.accepted, "rejected": sum(h.rejected.values())},
                "received_by_source": dict(h.received),
                "rejected_by_reason": dict(h.rejected),
                "recent_rejects": list(h.recent),
                "robots": robots,
                "silent_after_cycles": _SILENT_CYCLES,
                "latency_ms": {"last": None if math.isnan(h.latency_last) else round(1e3 * h.latency_last, 3),
                               "mean": None if not h.latency_n else round(1e3 * h.latency_sum / h.latency_n, 3),
                               "max": None if not h.latency_n else round(1e3 * h.latency_max, 3),
                               "updates": h.latency_n},
                "errors": h.solver_errors,
                "resumed": {"frames_pushed_again": h.resumed_frames, "from_checkpoint_cycle": h.resumed_from_cycle,
                            "estimates_differing": h.restart_mismatch},
            }
        st = tr.stats
        out["tracker"] = {"method": self.method, "origin": tr.origin, "heartbeats": st.heartbeats, "late": st.late,
                          "buffered": st.buffered, "cycles": st.cycles, "period_s": tr.period_s}
        out["queue"] = {"waiting": self._queue.unfinished_tasks, "max": self._queue.maxsize}   # queued or being handled
        out["clock"] = {"now_s": self.clock.now(wall), "rate": self.clock.rate,
                        "anchored": self.clock.anchor is not None}
        out["authenticated"] = self.key is not None
        return out

    def history(self) -> list[dict]:
        """``{"cycle", "t", "status"}`` of every journaled estimate (the console's time scrubber)."""
        with Journal(self.journal.folder, readonly=True) as j:
            return [{"cycle": c, "t": t, "status": s} for c, t, s in j.estimate_index()]

    def journaled(self, cycle: int) -> dict | None:
        """The journaled estimate record of ``cycle`` (estimate and candidates), or None."""
        with Journal(self.journal.folder, readonly=True) as j:
            text = j.estimate_record(cycle)
        return None if text is None else json.loads(text)


class _CycleProbe:
    """A replay guard seen through: checks with the real one, notes the cycle, records nothing yet.

    The service records (sender, cycle) in the real guard only once the
    heartbeat is journaled, so a heartbeat that fails later is not remembered.
    """

    def __init__(self, guard):
        self.guard = guard
        self.cycle: int | None = None

    def check(self, sender_id: int, cycle: int) -> None:
        self.guard.check(sender_id, cycle)

    def record(self, sender_id: int, cycle: int) -> None:
        self.cycle = int(cycle)


def _new_guard():
    from shoal.io.wire import ReplayGuard

    return ReplayGuard(window_cycles=_GUARD_CYCLES)
