"""The solver half of ``shoal demo``: solve the simulated log, score it against the truth, report.

``shoal demo`` (``cli/data.py``) calls :func:`run` after writing the simulation
run, then :func:`report`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

#: The demo solves this many first cycles heading-only (Method 2) to show the ghosts a swarm
#: without speed logs sees (the whole log with Method 1 is unique from its first motion step).
EARLY_CYCLES = 2


def early_heartbeats(heartbeats, n_cycles: int = EARLY_CYCLES, period_s: float | None = None):
    """The heartbeats of a log's first ``n_cycles`` cycles: those sent up to ``n_cycles`` periods after the first.

    ``period_s``: the heartbeat cycle (s); default inferred from the log.
    """
    from shoal.solve.epochs import infer_cycle_period

    hbs = list(heartbeats)
    if not hbs:
        return []
    p = infer_cycle_period(hbs) if period_s is None else float(period_s)
    t0 = min(h.t for h in hbs)
    return [h for h in hbs if h.t <= t0 + n_cycles * p]


def solve_early(heartbeats, n_cycles: int = EARLY_CYCLES):
    """A heading-only (Method 2) solve of the first ``n_cycles`` cycles; None when it finds no cycle.

    Compass heading and depth only, speeds ignored: the candidates (ghosts)
    of a swarm without speed logs, before its motion rules them out.
    """
    from shoal.solve import solve

    early = early_heartbeats(heartbeats, n_cycles)
    if not early:
        return None
    sol = solve(early, method="heading")
    return sol if sol.cycles else None


def _state_line(sol) -> str:
    """``first cycle (t = ... s): <state>`` of a solution (:func:`shoal.solve._result.cycle_state`)."""
    first = sol.cycles[0]
    return f"first cycle (t = {first.t:.1f} s): {first.state}"


def run(res, out: Path, summary: dict):
    """Solve ``res.heartbeats`` (Method 1 when speeds are logged), write and score the estimate.

    Returns the :class:`~shoal.solve.Solution` (``None`` when nothing was solved).
    """
    from shoal.cli._format import compile_notice
    from shoal.cli.evaluate import _summary
    from shoal.eval import evaluate
    from shoal.io.tables import read_estimate, read_truth, write_estimate
    from shoal.pipeline import run as run_log

    if not any(h.speed is not None for h in res.heartbeats):
        typer.echo("  solve: skipped (no speed logs; Method 2 is not available yet)")
        return None
    with compile_notice():
        sol = run_log(res.heartbeats, method="speed", screen=False, sound_speed="off", live=True).solution
    out = Path(out)
    est_path, cand_path = out / "estimate.csv", out / "candidates.jsonl"
    write_estimate(est_path, sol.to_estimate_table())
    with open(cand_path, "w", encoding="utf-8") as fh:
        for rec in sol.candidate_records():
            fh.write(json.dumps(rec, allow_nan=False) + "\n")
    ev = evaluate(read_estimate(est_path), read_truth(summary["files"]["truth"]), origin=sol.origin,
                  outside="drop")
    t = [c.solve_time_s for c in sol.cycles]
    typer.echo(f"  solve (method speed): {len(sol.cycles)} cycles in {sum(t):.1f} s "
               f"({1e3 * sum(t) / max(len(t), 1):.0f} ms per cycle); wrote {est_path.name}, {cand_path.name}")
    typer.echo(f"  {_state_line(sol)}")
    if sol.live is not None:
        lv = evaluate(sol.live.to_estimate_table(), read_truth(summary["files"]["truth"]), origin=sol.origin,
                      outside="drop")
        typer.echo(f"  live (on board, each cycle from the data up to its end): RMSE {lv.rmse_m:.3f} m, "
                   f"committed {lv.committed_fraction:.1%}; {sol.estimate} below")
    typer.echo(_summary(ev, est_path, summary["files"]["truth"], None))
    return sol


def report(res, out: Path, sol) -> Path:
    """The demo's report: the run's figures and page, plus the heading-only ghosts of the first cycles.

    Prints the page's path, and one line for what is skipped when the
    ``viz`` extra is missing.
    """
    from shoal.viz.report import viz_note, write_report

    early = None
    if sol is not None:
        t0 = time.perf_counter()
        try:
            early = solve_early(res.heartbeats)
        except ValueError as exc:             # e.g. too short a log for two cycles: the panel is left out
            typer.echo(f"  without speed logs (Method 2): not shown ({exc})")
        if early is not None:
            most = max(early.cycles, key=lambda c: c.n_candidates)
            typer.echo(f"  without speed logs (Method 2, first {len(early.cycles)} cycles, "
                       f"{time.perf_counter() - t0:.1f} s): cycle {most.cycle} (t = {most.t:.1f} s) "
                       f"{most.state}")
    page = write_report(out, solution=sol, early=early)
    note = viz_note()
    typer.echo(f"  report: {page}")
    if note:
        typer.echo(f"  note: {note}")
    return page
