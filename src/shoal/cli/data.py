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
    max_speed: float | None = typer.Option(None, "--max-speed", help="Largest speed a heartbeat's move may imply, "
                                           "m/s (default: shoal.io.screen.MOVE_MAX_SPEED_MPS, 5)."),
) -> None:
    """Check a heartbeat log; list every problem with file, line and field.

    Each ``move`` is also checked against the robot's previous heartbeat: its
    interval may not reach back before it, and its displacement may not
    imply more than --max-speed.

    Exit status 0 when the log is clean, 1 when it has problems (or holds no
    heartbeat at all), 2 when it cannot be read.
    """
    from shoal.cli._input import check_outputs
    from shoal.io.log import read_log

    from shoal.errors import ConfigError
    from shoal.io.screen import MOVE_MAX_SPEED_MPS

    check_outputs(("--rejects", rejects), inputs=(log,))
    if max_speed is not None and not max_speed > 0:
        raise ConfigError(f"--max-speed must be > 0 m/s; got {max_speed}")
    res = read_log(log, on_error="collect", rejects=rejects,
                   move_max_speed_mps=MOVE_MAX_SPEED_MPS if max_speed is None else max_speed)
    for p in res.problems[:max_shown]:
        typer.echo(str(p), err=True)
    if len(res.problems) > max_shown:
        typer.echo(f"... and {len(res.problems) - max_shown} more problems", err=True)
    n_ok = len(res.heartbeats)
    if res.ok and n_ok == 0:   # nothing wrong in it, but nothing to solve either: not a clean log
        typer.echo(f"{log}: no heartbeats ({res.n_lines} non-blank lines)", err=True)
        raise typer.Exit(1)
    if res.ok:
        typer.echo(f"{log}: OK, {n_ok} heartbeats")
        return
    msg = f"{log}: {len(res.problems)} problems in {res.n_rejected} of {res.n_lines} lines; {n_ok} heartbeats valid"
    if res.rejects_path:
        msg += f"; rejected lines written to {res.rejects_path}"
    typer.echo(msg, err=True)
    raise typer.Exit(1)


def _print_sim_summary(summary: dict, out: Path) -> None:
    re = summary["range_error"]
    st = summary["stats"]
    total = sum(summary["bytes"].values())
    typer.echo(f"simulated {summary['robots']} robots for {summary['duration_s']:.0f} s "
               f"({summary['cycles']} cycles of {summary['cycle_period_s']:.2f} s), seed {summary['seed']}")
    own = summary.get("own_navigation_records", 0)
    typer.echo(f"  heartbeats {summary['heartbeats']}, ranges {summary['ranges']} "
               f"(pings in range {st['n_pings_in_range']}, lost {st['n_lost']}, late multipath {st['n_outliers']})"
               + (f"; {own} own navigation records of the log robot" if own else ""))
    typer.echo(f"  range error vs truth: mean {re['bias_m']:+.3f} m, mean |err| {re['mean_abs_m']:.3f} m, "
               f"rms {re['rms_m']:.3f} m (sound-speed scale {re['scale_predicted']:.5f})")
    typer.echo(f"  wrote {total} bytes to {out}/ ({', '.join(Path(p).name for p in summary['files'].values())}); "
               f"{summary['bytes_per_heartbeat_json']:.0f} bytes per log line as JSON")


@app.command()
def simulate(
    scenario: Path | None = typer.Argument(None, help="Scenario file (TOML); see docs/scenario.md."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
    seed: int | None = typer.Option(None, "--seed", help="Random seed (default: the scenario's, else fresh)."),
    preset: str | None = typer.Option(None, "--preset", help="An embedded scenario instead of a file: "
                                      "acoustic-random, intermittent, radio, rates (docs/scenario.md, Presets)."),
) -> None:
    """Simulate a swarm mission: writes heartbeats.jsonl, truth.csv, scenario.toml (resolved, with seed)."""
    from shoal.cli._input import check_outputs
    from shoal.errors import ConfigError
    from shoal.io.run import write_run
    from shoal.sim import load_scenario, preset_scenario, simulate as run_sim

    if (scenario is None) == (preset is None):
        raise ConfigError("shoal simulate needs a scenario file or --preset NAME (one of them)")
    check_outputs(folders=(("--out", out),))
    sc = load_scenario(scenario) if preset is None else preset_scenario(preset)
    res = run_sim(sc, rng=seed)
    summary = write_run(res, out)
    _print_sim_summary(summary, out)


@app.command()
def demo(
    out: Path = typer.Option(Path("shoal-demo"), "--out", "-o", help="Output folder."),
    seed: int = typer.Option(1, "--seed", help="Random seed."),
) -> None:
    """Run the whole job on the embedded default scenario (20 robots, 4 s cycles)."""
    from shoal.cli._input import check_outputs
    from shoal.io.run import write_run
    from shoal.sim import default_scenario, simulate as run_sim

    check_outputs(folders=(("--out", out),))
    res = run_sim(default_scenario(), rng=seed)
    summary = write_run(res, out)
    _print_sim_summary(summary, out)
    from shoal.cli import _demo_pipeline

    sol = _demo_pipeline.run(res, out, summary)
    _demo_pipeline.report(res, out, sol)
