"""Sound-speed range scale: is the estimate right, and is its std honest?

Per seed: simulate with the water's sound speed ``--ratio`` x the assumed
1500 m/s (constant-speed water), solve with Method 1, estimate the range scale
(:func:`shoal.solve.sound_speed.estimate_range_scale`) and print the estimate,
its std, the error in sigmas.  At the end: RMS error, mean reported std,
RMS of error / std (1 when the std is honest), the worst error, and how
often the estimate was not observable.

Run:  python benchmarks/bench_sound_speed.py --seeds 10 [--robots 12] [--duration 80] [--ratio 1.0 1.01]
          [--only-range-noise [--keep depth]]   # which errors limit it
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time

import numpy as np


QUIET = {"sensors": {"compass_noise_deg": 0.0, "compass_bias_std_deg": 0.0, "speed_noise_frac": 0.0,
                     "depth_noise_m": 0.0, "depth_bias_std_m": 0.0},
         "clocks": {"offset_std_s": 0.0, "drift_std_ppm": 0.0}, "acoustics": {"outlier_rate": 0.0}}


def run(seed: int, n: int, duration: float, ratio: float, spread: float | None, window: int = 2,
        only_range_noise: bool = False, keep: str = "", start_depth: float | None = None,
        scout: bool = False) -> dict:
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve
    from shoal.solve.sound_speed import estimate_range_scale

    swarm = {"n_robots": n}
    if spread is not None:
        swarm["start_depth_spread_m"] = spread
    if start_depth is not None:
        swarm["start_depth_m"] = start_depth
    upd = {k: dict(v) for k, v in QUIET.items()} if only_range_noise else {"acoustics": {}}
    if only_range_noise and keep == "depth":
        upd["sensors"].pop("depth_noise_m")
        upd["sensors"].pop("depth_bias_std_m")
    upd["acoustics"].update({"sound_speed_model": "constant", "sound_speed_mps": 1500.0 * ratio})
    if scout:   # robot 4 surfaces from t = 0 to 60 s (the georeference benchmark's scout)
        upd["faults"] = {"surface": [{"robot": 4, "start_s": 0.0, "end_s": 60.0}]}
    sc = default_scenario().with_updates(swarm=swarm, duration_s=duration, **upd)
    res = simulate(sc, rng=seed)
    sol = solve(res.heartbeats, method="speed")
    t0 = time.perf_counter()
    est = estimate_range_scale(sol, res.heartbeats, window=window, max_std=1.0)   # every estimate, to judge
    return {"seed": seed, "ratio": ratio, "status": est.status, "scale": est.scale, "std": est.std,
            "windows": est.n_windows, "time_s": time.perf_counter() - t0, "message": est.message}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--robots", type=int, default=12)
    ap.add_argument("--duration", type=float, default=80.0)
    ap.add_argument("--spread", type=float, default=None, help="start depth spread (m), default the scenario's")
    ap.add_argument("--ratio", type=float, nargs="+", default=[1.0, 1.01])
    ap.add_argument("--window", type=int, default=2, help="cycles per pooled window")
    ap.add_argument("--only-range-noise", action="store_true",
                    help="switch every other sensor, clock and multipath error off")
    ap.add_argument("--keep", choices=["", "depth"], default="",
                    help="with --only-range-noise: keep the depth meter's noise and bias")
    ap.add_argument("--start-depth", type=float, default=None, help="mean start depth (m), default the scenario's")
    ap.add_argument("--scout", action="store_true", help="robot 4 surfaces from t = 0 to 60 s")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows = []
    for ratio in a.ratio:
        for seed in range(a.first_seed, a.first_seed + a.seeds):
            r = run(seed, a.robots, a.duration, ratio, a.spread, a.window, a.only_range_noise, a.keep,
                    a.start_depth, a.scout)
            rows.append(r)
            z = (r["scale"] - ratio) / r["std"] if r["status"] == "estimated" else float("nan")
            flag = "" if r["status"] != "estimated" or r["std"] <= 0.002 else " [std > 0.2 %: reported unobservable]"
            print(f"ratio {ratio:.4f} seed {seed:3d}: {r['status']:12s} scale {r['scale']:.5f} +/- {r['std']:.5f} "
                  f"({z:+.2f} sigma, {r['windows']} windows, {r['time_s']:.2f} s){flag}", flush=True)
    for ratio in a.ratio:
        rr = [r for r in rows if r["ratio"] == ratio and r["status"] == "estimated"]
        if not rr:
            print(f"ratio {ratio}: never observable")
            continue
        e = np.array([r["scale"] - ratio for r in rr])
        s = np.array([r["std"] for r in rr])
        print(f"ratio {ratio:.4f}: {len(rr)} of {a.seeds} estimated; RMS error {np.sqrt(np.mean(e**2)):.5f}, "
              f"worst {np.max(np.abs(e)):.5f}, mean std {s.mean():.5f}, RMS(error/std) "
              f"{np.sqrt(np.mean((e / s) ** 2)):.2f}, within 3 std {np.mean(np.abs(e) <= 3 * s):.0%}, "
              f"within 0.3 % {np.mean(np.abs(e) <= 0.003):.0%}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
