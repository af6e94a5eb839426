"""Commands on results: ``shoal evaluate`` and ``shoal compare``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer

from shoal.cli._app import app


def _solver_window(default: int = 3) -> int:
    """The shoal solver's default window (cycles), so the bound sees the same data; else ``default``."""
    try:
        from shoal.solve import SpeedOptions
    except ImportError:
        return default
    return int(getattr(SpeedOptions(), "window", default))


def _read_truth(path: Path):
    """The truth table; one with no rows is an error naming the file (not a later 'robot has no rows')."""
    from shoal.errors import LogFormatError
    from shoal.io.tables import read_truth

    tab = read_truth(path)
    if len(tab["t"]) == 0:
        raise LogFormatError("no rows (only the header)", file=str(path))
    return tab


def _num(v):
    """A float for JSON: None where it is not finite."""
    return None if v is None or not math.isfinite(v) else float(v)


def _fmt_m(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3f} m"


def _fmt_pct(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{100 * v:.1f} %"


def _summary(ev, est_path, truth_path, bound_note: str | None) -> str:
    from shoal.cli._format import first_unique_text

    c = ev.candidates_per_cycle
    lines = [
        f"{est_path} against {truth_path} (origin robot {ev.origin})",
        f"  truth              interpolated linearly per robot at the {len(ev.cycle_times_s)} estimate times",
        f"  committed          {ev.n_committed} of {ev.n_rows} robot-cycles ({_fmt_pct(ev.committed_fraction)})",
        f"  RMSE               {_fmt_m(ev.rmse_m)}",
        f"  95th percentile    {_fmt_m(ev.p95_m)}",
        f"  max error          {_fmt_m(ev.max_error_m)}",
        f"  wrong commits      {_fmt_pct(ev.wrong_commit_rate)} (off by more than {ev.wrong_threshold_m:g} m)",
    ]
    first = None if ev.cycles_to_unique is None else ev.cycles_to_unique - 1
    lines.append(f"  first unique       {first_unique_text(first, ev.cycle_times_s)}")
    if len(c):
        lines.append(f"  candidates/cycle   first {int(c[0])}, max {int(c.max())}, last {int(c[-1])}")
    if ev.n_outside:
        lines.append(f"  not scored         {ev.n_outside} rows outside the truth's time span "
                     "(left out; --strict-times: an error)")
    if ev.crlb_m is not None:
        ratio = "-" if ev.rmse_to_crlb is None else f"{ev.rmse_to_crlb:.2f}"
        lines.append(f"  Cramer-Rao bound   {_fmt_m(ev.crlb_m)} ({bound_note}); RMSE/bound {ratio}")
    return "\n".join(lines)


@app.command()
def evaluate(
    estimate: Path = typer.Argument(..., help="Estimate table (CSV: t,id,north,east,down,status,candidates)."),
    truth: Path = typer.Option(..., "--truth", help="Truth table (CSV: t,id,north,east,down)."),
    origin: int | None = typer.Option(None, "--origin", help="Origin robot id (default: the robot whose "
                                      "estimate is all zero, else the smallest id)."),
    threshold: float = typer.Option(1.0, "--threshold", help="A committed position off by more than this "
                                    "(m) is a wrong commit."),
    log: Path | None = typer.Option(None, "--log", help="Heartbeat log of the run: with --range-noise, "
                                    "report the Cramer-Rao bound and RMSE/bound."),
    range_noise: float | None = typer.Option(None, "--range-noise", help="Range noise std (m) for the bound."),
    window: int | None = typer.Option(None, "--window", help="Cycles of ranges and odometry per bound "
                                      "(default: the shoal solver's window; 0: every cycle so far)."),
    strict_times: bool = typer.Option(False, "--strict-times", help="Fail on an estimate row outside the "
                                      "truth's time span (default: leave it out and say how many)."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip malformed lines of --log instead of "
                                  "stopping (counted and reported, like shoal solve --skip-bad)."),
    rejects: Path | None = typer.Option(None, "--rejects", help="Write every rejected line of --log here."),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON."),
) -> None:
    """Score an estimate against the truth: RMSE, 95th percentile, wrong commits, time to unique.

    Truth is interpolated at each estimate time and made relative to the origin
    robot at that time; figures are over the robots other than the origin.
    A malformed row of either table stops it (file, line, column).
    """
    from shoal.cli._input import check_outputs
    from shoal.errors import ShoalError
    from shoal.eval.metrics import evaluate as _evaluate
    from shoal.io.tables import read_estimate

    check_outputs(("--rejects", rejects), inputs=(estimate, truth, log))

    est_t = read_estimate(estimate)
    truth_t = _read_truth(truth)
    if len(est_t["t"]) == 0:
        raise ShoalError(f"{estimate}: no rows (only the header): nothing to score")
    if (log is None) != (range_noise is None):
        raise ShoalError("--log and --range-noise go together (the bound needs the ranges and their noise)")
    bound, note = None, None
    try:
        if log is not None:
            from shoal.cli._input import read_heartbeats
            from shoal.eval.crlb import crlb_for_log
            from shoal.eval.metrics import default_origin

            o = origin if origin is not None else default_origin(est_t)
            hbs, _ = read_heartbeats(log, skip_bad=skip_bad, rejects=rejects)
            typer.echo(f"computing the Cramer-Rao bound over {log} ...", err=True)
            lb = crlb_for_log(hbs, truth_t, range_noise_m=range_noise, origin=o,
                              window=_solver_window() if window is None else window)
            bound = lb.at(est_t["t"], est_t["id"])
            note = (("all cycles so far, " if lb.window == 0 else f"window {lb.window} cycles, ")
                    + ("ranges only" if lb.motion is None else
                       "ranges + compass" + (" + speed" if lb.motion.speed_noise_frac else "")))
        ev = _evaluate(est_t, truth_t, origin=origin, wrong_threshold_m=threshold, crlb_m=bound,
                       outside="raise" if strict_times else "drop")
    except ShoalError:
        raise
    except ValueError as exc:  # a bad value in the inputs: one line, not a traceback
        raise ShoalError(str(exc)) from None
    if as_json:
        d = ev.to_dict()
        d.update(estimate=str(estimate), truth=str(truth), crlb_note=note)
        typer.echo(json.dumps(d, indent=2))
    else:
        typer.echo(_summary(ev, estimate, truth, note))


@app.command()
def compare(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines)."),
    truth: Path = typer.Option(..., "--truth", help="Truth table (CSV: t,id,north,east,down)."),
    origin: int | None = typer.Option(None, "--origin", help="Origin robot id (default: the smallest id)."),
    methods: str | None = typer.Option(None, "--methods", help="Comma-separated subset of "
                                       "classical_mds,smacof,sdp,factor_graph,gtsam_batch,gtsam_isam2,shoal (default: all)."),
    range_noise: float = typer.Option(0.1, "--range-noise", help="Range noise std (m): told to the factor graph, "
                                  "and used for the Cramer-Rao bound column."),
    threshold: float = typer.Option(1.0, "--threshold", help="Wrong-commit threshold (m)."),
    no_bound: bool = typer.Option(False, "--no-bound", help="Leave out the RMSE/CRLB column."),
    bound_window: int | None = typer.Option(None, "--bound-window", help="Cycles per bound for the "
                                            "unaligned rows (default: the solver's window; 0: every cycle so far)."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip malformed log lines instead of stopping "
                                  "(counted and reported, like shoal solve --skip-bad)."),
    rejects: Path | None = typer.Option(None, "--rejects", help="Write every rejected log line here."),
    period: float | None = typer.Option(None, "--period", min=0.001,
                                        help="Cycle (s) of every method, as shoal solve --period: an estimate every "
                                             "PERIOD seconds (default: the log's TDMA cycle, or its median heartbeat "
                                             "interval). A log at 1 Hz heartbeats of a slow swarm wants --period 4."),
    estimate: str = typer.Option("smoothed", "--estimate", help="The shoal solver's estimate scored: 'smoothed' "
                                 "(beside gtsam_batch), 'live' (beside gtsam_isam2) or 'window', as shoal solve "
                                 "--estimate."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows as JSON."),
) -> None:
    """Peers side by side on one log: classical MDS, SMACOF, SDP, factor graphs, and the shoal solver.

    The snapshot peers solve each cycle's ranges alone; gtsam_batch (Levenberg-Marquardt,
    smoothed) and gtsam_isam2 (incremental, live) solve the whole log as a GTSAM pose
    graph: odometry from speed and compass, each range at its own time.

    The peers cannot know the swarm's rotation or reflection, so each is
    aligned to the truth by Procrustes (the table says so); the shoal solver is
    scored as it is.  Peers whose package is not installed say so in their row
    (pip install 'shoal[peers]').  Besides each method's own committed rows,
    every method is scored on the rows all of them placed (RMSE shared).
    """
    import numpy as np

    from shoal.errors import ShoalError
    from shoal.eval.peers import compare as _compare
    from shoal.cli._format import compile_notice
    from shoal.cli._input import check_outputs, read_heartbeats
    from shoal.eval.peers import format_table

    check_outputs(("--rejects", rejects), inputs=(log, truth))
    if not (range_noise > 0):
        raise ShoalError(f"--range-noise must be > 0 m; got {range_noise}")
    if estimate not in ("smoothed", "live", "window"):
        raise ShoalError(f"--estimate must be one of smoothed, live, window; got {estimate!r}")
    hbs, _ = read_heartbeats(log, skip_bad=skip_bad, rejects=rejects)
    truth_t = _read_truth(truth)
    names = None if methods is None else [m.strip() for m in methods.split(",") if m.strip()]

    def said(k: int, n: int, name: str) -> None:
        typer.echo(f"solving {k}/{n}: {name} ...", err=True)

    try:
        with compile_notice():
            results = _compare(hbs, truth_t, origin=origin, methods=names, range_noise_m=range_noise,
                               wrong_threshold_m=threshold, period_s=period, solver_estimate=estimate,
                               progress=said)
        bounds = ratios = None
        if not no_bound:
            from shoal.eval.crlb import crlb_for_log
            from shoal.eval.peers import bound_ratios

            o = origin if origin is not None else int(min(hb.id for hb in hbs))
            uw = _solver_window() if bound_window is None else bound_window
            if uw < 0:
                raise ShoalError(f"--bound-window must be >= 0; got {uw}")
            lbs = {}
            for key, w, wanted in (("aligned", 1, any(r.aligned for r in results)),
                                   ("unaligned", uw, any(not r.aligned for r in results))):
                if wanted:
                    typer.echo(f"computing the Cramer-Rao bound for the {key} rows ...", err=True)
                lbs[key] = (crlb_for_log(hbs, truth_t, range_noise_m=range_noise, origin=o, window=w, period_s=period)
                            if wanted else None)
            ratios = bound_ratios(results, truth_t, aligned_bound=lbs["aligned"],
                                  unaligned_bound=lbs["unaligned"], wrong_threshold_m=threshold)
            bounds = {}
            for key, lb in lbs.items():
                fin = None if lb is None else lb.per_robot_m[:, lb.ids != o]
                fin = None if fin is None else fin[np.isfinite(fin)]
                bounds[key] = float(np.sqrt(np.mean(fin ** 2))) if fin is not None and fin.size else None
    except ShoalError:
        raise
    except ValueError as exc:
        raise ShoalError(str(exc)) from None
    if as_json:
        rows = []
        for r in results:
            d = {"method": r.method, "aligned": r.aligned, "status": r.status, "time_s": r.time_s,
                 "n_cycles": r.n_cycles, "placed_fraction": _num(r.placed_fraction),
                 "shared_rmse_m": _num(r.shared_rmse_m), "n_shared_rows": r.n_shared_rows}
            if r.evaluation is not None:
                d.update({k: v for k, v in r.evaluation.to_dict().items()
                          if k not in ("cycle_times_s", "candidates_per_cycle", "crlb_m", "rmse_to_crlb")})
                d["rmse_to_crlb"] = None if ratios is None else ratios.get(r.method)
            if r.as_is is not None:
                d.update(as_is_rmse_m=_num(r.as_is.rmse_m), as_is_p95_m=_num(r.as_is.p95_m),
                         as_is_wrong_commit_rate=_num(r.as_is.wrong_commit_rate))
            rows.append(d)
        typer.echo(json.dumps({"log": str(log), "truth": str(truth), "crlb_m": bounds, "rows": rows},
                              indent=2, default=lambda v: None))
        return
    typer.echo(f"{log}: {len(hbs)} heartbeats; errors relative to robot "
               f"{origin if origin is not None else min(hb.id for hb in hbs)}, "
               f"wrong commit = off by more than {threshold:g} m")
    typer.echo(format_table(results, ratios=ratios))
    scored = [r for r in results if r.evaluation is not None]
    if scored:
        typer.echo(f"RMSE, p95, wrong: over each method's own committed rows. Placed: of the robot-cycles "
                   f"(origin excluded) any method has a row for, those it committed a position for. RMSE shared: "
                   f"over the {scored[0].n_shared_rows} rows every method placed, the same rows for all.")
        if any(r.aligned and r.as_is is not None for r in scored):
            typer.echo("As is: the GTSAM track peers scored without the alignment, in the frame their compass "
                       "priors fix (a mirror image or a turned shape counts as the error it is).")
    if bounds:
        fmt = lambda v: "-" if v is None else f"{v:.3f} m"  # noqa: E731
        span = "every cycle so far" if uw == 0 else f"the last {uw} cycles"
        typer.echo(f"RMSE/CRLB over each method's committed rows (range noise {range_noise:g} m). Aligned rows: one-cycle "
                   f"bound, rotation aligned (RMS {fmt(bounds['aligned'])}); unaligned rows: bound from {span} "
                   f"with compass/speed odometry (RMS {fmt(bounds['unaligned'])}).")
        below = [m for m, v in ratios.items() if v is not None and v < 1
                 and not next(r for r in results if r.method == m).aligned]
        if below:
            typer.echo(f"Below 1 ({', '.join(below)}): the method keeps information from before the bound's "
                       f"window (its track); --bound-window 0 bounds with every cycle so far.")
