"""Per-cycle solve time of Method 2 (heading and depth, no speed): 3, 20 and 200 robots.

Per case (default scenario without a speed log; 200 robots start in a 60 m
disk so that they keep their 5 m separation): every cycle's wall time, its
status and candidate count, then the median time of the cycles spent
*searching* (multi-start, whole-swarm extension, pruning) and of those spent
*tracking* the committed solution (warm start + fixed-lag prior).  One BLAS
thread and one numba thread.  ``--opt KEY=VALUE`` passes solver options
(e.g. ``close_robots_m=3``).

Run:  python benchmarks/bench_heading.py [--sizes 3,20,200] [--cycles 6] [--seed 1] [--opt K=V] [--json OUT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import json
import time

import numpy as np


def run_case(n: int, cycles: int, seed: int, opts: dict) -> dict:
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve

    upd = {"swarm": {"n_robots": n}, "duration_s": 4.0 * cycles, "sensors": {"speed_log": False}}
    if n > 50:
        upd["swarm"]["cluster_radius_m"] = 60.0
    res = simulate(default_scenario().with_updates(**upd), rng=seed)
    t0 = time.perf_counter()
    sol = solve(res.heartbeats, method="heading", **opts)
    total = time.perf_counter() - t0
    per = [{"cycle": c.cycle, "status": c.status, "candidates": int(c.n_candidates),
            "s": round(c.solve_time_s, 3), "tracking": c.message.startswith("tracking")} for c in sol.cycles]
    tr = [p["s"] for p in per if p["tracking"]]
    se = [p["s"] for p in per if not p["tracking"]]
    return {"robots": n, "cycles": len(per), "seed": seed, "first_unique_cycle": sol.first_unique_cycle,
            "per_cycle": per, "search_s_median": float(np.median(se)) if se else None,
            "tracking_s_median": float(np.median(tr)) if tr else None,
            "mean_s_per_cycle": float(np.mean([p["s"] for p in per])), "total_s": round(total, 2)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3,20,200")
    ap.add_argument("--cycles", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    def val(v):
        for f in (int, float):
            try:
                return f(v)
            except ValueError:
                pass
        return {"true": True, "false": False}.get(v.lower(), v)

    opts = {k: val(v) for k, v in (o.split("=", 1) for o in a.opt)}
    out = []
    for n in (int(x) for x in a.sizes.split(",")):
        r = run_case(n, a.cycles, a.seed, opts)
        out.append(r)
        cyc = ", ".join(f"{p['cycle']}:{p['status'][0]}{p['candidates']} {p['s']:.2f}s" for p in r["per_cycle"])
        med = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"{n:>4} robots: search median {med(r['search_s_median'])} s/cycle, tracking median "
              f"{med(r['tracking_s_median'])} s/cycle, mean {r['mean_s_per_cycle']:.3f}, first unique "
              f"{r['first_unique_cycle']}  [{cyc}]", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"options": opts, "cases": out}, fh, indent=1)


if __name__ == "__main__":
    main()
