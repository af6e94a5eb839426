"""Other tools' files in and out: ``shoal import`` (PyFactorGraph ``.pyfg``, CSV) and ``shoal export``.

The formats, and what each way keeps and loses, are in ``docs/formats.md``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from shoal.cli._app import app

_FROM = ("pyfg", "csv")
_TO = ("pyfg", "csv")


@app.command("import")
def import_(
    file: Path = typer.Argument(..., help="The file to read: a .pyfg factor graph, or the ranges CSV "
                                          "(t,id,neighbour,r)."),
    from_: str = typer.Option(..., "--from", help="Its format: 'pyfg' or 'csv'."),
    out: Path = typer.Option(..., "--out", "-o", help="Heartbeat log to write (JSON Lines)."),
    nav: Path | None = typer.Option(None, "--nav", help="csv: the navigation CSV (t,id and any of "
                                                         "heading,depth,speed,lat,lon)."),
    truth: Path | None = typer.Option(None, "--truth", help="pyfg: write the vertices' positions here as a "
                                                             "truth table (CSV)."),
    period: float | None = typer.Option(None, "--period", min=0.001,
                                        help="At most one heartbeat per robot every PERIOD seconds "
                                             "(default: one per pose / navigation row)."),
) -> None:
    """Import another tool's log as a heartbeat log (docs/formats.md says what maps to what)."""
    from shoal.cli._input import check_outputs

    if from_ not in _FROM:
        raise typer.BadParameter(f"unknown format {from_!r}; one of {', '.join(_FROM)}", param_hint="--from")
    if from_ == "csv" and truth is not None:
        raise typer.BadParameter("--truth goes with --from pyfg", param_hint="--truth")
    if from_ == "pyfg" and nav is not None:
        raise typer.BadParameter("--nav goes with --from csv", param_hint="--nav")
    check_outputs(("--out", out), ("--truth", truth), inputs=(file, nav))
    from shoal.io.log import write_log

    if from_ == "csv":
        from shoal.io.csvlog import read_csv_log

        hbs = read_csv_log(file, nav, period_s=period)
        note = ""
    else:
        from shoal.io.pyfg import read_pyfg
        from shoal.io.tables import write_truth

        res = read_pyfg(file, period_s=period)
        hbs = list(res.heartbeats)
        if truth is not None:
            write_truth(truth, res.truth)
        left = [f"{n} {what}" for n, what in ((res.n_loop_closures, "loop closures"), (res.n_priors, "priors")) if n]
        note = f" ({res.dim}-D; robots {', '.join(f'{k}={v}' for k, v in res.robots.items())}" + \
               (f"; not kept: {', '.join(left)}" if left else "") + ")"
    write_log(out, hbs)
    n_r = sum(len(h.ranges) for h in hbs)
    typer.echo(f"{out}: {len(hbs)} heartbeats, {n_r} ranges, {len({h.id for h in hbs})} robots from {file}{note}"
               + (f"; truth written to {truth}" if truth is not None else ""))


@app.command("export")
def export(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines)."),
    to: str = typer.Option(..., "--to", help="Format: 'pyfg' or 'csv'."),
    out: Path = typer.Option(..., "--out", "-o", help="File to write: the .pyfg, or the ranges CSV."),
    nav: Path | None = typer.Option(None, "--nav", help="csv: the navigation CSV to write (required)."),
    truth: Path | None = typer.Option(None, "--truth", help="pyfg: truth table whose positions the vertices "
                                                             "take (default: dead reckoning from 0, 0)."),
    dim: int | None = typer.Option(None, "--dim", min=2, max=3, help="pyfg: 2 (horizontal ranges, depth lost) "
                                                                     "or 3 (default when the log has depths)."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip malformed lines instead of stopping."),
) -> None:
    """Export a heartbeat log to another tool's format (docs/formats.md says what is kept)."""
    from shoal.cli._input import check_outputs, read_heartbeats

    if to not in _TO:
        raise typer.BadParameter(f"unknown format {to!r}; one of {', '.join(_TO)}", param_hint="--to")
    if to == "csv" and nav is None:
        raise typer.BadParameter("--to csv writes two tables: give the navigation one with --nav", param_hint="--nav")
    if to == "csv" and (truth is not None or dim is not None):
        raise typer.BadParameter("--truth and --dim go with --to pyfg", param_hint="--to")
    if to == "pyfg" and nav is not None:
        raise typer.BadParameter("--nav goes with --to csv", param_hint="--nav")
    check_outputs(("--out", out), ("--nav", nav), inputs=(log, truth))
    hbs, _ = read_heartbeats(log, skip_bad=skip_bad)
    if to == "csv":
        from shoal.io.csvlog import write_csv_log

        n_r, n_nav = write_csv_log(hbs, out, nav)
        typer.echo(f"{out}: {n_r} ranges; {nav}: {n_nav} navigation rows")
        return
    from shoal.errors import LogFormatError
    from shoal.io.pyfg import write_pyfg

    tab = None
    if truth is not None:
        from shoal.io.tables import read_truth

        tab = read_truth(truth)
    try:
        g = write_pyfg(out, hbs, truth=tab, dim=dim)
    except ValueError as exc:
        if isinstance(exc, LogFormatError):
            raise
        raise LogFormatError(str(exc), file=str(log)) from None
    typer.echo(f"{out}: {g.n_poses} poses, {len(g.odo_from)} odometry and {len(g.range_r)} range factors "
               f"({'3-D' if (dim or (3 if any(h.depth is not None for h in hbs) else 2)) == 3 else '2-D'}); "
               f"vertices from {'the truth' if tab is not None else 'dead reckoning'}")
