"""Absolute position: lat/lon of a swarm with one surfaced scout, against the truth.

Per seed: simulate ``--robots`` robots starting near 6 m depth with robot 4
surfacing from t = 0 to 60 s (GPS fixes with ``gps_noise_m`` = 2 m per axis
once above 0.5 m), solve with Method 1, georeference, and compare every row
with lat/lon against the truth (converted with pymap3d from the scenario
origin, h = -depth).  Prints fixes used, rows placed (of the committed ones),
RMS and worst horizontal error, and the fraction within 3 reported sigmas;
``--current`` adds a water current that dead reckoning cannot see.

Run:  python benchmarks/bench_georef.py --seeds 10 [--robots 10] [--current 0.0] [--causal] [--method heading]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse

import numpy as np


def run(seed: int, n: int, current: float, causal: bool, method: str = "speed") -> dict:
    import pymap3d

    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve
    from shoal.solve.georef import georeference

    sc = default_scenario().with_updates(
        swarm={"n_robots": n, "start_depth_m": 6.0, "start_depth_spread_m": 1.0},
        motion={"current_north_mps": current}, duration_s=100.0, sensors={"speed_log": method == "speed"},
        faults={"surface": [{"robot": 4, "start_s": 0.0, "end_s": 60.0}]})
    res = simulate(sc, rng=seed)
    sol = solve(res.heartbeats, method=method)
    geo = georeference(sol, res.heartbeats, gps_noise_m=sc.sensors.gps_noise_m, smooth=not causal,
                       current_std_mps=abs(current))
    errs, z = [], []
    committed = 0
    for k, c in enumerate(sol.cycles):
        committed += int(np.sum(c.robot_status == "unique"))
        ok = geo.known[k]
        if not ok.any():
            continue
        p = res.positions_at(np.full(len(sol.ids), c.t), sol.ids)
        la, lo, _ = pymap3d.ned2geodetic(p[:, 0], p[:, 1], p[:, 2], sc.origin_lat_deg, sc.origin_lon_deg, 0.0)
        dn, de, _ = pymap3d.geodetic2ned(geo.lat[k, ok], geo.lon[k, ok], 0.0, la[ok], lo[ok], 0.0)
        errs.append(np.hypot(dn, de))
        z.append(np.hypot(dn / geo.sigma_m[k, ok, 0], de / geo.sigma_m[k, ok, 1]))
    e = np.concatenate(errs) if errs else np.zeros(0)
    zz = np.concatenate(z) if z else np.zeros(0)
    known_committed = int(sum(np.sum(geo.known[k] & (c.robot_status == "unique")) for k, c in enumerate(sol.cycles)))
    return {"seed": seed, "fixes": geo.n_fixes_used, "rows": int(e.size), "committed": committed,
            "known_committed": known_committed, "rms_m": float(np.sqrt(np.mean(e ** 2))) if e.size else np.nan,
            "max_m": float(e.max()) if e.size else np.nan,
            "within3": float(np.mean(zz <= 3.0)) if zz.size else np.nan,
            "sigma_m": float(np.nanmedian(np.hypot(*geo.sigma_m[geo.known].T))) if e.size else np.nan}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--current", type=float, default=0.0)
    ap.add_argument("--causal", action="store_true", help="forward filter only (what the swarm knew then)")
    ap.add_argument("--method", choices=["speed", "heading"], default="speed",
                    help="'heading': no speed log, Method 2 (the anchor is carried by its recovered speeds)")
    a = ap.parse_args(argv)
    rows = []
    for seed in range(1, a.seeds + 1):
        r = run(seed, a.robots, a.current, a.causal, a.method)
        rows.append(r)
        print(f"seed {seed:3d}: {r['fixes']:2d} fixes, {r['rows']:4d} rows placed ({r['known_committed']} of "
              f"{r['committed']} committed), RMS {r['rms_m']:.2f} m, max {r['max_m']:.2f} m, median sigma "
              f"{r['sigma_m']:.2f} m, within 3 sigma {r['within3']:.1%}", flush=True)
    mx = np.array([r["max_m"] for r in rows])
    print(f"{a.seeds} seeds: worst row {np.nanmax(mx):.2f} m; seeds with every row within GPS error + 0.5 m "
          f"(2.5 m): {np.sum(mx <= 2.5)} of {a.seeds}; rows within 3 sigma "
          f"{np.nanmean([r['within3'] for r in rows]):.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
