"""The on-board tracker's cost: time per heartbeat update, and memory over a long mission.

Two measurements:

1. *Latency*: the default scenario (20 robots, a heartbeat every 0.2 s, 4 s
   cycles) streamed through ``shoal.Tracker``, ``--seeds`` seeds: time of each
   ``push`` (mean, 99th percentile, max) and of the pushes that close a cycle.
2. *Memory*: an ``--hours``-long mission of ``--robots`` robots on circles
   (exact ranges plus 0.1 m noise, generated lazily heartbeat by heartbeat, so
   the log itself never sits in memory) streamed through one tracker; the
   process's RSS after each simulated ``--every-min`` minutes.

Run:  python benchmarks/bench_tracker.py [--seeds 3] [--hours 8] [--robots 20] [--json OUT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import platform
import resource
import time
from datetime import datetime, timezone

import numpy as np


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def latency(seeds: int, robots: int) -> dict:
    import shoal

    per_push, closing = [], []
    for seed in range(1, seeds + 1):
        res = shoal.simulate(shoal.default_scenario().with_updates(swarm={"n_robots": robots}), rng=seed)
        tr = shoal.Tracker("speed", origin=1)
        for hb in res.heartbeats:
            t0 = time.perf_counter()
            out = tr.push(hb)
            dt = time.perf_counter() - t0
            per_push.append(dt)
            if out:
                closing.append(dt)
    a, c = np.array(per_push) * 1e3, np.array(closing) * 1e3
    return {"robots": robots, "seeds": seeds, "pushes": int(a.size), "mean_ms": float(a.mean()),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
            "cycle_close_mean_ms": float(c.mean()), "cycle_close_p99_ms": float(np.percentile(c, 99))}


def circling_heartbeats(robots: int, hours: float, *, period_s: float = 4.0, seed: int = 1,
                        sound_speed_mps: float = 1500.0, noise_m: float = 0.1):
    """Heartbeats of robots circling for ``hours``, one at a time (a generator)."""
    from shoal.model import Heartbeat, Range

    rng = np.random.default_rng(seed)
    centre = rng.uniform(-25.0, 25.0, (robots, 2))
    radius = rng.uniform(8.0, 20.0, robots)
    speed = rng.uniform(0.4, 0.8, robots)
    omega = speed / radius * rng.choice([-1.0, 1.0], robots)
    phase = rng.uniform(0, 2 * np.pi, robots)
    depth = rng.uniform(5.0, 60.0, robots)
    slot = period_s / robots

    def pos(i, t):
        a = phase[i] + omega[i] * t
        return np.array([centre[i, 0] + radius[i] * np.cos(a), centre[i, 1] + radius[i] * np.sin(a), depth[i]])

    def heading(i, t):
        a = phase[i] + omega[i] * t
        v = omega[i] * radius[i] * np.array([-np.sin(a), np.cos(a)])
        return float(np.degrees(np.arctan2(v[1], v[0])) % 360.0)

    last_ping = np.full(robots, np.nan)
    n_cycles = int(hours * 3600.0 / period_s)
    for k in range(n_cycles):
        for i in range(robots):
            t = k * period_s + i * slot
            rgs = []
            for j in range(robots):
                if j == i or not np.isfinite(last_ping[j]):
                    continue
                te = last_ping[j]
                pj = pos(j, te)
                trx = te + np.linalg.norm(pos(i, te) - pj) / sound_speed_mps
                for _ in range(2):
                    trx = te + np.linalg.norm(pos(i, trx) - pj) / sound_speed_mps
                r = float(np.linalg.norm(pos(i, trx) - pj) + noise_m * rng.standard_normal())
                rgs.append(Range(id=j + 1, r=r, t=float(trx)))
            yield Heartbeat(id=i + 1, t=float(t), depth=float(depth[i]), heading=heading(i, t),
                            speed=float(speed[i]), ranges=tuple(rgs))
            last_ping[i] = t


def memory(robots: int, hours: float, every_min: float) -> dict:
    import shoal

    tr = shoal.Tracker("speed", origin=1)
    marks, next_mark = [], every_min * 60.0
    t_start = time.perf_counter()
    statuses: dict[str, int] = {}
    for hb in circling_heartbeats(robots, hours):
        for est in tr.push(hb):
            statuses[est.status] = statuses.get(est.status, 0) + 1
        if hb.t >= next_mark:
            marks.append({"mission_h": hb.t / 3600.0, "rss_mb": _rss_mb(), "buffered": tr.stats.buffered,
                          "cpu_s": time.perf_counter() - t_start})
            print(f"  {hb.t / 3600.0:5.2f} h  RSS {marks[-1]['rss_mb']:7.1f} MB  buffered {tr.stats.buffered:4d}"
                  f"  {marks[-1]['cpu_s']:7.1f} s", flush=True)
            next_mark += every_min * 60.0
    after_1h = [m["rss_mb"] for m in marks if m["mission_h"] >= 1.0]
    return {"robots": robots, "hours": hours, "marks": marks, "statuses": statuses,
            "peak_rss_mb": max(m["rss_mb"] for m in marks) if marks else float("nan"),
            "rss_growth_after_1h_mb": (max(after_1h) - after_1h[0]) if after_1h else float("nan"),
            "wall_s": time.perf_counter() - t_start}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--hours", type=float, default=8.0, help="mission length of the memory run (0: skip it)")
    ap.add_argument("--every-min", type=float, default=30.0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = {"command": "python benchmarks/bench_tracker.py " + " ".join(argv or __import__("sys").argv[1:]),
           "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.python_implementation()} "
                      f"{platform.python_version()}",
           "date": datetime.now(timezone.utc).strftime("%Y-%m-%d")}
    if a.seeds:
        out["latency"] = latency(a.seeds, a.robots)
        lt = out["latency"]
        print(f"latency, {lt['robots']} robots, {lt['seeds']} seeds, {lt['pushes']} heartbeats: mean "
              f"{lt['mean_ms']:.2f} ms, p99 {lt['p99_ms']:.1f} ms, max {lt['max_ms']:.1f} ms; a push that closes "
              f"a cycle: mean {lt['cycle_close_mean_ms']:.1f} ms, p99 {lt['cycle_close_p99_ms']:.1f} ms")
    if a.hours > 0:
        print(f"memory, {a.robots} robots, {a.hours} h mission:")
        out["memory"] = memory(a.robots, a.hours, a.every_min)
        m = out["memory"]
        print(f"peak RSS {m['peak_rss_mb']:.1f} MB, growth after the first hour {m['rss_growth_after_1h_mb']:.1f} MB, "
              f"cycles {m['statuses']}, {m['wall_s']:.0f} s")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
