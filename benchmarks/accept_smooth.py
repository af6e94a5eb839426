"""Smoothed against live: Method 1 on simulated logs, many seeds, with the whole-log bound.

Per seed: the log is solved live (``shoal.solve(..., method="speed")``, each
cycle from the data up to it) and then smoothed (:func:`shoal.solve.smoother.smooth`,
one fit per committed run, every cycle from the whole log).  Over the committed
rows (cycles ``unique``, every placed robot but the origin, as
``benchmarks/accept_speed.py`` counts them), for both estimates:

* pooled RMSE against the truth (north frame, relative to the origin);
* calibration: the mean normalised squared error per axis (north, east;
  1 when the covariance is right, below 1 when it is pessimistic) and the
  fraction of row-axes beyond 3.5 sigma (a Gaussian: 0.05 %);
* wrong commits: seeds with a committed cycle more than ``--wrong-m`` RMS off.

With ``--bound``: the Cramer-Rao bound on the same rows from the WHOLE log
(``shoal.eval.crlb.crlb_for_sim`` with the look-ahead reaching the end: every
heartbeat sample and range, the simulator's sensor model, the motion between
samples known), its model term (the error of an efficient estimator that takes
the dead reckoning between samples as exact) and ``b+m``; with ``--proc`` also
the bound with that motion an unknown random walk (indicative, not strict).
The ratio ``smoothed / bound`` is the figure of merit of a smoother.

Run:  python benchmarks/accept_smooth.py --seeds 20 --bound [--proc] [--estimate-noise] [--jobs 2] [--json OUT]
      python benchmarks/accept_smooth.py --scenario examples/sparse200.toml --cycles 10 --seeds 3
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread per process
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _rows(sol, res):
    """Per committed row (cycle, robot): cycle index, robot index, error (2,), variance (2,)."""
    from shoal.eval import row_errors

    r = row_errors(sol, res)
    return list(zip(r.cycle.tolist(), r.robot.tolist(), r.error_m, r.variance_m2))


def _stats(rows, wrong_m):
    if not rows:
        return {"rows": 0, "sse": 0.0, "nse_sum": [0.0, 0.0], "beyond": 0, "wrong": False, "nse_rows": 0}
    e = np.array([r[2] for r in rows])
    v = np.array([r[3] for r in rows])
    z = e ** 2 / v
    fin = np.all(np.isfinite(z), axis=1)
    cyc = np.array([r[0] for r in rows])
    wrong = any(np.sqrt(np.mean(np.sum(e[cyc == k] ** 2, axis=1))) > wrong_m for k in np.unique(cyc))
    return {"rows": len(rows), "sse": float(np.sum(e ** 2)), "nse_sum": z[fin].sum(axis=0).tolist(),
            "nse_rows": int(fin.sum()), "beyond": int(np.sum(np.sqrt(z[fin]) > 3.5)), "wrong": bool(wrong)}


def run_seed(seed: int, a) -> dict:
    from shoal.sim import default_scenario, load_scenario, simulate
    from shoal.solve import build_epochs, solve
    from shoal.solve.smoother import smooth

    upd = {"duration_s": 4.0 * a.cycles}
    if a.scenario:
        sc = load_scenario(a.scenario).with_updates(**upd)
    else:
        sc = default_scenario().with_updates(swarm={"n_robots": a.robots}, **upd)
    res = simulate(sc, rng=seed)
    ep = build_epochs(res.heartbeats)
    t0 = time.perf_counter()
    sol = solve(ep, method="speed")
    t_live = time.perf_counter() - t0
    t0 = time.perf_counter()
    sm = smooth(ep, sol, estimate_noise=a.estimate_noise)
    t_smooth = time.perf_counter() - t0
    live, smoothed = _rows(sol, res), _rows(sm, res)
    out = {"seed": seed, "robots": len(sol.ids), "cycles": len(sol.cycles), "live_s": t_live, "smooth_s": t_smooth,
           "live": _stats(live, a.wrong_m), "smoothed": _stats(smoothed, a.wrong_m),
           "runs": [{k: v for k, v in r.items() if k != "message"} for r in sm.options["smoother"]]}
    if a.bound and smoothed:
        from shoal.eval.crlb import crlb_for_sim, motion_residual_sigma_m
        ks = sorted({r[0] for r in smoothed})
        t0 = time.perf_counter()
        b = crlb_for_sim(res, cycles=ks, query_t_s=[sol.cycles[k].t for k in ks],
                         lookahead_cycles=ep.n_cycles, model_error=True)
        at = {k: q for q, k in enumerate(ks)}
        out["bound_sse"] = float(sum(b.per_robot_m[at[j], i] ** 2 for j, i, _, _ in smoothed))
        # the model term per cycle (RMS over the robots), counted once per committed row (as bound_rmse.py)
        out["model_sse"] = float(sum(b.model_rms_m[at[j]] ** 2 for j, _, _, _ in smoothed))
        if a.proc:
            nz = dataclasses.replace(b.noise, process_sigma_m=motion_residual_sigma_m(res))
            bp = crlb_for_sim(res, cycles=ks, query_t_s=[sol.cycles[k].t for k in ks], lookahead_cycles=ep.n_cycles,
                              noise=nz)
            out["proc_sse"] = float(sum(bp.per_robot_m[at[j], i] ** 2 for j, i, _, _ in smoothed))
        out["bound_s"] = time.perf_counter() - t0
    return out


def _pool(rows, which):
    n = sum(r[which]["rows"] for r in rows)
    m = sum(r[which]["nse_rows"] for r in rows)
    nse = np.sum([r[which]["nse_sum"] for r in rows], axis=0) / max(m, 1)
    return {"committed_rows": n, "pooled_rmse_m": float(np.sqrt(sum(r[which]["sse"] for r in rows) / max(n, 1))),
            "nse_north": round(float(nse[0]), 3), "nse_east": round(float(nse[1]), 3),
            "beyond_3p5_sigma_frac": float(sum(r[which]["beyond"] for r in rows) / max(2 * m, 1)),
            "wrong_commit_seeds": int(sum(r[which]["wrong"] for r in rows))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--robots", type=int, default=20, help="swarm size (default scenario)")
    ap.add_argument("--cycles", type=int, default=30, help="cycles per run (30: the default 120 s mission)")
    ap.add_argument("--scenario", default=None, help="a scenario TOML instead of the default scenario")
    ap.add_argument("--wrong-m", type=float, default=3.0)
    ap.add_argument("--bound", action="store_true", help="the whole-log Cramer-Rao bound on the same rows")
    ap.add_argument("--proc", action="store_true", help="with --bound: also the random-walk motion bound")
    ap.add_argument("--estimate-noise", action="store_true",
                    help="smooth(..., estimate_noise=True): odometry and common-heading sigmas from the residuals")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_seed, seeds, [a] * len(seeds)))
    print(f"{'seed':>5} {'rows':>5} {'live_m':>7} {'smooth_m':>8} {'bound_m':>7} {'ratio':>6} {'live_s':>6} "
          f"{'smooth_s':>8}")
    for r in rows:
        n = max(r["smoothed"]["rows"], 1)
        lv = np.sqrt(r["live"]["sse"] / max(r["live"]["rows"], 1))
        sm = np.sqrt(r["smoothed"]["sse"] / n)
        bd = np.sqrt(r["bound_sse"] / n) if "bound_sse" in r else float("nan")
        print(f"{r['seed']:>5} {r['smoothed']['rows']:>5} {lv:>7.3f} {sm:>8.3f} {bd:>7.3f} {sm / bd:>6.2f} "
              f"{r['live_s']:>6.1f} {r['smooth_s']:>8.1f}")
    summary = {"seeds": len(rows), "scenario": a.scenario or "default", "estimate_noise": a.estimate_noise, "robots": rows[0]["robots"] if rows else 0,
               "cycles": a.cycles, "live": _pool(rows, "live"), "smoothed": _pool(rows, "smoothed"),
               "failed_runs": int(sum(not q["passed"] for r in rows for q in r["runs"])),
               "mean_smooth_s": float(np.mean([r["smooth_s"] for r in rows])),
               "mean_live_s": float(np.mean([r["live_s"] for r in rows]))}
    br = [r for r in rows if "bound_sse" in r]
    if br:
        n = sum(r["smoothed"]["rows"] for r in br)
        bnd = float(np.sqrt(sum(r["bound_sse"] for r in br) / n))
        mod = float(np.sqrt(sum(r["model_sse"] for r in br) / n))
        sm = float(np.sqrt(sum(r["smoothed"]["sse"] for r in br) / n))
        summary["whole_log_bound"] = {"bound_m": bnd, "model_m": mod, "bound_plus_model_m": float(np.hypot(bnd, mod)),
                                      "smoothed_over_bound": sm / bnd, "smoothed_over_bound_plus_model":
                                      sm / float(np.hypot(bnd, mod))}
        if all("proc_sse" in r for r in br):
            pr = float(np.sqrt(sum(r["proc_sse"] for r in br) / n))
            summary["whole_log_bound"].update(proc_bound_m=pr, smoothed_over_proc_bound=sm / pr)
    print(json.dumps(summary, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"summary": summary, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
