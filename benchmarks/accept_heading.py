"""Acceptance study for Method 2: heading and depth only, many seeds.

Scenario: the default (flocking at ~0.4-0.7 m/s, 4 s TDMA cycles, range noise
0.1 m, compass 2 deg + 0.5 deg bias, 2 % multipath outliers) *without* a speed
log, ``--robots`` robots, ``--cycles`` cycles; ``--outliers 0.05`` and
``--current 0.1`` for the robustness rows.  Per seed: the first cycle with
status ``unique``, the RMSE of committed rows against the truth (all robots but
the origin), and whether a *wrong candidate* was ever committed (a committed
configuration more than ``--wrong-m`` RMS from the truth: the reported
positions, and the best candidate's whole configuration).  Also the calibration
of the rotation std (best candidate within ``--wrong-m`` of the truth: its
rotation error about the origin over its rotation std) and the median
rotation std x RMS radius at the target cycle where one candidate remains
(the position error that commit rule ``max_rotation_shift_m`` bounds).  Prints one row per
seed and a summary line (the table of ``docs/method2.md``).

The summary gives the pooled RMSE, per cycle, and without the log's last
cycle: the ranges measured in a cycle are reported in the receivers' next
heartbeats, so a log's last cycle lacks about half of them.

Run:  python benchmarks/accept_heading.py --robots 4 --cycles 7 --target 4 --seeds 50 [--jobs 1]
      [--outliers 0.05] [--current 0.1] [--opt model=sign] [--json OUT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def run_seed(seed: int, n: int, cycles: int, wrong_m: float, current: float, outliers, opts):
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve

    upd = {"swarm": {"n_robots": n}, "duration_s": 4.0 * cycles, "sensors": {"speed_log": False}}
    if current:
        upd["motion"] = {"current_north_mps": current}
    if outliers is not None:
        upd["acoustics"] = {"outlier_rate": outliers}
    res = simulate(default_scenario().with_updates(**upd), rng=seed)
    t0 = time.perf_counter()
    sol = solve(res.heartbeats, method="heading", **(opts or {}))
    dt = time.perf_counter() - t0
    errs, wrong, cands = [], False, []
    cyc_sq = {}
    true_top = []
    rot_z, shift = [], {}
    for c in sol.cycles:
        cands.append(int(c.n_candidates))
        tr = res.positions_at(np.full(len(sol.ids), c.t), sol.ids)[:, :2]
        tr = tr - tr[np.searchsorted(sol.ids, sol.origin)]
        ok = np.all(np.isfinite(c.positions), axis=1)
        if c.status != "unresolved" and ok.sum() >= 3 and np.isfinite(c.rotation_std_deg):
            q, t = c.positions[ok], tr[ok]
            sh = float(np.deg2rad(c.rotation_std_deg) * np.sqrt(np.mean(np.sum(q * q, axis=1))))
            shift[int(c.cycle)] = [sh, int(c.n_candidates)]
            if np.sqrt(np.mean(np.sum((q - t) ** 2, axis=1))) < wrong_m and c.rotation_std_deg > 0:
                # calibration: the best candidate's rotation error (vs the truth, about the origin) / its std
                ang = np.arctan2(np.sum(q[:, 0] * t[:, 1] - q[:, 1] * t[:, 0]), np.sum(q * t))
                rot_z.append(float(ang / np.deg2rad(c.rotation_std_deg)))
        # the best candidate's whole configuration (positions leave out robots with too few ranges in
        # the cycle; with 3 robots that was every robot but the origin, so nothing could be "wrong")
        best = c.candidates[0] if len(c.candidates) else None
        if c.status == "ambiguous" and c.n_candidates > 1 and best is not None:
            ok = np.all(np.isfinite(best), axis=1)
            true_top.append(float(np.sqrt(np.mean(np.sum((best[ok] - tr[ok]) ** 2, axis=1)))) < wrong_m)
        if c.status != "unique":
            continue
        if best is not None:
            ok = np.all(np.isfinite(best), axis=1)
            if ok.sum() < 2 or np.sqrt(np.mean(np.sum((best[ok] - tr[ok]) ** 2, axis=1))) > wrong_m:
                wrong = True
        ok = np.all(np.isfinite(c.positions), axis=1)
        ok[np.searchsorted(sol.ids, sol.origin)] = False
        e = np.linalg.norm(c.positions[ok] - tr[ok], axis=1)
        errs.append(e)
        cyc_sq[int(c.cycle)] = [float(np.sum(e ** 2)), int(e.size)]
        if np.sqrt(np.mean(e ** 2)) > wrong_m:
            wrong = True
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {"seed": seed, "first_unique_cycle": sol.first_unique_cycle,
            "rmse_m": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
            "committed_rows": int(e.size), "wrong_candidate": wrong, "candidates_per_cycle": cands,
            "ambiguous_top_is_true": true_top, "rotation_z": rot_z, "rotation_shift_m": shift, "cycle_sq_err": cyc_sq, "s_per_cycle": dt / max(len(sol.cycles), 1)}


def _by_cycle(rows, n_cycles):
    """Pooled RMSE of the committed rows per cycle index (NaN where nothing was committed)."""
    out = []
    for k in range(n_cycles):
        sq = sum(r["cycle_sq_err"].get(k, r["cycle_sq_err"].get(str(k), [0.0, 0]))[0] for r in rows)
        cnt = sum(r["cycle_sq_err"].get(k, r["cycle_sq_err"].get(str(k), [0.0, 0]))[1] for r in rows)
        out.append(round(float(np.sqrt(sq / cnt)), 3) if cnt else None)
    return out


def _pooled_but_last(rows):
    """Pooled RMSE without each run's last cycle (its ranges reported in the next cycle are missing)."""
    sq, cnt = 0.0, 0
    for r in rows:
        cs = {int(k): v for k, v in r["cycle_sq_err"].items()}
        if not cs:
            continue
        last = len(r["candidates_per_cycle"]) - 1
        for k, (a, b) in cs.items():
            if k != last:
                sq, cnt = sq + a, cnt + b
    return round(float(np.sqrt(sq / cnt)), 3) if cnt else None


def _median_shift(rows, k):
    v = [sh for r in rows for kk, (sh, nc) in r["rotation_shift_m"].items() if int(kk) == k and nc == 1]
    return round(float(np.median(v)), 3) if v else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--cycles", type=int, default=6)
    ap.add_argument("--target", type=int, default=3, help="committed by this cycle index (0-based)")
    ap.add_argument("--wrong-m", type=float, default=3.0)
    ap.add_argument("--current", type=float, default=0.0, help="north current (m/s)")
    ap.add_argument("--outliers", type=float, default=None, help="outlier rate (default: scenario's 0.02)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    ap.add_argument("--results", default=None, metavar="FILE.json",
                    help="write the rows, summary, command line, machine and date here "
                         "(benchmarks/render_docs.py renders the docs' tables from such files)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)

    def val(v):
        for f in (int, float):
            try:
                return f(v)
            except ValueError:
                pass
        return {"true": True, "false": False}.get(v.lower(), v)

    opts = {k: val(v) for k, v in (o.split("=", 1) for o in a.opt)}
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_seed, seeds, [a.robots] * len(seeds), [a.cycles] * len(seeds),
                           [a.wrong_m] * len(seeds), [a.current] * len(seeds), [a.outliers] * len(seeds),
                           [opts] * len(seeds)))
    if not a.quiet:
        print(f"{'seed':>5} {'unique@':>7} {'rmse_m':>7} {'wrong':>5} {'s/cycle':>7}  candidates per cycle")
        for r in rows:
            fu = "-" if r["first_unique_cycle"] is None else r["first_unique_cycle"]
            print(f"{r['seed']:>5} {fu:>7} {r['rmse_m']:>7.3f} {str(r['wrong_candidate']):>5} "
                  f"{r['s_per_cycle']:>7.2f}  {r['candidates_per_cycle']}")
    fu = np.array([np.inf if r["first_unique_cycle"] is None else r["first_unique_cycle"] for r in rows])
    n_rows = sum(r["committed_rows"] for r in rows)
    pooled = np.sqrt(np.nansum([r["rmse_m"] ** 2 * r["committed_rows"] for r in rows]) / max(n_rows, 1))
    top = [x for r in rows for x in r["ambiguous_top_is_true"]]
    summary = {
        "robots": a.robots, "seeds": len(rows), "cycles": a.cycles, "target_cycle": a.target,
        "current_mps": a.current, "outlier_rate": a.outliers, "options": opts,
        "unique_by_target": int(np.sum(fu <= a.target)), "never_unique": int(np.sum(~np.isfinite(fu))),
        "median_first_unique_cycle": float(np.median(fu)),
        "wrong_candidate_seeds": int(sum(r["wrong_candidate"] for r in rows)),
        "pooled_rmse_m": float(pooled), "committed_rows": int(n_rows),
        "mean_candidates_per_cycle": [round(float(np.mean([r["candidates_per_cycle"][k] for r in rows
                                                            if len(r["candidates_per_cycle"]) > k])), 2)
                                      for k in range(max(len(r["candidates_per_cycle"]) for r in rows))],
        "ambiguous_cycles_top_candidate_true": f"{sum(top)}/{len(top)}",
        "pooled_rmse_by_cycle_m": _by_cycle(rows, a.cycles),
        "pooled_rmse_m_but_last_cycle": _pooled_but_last(rows),
        "mean_s_per_cycle": float(np.mean([r["s_per_cycle"] for r in rows])),
        # rotation std calibration: best candidate within --wrong-m of the truth, rotation error / std
        "rotation_z_rms": round(float(np.sqrt(np.mean(np.square(z)))), 3) if (z := [v for r in rows
                                                                                       for v in r["rotation_z"]])
        else None,
        "rotation_z_beyond_3": f"{sum(abs(v) > 3 for v in z)}/{len(z)}",
        # rotation std x RMS radius (m) of the best candidate at the target cycle, seeds with one candidate
        "median_rotation_shift_m_at_target_one_candidate": _median_shift(rows, a.target),
    }
    print(json.dumps(summary))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"summary": summary, "rows": rows}, fh, indent=1)
    if a.results:
        from _results import write_results
        write_results(a.results, __file__, argv, summary, rows)


if __name__ == "__main__":
    main()
