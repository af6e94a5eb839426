"""``shoal study``: Monte Carlo over scenario parameters, on Dask."""

from __future__ import annotations

from pathlib import Path

import typer

from shoal.cli._app import app


@app.command()
def study(
    sweep: Path = typer.Argument(..., help="Sweep file (TOML): [sweep] methods/seeds, [base], [grid]."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (cells/, results.parquet)."),
    workers: int | None = typer.Option(None, "--workers", help="Worker processes of the local cluster "
                                       "(default 2)."),
    scheduler: str | None = typer.Option(None, "--scheduler", help="Address of a running dask scheduler, "
                                         "e.g. tcp://127.0.0.1:8786 (default: an embedded local cluster)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write OUT/plots/*.png (needs matplotlib)."),
) -> None:
    """Run a sweep: every parameter combination x method x seed; resumable; results as Parquet.

    Finished cells are kept in OUT/cells/ and not rerun when the same command
    runs again (Ctrl-C stops it cleanly, says how many cells are kept, exit
    status 130); OUT/results.parquet holds every cell.  Needs shoal[study]
    (dask.distributed, pyarrow).
    """
    from shoal.cli._input import check_outputs
    from shoal.errors import ShoalError
    from shoal.eval.study import StudyInterrupted, load_sweep, plot_study, run_study, summarise

    check_outputs(folders=(("--out", out),))
    try:
        import distributed  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as exc:
        raise ShoalError(f"shoal study needs {exc.name}: pip install 'shoal[study]'") from None
    sw = load_sweep(sweep)
    if workers is not None and workers < 1:
        raise ShoalError(f"--workers must be >= 1; got {workers}")
    try:
        res = run_study(sw, out, workers=workers, scheduler=scheduler, progress=not quiet)
    except StudyInterrupted as exc:   # Ctrl-C: the cluster is closed, the finished cells kept
        typer.echo(str(exc), err=True)
        raise typer.Exit(130) from None
    typer.echo(summarise(res.results_path))
    typer.echo(f"{res.n_cells} cells: {res.n_run} run now, {res.n_skipped} finished before, "
               f"{res.n_failed} failed; {res.wall_s:.1f} s; results in {res.results_path}")
    if plots:
        try:
            files = plot_study(res.results_path, out / "plots")
        except ImportError:
            typer.echo("no plots: matplotlib is not installed", err=True)
        else:
            if files:
                typer.echo(f"plots: {len(files)} in {out / 'plots'}")
