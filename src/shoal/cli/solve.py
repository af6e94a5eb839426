"""``shoal solve``: a heartbeat log to the estimate table (and every candidate)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from shoal.cli._app import app


@app.command()
def solve(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines) or frame file (shoal encode)."),
    out: Path = typer.Option(..., "--out", "-o", help="Estimate table to write (CSV)."),
    method: str = typer.Option("auto", "--method",
                               help="Solver method: 'speed' (Method 1, known speed), 'heading' (Method 2), "
                                    "'auto' (speed when every robot logs it)."),
    origin: int | None = typer.Option(None, "--origin", help="Origin robot id (default: the smallest id)."),
    candidates: Path | None = typer.Option(None, "--candidates",
                                           help="Write every candidate configuration, one JSON line per cycle."),
    window: int | None = typer.Option(None, "--window",
                                      help="Cycles in the sliding window (default: the method's; 4 for speed, "
                                           "8 for heading)."),
    period: float | None = typer.Option(None, "--period", min=0.001,
                                        help="Output period (s): an estimate every PERIOD seconds, the window's node "
                                             "spacing (default: the log's TDMA cycle, or its median heartbeat "
                                             "interval). A log at 1 Hz heartbeats of a slow swarm wants --period 4."),
    at: str = typer.Option("cycles", "--at",
                           help="Output times: 'cycles' (an estimate every PERIOD) or 'heartbeats' (at every "
                                "heartbeat's time t, every robot; live: the last cycle dead-reckoned on to t "
                                "from the data up to t; smoothed/window: the track between the cycle ends). "
                                "With --period, the window's nodes stay every PERIOD. --candidates stays per "
                                "cycle."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip malformed lines / frames instead of stopping."),
    rejects: Path | None = typer.Option(None, "--rejects",
                                        help="Write every rejected line, frame and screened-out range here."),
    key: Path | None = typer.Option(None, "--key", help="Swarm key file, for authenticated frames."),
    screen: bool = typer.Option(True, "--screen/--no-screen",
                                help="Screen the log across heartbeats (duplicates, clock jumps, ...)."),
    georef: bool = typer.Option(True, "--georef/--no-georef",
                                help="When the log has GPS fixes, add lat, lon, sigma_lat_m, sigma_lon_m columns."),
    gps_sigma: float = typer.Option(2.0, "--gps-sigma", min=0.0,
                                    help="GPS error, std per horizontal axis (m)."),
    current_std: float = typer.Option(0.0, "--current-std", min=0.0,
                                      help="Unknown water current to allow for in the lat/lon uncertainty, std per "
                                           "axis (m/s)."),
    online_scale: bool | None = typer.Option(
        None, "--online-scale/--no-online-scale",
        help="On board, causal (Method 1; default on): estimate the range scale (true / assumed sound speed) "
             "while solving, each cycle from its own and earlier ranges only, and multiply the following "
             "cycles' ranges by it once its std is under 0.1 %. Printed at the last cycle; per cycle in "
             "--summary. Does not apply to Method 2 (said so, ignored)."),
    sound_speed: bool = typer.Option(True, "--sound-speed/--no-sound-speed",
                                     help="Post-hoc, after the whole solve: estimate the range scale (true / "
                                          "assumed sound speed) from every committed cycle, where the data make "
                                          "it observable (Method 1), and print it. Unlike --online-scale it "
                                          "looks at the whole log and changes nothing unless "
                                          "--correct-sound-speed."),
    assumed_sound_speed: float = typer.Option(1500.0, "--assumed-sound-speed", min=1300.0, max=1700.0,
                                              help="Sound speed the log's ranges were converted with (m/s)."),
    correct_sound_speed: bool = typer.Option(False, "--correct-sound-speed",
                                             help="Post-hoc, two passes: re-solve with every range multiplied by "
                                                  "the scale the post-hoc estimate found (when estimated)."),
    estimate: str = typer.Option("smoothed", "--estimate",
                                 help="Which estimate to write: 'smoothed' (the window pass refitted over the "
                                      "whole log; Method 2: the window one), 'live' (every cycle from the "
                                      "heartbeats emitted before its end, as on board), 'window' (each cycle "
                                      "from its sliding window and the heartbeats just after it)."),
    live: bool = typer.Option(False, "--live", help="Same as --estimate live."),
    summary: Path | None = typer.Option(None, "--summary",
                                        help="Write a JSON summary (statuses, sound-speed scale, georeference)."),
) -> None:
    """Solve the swarm's configuration at every heartbeat cycle of LOG.

    Positions (north, east, metres) are relative to the origin robot at the
    same time; status is unique (committed), ambiguous or unresolved.
    Rejected input is counted by kind and, with --rejects, written aside.
    With GPS fixes in the log (a surfaced member), lat/lon of every committed
    robot are added (docs/georef.md).

    Sound speed (Method 1 only; not observable with Method 2: said so): the
    range scale is estimated two ways.  On board (--online-scale, default):
    causally while solving, each cycle from data up to it, applied to later
    cycles' ranges once precise; the last cycle's value is printed and every
    cycle's is in --summary.  Post-hoc (--sound-speed, default): once, from
    the whole solved log; --correct-sound-speed re-solves with it (two passes).
    """
    from shoal.cli._format import compile_notice, first_unique_text
    from shoal.cli._input import check_outputs

    check_outputs(("--out", out), ("--candidates", candidates), ("--rejects", rejects), ("--summary", summary),
                  inputs=(log, key))
    from shoal.io.ingest import load_heartbeats
    from shoal.io.tables import write_estimate
    from shoal.solve import available_methods

    if at not in _AT_CHOICES:
        from shoal.errors import ShoalError
        raise ShoalError(f"--at must be {' or '.join(map(repr, _AT_CHOICES))}; got {at!r}")
    if estimate not in _ESTIMATE_WORDS:
        raise typer.BadParameter(f"unknown estimate {estimate!r}; one of {', '.join(_ESTIMATE_WORDS)}",
                                 param_hint="--estimate")
    if method not in available_methods():
        raise typer.BadParameter(f"unknown method {method!r}; available: {', '.join(available_methods())}",
                                 param_hint="--method")
    key_bytes = None
    if key is not None:
        from shoal.cli.wire import _read_key

        key_bytes = _read_key(key)
    ing = load_heartbeats(log, key=key_bytes, on_error="skip" if skip_bad else "raise", rejects=rejects,
                          screen=screen)
    if ing.rejected or ing.screen.flags:
        typer.echo(f"{log}: {ing.summary()}" + (f"; written to {rejects}" if rejects else ""), err=True)
    if not ing.heartbeats:
        from shoal.errors import LogFormatError
        raise LogFormatError("no valid heartbeats", file=str(log))
    from shoal.pipeline import run

    with compile_notice():
        r = _guarded(lambda: run(ing.heartbeats, method=method, origin=origin,
                                 estimate="live" if live else estimate, screen=False, window=window,
                                 online_scale=online_scale,
                                 sound_speed="correct" if correct_sound_speed else
                                 ("estimate" if sound_speed else "off"),
                                 assumed_sound_speed_mps=assumed_sound_speed, georef=georef,
                                 gps_noise_m=gps_sigma, current_std_mps=current_std, at=at,
                                 **({} if period is None else {"period_s": period})))
    sol, scale, geo, table = r.solution, r.range_scale, r.georeference, r.table
    if scale is not None:
        typer.echo(f"sound speed: {scale.message}" if scale.status == "estimated"
                   else f"sound speed: not observable: {scale.message}")
        if r.corrected:
            typer.echo(f"re-solved with every range x {scale.scale:.5f} (sound speed {scale.sound_speed_mps:.1f} m/s)")
    board = online_scale_records(sol)
    typer.echo(online_scale_line(sol, board, flag=online_scale, assumed_mps=assumed_sound_speed))
    if geo is not None:
        typer.echo(f"georeference: {geo.message}" + ("" if "lat" in table or not geo.known.any() else
                                                        "; lat/lon columns only with --at cycles"))
    write_estimate(out, table)
    if candidates is not None:
        with open(candidates, "w", encoding="utf-8") as fh:
            for rec in sol.candidate_records():
                fh.write(json.dumps(rec, allow_nan=False) + "\n")
    first = sol.first_unique_cycle
    used = sol.method + (f" ({sol.options['picked']})" if "picked" in sol.options else "")
    rows = (f"{len(sol.cycles)} cycles x {len(sol.ids)} robots" if not sol.resampled else
            f"{len(sol.resampled)} heartbeat times x {len(sol.ids)} robots (from {len(sol.cycles)} cycles)")
    typer.echo(f"{out}: {sol.estimate} estimate ({_ESTIMATE_WORDS[sol.estimate]}), "
               f"{rows}, origin {sol.origin}, method {used}; "
               + "first unique: " + first_unique_text(first, [c.t for c in sol.cycles])
               + ("" if first is not None else f": {sol.message}"))
    if summary is not None:
        rec = {"estimate": str(out), "estimate_kind": sol.estimate, "at": at, "cycles": len(sol.cycles),
               "times": len(sol.resampled) if sol.resampled else len(sol.cycles),
               "robots": int(len(sol.ids)),
               "origin": int(sol.origin), "method": used, "first_unique_cycle": first,
               "status": list(sol.status),
               "sound_speed": None if scale is None else scale.to_dict(),
               "online_scale": None if board is None else any(r is not None for r in board),
               "online_range_scale": None if board is None else board,
               "corrected_sound_speed": r.corrected,
               "georeference": None if geo is None else {
                   "message": geo.message, "reference_lat_deg": _num_or_none(geo.reference[0]),
                   "reference_lon_deg": _num_or_none(geo.reference[1]), "fixes": len(geo.fixes),
                   "fixes_used": geo.n_fixes_used, "robot_cycles_known": int(geo.known.sum())}}
        Path(summary).write_text(json.dumps(rec, indent=2, allow_nan=False) + "\n", encoding="utf-8")


_AT_CHOICES = ("cycles", "heartbeats")

_ESTIMATE_WORDS = {
    "smoothed": "the window pass refitted over the whole log",
    "live": "each cycle from the heartbeats emitted before its end",
    "window": "each cycle from its window and the heartbeats just after it",
}


def _guarded(fn):
    """``fn()``, a plain ValueError of the solver (no speed for Method 1, a bad origin) as a ShoalError."""
    from shoal.errors import ShoalError

    try:
        return fn()
    except ShoalError:
        raise
    except ValueError as exc:
        raise _SolveInputError(str(exc)) from None


def _method_ran(sol) -> str:
    return str(sol.options.get("picked", sol.method)) if sol.method == "auto" else str(sol.method)


def online_scale_records(sol) -> list | None:
    """Per cycle, the on-board range scale as JSON: ``{"estimate", "std", "applied"}`` or None.

    ``estimate`` (``c_true / c_assumed`` from this and earlier cycles) and
    ``std`` are null until a first block is measured; ``applied`` is the scale
    this cycle's own ranges were multiplied by (1.0 until one is applied).  An
    entry is None where the cycle carries none (``--no-online-scale``); the
    whole list is None when Method 1 did not run (Method 2).
    """
    if _method_ran(sol) != "speed":
        return None
    out = []
    for c in sol.cycles:
        rs = tuple(getattr(c, "range_scale", ()) or ())
        out.append(None if len(rs) != 3 else
                   {"estimate": _num_or_none(rs[0]), "std": _num_or_none(rs[1]), "applied": _num_or_none(rs[2])})
    return out


def online_scale_line(sol, board: list | None, *, flag: bool | None, assumed_mps: float) -> str:
    """One line on the on-board range scale at the last cycle (``shoal solve``'s output)."""
    head = "on-board sound speed: "
    if board is None:
        given = "" if flag is None else f"; --{'' if flag else 'no-'}online-scale ignored"
        return head + f"does not apply to Method 2 ({_method_ran(sol)}: no speed log){given}"
    if not board or all(r is None for r in board):
        return head + "off (--no-online-scale): every range used as logged"
    last = board[-1] or {}
    k, std, used = last.get("estimate"), last.get("std"), last.get("applied")
    if k is None or std is None:
        return head + ("no estimate by the last cycle (it needs a block of "
                       f"{sol.options.get('online_scale_block', 2)} committed cycles); every range used as logged")
    max_std = float(sol.options.get("online_scale_max_std", 0.001))
    line = (head + f"range scale {k:.5f} +- {std:.5f} at the last cycle ({k * assumed_mps:.1f} m/s for an "
            f"assumed {assumed_mps:.1f})")
    if used is not None and used != 1.0:
        from shoal.cli._format import cycle_text

        first = next(i for i, r in enumerate(board) if r is not None and r["applied"] != 1.0)
        return line + f"; applied: its ranges x {used:.5f} (applied from {cycle_text(first, len(board))})"
    if std < max_std:
        return line + f"; std under {max_std:.1%}: applied from the next cycle"
    return line + f"; not applied yet (applied once its std is under {max_std:.1%})"


def _num_or_none(x: float):
    import math
    return float(x) if math.isfinite(x) else None


def _error_type():
    from shoal.errors import ShoalError

    class SolveInputError(ShoalError):
        """The log lacks what the method needs (e.g. no speed for Method 1), or a bad origin."""

    return SolveInputError


_SolveInputError = _error_type()
