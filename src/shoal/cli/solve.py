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
    sound_speed: bool = typer.Option(True, "--sound-speed/--no-sound-speed",
                                     help="Estimate the range scale (true / assumed sound speed) where the data "
                                          "make it observable (Method 1) and print it."),
    assumed_sound_speed: float = typer.Option(1500.0, "--assumed-sound-speed", min=1300.0, max=1700.0,
                                              help="Sound speed the log's ranges were converted with (m/s)."),
    correct_sound_speed: bool = typer.Option(False, "--correct-sound-speed",
                                             help="Re-solve with every range multiplied by the estimated scale "
                                                  "(when estimated)."),
    summary: Path | None = typer.Option(None, "--summary",
                                        help="Write a JSON summary (statuses, sound-speed scale, georeference)."),
) -> None:
    """Solve the swarm's configuration at every heartbeat cycle of LOG.

    Positions (north, east, metres) are relative to the origin robot at the
    same time; status is unique (committed), ambiguous or unresolved.
    Rejected input is counted by kind and, with --rejects, written aside.
    With GPS fixes in the log (a surfaced member), lat/lon of every committed
    robot are added (docs/georef.md); with Method 1 the sound-speed range
    scale is estimated and printed (not observable with Method 2: said so).
    """
    from shoal.io.ingest import load_heartbeats
    from shoal.io.tables import write_estimate
    from shoal.solve import available_methods
    from shoal.solve import solve as _solve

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
    hbs = ing.heartbeats
    opts = {} if window is None else {"window": window}

    def run(hb):
        try:
            return _solve(hb, method=method, origin=origin, sound_speed_mps=assumed_sound_speed, **opts)
        except ValueError as exc:
            from shoal.errors import ShoalError
            if isinstance(exc, ShoalError):
                raise
            raise _SolveInputError(str(exc)) from None

    sol = run(hbs)
    scale = None
    if correct_sound_speed:
        from shoal.solve.sound_speed import correct_sound_speed as _correct

        sol, scale, hbs = _correct(hbs, method=method, origin=origin, assumed_sound_speed_mps=assumed_sound_speed,
                                   solution=sol, **opts)
    elif sound_speed:
        from shoal.solve.sound_speed import estimate_range_scale

        scale = estimate_range_scale(sol, hbs, assumed_sound_speed_mps=assumed_sound_speed)
    if scale is not None:
        typer.echo(f"sound speed: {scale.message}" if scale.status == "estimated"
                   else f"sound speed: not observable: {scale.message}")
        if correct_sound_speed and scale.status == "estimated":
            typer.echo(f"re-solved with every range x {scale.scale:.5f} (sound speed {scale.sound_speed_mps:.1f} m/s)")
    table = sol.to_estimate_table()
    geo = None
    if georef and any(hb.gps is not None for hb in hbs):
        from shoal.solve.georef import georeference

        geo = georeference(sol, hbs, gps_sigma_m=gps_sigma, current_std_mps=current_std)
        typer.echo(f"georeference: {geo.message}")
        if geo.known.any():
            table.update(geo.to_columns())
    write_estimate(out, table)
    if candidates is not None:
        with open(candidates, "w", encoding="utf-8") as fh:
            for rec in sol.candidate_records():
                fh.write(json.dumps(rec, allow_nan=False) + "\n")
    first = sol.first_unique_cycle
    used = sol.method + (f" ({sol.options['picked']})" if "picked" in sol.options else "")
    typer.echo(f"{out}: {len(sol.cycles)} cycles x {len(sol.ids)} robots, origin {sol.origin}, method {used}; "
               + (f"unique from cycle {first} (t = {sol.cycles[first].t:.1f} s)" if first is not None
                  else f"never unique: {sol.message}"))
    if summary is not None:
        rec = {"estimate": str(out), "cycles": len(sol.cycles), "robots": int(len(sol.ids)),
               "origin": int(sol.origin), "method": used, "first_unique_cycle": first,
               "status": list(sol.status),
               "sound_speed": None if scale is None else scale.to_dict(),
               "corrected_sound_speed": bool(correct_sound_speed and scale is not None
                                             and scale.status == "estimated"),
               "georeference": None if geo is None else {
                   "message": geo.message, "reference_lat_deg": _num_or_none(geo.reference[0]),
                   "reference_lon_deg": _num_or_none(geo.reference[1]), "fixes": len(geo.fixes),
                   "fixes_used": geo.n_fixes_used, "robot_cycles_known": int(geo.known.sum())}}
        Path(summary).write_text(json.dumps(rec, indent=2, allow_nan=False) + "\n", encoding="utf-8")


def _num_or_none(x: float):
    import math
    return float(x) if math.isfinite(x) else None


def _error_type():
    from shoal.errors import ShoalError

    class SolveInputError(ShoalError):
        """The log lacks what the method needs (e.g. no speed for Method 1), or a bad origin."""

    return SolveInputError


_SolveInputError = _error_type()
