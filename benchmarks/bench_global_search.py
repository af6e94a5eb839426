"""Benchmark of Method 2: global-search throughput and per-cycle solve time.

1. Global search throughput, in candidate evaluations per second.  An
   evaluation is one grid point examined: one value of one robot's speed on
   its grid, for one surviving partial assignment (the robots before it in the
   enumeration order, this interval), whose range rows to the robots already
   placed are computed and tested (at least the first row and the chi-square
   limit; the points passing those, every row).  Points of pruned subtrees are
   not counted: a partial assignment that fails is never extended, and the
   grid points below it are not evaluated.  ``implied`` is the size of the
   unpruned grid those evaluations stand for (the product of the per-robot
   grid sizes, per state and interval), printed for scale only.
   Figures: evaluations per second of wall time for the whole search and for
   the kernel alone, and per CPU-second of the kernel (all threads of the
   process; on a shared machine this is the per-core rate, wall rates are
   lower bounds).  Single- and two-thread runs, numba kernel; ``--numpy``
   adds the numpy fallback.
2. Per-cycle solve time of ``solve(method="heading")`` on simulated swarms of
   3, 20 and 200 robots (no speed log).

Run:  python benchmarks/bench_global_search.py [--json OUT] [--skip-solve] [--skip-200] [--numpy]
      [--grid 0.1] [--rigid]
      (``taskset -c 0`` with ``--threads 1`` for a per-core figure)
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time

CASES = {
    "3 robots, 2 steps": ([[0, 0], [12, 3], [4, 14]], [[0, 90, 200], [10, 80, 210]],
                          [[0.5, 0.8, 0.3], [0.6, 0.7, 0.4]], [10, 14, 8]),
    "4 robots, 2 steps": ([[0, 0], [12, 3], [4, 14], [-9, 7]], [[0, 90, 200, 300], [10, 80, 210, 290]],
                          [[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]], [10, 14, 8, 20]),
}


def throughput(threads, numpy_too: bool, grid_m: float = 0.1, rigid: bool = False):
    import numpy as np

    from shoal.solve.global_search import global_search, sync_case

    out = []
    global_search(sync_case(*CASES["3 robots, 2 steps"]), grid_m=0.5)  # compile (cached afterwards)
    first = ("first node's shape rigid (MDS), rotation grid {g} m at the farthest robot" if rigid else
             "first node's positions on a {g2} m lattice within the range bounds, rotation grid {g2} m at the "
             "farthest robot").format(g=grid_m, g2=2 * grid_m)
    print(f"configuration: grid {grid_m} m (speeds on a grid of {grid_m} m of displacement per 4 s interval), "
          f"{first}, window range sigma {grid_m} m, chi-square alpha 1e-3, merge lattice 3 grid cells, no slack")
    kernels = [("numba", t) for t in threads] + ([("numpy", 1)] if numpy_too else [])
    for name, args in CASES.items():
        w = sync_case(*args, assumed_range_noise_m=grid_m)
        for kind, t in kernels:
            c0 = time.process_time()
            g = global_search(w, grid_m=grid_m, use_numba=kind == "numba", threads=t, rigid_shape=rigid)
            cpu = time.process_time() - c0
            # grid sizes per robot and interval: the unpruned grid the evaluations stand for
            nk = [int(np.floor((w.v_max + 0.09) / (grid_m / np.linalg.norm(w.Bf[i, 0, 0])) + 1e-9)
                      + np.floor(0.09 / (grid_m / np.linalg.norm(w.Bf[i, 0, 0])) + 1e-9) + 1) for i in range(w.n)]
            implied = sum(s * float(np.prod(nk)) for s in g.states_per_step[:-1])
            row = {"case": name, "kernel": f"{kind} x{t} thread{'s' if t > 1 else ''}", "grid_m": grid_m,
                   "evaluations": g.n_evaluations, "implied_unpruned": implied, "elapsed_s": round(g.elapsed_s, 3),
                   "kernel_s": round(g.kernel_s, 3), "kernel_cpu_s": round(g.kernel_cpu_s, 3),
                   "search_cpu_s": round(cpu, 3), "evals_per_s": g.evaluations_per_s,
                   "kernel_evals_per_s": g.kernel_evaluations_per_s,
                   "kernel_evals_per_cpu_s": g.n_evaluations / max(g.kernel_cpu_s, 1e-12),
                   "states_per_step": list(g.states_per_step), "candidates": g.n_candidates}
            print(f"{name:18s} {row['kernel']:16s} {g.n_evaluations:>12,d} evals (implied unpruned {implied:.2g})  "
                  f"{g.elapsed_s:6.2f} s  {g.evaluations_per_s:8.3g}/s overall  "
                  f"{g.kernel_evaluations_per_s:8.3g}/s kernel wall  "
                  f"{row['kernel_evals_per_cpu_s']:8.3g}/s per kernel CPU-second  candidates {g.n_candidates}",
                  flush=True)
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
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--skip-solve", action="store_true")
    ap.add_argument("--skip-200", action="store_true")
    ap.add_argument("--numpy", action="store_true", help="also time the numpy fallback (slow)")
    ap.add_argument("--grid", type=float, default=0.1, help="grid (m); the window range sigma is set to it")
    ap.add_argument("--rigid", action="store_true", help="the rigid first-node shape (a search that keeps the first node rigid)")
    a = ap.parse_args(argv)
    print("1. global search throughput")
    thr = throughput(a.threads, a.numpy, a.grid, a.rigid)
    st = []
    if not a.skip_solve:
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
