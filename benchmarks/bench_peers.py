"""The peers beside shoal on simulated logs: ``shoal compare`` over scenario presets and seeds.

Per preset (``docs/scenario.md``, "Presets"; ``default`` is the TDMA
scenario of ``shoal demo``) and seed: simulate, then run
:func:`shoal.eval.peers.compare` on the log and its truth, as ``shoal compare
LOG --truth TRUTH --methods ... --period ...`` does: the peers aligned to the
truth by Procrustes, shoal (its ``--estimate``, smoothed by default) as it is.  Per method it
records the committed rows, their RMSE and p95, the wrong commits (rows more
than ``--threshold`` m off), the placed fraction, the RMSE on the rows every
method placed, the method's wall time and, for the GTSAM peers, the RMSE and
wrong rows as they came, not aligned (``PeerResult.as_is``).  The summary pools each method's
rows over the seeds of a preset.

Run:  python benchmarks/bench_peers.py --presets acoustic-random,rates --seeds 2 [--period 4] [--results OUT.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread

import argparse
import json
import math

import numpy as np

PRESETS = ("acoustic-random", "rates", "intermittent", "radio")
METHODS = ("gtsam_batch", "gtsam_isam2", "shoal")


def run_seed(preset: str, seed: int, methods: tuple[str, ...], period: float | None, range_noise: float,
             threshold: float, estimate: str = "smoothed") -> dict:
    """One preset and seed: the log's size and a record per method."""
    from shoal.eval.peers import compare
    from shoal.io.tables import Table
    from shoal.sim import default_scenario, preset_scenario, simulate

    sc = default_scenario() if preset == "default" else preset_scenario(preset)
    res = simulate(sc, rng=seed)
    truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
    n_ranges = sum(len(h.ranges) for h in res.heartbeats)
    out = []
    for r in compare(res.heartbeats, truth, methods=list(methods), range_noise_m=range_noise, wrong_threshold_m=threshold,
                     period_s=period, solver_estimate=estimate):
        ev, raw = r.evaluation, r.as_is
        out.append({"method": r.method, "aligned": r.aligned, "status": r.status,
                    "committed_rows": 0 if ev is None else int(ev.n_committed),
                    "rmse_m": math.nan if ev is None else ev.rmse_m, "p95_m": math.nan if ev is None else ev.p95_m,
                    "wrong_rows": 0 if ev is None or not ev.n_committed else
                    int(round(ev.wrong_commit_rate * ev.n_committed)),
                    "placed_fraction": r.placed_fraction, "shared_rmse_m": r.shared_rmse_m,
                    "shared_rows": r.n_shared_rows, "time_s": r.time_s,
                    "as_is_rmse_m": math.nan if raw is None else raw.rmse_m,
                    "as_is_wrong_rows": None if raw is None or not raw.n_committed else
                    int(round(raw.wrong_commit_rate * raw.n_committed))})
    return {"preset": preset, "seed": seed, "duration_s": sc.duration_s, "heartbeats": len(res.heartbeats),
            "ranges": n_ranges, "methods": out}


def summarise(runs: list[dict], period: float | None, estimate: str = "smoothed") -> dict:
    """Per preset, per method: the committed rows pooled over the seeds."""
    out: dict = {"seeds": len(runs), "period_s": period, "solver_estimate": estimate, "presets": {}}
    rows = [{"preset": run["preset"], "seed": run["seed"], **m} for run in runs for m in run["methods"]]
    for preset in dict.fromkeys(r["preset"] for r in rows):
        out["presets"][preset] = by = {}
        for method in dict.fromkeys(r["method"] for r in rows if r["preset"] == preset):
            rr = [r for r in rows if r["preset"] == preset and r["method"] == method]
            n = sum(r["committed_rows"] for r in rr)
            pooled = math.sqrt(sum(r["rmse_m"] ** 2 * r["committed_rows"] for r in rr if r["committed_rows"]) / n) \
                if n else math.nan
            ns = sum(r["shared_rows"] for r in rr if math.isfinite(r["shared_rmse_m"]))
            shared = math.sqrt(sum(r["shared_rmse_m"] ** 2 * r["shared_rows"] for r in rr
                                   if math.isfinite(r["shared_rmse_m"])) / ns) if ns else math.nan
            raw = [r for r in rr if r["as_is_wrong_rows"] is not None]
            by[method] = {
                "seeds": [r["seed"] for r in rr], "aligned": rr[0]["aligned"],
                "failed": [f"seed {r['seed']}: {r['status']}" for r in rr if r["status"] != "ok"],
                "committed_rows": n, "pooled_rmse_m": pooled,
                "worst_seed_rmse_m": max((r["rmse_m"] for r in rr if r["committed_rows"]), default=math.nan),
                "wrong_rows": sum(r["wrong_rows"] for r in rr),
                "mean_placed_fraction": float(np.nanmean([r["placed_fraction"] for r in rr])),
                "pooled_shared_rmse_m": shared, "shared_rows": ns,
                "mean_time_s": float(np.mean([r["time_s"] for r in rr])),
                "max_time_s": float(np.max([r["time_s"] for r in rr])),
                "pooled_as_is_rmse_m": math.sqrt(sum(r["as_is_rmse_m"] ** 2 * r["committed_rows"] for r in raw) /
                                                 sum(r["committed_rows"] for r in raw)) if raw else math.nan,
                "as_is_wrong_rows": sum(r["as_is_wrong_rows"] for r in raw) if raw else None}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default=",".join(PRESETS), help="comma-separated presets, or default (TDMA)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--methods", default=",".join(METHODS), help="as shoal compare --methods")
    ap.add_argument("--period", type=float, default=None, help="cycle (s) of every method, as shoal compare --period")
    ap.add_argument("--range-noise", type=float, default=0.1, help="range noise told to the peers (m)")
    ap.add_argument("--threshold", type=float, default=1.0, help="wrong-commit threshold (m)")
    ap.add_argument("--estimate", default="smoothed", choices=("smoothed", "live", "window"),
                    help="shoal's estimate scored, as shoal compare --estimate")
    ap.add_argument("--results", default=None, metavar="FILE.json")
    a = ap.parse_args(argv)
    methods = tuple(m.strip() for m in a.methods.split(",") if m.strip())
    runs = []
    for preset in a.presets.split(","):
        for seed in range(a.first_seed, a.first_seed + a.seeds):
            run = run_seed(preset, seed, methods, a.period, a.range_noise, a.threshold, a.estimate)
            for r in run["methods"]:
                print(f"{preset:>16} {seed:>3} {r['method']:>12} rmse {r['rmse_m']:.3f} m "
                      f"as is {r['as_is_rmse_m']:.3f} m "
                      f"rows {r['committed_rows']:>4} wrong {r['wrong_rows']:>3} placed {r['placed_fraction']:.3f} "
                      f"shared {r['shared_rmse_m']:.3f} m  {r['time_s']:.1f} s  {r['status']}", flush=True)
            runs.append(run)
    summary = summarise(runs, a.period, a.estimate)
    print(json.dumps(summary, indent=1))
    if a.results:
        from _results import write_results
        write_results(a.results, __file__, argv, summary, runs)


if __name__ == "__main__":
    main()
