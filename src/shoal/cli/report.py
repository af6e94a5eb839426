"""``shoal report``: figures and one self-contained HTML page of a run folder."""

from __future__ import annotations

from pathlib import Path

import typer

from shoal.cli._app import app


@app.command()
def report(
    run_dir: Path = typer.Argument(..., help="Run folder (shoal simulate / shoal demo output)."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Folder for the PNGs and report.html "
                                    "(default: RUN_DIR/report)."),
    method: str = typer.Option("auto", "--method", help="Solver method when RUN_DIR has no estimate.csv + "
                               "candidates.jsonl ('auto': speed when the log has speeds)."),
    range_noise: float | None = typer.Option(None, "--range-noise", help="Range noise std (m) for the Cramer-Rao "
                                         "bound (default: the run's scenario.toml)."),
    threshold: float = typer.Option(1.0, "--threshold", help="Wrong-commit threshold (m)."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip malformed lines of RUN_DIR/heartbeats.jsonl "
                                  "instead of stopping (counted and reported, like shoal solve --skip-bad)."),
    rejects: Path | None = typer.Option(None, "--rejects", help="Write every rejected log line here."),
) -> None:
    """Write PNG figures and one offline HTML page (tracks, candidate ghosts, error vs bound,
    candidate count, interactive time slider) for RUN_DIR; print the page's path.

    Solves the log first when RUN_DIR lacks estimate.csv or candidates.jsonl
    (and writes them there). Positions: NED metres, relative to the origin robot.
    A malformed file of the run folder stops it (file, line, field); for the
    log, --skip-bad leaves bad lines out instead (counted, --rejects).
    Without matplotlib (plotly) the figures (the interactive view) are
    skipped, with a one-line note on stderr: pip install 'shoal[viz]'.
    """
    from shoal.cli._format import compile_notice
    from shoal.cli._input import check_outputs
    from shoal.viz.report import viz_note, write_report

    check_outputs(("--rejects", rejects), folders=(("--out", out),))
    hbs = None
    log = run_dir / "heartbeats.jsonl"
    if skip_bad and log.is_file():
        from shoal.cli._input import read_heartbeats

        hbs, _ = read_heartbeats(log, skip_bad=True, rejects=rejects)
    with compile_notice():   # when RUN_DIR has no estimate, the report solves the log
        page = write_report(run_dir, out=out, method=method, range_noise_m=range_noise, wrong_threshold_m=threshold,
                            heartbeats=hbs)
    typer.echo(str(page))
    note = viz_note()
    if note:
        typer.echo(f"shoal report: note: {note}", err=True)
