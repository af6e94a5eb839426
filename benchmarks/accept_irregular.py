"""Acceptance study for logs without a TDMA cycle: the scenario presets, many seeds, Method 1.

Per preset (``docs/scenario.md``, "Presets") and seed: simulate, then screen and
solve the log as ``shoal solve`` does (:func:`shoal.run`: the screening across
heartbeats first, then Method 1; ``--estimate``, output period ``--period`` s, default 4: the
window is 4 periods, so a shorter period is a shorter window), then score every
placed row of the cycles committed ``unique`` against the truth
(``shoal.eval.metrics.row_errors``, all robots but the origin): the first commit time, the RMSE, whether a *wrong candidate* was ever committed (a
committed cycle more than ``--wrong-m`` RMS off: a mirror image or a ghost),
the rows dead-reckoned (``robot_reason`` "dead-reckoned since ..."), and the
solve time as a fraction of the log's duration.  Beside each preset, the TDMA
reference: the preset itself on the default TDMA schedule and ranging (4 s
cycles, every heartbeat a ping, the latest range per neighbour), same seeds,
same options.

Run:  python benchmarks/accept_irregular.py --seeds 20 [--jobs 2] [--presets radio,rates] [--results OUT.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread per process

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

PRESETS = ("acoustic-random", "rates", "intermittent", "radio")


def _tdma_reference(sc):
    """Preset ``sc`` on the default TDMA schedule and ranging: 4 s cycles, one range per neighbour per heartbeat.

    Everything else (swarm, motion, range noise and limit, sensors) is the preset's.
    """
    from shoal.sim.scenario import Ranging, Schedule
    return sc.with_updates(schedule=Schedule().model_dump(), ranging=Ranging().model_dump())


def run_seed(preset: str, seed: int, period: float, estimate: str, wrong_m: float, tdma: bool) -> dict:
    from shoal.eval.metrics import row_errors
    from shoal.pipeline import run
    from shoal.sim import preset_scenario, simulate
    from shoal.solve import SensorNoise

    sc = preset_scenario(preset)
    noise = SensorNoise(range_noise_m=max(sc.acoustics.range_noise_m, 0.01))
    if tdma:
        sc = _tdma_reference(sc)
    res = simulate(sc, rng=seed)
    n_ranges = sum(len(h.ranges) for h in res.heartbeats)
    t0 = time.perf_counter()
    r = run(res.heartbeats, method="speed", estimate=estimate, screen=True, sound_speed="off", georef=False,
            period_s=period, noise=noise)   # screened and solved as `shoal solve` does
    sol = r.solution
    dt = time.perf_counter() - t0
    excluded = sum(f.excluded for f in r.screen.flags) if r.screen is not None else 0
    err = row_errors(sol, res)                       # every placed row of the committed cycles
    wrong = any(v > wrong_m for v in err.per_cycle_rmse_m().values())
    first = next((c.t for c in sol.cycles if c.status == "unique"), None)
    n_dr = sum(r.startswith("dead-reckoned") for c in sol.cycles if c.status == "unique" for r in c.robot_reason)
    return {"preset": preset + (" (tdma)" if tdma else ""), "seed": seed, "duration_s": sc.duration_s,
            "n_ranges": n_ranges, "solve_s": dt, "solve_fraction": dt / sc.duration_s, "first_unique_t": first,
            "rmse_m": err.rmse_m if len(err) else float("nan"), "committed_rows": len(err),
            "dead_reckoned_rows": int(n_dr), "wrong_candidate": wrong, "screen_excluded": int(excluded)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--period", type=float, default=4.0, help="output period (s): estimates at these regular times")
    ap.add_argument("--estimate", default="window", choices=("window", "live", "smoothed"))
    ap.add_argument("--wrong-m", type=float, default=3.0)
    ap.add_argument("--no-tdma", action="store_true", help="skip the TDMA reference runs")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--results", default=None, metavar="FILE.json")
    a = ap.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    jobs = [(p, s, a.period, a.estimate, a.wrong_m, t) for p in a.presets.split(",") for t in
            ((False,) if a.no_tdma else (False, True)) for s in seeds]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_seed, *zip(*jobs)))
    print(f"{'preset':>24} {'seed':>4} {'ranges':>6} {'unique@s':>8} {'rmse_m':>7} {'dr_rows':>7} {'wrong':>5} "
          f"{'solve/dur':>9} {'excl':>5}")
    for r in rows:
        fu = "-" if r["first_unique_t"] is None else f"{r['first_unique_t']:.1f}"
        print(f"{r['preset']:>24} {r['seed']:>4} {r['n_ranges']:>6} {fu:>8} {r['rmse_m']:>7.3f} "
              f"{r['dead_reckoned_rows']:>7} {str(r['wrong_candidate']):>5} {r['solve_fraction']:>9.4f} "
              f"{r['screen_excluded']:>5}")
    summary = {}
    for name in dict.fromkeys(r["preset"] for r in rows):
        rr = [r for r in rows if r["preset"] == name]
        n = sum(r["committed_rows"] for r in rr)
        pooled = np.sqrt(np.nansum([r["rmse_m"] ** 2 * r["committed_rows"] for r in rr]) / max(n, 1))
        fu = np.array([np.inf if r["first_unique_t"] is None else r["first_unique_t"] for r in rr])
        summary[name] = {"seeds": len(rr), "pooled_rmse_m": float(pooled), "committed_rows": int(n),
                         "wrong_candidate_seeds": int(sum(r["wrong_candidate"] for r in rr)),
                         "never_unique": int(np.sum(~np.isfinite(fu))),
                         "median_first_unique_s": float(np.median(fu)),
                         "committed_by_30s": int(np.sum(fu <= 30.0)),
                         "dead_reckoned_rows": int(sum(r["dead_reckoned_rows"] for r in rr)),
                         "screen_excluded": int(sum(r["screen_excluded"] for r in rr)),
                         "max_solve_fraction": float(max(r["solve_fraction"] for r in rr))}
    for name in list(summary):
        ref = summary.get(name + " (tdma)")
        if ref and ref["pooled_rmse_m"] > 0:
            summary[name]["rmse_ratio_to_tdma"] = summary[name]["pooled_rmse_m"] / ref["pooled_rmse_m"]
    print(json.dumps(summary, indent=1))
    if a.results:
        from _results import write_results
        write_results(a.results, __file__, argv, summary, rows)


if __name__ == "__main__":
    main()
