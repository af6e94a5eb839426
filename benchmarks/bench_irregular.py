"""Solve time on logs without a cycle: how it grows with the number of ranges, not their rate.

Cases (``--cases``): the ``intermittent`` preset (five robots, 1 Hz heartbeats,
about 10 ranges per second, pairs occluded now and then) and the ``radio``
preset at several pair-ranging rates (``--rates``, Hz; every range reported,
several per neighbour per heartbeat).  Each is solved with Method 1 at output
period ``--period`` s for each estimate (``--estimates``); printed per case:
ranges, ranges per second, solve seconds, solve time as a fraction of the
log's duration, and microseconds per range.

Run:  python benchmarks/bench_irregular.py [--seed 1] [--rates 2,5,10,20] [--estimates window,live,smoothed]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time


def run(case: str, rate: float | None, seed: int, period: float, estimate: str) -> dict:
    from shoal.sim import preset_scenario, simulate
    from shoal.solve import SensorNoise, solve

    sc = preset_scenario(case)
    if rate is not None:
        sc = sc.with_updates(ranging={"pair_rate_hz": rate})
    res = simulate(sc, rng=seed)
    hbs = res.heartbeats
    n_r = sum(len(h.ranges) for h in hbs)
    noise = SensorNoise(range_noise_m=max(sc.acoustics.range_noise_m, 0.01))
    t0 = time.perf_counter()
    sol = solve(hbs, method="speed", estimate=estimate, live=False, period_s=period, noise=noise)
    dt = time.perf_counter() - t0
    return {"case": case + ("" if rate is None else f"@{rate:g}Hz"), "estimate": estimate,
            "robots": sc.swarm.n_robots, "duration_s": sc.duration_s, "heartbeats": len(hbs), "ranges": n_r,
            "ranges_per_s": n_r / sc.duration_s, "solve_s": dt, "fraction_of_duration": dt / sc.duration_s,
            "us_per_range": 1e6 * dt / max(n_r, 1), "unique_cycles": sum(c.status == "unique" for c in sol.cycles),
            "cycles": len(sol.cycles)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cases", default="intermittent,radio")
    ap.add_argument("--rates", default="2,5,10,20", help="radio pair-ranging rates (Hz)")
    ap.add_argument("--period", type=float, default=4.0)
    ap.add_argument("--estimates", default="window,live,smoothed")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    jobs = []
    for case in a.cases.split(","):
        rates = [float(r) for r in a.rates.split(",")] if case == "radio" else [None]
        jobs += [(case, r, est) for r in rates for est in a.estimates.split(",")]
    rows = [run(c, r, a.seed, a.period, est) for c, r, est in jobs]
    print(f"{'case':>18} {'estimate':>9} {'ranges':>7} {'per_s':>6} {'solve_s':>8} {'frac':>7} {'us/range':>8} "
          f"{'unique':>9}")
    for r in rows:
        print(f"{r['case']:>18} {r['estimate']:>9} {r['ranges']:>7} {r['ranges_per_s']:>6.1f} {r['solve_s']:>8.2f} "
              f"{r['fraction_of_duration']:>7.4f} {r['us_per_range']:>8.0f} {r['unique_cycles']:>4}/{r['cycles']:<4}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
