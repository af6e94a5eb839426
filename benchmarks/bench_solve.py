"""Solve-time benchmark for Method 1: time per cycle, 20 and 200 robots.

Target: under 20 ms per cycle for 20 robots on one core.  Printed per case,
split into the cycles spent *searching* (candidate enumeration: every cycle
until the first commit, and any cycle that lost its track) and those spent
*tracking* the committed solution (warm start + fixed-lag prior): mean, 95th
percentile and maximum wall time per cycle (ms), and the same over all
cycles; the first unique cycle; and the whole run's wall and CPU time (their
ratio shows how loaded the machine was: per-cycle wall times are upper bounds
when CPU < wall).  An untimed warm-up run first loads the compiled kernels.  One BLAS thread (the matrices are small; multi-threaded
OpenBLAS is much slower for them on a loaded machine).  ``--seeds`` runs
several simulated swarms and pools their cycles.

``--cpu`` reads the per-cycle times as process CPU time instead (a fair
figure for one idle core when the machine is shared).  ``--repeat N`` solves
every log N times (same results, checked) and keeps each cycle's fastest
time: other processes on a shared machine then inflate a cycle only if they
hit it in all N runs.

Run:  python benchmarks/bench_solve.py [--cycles 15] [--seeds 1] [--big 200] [--cpu] [--repeat 1] [--json OUT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time

import numpy as np


def _stats(ms):
    ms = np.asarray(ms, float)
    if not ms.size:
        return {"n": 0, "mean": None, "p95": None, "max": None}
    return {"n": int(ms.size), "mean": round(float(ms.mean()), 1), "p95": round(float(np.percentile(ms, 95)), 1),
            "max": round(float(ms.max()), 1)}


class _CPUClock:
    """Stand-in for the ``time`` module inside the solver: its per-cycle clock reads CPU time."""

    perf_counter = staticmethod(time.process_time)


def run_case(name, n, cycles, seeds=(1,), radius=None, cpu=False, repeat=1, **solve_kw):
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve
    import shoal.solve._speed as speed

    if cpu:  # per-cycle solve_time_s in process CPU seconds (a loaded machine inflates wall time)
        speed.time = _CPUClock

    upd = {"swarm": {"n_robots": n}, "duration_s": 4.0 * cycles}
    if radius:
        upd["swarm"]["cluster_radius_m"] = radius
    search, tracking, first, wall, cpu_s, n_ranges, n_cycles = [], [], [], 0.0, 0.0, 0, 0
    for seed in seeds:
        hbs = simulate(default_scenario().with_updates(**upd), rng=seed).heartbeats
        t0, c0 = time.perf_counter(), time.process_time()
        sol = solve(hbs, method="speed", **solve_kw)
        wall += time.perf_counter() - t0
        cpu_s += time.process_time() - c0
        per_cycle = np.array([c.solve_time_s for c in sol.cycles])
        for _ in range(repeat - 1):   # the same solve again: keep each cycle's fastest time
            again = solve(hbs, method="speed", **solve_kw)
            assert [c.status for c in again.cycles] == [c.status for c in sol.cycles]
            per_cycle = np.minimum(per_cycle, [c.solve_time_s for c in again.cycles])
        n_ranges += int(sum(len(h.ranges) for h in hbs))
        n_cycles += len(sol.cycles)
        first.append(sol.first_unique_cycle)
        for c, dt in zip(sol.cycles, per_cycle):
            (tracking if c.status == "unique" and "tracking" in c.message else search).append(dt * 1e3)
    row = {"case": name, "robots": n, "seeds": len(seeds), "cycles": n_cycles, "ranges": n_ranges,
           "first_unique_cycle": first if len(first) > 1 else first[0]}
    for key, v in (("search", search), ("tracking", tracking), ("all", search + tracking)):
        st = _stats(v)
        row[f"{key}_cycles"] = st["n"]
        for q in ("mean", "p95", "max"):
            row[f"{key}_ms_{q}"] = st[q]
    row["total_wall_s"] = round(wall, 2)
    row["total_cpu_s"] = round(cpu_s, 2)
    row["clock"] = ("cpu" if cpu else "wall") + (f", best of {repeat}" if repeat > 1 else "")
    speed.time = time
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=15)
    ap.add_argument("--seeds", type=int, default=1, help="simulated swarms per case (cycles pooled)")
    ap.add_argument("--cpu", action="store_true",
                    help="per-cycle times in process CPU time instead of wall time (on a loaded machine)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="solve every log this many times and keep each cycle's fastest time (strips "
                         "interference from other processes on a shared machine; totals are the first run's)")
    ap.add_argument("--big", type=int, default=200, help="robots in the large case (0: skip)")
    ap.add_argument("--big-cycles", type=int, default=6)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    seeds = tuple(range(1, a.seeds + 1))
    run_case("warm-up", 8, 3)   # untimed: imports and numba's compiled kernels load once per process
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores)")
    rows = [run_case("20 robots", 20, a.cycles, seeds, cpu=a.cpu, repeat=a.repeat)]
    if a.big:
        rows.append(run_case(f"{a.big} robots", a.big, a.big_cycles, (1,), radius=max(20.0, 4.5 * np.sqrt(a.big)),
                             cpu=a.cpu))
    for r in rows:
        print(f"{r['case']}: {r['seeds']} seed(s), {r['cycles']} cycles, {r['ranges']} ranges, "
              f"first unique cycle {r['first_unique_cycle']}, wall {r['total_wall_s']} s, CPU {r['total_cpu_s']} s")
        print(f"  {'ms per cycle (' + r['clock'] + ')':>19} {'cycles':>6} {'mean':>8} {'p95':>8} {'max':>8}")
        for key in ("search", "tracking", "all"):
            print(f"  {key:>19} {r[key + '_cycles']:>6} " + " ".join(
                f"{'-' if r[f'{key}_ms_{q}'] is None else r[f'{key}_ms_{q}']:>8}" for q in ("mean", "p95", "max")))
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
