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
) -> None:
    """Solve the swarm's configuration at every heartbeat cycle of LOG.

    Positions (north, east, metres) are relative to the origin robot at the
    same time; status is unique (committed), ambiguous or unresolved.
    Rejected input is counted by kind and, with --rejects, written aside.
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
    try:
        opts = {} if window is None else {"window": window}
        sol = _solve(ing.heartbeats, method=method, origin=origin, **opts)
    except ValueError as exc:
        from shoal.errors import ShoalError
        if isinstance(exc, ShoalError):
            raise
        raise _SolveInputError(str(exc)) from None
    write_estimate(out, sol.to_estimate_table())
    if candidates is not None:
        with open(candidates, "w", encoding="utf-8") as fh:
            for rec in sol.candidate_records():
                fh.write(json.dumps(rec, allow_nan=False) + "\n")
    first = sol.first_unique_cycle
    used = sol.method + (f" ({sol.options['picked']})" if "picked" in sol.options else "")
    typer.echo(f"{out}: {len(sol.cycles)} cycles x {len(sol.ids)} robots, origin {sol.origin}, method {used}; "
               + (f"unique from cycle {first} (t = {sol.cycles[first].t:.1f} s)" if first is not None
                  else f"never unique: {sol.message}"))


def _error_type():
    from shoal.errors import ShoalError

    class SolveInputError(ShoalError):
        """The log lacks what the method needs (e.g. no speed for Method 1), or a bad origin."""

    return SolveInputError


_SolveInputError = _error_type()
