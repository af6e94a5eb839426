"""The solver half of ``shoal demo``: solve the simulated log and score it against the truth.

``shoal demo`` (``cli/data.py``) calls :func:`run` after writing the simulation
run, when this module exists.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer


def run(res, out: Path, summary: dict):
    """Solve ``res.heartbeats`` (Method 1 when speeds are logged), write and score the estimate.

    Returns the :class:`~shoal.solve.Solution` (``None`` when nothing was solved).
    """
    from shoal.cli._format import compile_notice
    from shoal.cli.evaluate import _summary
    from shoal.eval import evaluate
    from shoal.io.tables import read_estimate, read_truth, write_estimate
    from shoal.solve import solve

    if not any(h.speed is not None for h in res.heartbeats):
        typer.echo("  solve: skipped (no speed logs; Method 2 is not available yet)")
        return None
    with compile_notice():
        sol = solve(res.heartbeats, method="speed")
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
    typer.echo(_summary(ev, est_path, summary["files"]["truth"], None))
    return sol
