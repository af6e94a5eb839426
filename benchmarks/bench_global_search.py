"""Benchmark of Method 2 (issue 4): global-search throughput and per-cycle solve time.

1. Global search throughput: candidate evaluations (grid points whose ranges
   are evaluated) per second, numba kernel (2 threads) and numpy fallback, on
   synchronous reference cases with 3 and 4 robots at the paper's 0.1 m grid.
   The paper's Mathematica examined 1e7 per second; the target is 1e8.
2. Per-cycle solve time of ``solve(method="heading")`` on simulated swarms of
   3, 20 and 200 robots (no speed log).

Run:  python benchmarks/bench_global_search.py [--json OUT] [--skip-200] [--numpy]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time



def throughput(numpy_too: bool):
    from shoal.solve.global_search import global_search, sync_case

    out = []
    cases = {
        "3 robots, 2 steps": sync_case([[0, 0], [12, 3], [4, 14]], [[0, 90, 200], [10, 80, 210]],
                                       [[0.5, 0.8, 0.3], [0.6, 0.7, 0.4]], [10, 14, 8]),
        "4 robots, 2 steps": sync_case([[0, 0], [12, 3], [4, 14], [-9, 7]], [[0, 90, 200, 300], [10, 80, 210, 290]],
                                       [[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]], [10, 14, 8, 20]),
    }
    global_search(cases["3 robots, 2 steps"], grid_m=0.5)  # compile (cached afterwards)
    for name, w in cases.items():
        for use in ((True, False) if numpy_too else (True,)):
            g = global_search(w, grid_m=0.1, use_numba=use)
            row = {"case": name, "kernel": "numba x2 threads" if use else "numpy", "grid_m": 0.1,
                   "evaluations": g.n_evaluations, "elapsed_s": round(g.elapsed_s, 3),
                   "evals_per_s": g.evaluations_per_s, "kernel_evals_per_s": g.kernel_evaluations_per_s,
                   "states_per_step": list(g.states_per_step), "candidates": g.n_candidates}
            print(f"{name:20s} {row['kernel']:17s} {g.n_evaluations:>12,d} evals  {g.elapsed_s:7.2f} s  "
                  f"{g.evaluations_per_s:9.3g}/s overall  {g.kernel_evaluations_per_s:9.3g}/s in kernel  "
                  f"candidates {g.n_candidates}")
            out.append(row)
    return out


def solve_times(sizes, cycles):
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve

    out = []
    for n, k in zip(sizes, cycles):
        radius = max(20.0, 20.0 * (n / 20) ** 0.5)   # the default 20 m disk cannot hold 200 robots 3 m apart
        res = simulate(default_scenario().with_updates(swarm={"n_robots": n, "cluster_radius_m": radius},
                                                       duration_s=4.0 * k, sensors={"speed_log": False}), rng=1)
        t0 = time.perf_counter()
        sol = solve(res.heartbeats, method="heading")
        dt = time.perf_counter() - t0
        per = [round(c.solve_time_s, 3) for c in sol.cycles]
        row = {"robots": n, "cycles": len(sol.cycles), "total_s": round(dt, 2),
               "mean_s_per_cycle": round(dt / max(len(sol.cycles), 1), 3), "per_cycle_s": per,
               "status": list(sol.status)}
        print(f"{n:4d} robots  {len(sol.cycles)} cycles  {row['mean_s_per_cycle']:7.3f} s/cycle  per cycle {per}  "
              f"status {row['status']}")
        out.append(row)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--skip-200", action="store_true")
    ap.add_argument("--numpy", action="store_true", help="also time the numpy fallback (slow)")
    a = ap.parse_args(argv)
    print("1. global search throughput")
    thr = throughput(a.numpy)
    print("2. solve time per cycle, method 'heading'")
    sizes, cycles = [3, 20], [6, 5]
    if not a.skip_200:
        sizes, cycles = sizes + [200], cycles + [3]
    st = solve_times(sizes, cycles)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"throughput": thr, "solve": st}, fh, indent=1)


if __name__ == "__main__":
    main()
