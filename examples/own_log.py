"""Bring your own data: write a heartbeat log by hand, validate it, solve it, write the estimate.

Run it from a checkout (``pip install shoal`` first)::

    python examples/own_log.py --robots 6 --out runs/own_log

Real robots keep their own logs: a navigation log (time, depth, compass heading,
speed through water) and a modem log (which neighbour's ping arrived when, and
the range from its time of flight).  shoal reads one file, the heartbeat log:
JSON Lines, one heartbeat a line, as the robots broadcast them::

    {"id": 3, "t": 12.50, "depth": 21.3, "heading": 47.0, "speed": 0.8,
     "ranges": [{"id": 1, "r": 12.31, "t": 12.29}, {"id": 4, "r": 33.05}]}

``id`` and ``t`` (emission time, s) are required; ``depth`` (m, positive
down), ``heading`` (degrees clockwise from north), ``speed`` (m/s) optional;
each range names the neighbour, the range ``r`` (m) and optionally ``t``, when
that neighbour's ping arrived.  Any other key is kept and ignored.

The story, in numbered steps:

1. the vehicles' own logs (made up here: a few robots on gently turning tracks,
   each ranging the others when their pings arrive);
2. export them as heartbeats, one JSON object a line, with nothing but the
   standard library;
3. validate the file: every problem is reported with its line and field (shown
   on a copy with one broken line);
4. solve it with Method 1 (speed and compass known);
5. write the estimate table (CSV), relative to the origin robot;
6. compare with the tracks the made-up robots really followed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import shoal


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=6, help="swarm size (default 6)")
    ap.add_argument("--cycles", type=int, default=12, help="heartbeat cycles of 4 s (default 12)")
    ap.add_argument("--seed", type=int, default=1, help="random seed of the made-up vehicle logs (default 1)")
    ap.add_argument("--out", type=Path, default=Path("own_log-out"), help="output folder")
    return ap.parse_args(argv)


def vehicle_logs(n_robots: int, n_cycles: int, rng: np.random.Generator, *, period_s: float = 4.0,
                 dt_s: float = 0.1, range_noise_m: float = 0.05):
    """Made-up navigation and modem logs of ``n_robots`` robots over ``n_cycles`` cycles.

    Returns
    -------
    nav : dict
        ``t`` (s), and per robot id ``north, east, depth, heading, speed`` arrays
        (m, m, m, degrees clockwise from north, m/s) sampled every ``dt_s``.
    pings : list of (sender, t_emit, receiver, range_m)
        Every ping heard: robot ``sender`` broadcast at ``t_emit`` (its TDMA
        slot), ``receiver`` measured ``range_m``.
    """
    t = np.arange(0.0, n_cycles * period_s + dt_s, dt_s)
    nav = {"t": t}
    for i in range(1, n_robots + 1):
        north0, east0 = rng.uniform(-15.0, 15.0, 2)
        turn = rng.uniform(-4.0, 4.0)                       # each robot turns at its own rate (deg/s)
        heading = (45.0 + rng.normal(0.0, 10.0) + turn * t + 20.0 * np.sin(t / rng.uniform(5, 9))) % 360.0
        speed = 0.6 + 0.15 * np.sin(t / rng.uniform(4, 8) + rng.uniform(0, 6))
        psi = np.deg2rad(heading)
        north = north0 + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.cos(psi[:-1]) * dt_s)])
        east = east0 + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.sin(psi[:-1]) * dt_s)])
        nav[i] = {"north": north, "east": east, "depth": 20.0 + 2.0 * i + 0.5 * np.sin(t / 10.0),
                  "heading": heading, "speed": speed}
    slot = period_s / n_robots
    pings = []
    for k in range(n_cycles):
        for i in range(1, n_robots + 1):
            te = k * period_s + (i - 1) * slot
            pi = np.array([np.interp(te, t, nav[i]["north"]), np.interp(te, t, nav[i]["east"]),
                           np.interp(te, t, nav[i]["depth"])])
            for j in range(1, n_robots + 1):
                if j == i:
                    continue
                pj = np.array([np.interp(te, t, nav[j][c]) for c in ("north", "east", "depth")])
                pings.append((i, te, j, float(np.linalg.norm(pi - pj) + rng.normal(0.0, range_noise_m))))
    return nav, pings


def _heading_at(te: float, t: np.ndarray, heading_deg: np.ndarray) -> float:
    """Compass heading at ``te`` (degrees clockwise from north, [0, 360)): interpolated on the circle."""
    psi = np.deg2rad(heading_deg)
    s, c = np.interp(te, t, np.sin(psi)), np.interp(te, t, np.cos(psi))
    return float(np.rad2deg(np.arctan2(s, c)) % 360.0)


def export_heartbeats(nav: dict, pings, path: Path, *, n_robots: int, n_cycles: int,
                      period_s: float = 4.0) -> int:
    """Write the heartbeat log: each robot, in its slot, sends its state and the ranges heard since its last one.

    Returns the number of heartbeats written.
    """
    t = nav["t"]
    slot = period_s / n_robots
    n = 0
    with open(path, "w", encoding="utf-8") as fh:
        for k in range(n_cycles):
            for i in range(1, n_robots + 1):
                te = k * period_s + (i - 1) * slot
                heard = [{"id": s, "r": round(r, 3), "t": round(ts, 3)} for s, ts, rcv, r in pings
                         if rcv == i and te - period_s <= ts < te]
                hb = {"id": i, "t": round(te, 3),
                      "depth": round(float(np.interp(te, t, nav[i]["depth"])), 2),
                      "heading": round(_heading_at(te, t, nav[i]["heading"]), 1),
                      "speed": round(float(np.interp(te, t, nav[i]["speed"])), 3),
                      "ranges": heard}
                fh.write(json.dumps(hb) + "\n")
                n += 1
    return n


def main(argv=None) -> int:
    args = parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)

    # 1. The vehicles' own logs: navigation (depth, compass, speed log) and modem (ranges).
    nav, pings = vehicle_logs(args.robots, args.cycles, rng)
    print(f"1. vehicle logs: {args.robots} robots, {len(nav['t'])} navigation samples each, {len(pings)} ranges")

    # 2. Export them as a heartbeat log (JSON Lines).
    log = out / "heartbeats.jsonl"
    n = export_heartbeats(nav, pings, log, n_robots=args.robots, n_cycles=args.cycles)
    first = log.read_text(encoding="utf-8").splitlines()[args.robots]
    print(f"2. wrote {n} heartbeats to {log}; one of them:\n   {first[:150]}{' ...' if len(first) > 150 else ''}")

    # 3. Validate.  A clean log: no problems.  A broken line (a negative range) is named
    #    with its file, line and field, and the rest of the file stays usable.
    check = shoal.validate_log(log)
    print(f"3. {log.name}: {len(check.heartbeats)} heartbeats, {len(check.problems)} problems")
    broken = out / "broken.jsonl"
    lines = log.read_text(encoding="utf-8").splitlines()
    bad = json.loads(lines[3])
    bad["ranges"][0]["r"] = -3.1
    lines[3] = json.dumps(bad)
    broken.write_text("\n".join(lines) + "\n", encoding="utf-8")
    for p in shoal.validate_log(broken).problems:
        print(f"   {p}")

    # 4. Solve the clean log: Method 1 (speed log and compass known).
    heartbeats = shoal.read_log(log).heartbeats
    sol = shoal.solve(heartbeats, method="speed")
    first_unique = next((c for c in sol.cycles if c.status == "unique"), None)
    print(f"4. solved {len(sol.cycles)} cycles; first cycle: {sol.cycles[0].state}; "
          + ("never unique" if first_unique is None else
             f"unique from t = {first_unique.t:.1f} s (cycle {first_unique.cycle})"))

    # 5. The estimate: t, id, north, east (relative to the origin robot), down, status, candidates.
    est = out / "estimate.csv"
    shoal.write_estimate(est, sol.to_estimate_table())
    print(f"5. wrote {est}")

    # 6. These robots are made up, so their true tracks are known: how close is the estimate?
    table = shoal.read_estimate(est)
    ok = np.asarray(table["status"]) == "unique"
    t_est, id_est = np.asarray(table["t"])[ok], np.asarray(table["id"])[ok]
    o = sol.origin
    err = []
    for t_, i_, n_, e_ in zip(t_est, id_est, np.asarray(table["north"])[ok], np.asarray(table["east"])[ok]):
        dn = np.interp(t_, nav["t"], nav[int(i_)]["north"]) - np.interp(t_, nav["t"], nav[o]["north"])
        de = np.interp(t_, nav["t"], nav[int(i_)]["east"]) - np.interp(t_, nav["t"], nav[o]["east"])
        if int(i_) != o:
            err.append(np.hypot(n_ - dn, e_ - de))
    if err:
        print(f"6. committed positions vs the true tracks: RMSE {np.sqrt(np.mean(np.square(err))):.3f} m "
              f"over {len(err)} robot-cycles")
    else:
        print("6. nothing committed yet: give the swarm more cycles (--cycles)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
