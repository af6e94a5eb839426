"""The origin robot's loop: heartbeats in as they arrive, the configuration out, live.

1. Simulate a mission (the default scenario, a smaller swarm).
2. Feed its heartbeats one at a time to a ``shoal.Tracker``, as the acoustic
   link delivers them, and print every cycle it closes: status, candidates,
   the farthest robot and its uncertainty.
3. Halfway, save a checkpoint, "restart the process" from it, and go on:
   the estimates are the ones an uninterrupted tracker makes.
4. Score the live estimate against the simulator's truth.

Run:  python examples/live_tracker.py [--robots 8] [--seconds 80] [--seed 3]
"""

from __future__ import annotations

import argparse

import numpy as np

import shoal


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=80.0)
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args(argv)

    # 1. a mission
    res = shoal.simulate(shoal.default_scenario().with_updates(swarm={"n_robots": a.robots},
                                                               duration_s=a.seconds), rng=a.seed)
    heartbeats = list(res.heartbeats)
    print(f"1. simulated {a.robots} robots for {a.seconds:.0f} s: {len(heartbeats)} heartbeats")

    # 2. the loop on board, and 3. a restart halfway
    tracker = shoal.Tracker(method="speed", origin=1)
    live = []
    half = len(heartbeats) // 2
    for i, hb in enumerate(heartbeats):
        if i == half:
            saved = tracker.checkpoint()
            tracker = shoal.Tracker.restore(saved)
            print(f"3. restarted from a {len(saved)}-byte checkpoint after {i} heartbeats")
        for est in tracker.push(hb):
            live.append(est)
            far = int(np.nanargmax(np.linalg.norm(est.positions, axis=1))) if np.isfinite(est.positions).any() \
                else None
            where = "" if far is None else (f"; robot {tracker.ids[far]} at ({est.positions[far, 0]:+.1f}, "
                                            f"{est.positions[far, 1]:+.1f}) m +- {np.nanmax(est.sigma[far]):.2f} m")
            print(f"2. cycle {est.cycle + 1:2d} t={est.t:6.1f} s  {est.status:10s} "
                  f"{est.n_candidates} candidate(s){where}")
    live.extend(tracker.finish())

    # 4. how far off the live estimate is
    rows = shoal.row_errors(live, res, ids=tracker.ids, origin=tracker.origin)   # against the simulation's truth
    committed = sum(est.status == "unique" for est in live)
    print(f"4. live estimate: {len(live)} cycles, {committed} committed, RMSE {rows.rmse_m:.2f} m over {len(rows)} "
          f"robot-cycles ({tracker.stats.buffered} heartbeats held at the end)")
    return {"cycles": len(live), "committed": committed, "rmse_m": rows.rmse_m, "stats": tracker.stats}


if __name__ == "__main__":
    main()
