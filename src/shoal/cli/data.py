"""Commands on data: ``shoal validate``, ``shoal simulate``, ``shoal demo``."""

from __future__ import annotations

from pathlib import Path

import typer

from shoal.cli._app import app


@app.command()
def validate(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines)."),
    rejects: Path | None = typer.Option(None, "--rejects", help="Write each bad line, with its problems, here."),
    max_shown: int = typer.Option(50, "--max-shown", help="Print at most this many problems (all are counted)."),
) -> None:
    """Check a heartbeat log; list every problem with file, line and field.

    Exit status 0 when the log is clean, 1 when it has problems.
    """
    from shoal.io.log import read_log

    res = read_log(log, on_error="collect", rejects=rejects)
    for p in res.problems[:max_shown]:
        typer.echo(str(p), err=True)
    if len(res.problems) > max_shown:
        typer.echo(f"... and {len(res.problems) - max_shown} more problems", err=True)
    n_ok = len(res.heartbeats)
    if res.ok:
        typer.echo(f"{log}: OK, {n_ok} heartbeats")
        return
    msg = f"{log}: {len(res.problems)} problems in {res.n_rejected} of {res.n_lines} lines; {n_ok} heartbeats valid"
    if res.rejects_path:
        msg += f"; rejected lines written to {res.rejects_path}"
    typer.echo(msg, err=True)
    raise typer.Exit(1)
