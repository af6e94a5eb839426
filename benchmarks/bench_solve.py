"""Solve-time benchmark for Method 1 (issue 3): time per cycle, 20 and 200 robots.

Target: under 20 ms per cycle for 20 robots on one core.  Printed per case:
the cycles spent *searching* (multi-start candidate enumeration, until the
first commit) and the cycles spent *tracking* the committed solution (warm
start + fixed-lag prior), their median wall time per cycle, the mean over the
whole run, and the first unique cycle.  One BLAS thread (the matrices are
small; multi-threaded OpenBLAS is much slower for them on a loaded machine).

Run:  python benchmarks/bench_solve.py [--cycles 15] [--big 200] [--json OUT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time

import numpy as np


def run_case(name, n, cycles, seed=1, radius=None, **solve_kw):
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve

    upd = {"swarm": {"n_robots": n}, "duration_s": 4.0 * cycles}
    if radius:
        upd["swarm"]["cluster_radius_m"] = radius
    res = simulate(default_scenario().with_updates(**upd), rng=seed)
    hbs = res.heartbeats
    t0 = time.perf_counter()
    sol = solve(hbs, method="speed", **solve_kw)
    total = time.perf_counter() - t0
    t = np.array([c.solve_time_s for c in sol.cycles])
    fu = sol.first_unique_cycle
    tracking = np.array([c.solve_time_s for c in sol.cycles if c.status == "unique" and "tracking" in c.message])
    search = np.array([c.solve_time_s for c in sol.cycles if not (c.status == "unique" and "tracking" in c.message)])
    return {"case": name, "robots": n, "cycles": len(sol.cycles),
            "ranges": int(sum(len(h.ranges) for h in hbs)),
            "first_unique_cycle": fu, "search_cycles": int(search.size),
            "search_ms_median": round(float(np.median(search)) * 1e3, 1) if search.size else None,
            "tracking_cycles": int(tracking.size),
            "tracking_ms_median": round(float(np.median(tracking)) * 1e3, 1) if tracking.size else None,
            "mean_ms_per_cycle": round(float(t.mean()) * 1e3, 1), "total_s": round(total, 2)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=15)
    ap.add_argument("--big", type=int, default=200, help="robots in the large case (0: skip)")
    ap.add_argument("--big-cycles", type=int, default=6)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows = [run_case("20 robots", 20, a.cycles)]
    if a.big:
        rows.append(run_case(f"{a.big} robots", a.big, a.big_cycles, radius=max(20.0, 4.5 * np.sqrt(a.big))))
    cols = list(rows[0])
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) for c in cols))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
