"""Acceptance study for Method 1: simulated 20-robot swarms, many seeds.

Scenario: the default (20 robots 3-50 m apart, flocking at ~0.7 m/s, 4 s TDMA
cycles, range noise 0.1 m, 2 % multipath outliers, compass 2 deg (+0.5 deg
bias), speed log 3 %), ``--cycles`` cycles (default 30: the default scenario's 120 s mission).  Per seed: the first cycle with
status ``unique``, the RMSE of committed rows against the truth (all robots but
the origin), the largest committed row error, and whether a *wrong candidate*
was ever committed (a committed configuration more than ``--wrong-m`` RMS from
the truth: a mirror image or a rotated ghost, not an imprecise true one).
The row-level figure of ``shoal.eval.evaluate`` (rows > 1 m off) is printed too.

Run:  python benchmarks/accept_speed.py --seeds 50 [--jobs 2] [--json OUT] [--current 0.1]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread per process

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def run_seed(seed: int, n: int, cycles: int, wrong_m: float, current: float, outliers: float | None,
             opts: dict | None = None):
    from shoal.eval import row_errors
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve

    upd = {"swarm": {"n_robots": n}, "duration_s": 4.0 * cycles}
    if current:
        upd["motion"] = {"current_north_mps": current}
    if outliers is not None:
        upd["acoustics"] = {"outlier_rate": outliers}
    res = simulate(default_scenario().with_updates(**upd), rng=seed)
    t0 = time.perf_counter()
    sol = solve(res.heartbeats, method="speed", **(opts or {}))
    dt = time.perf_counter() - t0
    rows = row_errors(sol, res)
    e = np.linalg.norm(rows.error_m, axis=1)
    errs_by_cycle = {int(k): e[rows.cycle == k] for k in np.unique(rows.cycle)}
    rows_over_1m = int(np.sum(e > 1.0))
    wrong = any(r > wrong_m for r in rows.per_cycle_rmse_m().values())
    rs = sol.cycles[-1].range_scale if sol.cycles else ()
    true_k = float(np.mean(res.receptions["c_true"])) / res.scenario.acoustics.assumed_sound_speed_mps \
        if hasattr(res, "scenario") else float("nan")
    return {"seed": seed, "range_scale": list(rs) if rs else None, "true_scale": true_k, "first_unique_cycle": sol.first_unique_cycle,
            "rmse_m": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
            "max_m": float(e.max()) if e.size else float("nan"), "committed_rows": int(e.size),
            "rows_over_1m": rows_over_1m, "wrong_candidate": wrong, "solve_s": dt,
            "rmse_from_cycle_5_m": _rmse_from(errs_by_cycle, 5),
            "s_per_cycle": dt / max(len(sol.cycles), 1)}


def _pooled_from(rows):
    v = [r["rmse_from_cycle_5_m"] for r in rows if np.isfinite(r["rmse_from_cycle_5_m"])]
    return float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")


def _rmse_from(errs_by_cycle, k0):
    e = [v for k, v in errs_by_cycle.items() if k >= k0]
    e = np.concatenate(e) if e else np.zeros(0)
    return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--cycles", type=int, default=30, help="cycles per run (30: the default 120 s mission)")
    ap.add_argument("--wrong-m", type=float, default=3.0)
    ap.add_argument("--current", type=float, default=0.0, help="north current (m/s)")
    ap.add_argument("--outliers", type=float, default=None, help="outlier rate (default: scenario's 0.02)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                    help="solver option, e.g. --opt max_rotation_std_deg=1.5 (repeatable)")
    ap.add_argument("--online-scale", action=argparse.BooleanOptionalAction, default=None,
                    help="estimate the range scale (sound speed) on board (SpeedOptions.online_scale; "
                         "default: the solver's default, on)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--results", default=None, metavar="FILE.json",
                    help="write the rows, summary, command line, machine and date here "
                         "(benchmarks/render_docs.py renders the docs' tables from such files)")
    a = ap.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    opts = {k: float(v) if "." in v else int(v) for k, v in (o.split("=", 1) for o in a.opt)}
    if a.online_scale is not None:
        opts["online_scale"] = bool(a.online_scale)
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_seed, seeds, [a.robots] * len(seeds), [a.cycles] * len(seeds),
                           [a.wrong_m] * len(seeds), [a.current] * len(seeds), [a.outliers] * len(seeds),
                           [opts] * len(seeds)))
    print(f"{'seed':>5} {'unique@':>7} {'rmse_m':>7} {'max_m':>6} {'rows>1m':>7} {'wrong':>5} {'s/cycle':>7}"
          f" {'scale(k,std,applied)':>28} {'true_k':>8}")
    for r in rows:
        fu = "-" if r["first_unique_cycle"] is None else r["first_unique_cycle"]
        rs = "-" if not r["range_scale"] else " ".join(f"{v:.5f}" for v in r["range_scale"])
        print(f"{r['seed']:>5} {fu:>7} {r['rmse_m']:>7.3f} {r['max_m']:>6.2f} {r['rows_over_1m']:>7} "
              f"{str(r['wrong_candidate']):>5} {r['s_per_cycle']:>7.3f} {rs:>28} {r['true_scale']:>8.5f}")
    fu = np.array([np.inf if r["first_unique_cycle"] is None else r["first_unique_cycle"] for r in rows])
    allerr = np.array([r["rmse_m"] for r in rows])
    n_rows = sum(r["committed_rows"] for r in rows)
    pooled = np.sqrt(np.nansum([r["rmse_m"] ** 2 * r["committed_rows"] for r in rows]) / max(n_rows, 1))
    summary = {
        "seeds": len(rows), "robots": a.robots, "cycles": a.cycles, "current_mps": a.current,
        "unique_by_cycle_2": int(np.sum(fu <= 2)), "unique_by_cycle_4": int(np.sum(fu <= 4)),
        "never_unique": int(np.sum(~np.isfinite(fu))),
        "median_first_unique_cycle": float(np.median(fu)),
        "options": opts, "outlier_rate": a.outliers,
        "pooled_rmse_m": float(pooled),
        "pooled_rmse_from_cycle_5_m": _pooled_from(rows), "median_seed_rmse_m": float(np.nanmedian(allerr)),
        "wrong_candidate_seeds": int(sum(r["wrong_candidate"] for r in rows)),
        "rows_over_1m": int(sum(r["rows_over_1m"] for r in rows)), "committed_rows": int(n_rows),
        "mean_s_per_cycle": float(np.mean([r["s_per_cycle"] for r in rows])),
    }
    print(json.dumps(summary, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"summary": summary, "rows": rows}, fh, indent=1)
    if a.results:
        from _results import write_results
        write_results(a.results, __file__, argv, summary, rows)


if __name__ == "__main__":
    main()
