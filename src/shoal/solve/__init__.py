"""Solvers: from a heartbeat log to the swarm's configuration, cycle by cycle.

One entry point, :func:`solve`, and a registry of methods by name, so that a
new method plugs in with :func:`register_method` and is immediately covered by
the contract tests (``tests/test_solve_contract.py``) that every method must
pass.  Registered here:

* ``"speed"`` -- Method 1 (paper section 8): known speed and heading.
* ``"heading"`` -- Method 2 (paper section 9): heading and depth, no speed.
* ``"auto"`` -- ``"speed"`` when every robot reports speed, else ``"heading"``.

A swarm wider than the acoustic range (some robot never ranged with the
origin) is solved as several constellations with different origins, merged
on their shared robots and refined jointly (:mod:`shoal.solve.swarm`;
``solve(..., clusters="auto")``).  Every solution carries the per-robot
flip-risk diagnostic (:mod:`shoal.geometry.rigidity`).

Building blocks shared by the methods: :mod:`shoal.solve.epochs` (cycles,
ranges at their measurement times, dead reckoning), the constellation and
candidate search, and the frozen :class:`Solution` (Method 2's cycles are
:class:`HeadingCycleEstimate`, with the recovered speeds).  Reference cases:
:func:`exact_log`, an exact heartbeat log of robots on straight tracks and its
truth.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from shoal._checks import field_names, unknown_fields
from shoal.model import Heartbeat
from shoal.solve._at import estimate_at, output_times
from shoal.solve._fit import FitOptions
from shoal.solve._result import CycleEstimate, Solution
from shoal.solve._speed import solve_speed
from shoal.solve._speed_options import SpeedOptions
from shoal.solve._synthetic import EXACT_HEADING_OPTIONS, EXACT_SPEED_NOISE, exact_log
from shoal.noise import SensorNoise
from shoal.solve.epochs import Epochs, build_epochs, screen_moves

__all__ = [
    "AutoOptions",
    "CycleEstimate",
    "FitOptions",
    "HeadingCycleEstimate",
    "HeadingOptions",
    "MethodSpec",
    "SensorNoise",
    "Solution",
    "SpeedOptions",
    "SwarmOptions",
    "Tracker",
    "TrackerStats",
    "available_methods",
    "build_epochs",
    "EXACT_HEADING_OPTIONS",
    "EXACT_SPEED_NOISE",
    "exact_log",
    "register_method",
    "solve",
]


@dataclass(frozen=True)
class MethodSpec:
    """A registered solver method.

    Attributes
    ----------
    name : str
    run : callable
        ``run(epochs, origin_index, options, rng) -> Solution``.
    options : type
        Frozen dataclass of its options; :func:`solve` builds it from keyword
        arguments (unknown keywords are a ``TypeError``).
    needs_speed : bool
        Whether the method needs a speed log in every heartbeat.
    description : str
    """

    name: str
    run: Callable[[Epochs, int, Any, np.random.Generator], Solution]
    options: type
    needs_speed: bool = False
    description: str = ""


_METHODS: dict[str, MethodSpec] = {}


def register_method(name: str, run: Callable, options: type, *, needs_speed: bool = False,
                    description: str = "", replace_existing: bool = False) -> MethodSpec:
    """Register a solver method under ``name`` (``solve(..., method=name)``)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"method name must be a non-empty string; got {name!r}")
    if name in _METHODS and not replace_existing:
        raise ValueError(f"method {name!r} is already registered")
    spec = MethodSpec(name, run, options, needs_speed, description)
    _METHODS[name] = spec
    return spec


def available_methods() -> tuple[str, ...]:
    """Names of the registered methods, sorted."""
    return tuple(sorted(_METHODS))


def _run_speed(ep: Epochs, origin: int, opts: SpeedOptions, rng: np.random.Generator) -> Solution:
    return solve_speed(ep, origin, opts)


register_method("speed", _run_speed, SpeedOptions, needs_speed=True,
                description="Method 1 (paper section 8): known speed along compass heading")


def _run_heading(ep: Epochs, origin: int, opts, rng: np.random.Generator) -> Solution:
    from shoal.solve._heading import solve_heading
    return solve_heading(ep, origin, opts)


def _run_auto(ep: Epochs, origin: int, opts, rng: np.random.Generator) -> Solution:
    from shoal.solve._heading import solve_heading
    kw = {} if opts.window is None else {"window": opts.window}
    if opts.causal:
        kw["causal"] = True
    if bool(np.all(ep.has_speed())):
        sol, picked = solve_speed(ep, origin, SpeedOptions(**kw, online_scale=opts.online_scale)), "speed"
    else:
        sol, picked = solve_heading(ep, origin, HeadingOptions(**kw)), "heading"
    return replace(sol, method="auto", options={"picked": picked, **sol.options})


from shoal.solve._heading_options import AutoOptions, HeadingCycleEstimate, HeadingOptions  # noqa: E402
from shoal.solve.tracker import Tracker, TrackerStats  # noqa: E402
from shoal.solve.constellations import SwarmOptions, swarm_options  # noqa: E402

register_method("heading", _run_heading, HeadingOptions,
                description="Method 2 (paper section 9): compass heading and depth, unknown speed")
register_method("auto", _run_auto, AutoOptions,
                description="Method 1 when every robot reports speed, else Method 2")


def _make_options(spec: MethodSpec, kwargs: dict[str, Any]):
    bad = unknown_fields(spec.options, kwargs)
    if bad:
        raise TypeError(f"solve() got unexpected option(s) {', '.join(map(repr, bad))} for method "
                        f"{spec.name!r}; its options are {', '.join(field_names(spec.options))}")
    return spec.options(**kwargs)


_ESTIMATES = ("smoothed", "live", "window")


def solve(heartbeats: Sequence[Heartbeat] | Epochs, *, method: str = "auto", origin: int | None = None,
          estimate: str = "smoothed", live: bool = True, period_s: float | None = None,
          at: str | Sequence[float] = "cycles", sound_speed_mps: float = 1500.0,
          rng: np.random.Generator | int | None = None, blas_threads: int | None = 1,
          clusters: str = "auto", swarm: SwarmOptions | Mapping[str, Any] | None = None,
          **options: Any) -> Solution:
    """The swarm's configuration at every heartbeat cycle of a log.

    Parameters
    ----------
    heartbeats : sequence of Heartbeat, or Epochs
        The log (any order), e.g. ``read_log(path).heartbeats``.
    method : str
        A registered method (:func:`available_methods`): ``"auto"`` (the
        default, as ``shoal solve``'s) is Method 1 when every robot logs its
        speed, else Method 2; ``"speed"`` is Method 1, which needs speed and
        heading in the heartbeats; ``"heading"`` Method 2.
    origin : int, optional
        Id of the origin robot; default the smallest id.
    estimate : {"smoothed", "live", "window"}
        ``"smoothed"`` (default): the window pass, then Method 1's (and the
        merged swarm's) whole-log smoother over its committed cycles
        (:func:`shoal.solve.smoother.smooth`: statuses and candidates are the
        window pass's, positions and covariances from one fit of each committed
        run).  Method 2 has no smoother: there it is the ``"window"`` estimate.
        ``"live"``: every cycle from the heartbeats emitted before its end
        only, equal to what :class:`Tracker` computes heartbeat by heartbeat.
        ``"window"``: every cycle from its sliding window and the heartbeats
        just after its end.
    live : bool
        With ``estimate="smoothed"`` or ``"window"``: also run the live pass and
        return it as the result's ``live`` (a second solve of the log).
    period_s : float, optional
        Output period (s): an estimate every ``period_s``, the nodes of the
        window problem (a window is ``window`` periods long).  Inferred from the
        log when None: the TDMA cycle, or, in a log without one, the median
        interval between a robot's heartbeats.  Every range is used at its own
        time whatever the period; a log at 1 Hz heartbeats of a slow swarm wants
        ``period_s=4.0`` or so, for windows that hold enough motion
        (``docs/concepts.md``, "Logs without a cycle").
    at : {"cycles", "heartbeats"} or sequence of float
        Where the estimate is wanted besides the cycles (:attr:`Solution.resampled`,
        which :meth:`Solution.to_estimate_table` then writes): ``"cycles"``
        (default) the cycle ends alone; ``"heartbeats"`` every heartbeat's
        emission time ``t``, every robot at each; or the given times (s).
        Live: what the origin knew once the heartbeat at ``t`` was in (the
        last cycle solved by then, each robot dead-reckoned on to ``t``);
        smoothed and window: the fitted track between the cycle ends around
        ``t``.  The window's nodes stay every ``period_s``
        (:mod:`shoal.solve._at`).
    sound_speed_mps : float
        Sound speed the ranges were converted with (m/s), for ping emission times.
    rng : Generator, int or None
        Randomness for methods that use it (Method 1 is deterministic).
    blas_threads : int or None
        BLAS threads while solving (needs ``threadpoolctl``; None: leave as
        is).  The solver factorises many small matrices, for which
        multi-threaded OpenBLAS is up to 30x slower on a loaded 2-core machine.
    clusters : {"auto", "on", "off"}
        Solve the swarm as several constellations with different origins,
        merged on their shared robots (:mod:`shoal.solve.swarm`, Method 1
        only).  ``"auto"``: when some robot was never ranged with the origin
        (a swarm wider than the acoustic range); ``"on"``: always (with
        speed); ``"off"``: never (one constellation, the rest multilaterated).
    swarm : SwarmOptions or mapping, optional
        How the merged swarm cuts the robots into constellations and merges
        them (:class:`SwarmOptions`, or a mapping of its fields, e.g.
        ``{"max_cluster": 8}``); default ``SwarmOptions()``.  Only with Method 1
        data and ``clusters`` not ``"off"``.
    **options
        Method options, e.g. ``window=4``, ``n_rotations=24``; see
        :class:`SpeedOptions`.  ``causal=True`` is ``estimate="live"``.

    Returns
    -------
    Solution
        Per cycle: status (``unique`` / ``ambiguous`` / ``unresolved``) with a
        message, the configuration relative to the origin, every candidate,
        covariance.  Not converging is a status, never an exception.  Every
        method's robots also get the flip-risk diagnostic
        (:func:`shoal.solve.flip_risk.annotate_flip_risk`): a placed robot not
        braced by a robust quadrilateral of ranges is ``ambiguous``, never
        ``unique``, and ``robot_reason`` says why.

    Raises
    ------
    ValueError
        Unknown method, origin not in the log, empty log, or a method needing
        data the log lacks (e.g. no speed for ``"speed"``).
    TypeError
        An option the method does not have.

    Examples
    --------
    >>> import numpy as np
    >>> from shoal.model import Heartbeat, Range
    >>> sol = solve([Heartbeat(id=1, t=0.0, speed=0.0, heading=0.0)], method="speed")
    >>> sol.status, sol.estimate, sol.live.estimate
    (('unresolved',), 'smoothed', 'live')
    """
    if estimate not in _ESTIMATES:
        raise ValueError(f"The 'estimate' parameter of solve must be one of {', '.join(map(repr, _ESTIMATES))}. "
                         f"Got {estimate!r} instead.")
    if options.get("causal"):
        estimate = "live"
    if method not in _METHODS:
        raise ValueError(f"unknown method {method!r}; available: {', '.join(available_methods())}")
    if clusters not in ("auto", "on", "off"):
        raise ValueError(f"The 'clusters' parameter of solve must be 'auto', 'on' or 'off'. Got {clusters!r} instead.")
    swarm_opts = swarm_options(swarm)
    if swarm is not None and (clusters == "off" or method == "heading"):
        raise ValueError("The 'swarm' parameter of solve sets the merged swarm, which needs Method 1 "
                         f"(method 'speed' or 'auto') and clusters 'auto' or 'on'; got method {method!r}, "
                         f"clusters {clusters!r}")
    ep = heartbeats if isinstance(heartbeats, Epochs) else build_epochs(
        list(heartbeats), period_s=period_s if period_s is not None else _period_or_default(heartbeats),
        sound_speed_mps=sound_speed_mps)
    asked = method
    if method == "auto":   # resolved here, so that every option of the method it picks is reachable
        method = "speed" if bool(np.all(ep.has_speed())) else "heading"
        if method == "heading":
            options = {k: v for k, v in options.items() if k != "online_scale"}   # Method 2 cannot observe it
    spec = _METHODS[method]
    # the smoother refits Method 1's (and the merged swarm's) windows; Method 2's finished-log
    # estimate is its window one
    smoothed = estimate == "smoothed" and method == "speed"
    options = {k: v for k, v in options.items() if k != "causal"}
    has_live = "causal" in {f.name for f in fields(spec.options)}
    if estimate == "live":
        if not has_live:
            raise ValueError(f"method {method!r} has no live (causal) mode; use estimate='window'")
        options["causal"] = True
    opts = _make_options(spec, options)
    ep = screen_moves(ep, getattr(opts, "noise", None) or SensorNoise())   # the movement vectors every method reads
    times = output_times(at, ep)
    o = int(ep.ids[0]) if origin is None else int(origin)
    oi = ep.index_of(o)
    if spec.needs_speed:
        hs = ep.has_speed()
        if not hs.any():
            raise ValueError(f"method {method!r} needs speed and heading in the heartbeats; this log has none "
                             "(use a method without speed)")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    kind = "live" if getattr(opts, "causal", False) else "window"
    with _blas_limit(blas_threads):
        from shoal.solve.flip_risk import annotate_flip_risk, flip_d_min_m
        from shoal.solve.swarm import solve_swarm
        if clusters != "off" and _swarm_applies(method, ep, oi, opts, clusters):
            sol = solve_swarm(ep, oi, SpeedOptions(**_speed_kwargs(opts)), swarm_opts)
        else:
            sol = spec.run(ep, oi, opts, gen)
            sol = annotate_flip_risk(sol, ep, window=getattr(opts, "window", None) or 4,
                                     causal=bool(getattr(opts, "causal", False)), d_min_m=flip_d_min_m(opts))
        sol = replace(sol, method=asked, estimate=kind, sound_speed_mps=ep.sound_speed_mps,
                      options={**({"picked": method} if asked == "auto" else {}), **sol.options})
        if estimate == "live":
            return _resample(sol, ep, times)
        passed = dict(origin=origin, rng=rng, blas_threads=None, clusters=clusters, swarm=swarm, **options)
        online = solve(ep, method=asked, estimate="live", **passed) if live and has_live else None
        if not smoothed:
            return _resample(replace(sol, live=online), ep, times)
        from shoal.solve.smoother import smooth
        sm = smooth(ep, sol, blas_threads=None)
        return _resample(replace(sm, estimate="smoothed", live=online, sound_speed_mps=ep.sound_speed_mps),
                         ep, times)


def _resample(sol: Solution, ep: Epochs, times) -> Solution:
    """``sol`` with its estimate at ``times`` (s; None: the cycles alone)."""
    if times is None:
        return sol
    return replace(sol, resampled=estimate_at(sol, ep, times))



def _speed_kwargs(opts) -> dict[str, Any]:
    if isinstance(opts, SpeedOptions):
        return {f.name: getattr(opts, f.name) for f in fields(SpeedOptions)}
    kw = {} if getattr(opts, "window", None) is None else {"window": opts.window}
    kw |= {"causal": True} if getattr(opts, "causal", False) else {}
    return kw | ({"online_scale": opts.online_scale} if hasattr(opts, "online_scale") else {})


def _swarm_applies(method: str, ep: Epochs, oi: int, opts, clusters: str) -> bool:
    """Whether ``solve`` takes the merged-constellations path (Method 1 data only)."""
    if method not in ("speed", "auto"):
        return False
    hs = ep.has_speed()
    if method == "auto" and not bool(np.all(hs)):
        return False
    if not hs[oi] or ep.n_robots < 4:   # the origin's own track anchors every cluster's frame
        return False
    if clusters == "on":
        return True
    from shoal.solve.constellations import needs_clusters
    return needs_clusters(ep, oi)


def _blas_limit(n: int | None):
    import contextlib
    if n is None:
        return contextlib.nullcontext()
    ctl = _blas_controller()
    if ctl is None:   # optional: only speed depends on it
        return contextlib.nullcontext()
    return ctl.limit(limits=n, user_api="blas")


@__import__("functools").lru_cache(maxsize=1)
def _blas_controller():
    """The process's threadpool controller, found once (scanning the loaded libraries takes ~7 ms)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController()


def _period_or_default(heartbeats) -> float | None:
    from shoal.solve.epochs import infer_cycle_period
    try:
        return infer_cycle_period(list(heartbeats))
    except ValueError:
        return 1.0


class _CallableModule(__import__("types").ModuleType):
    """``shoal.solve`` is both this package and the function :func:`solve`.

    Importing a submodule (``shoal.solve.epochs``) rebinds ``shoal.solve`` to the
    package, so the package itself is made callable: ``shoal.solve(log, ...)``
    always means :func:`solve`.
    """

    def __call__(self, *args: Any, **kwargs: Any) -> Solution:
        return solve(*args, **kwargs)


__import__("sys").modules[__name__].__class__ = _CallableModule
