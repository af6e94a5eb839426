"""``shoal solve``: a heartbeat log to the estimate table (and every candidate)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from shoal.cli._app import app


@app.command()
def solve(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines)."),
    out: Path = typer.Option(..., "--out", "-o", help="Estimate table to write (CSV)."),
    method: str = typer.Option("speed", "--method", help="Solver method ('speed': Method 1, known speed)."),
    origin: int | None = typer.Option(None, "--origin", help="Origin robot id (default: the smallest id)."),
    candidates: Path | None = typer.Option(None, "--candidates",
                                           help="Write every candidate configuration, one JSON line per cycle."),
    window: int = typer.Option(4, "--window", help="Cycles in the sliding window."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip malformed log lines instead of stopping."),
    rejects: Path | None = typer.Option(None, "--rejects", help="With --skip-bad: write rejected lines here."),
) -> None:
    """Solve the swarm's configuration at every heartbeat cycle of LOG.

    Positions (north, east, metres) are relative to the origin robot at the
    same time; status is unique (committed), ambiguous or unresolved.
    """
    from shoal.io.log import read_log
    from shoal.io.tables import write_estimate
    from shoal.solve import available_methods
    from shoal.solve import solve as _solve

    if method not in available_methods():
        raise typer.BadParameter(f"unknown method {method!r}; available: {', '.join(available_methods())}",
                                 param_hint="--method")
    res = read_log(log, on_error="skip" if skip_bad else "raise", rejects=rejects)
    if res.n_rejected:
        typer.echo(f"{log}: skipped {res.n_rejected} bad line(s)"
                   + (f", written to {res.rejects_path}" if res.rejects_path else ""), err=True)
    if not res.heartbeats:
        from shoal.errors import LogFormatError
        raise LogFormatError("no valid heartbeats", file=str(log))
    try:
        sol = _solve(res.heartbeats, method=method, origin=origin, window=window)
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
    typer.echo(f"{out}: {len(sol.cycles)} cycles x {len(sol.ids)} robots, origin {sol.origin}; "
               + (f"unique from cycle {first} (t = {sol.cycles[first].t:.1f} s)" if first is not None
                  else f"never unique: {sol.message}"))


def _error_type():
    from shoal.errors import ShoalError

    class SolveInputError(ShoalError):
        """The log lacks what the method needs (e.g. no speed for Method 1), or a bad origin."""

    return SolveInputError


_SolveInputError = _error_type()
