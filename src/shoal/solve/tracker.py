"""The on-board tracker: heartbeats in, one at a time; the live configuration out.

The origin robot computes the swarm's configuration as heartbeats arrive
(paper, section 7).  :class:`Tracker` does that: :meth:`Tracker.push` takes
each heartbeat as it is received and, whenever it closes a cycle, returns that
cycle's estimate, made from what had arrived by the cycle's end and nothing
later (the *live* estimate; DESIGN.md, "Live and smoothed").  It keeps only
the heartbeats its sliding window still needs, so its memory is bounded by the
fixed lag whatever the mission's length, and :meth:`Tracker.checkpoint` /
:meth:`Tracker.restore` let a restarted process resume exactly where it stopped.

Running a finished log through a tracker gives, cycle by cycle, the same
estimates as ``shoal.solve(log, method="speed", causal=True)``: each equals
the last cycle of solving the log cut just after it
(``tests/test_tracker.py``).

Methods: ``"speed"`` (Method 1, one constellation with the rest
multilaterated), ``"heading"`` (Method 2, compass without speed logs) and
``"swarm"`` (Method 1 over several constellations merged, for a swarm wider
than the acoustic range).  Each is a *stepper*
(:class:`~shoal.solve._speed.SpeedStepper`,
:class:`~shoal.solve._heading.HeadingStepper`,
:class:`~shoal.solve.swarm.SwarmStepper`) that solves the next cycle from the
log as known now, and the tracker drives every one through the same
buffering, grid, roster and checkpoints.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping

import numpy as np

from shoal._checks import field_names, unknown_fields
from shoal.model import Heartbeat
from shoal.solve._heading import HeadingStepper
from shoal.solve._heading_options import HeadingOptions
from shoal.solve._result import CycleEstimate
from shoal.solve._speed import SpeedStepper
from shoal.solve._speed_options import SpeedOptions
from shoal.solve.stepper import Stepper
from shoal.solve.epochs import build_epochs, infer_cycle_period
from shoal.solve.flip_risk import flip_d_min_m, flip_risk_cycle
from shoal.solve.constellations import SwarmOptions, swarm_options
from shoal.solve.swarm import SwarmStepper

__all__ = ["Tracker", "TrackerStats"]

_FORMAT = b"shoal-tracker-1\n"
# method -> (its options, its stepper): the stepper solves the next cycle of the log it is given
_STEPPERS: dict[str, tuple[type, type]] = {"speed": (SpeedOptions, SpeedStepper),
                                           "heading": (HeadingOptions, HeadingStepper),
                                           "swarm": (SpeedOptions, SwarmStepper)}


@dataclass(frozen=True)
class TrackerStats:
    """What a tracker has taken in.

    Attributes
    ----------
    heartbeats : int
        Heartbeats pushed.
    late : int
        Heartbeats that arrived after the cycle they were emitted in had been
        solved: kept for later cycles, but that cycle's estimate did not have them.
    buffered : int
        Heartbeats held now (the window's and a few per robot before it).
    cycles : int
        Cycles solved.
    """

    heartbeats: int
    late: int
    buffered: int
    cycles: int


class Tracker:
    """The swarm's configuration, live, heartbeat by heartbeat.

    Parameters
    ----------
    method : {"speed", "heading", "swarm"}
        ``"speed"``: Method 1 (paper section 8), speed logs and compass.
        ``"heading"``: Method 2 (paper section 9), compass only; each robot's
        speed is estimated.  ``"swarm"``: Method 1 by constellations merged
        into one (paper section 10), as ``shoal.solve(..., clusters="on")``.
    origin : int, optional
        Id of the origin robot; default the smallest id heard before the first
        cycle is solved.
    period_s : float, optional
        Heartbeat cycle period (s); inferred from the first heartbeats (once
        some robot has sent three) when None.
    start_s : float, optional
        A cycle boundary (s), with ``period_s`` the cycle grid; placed in the
        widest gap of the schedule of the first heartbeats when None.
    ids : sequence of int, optional
        The swarm's roster, when known in advance; default: the robots heard so far.
    sound_speed_mps : float
        Sound speed the ranges were converted with (m/s), for ping emission times.
    blas_threads : int or None
        BLAS threads while a cycle is solved, as :func:`shoal.solve`'s (None:
        leave as is).
    swarm : SwarmOptions or mapping, optional
        With ``method="swarm"``: how the robots are cut into constellations and
        merged (as :func:`shoal.solve`'s ``swarm``); default ``SwarmOptions()``.
    **options
        The method's options (:class:`~shoal.solve.SpeedOptions`,
        :class:`~shoal.solve.HeadingOptions`), e.g. ``window=4``; ``causal``
        is always on.

    Notes
    -----
    On board, push the origin's own navigation too: a heartbeat of the origin
    with its ``heading``, ``speed`` and ``depth`` and no ranges, about once a
    second.  Each live estimate then carries the origin from its latest record
    rather than from its last heartbeat, up to a period old; the cycle grid is
    read from the heartbeats that carry ranges, so the records do not move it
    (``docs/concepts.md``, "Live and smoothed").

    Raises
    ------
    ValueError
        Unknown method, bad period, ``swarm`` without ``method="swarm"``.
    TypeError
        An option the method does not have.

    Examples
    --------
    >>> import shoal
    >>> res = shoal.simulate(shoal.default_scenario().with_updates(swarm={"n_robots": 6},
    ...                      duration_s=40.0), rng=3)
    >>> tr = shoal.Tracker(method="speed", origin=1)
    >>> for hb in res.heartbeats:
    ...     for est in tr.push(hb):
    ...         pass            # est: the cycle just closed, from data up to its end
    >>> tr.estimate().status in ("unique", "ambiguous", "unresolved")
    True
    """

    def __init__(self, method: str = "speed", *, origin: int | None = None, period_s: float | None = None,
                 start_s: float | None = None, ids: Iterable[int] | None = None,
                 sound_speed_mps: float = 1500.0, blas_threads: int | None = 1,
                 swarm: SwarmOptions | Mapping[str, Any] | None = None, **options: Any):
        if method not in _STEPPERS:
            raise ValueError(f"The 'method' parameter of Tracker must be one of {', '.join(map(repr, _STEPPERS))}. "
                             f"Got {method!r} instead.")
        if period_s is not None and not (isinstance(period_s, (int, float)) and period_s > 0):
            raise ValueError(f"The 'period_s' parameter of Tracker must be a number > 0. Got {period_s!r} instead.")
        opt_cls, self._stepper_cls = _STEPPERS[method]
        bad = unknown_fields(opt_cls, options)
        if bad:
            raise TypeError(f"Tracker() got unexpected option(s) {', '.join(map(repr, bad))} for method "
                            f"{method!r}; its options are {', '.join(field_names(opt_cls))}")
        if swarm is not None and method != "swarm":
            raise ValueError(f"The 'swarm' parameter of Tracker sets the merged swarm (method 'swarm'); "
                             f"got method {method!r}")
        self.method = method
        self.options = replace(opt_cls(**options), causal=True)
        self.swarm = swarm_options(swarm) if method == "swarm" else None
        self.sound_speed_mps = float(sound_speed_mps)
        self.blas_threads = blas_threads
        self._origin_id = None if origin is None else int(origin)
        self._period = None if period_s is None else float(period_s)
        self._start = None if start_s is None else float(start_s)
        self._ids = np.array(sorted(set(map(int, ids))), np.int64) if ids is not None else np.zeros(0, np.int64)
        self._fixed_roster = ids is not None
        self._buf: list[Heartbeat] = []      # emission order
        self._dropped_ranges = 0             # ranges of heartbeats no longer buffered (range_base of the tail)
        self._stepper: Stepper | None = None
        self._last: CycleEstimate | None = None
        self._n_hb = 0
        self._n_late = 0
        self._t_max = -np.inf

    # ------------------------------------------------------------------ the grid
    @property
    def period_s(self) -> float | None:
        """The cycle period (s), once known."""
        return self._period

    @property
    def start_s(self) -> float | None:
        """The first cycle boundary (s), once known."""
        return self._start

    @property
    def ids(self) -> np.ndarray:
        """Robot ids the estimates' rows refer to (sorted)."""
        return self._ids.copy()

    @property
    def origin(self) -> int | None:
        """Id of the origin robot, once chosen."""
        return self._origin_id

    @property
    def next_cycle(self) -> int:
        """The cycle the tracker solves next."""
        return 0 if self._stepper is None else self._stepper.next_cycle

    def _boundary(self, k: int) -> float:
        return self._start + self._period * k

    # ------------------------------------------------------------------ input
    def push(self, heartbeat: Heartbeat) -> tuple[CycleEstimate, ...]:
        """Take one heartbeat; the estimates of the cycles it closes (usually none or one).

        A heartbeat emitted at ``t`` closes every cycle that ended at or before
        ``t``: those are solved, each from the heartbeats emitted before its
        end, before this one is stored.

        Parameters
        ----------
        heartbeat : Heartbeat
            As received (``shoal.read_log``, the wire codec), emission time on
            the swarm's clock.

        Returns
        -------
        tuple of CycleEstimate
            Live estimates, oldest first; positions relative to the origin at
            the cycle's end (north, east; metres), rows in :attr:`ids` order
            (the roster grows when a robot is heard for the first time; pass
            ``ids=`` to fix it in advance).
        """
        if not isinstance(heartbeat, Heartbeat):
            raise TypeError(f"Tracker.push takes a shoal.Heartbeat; got {type(heartbeat).__name__}")
        out = self.advance(heartbeat.t) if self._period is not None else ()
        self._n_hb += 1
        self._grow_roster([heartbeat.id] + [rg.id for rg in heartbeat.ranges])
        if self._period is not None and heartbeat.t < self._boundary(self.next_cycle):
            self._n_late += 1
        i = len(self._buf)
        while i > 0 and self._buf[i - 1].t > heartbeat.t:   # a late one goes in its place
            i -= 1
        self._buf.insert(i, heartbeat)
        self._t_max = max(self._t_max, heartbeat.t)
        if self._period is None:
            out = self._try_grid()
        return tuple(out)

    def advance(self, t_s: float) -> tuple[CycleEstimate, ...]:
        """Solve every cycle that ended at or before ``t_s`` (s): the clock moved on with no heartbeat."""
        if self._period is None:
            return ()
        out = []
        while self._boundary(self.next_cycle + 1) <= t_s:
            est = self._solve_next()
            if est is None:
                break
            out.append(est)
        return tuple(out)

    def finish(self) -> tuple[CycleEstimate, ...]:
        """End of the log: solve the last cycle if it is complete enough.

        As :func:`shoal.solve` does, the last cycle is solved when its end is
        at most half a period after the last heartbeat.
        """
        if self._period is None and self._buf:
            self._fix_grid(require=False)
        if self._period is None:
            return ()
        return self.advance(self._t_max + 0.5 * self._period)

    def estimate(self) -> CycleEstimate | None:
        """The latest estimate (None before the first cycle is solved)."""
        return self._last

    @property
    def stats(self) -> TrackerStats:
        """What the tracker has taken in so far."""
        return TrackerStats(self._n_hb, self._n_late, len(self._buf), self.next_cycle)

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> bytes:
        """The tracker's whole state, to resume from with :meth:`restore`.

        Bytes to keep in the tracker's own journal: they are unpickled on
        restore, so restore only checkpoints this process or a trusted one wrote.
        """
        state = dict(self.__dict__)
        st = state.get("_stepper")
        if st is not None:   # the tail is rebuilt from the buffer; its caches are not state
            st = _copy_stepper(st)
            st.ep = None
            state["_stepper"] = st
        return _FORMAT + pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(cls, data: bytes) -> "Tracker":
        """A tracker in the state :meth:`checkpoint` saved; it goes on exactly as the saved one would.

        Raises
        ------
        ValueError
            If ``data`` is not a tracker checkpoint.
        """
        if not isinstance(data, (bytes, bytearray)) or not bytes(data).startswith(_FORMAT):
            raise ValueError("not a shoal tracker checkpoint (missing header 'shoal-tracker-1')")
        obj = cls.__new__(cls)
        obj.__dict__.update(pickle.loads(bytes(data)[len(_FORMAT):]))
        return obj

    # ------------------------------------------------------------------ internals
    def _grow_roster(self, ids: list[int]) -> None:
        new = sorted(set(ids) - set(self._ids.tolist()))
        if not new:
            return
        if self._fixed_roster:
            raise ValueError(f"heartbeat names robot(s) {', '.join(map(str, new))}, not in the tracker's ids")
        old = self._ids
        self._ids = np.array(sorted(set(old.tolist()) | set(new)), np.int64)
        if self._stepper is not None and len(old):
            self._stepper.reindex(np.searchsorted(self._ids, old))

    def _try_grid(self) -> tuple[CycleEstimate, ...]:
        counts: dict[int, int] = {}
        for hb in self._buf:
            counts[hb.id] = counts.get(hb.id, 0) + 1
        if max(counts.values()) < 3:
            return ()
        self._fix_grid(require=True)
        return self.advance(self._t_max)

    def _fix_grid(self, require: bool) -> None:
        try:
            period = infer_cycle_period(self._buf)
        except ValueError:
            if require:
                raise
            period = 1.0
        ep = build_epochs(self._buf, period_s=period, sound_speed_mps=self.sound_speed_mps,
                          start_s=self._start)
        self._period, self._start = float(period), ep.start_s

    def _tail(self, k: int):
        """The log as known at the end of cycle ``k``, from the buffer, on the tracker's grid."""
        t_end = self._boundary(k + 1)
        hbs = [hb for hb in self._buf if hb.t < t_end]
        if not hbs:
            return None
        return build_epochs(hbs, period_s=self._period, sound_speed_mps=self.sound_speed_mps,
                            start_s=self._start, ids=self._ids, range_base=self._dropped_ranges, end_s=t_end)

    def _solve_next(self) -> CycleEstimate | None:
        k = self.next_cycle
        ep = self._tail(k)
        if ep is None:
            return None
        if self._stepper is None:
            o = int(self._ids[0]) if self._origin_id is None else self._origin_id
            self._origin_id = o
            extra = () if self.swarm is None else (self.swarm,)
            self._stepper = self._stepper_cls(ep, ep.index_of(o), self.options, *extra, keep_history=False)
        from shoal.solve import _blas_limit

        with _blas_limit(self.blas_threads):
            est = self._stepper.step(ep)
        # the robots not braced by the ranges of the window, as shoal.solve marks them (the merged swarm
        # marks its own)
        est = flip_risk_cycle(est, ep.until(ep.boundaries[k + 1]), ep.index_of(self._origin_id),
                              window=self.options.window, d_min_m=flip_d_min_m(self.options))
        self._last = est
        self._trim(self.next_cycle)
        return est

    def _trim(self, k_next: int) -> None:
        """Drop what cycle ``k_next`` and later no longer read (bounded memory).

        Kept: every heartbeat from the first cycle the stepper still reads
        (the start of ``k_next``'s window; for the merged swarm, the start of
        its constellations' runs too) on, and each robot's last two before it
        with their ranges stripped (the speed, heading and depth samples its
        dead reckoning interpolates from).
        """
        k0 = self._stepper.reads_from(k_next)
        t0 = self._boundary(k0)
        cut = 0
        while cut < len(self._buf) and self._buf[cut].t < t0:
            cut += 1
        if cut == 0:
            return
        old, keep = self._buf[:cut], self._buf[cut:]
        last: dict[int, list[Heartbeat]] = {}
        for hb in old:
            last.setdefault(hb.id, []).append(hb)
        before = sorted((replace(h, ranges=()) if h.ranges else h for hs in last.values() for h in hs[-2:]),
                        key=lambda h: h.t)
        self._dropped_ranges += sum(len(h.ranges) for h in old)
        self._buf = before + keep


def _copy_stepper(st):
    c = type(st).__new__(type(st))
    c.__dict__.update(st.__dict__)
    c.cycles = list(st.cycles)
    return c
