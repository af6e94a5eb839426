"""Simulator benchmark: how long a mission takes to simulate.

Targets (2-core machine): 20 robots for one hour of mission, and 1000 robots
for 100 cycles, each under 30 s.  Run:  python benchmarks/bench_sim.py [--json OUT]

The 1000-robot swarm is range-limited (50 m) and spread over a ~500 m wide
patch; it uses the default 4 s cycle (a 1000-slot TDMA cycle is not
physical at that rate: the point is the simulator's cost per robot-cycle).
Figures printed: wall time of `simulate()` (motion, schedule, acoustics,
sensors), of building the heartbeat objects, and of writing the JSON log.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def run_case(name, scenario, seed=1):
    from shoal.io.log import write_log
    from shoal.sim import simulate

    t0 = time.perf_counter()
    res = simulate(scenario, rng=seed)
    t1 = time.perf_counter()
    hbs = res.heartbeats
    t2 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        nbytes = write_log(Path(d) / "hb.jsonl", hbs)
    t3 = time.perf_counter()
    return {"case": name, "robots": scenario.swarm.n_robots, "cycles": res.stats["n_cycles"],
            "mission_s": scenario.duration_s, "heartbeats": len(hbs), "ranges": res.stats["n_reported"],
            "simulate_s": round(t1 - t0, 2), "heartbeat_objects_s": round(t2 - t1, 2),
            "write_log_s": round(t3 - t2, 2), "log_mb": round(nbytes / 1e6, 1),
            "total_s": round(t3 - t0, 2), "target_s": 30.0, "pass": (t1 - t0) < 30.0}


def cases():
    from shoal.sim import default_scenario

    base = default_scenario()
    yield "20 robots, 1 h", base.with_updates(duration_s=3600.0)
    yield "1000 robots, 100 cycles", base.with_updates(
        duration_s=100 * 4.0 - 1.0,
        swarm={"n_robots": 1000, "cluster_radius_m": 250.0},
        acoustics={"max_range_m": 50.0},
        output={"truth_period_s": 4.0})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    rows = []
    for name, sc in cases():
        r = run_case(name, sc)
        rows.append(r)
        print(f"{r['case']:<26} simulate {r['simulate_s']:6.2f} s  heartbeats {r['heartbeat_objects_s']:5.2f} s  "
              f"write {r['write_log_s']:5.2f} s  ({r['heartbeats']} heartbeats, {r['ranges']} ranges, "
              f"{r['log_mb']} MB)  target simulate < {r['target_s']:.0f} s: {'PASS' if r['pass'] else 'FAIL'}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
