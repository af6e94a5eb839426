"""Simulate a swarm, solve its configuration, score it against the truth, plot it.

Run it from a checkout (``pip install shoal`` first; ``shoal[viz]`` for the figure)::

    python examples/simulate_solve_plot.py --robots 8 --out runs/example

The story, in numbered steps (the same steps as ``shoal demo``, written out with
the library's public API):

1. a scenario: the embedded default, made smaller;
2. simulate it: the heartbeat log the robots would exchange, and the truth;
3. solve the log with Method 1 (known speed and compass heading), cycle by
   cycle, and watch the state of each cycle (candidates, rotation, unique);
4. write the estimate table (CSV);
5. score the estimate against the truth;
6. plot the configuration and the error over time (skipped, with a note, when
   matplotlib is not installed).

Units everywhere: NED metres (north, east, down), seconds, degrees clockwise
from north; the estimate is relative to the origin robot.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import shoal


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=8, help="swarm size (default 8)")
    ap.add_argument("--duration", type=float, default=60.0, help="mission length, seconds (default 60)")
    ap.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    ap.add_argument("--out", type=Path, default=Path("simulate_solve_plot-out"), help="output folder")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    # 1. A scenario: the default one (the paper's robots, 4 s heartbeat cycle), smaller and shorter.
    scenario = shoal.default_scenario().with_updates(swarm={"n_robots": args.robots}, duration_s=args.duration)
    print(f"1. scenario: {scenario.swarm.n_robots} robots, {scenario.duration_s:.0f} s")

    # 2. Simulate it.  The heartbeats are what a real swarm's origin robot would receive;
    #    the truth is what only a simulation knows.  Both go to files, as from a mission.
    sim = shoal.simulate(scenario, rng=args.seed)
    shoal.write_log(out / "heartbeats.jsonl", sim.heartbeats)
    shoal.write_truth(out / "truth.csv", sim.truth())
    print(f"2. simulated {len(sim.heartbeats)} heartbeats; wrote heartbeats.jsonl and truth.csv to {out}/")

    # 3. Solve: Method 1 ("speed") uses each robot's speed log and compass.  Every cycle has a
    #    state: several candidate configurations may fit, or one whose rotation is not yet
    #    known (the swarm has not moved enough), until one candidate survives: unique.
    log = shoal.read_log(out / "heartbeats.jsonl").heartbeats
    sol = shoal.solve(log, method="speed")
    print(f"3. solved {len(sol.cycles)} cycles (origin robot {sol.origin}); the state of each:")
    for c in sol.cycles:
        print(f"   cycle {c.cycle:2d}, t = {c.t:5.1f} s: {c.state}")

    # 4. The estimate table: t, id, north, east, down, status, candidates (+ sigma_north, sigma_east).
    est_path = out / "estimate.csv"
    shoal.write_estimate(est_path, sol.to_estimate_table())
    print(f"4. wrote {est_path}")

    # 5. Score it against the truth (committed rows only; the origin is left out).
    ev = shoal.evaluate(shoal.read_estimate(est_path), shoal.read_truth(out / "truth.csv"), origin=sol.origin,
                        outside="drop")
    unique = "never" if ev.cycles_to_unique is None else f"after {ev.cycles_to_unique} cycles"
    print(f"5. RMSE {ev.rmse_m:.3f} m, 95th percentile {ev.p95_m:.3f} m, committed "
          f"{100 * ev.committed_fraction:.0f} % of robot-cycles, wrong commits "
          f"{100 * ev.wrong_commit_rate:.1f} %, every robot unique {unique}")

    # 6. Plot, when matplotlib is there.
    fig_path = plot(sol, sim.truth(), out / "configuration.png")
    print(f"6. wrote {fig_path}" if fig_path else
          "6. figure skipped (matplotlib is not installed: pip install 'shoal[viz]')")
    return 0


def plot(sol, truth: dict, path: Path) -> Path | None:
    """The last configuration against the truth, and the error of each cycle; None without matplotlib."""
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    ids = list(sol.ids)
    times = sol.times
    conf = sol.configurations                        # (n_cycles, n_robots, 2), north/east of the origin
    t_truth, id_truth = np.asarray(truth["t"]), np.asarray(truth["id"])

    def true_rel(t):                                 # truth relative to the origin robot at time t
        pos = np.array([[np.interp(t, t_truth[id_truth == i], np.asarray(truth[c])[id_truth == i])
                         for c in ("north", "east")] for i in ids])
        return pos - pos[ids.index(sol.origin)]

    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    last = len(times) - 1
    tr = true_rel(times[last])
    ax1.plot(tr[:, 1], tr[:, 0], "o", ms=12, color="#bbbbbb", label="truth")
    ax1.plot(conf[last, :, 1], conf[last, :, 0], "o", ms=5, color="#d62728", label="estimate")
    ax1.plot([0], [0], "*", ms=14, color="#1a9e1a", label=f"origin (robot {sol.origin})")
    for i, p in zip(ids, tr):
        ax1.annotate(str(i), (p[1], p[0]), textcoords="offset points", xytext=(6, 4), fontsize=8)
    ax1.set(xlabel="east of origin (m)", ylabel="north of origin (m)", aspect="equal",
            title=f"t = {times[last]:.0f} s: {sol.cycles[last].state}")
    ax1.legend(fontsize=8)
    others = np.array(ids) != sol.origin            # the origin's error is zero by construction
    err = np.array([np.sqrt(np.nanmean(np.sum((conf[k] - true_rel(t)) ** 2, axis=1)[others]))
                    for k, t in enumerate(times)])
    unique = np.array(sol.status) == "unique"
    ax2.plot(times, err, "-", color="#999999")
    ax2.plot(times[~unique], err[~unique], "o", mfc="white", color="#ff7f0e", label="not unique (best candidate)")
    ax2.plot(times[unique], err[unique], "o", color="#2ca02c", label="unique (committed)")
    ax2.set(xlabel="time (s)", ylabel="RMS error, robots other than the origin (m)",
            title="Error of the reported configuration, every cycle")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.savefig(path, dpi=100)
    return path


if __name__ == "__main__":
    raise SystemExit(main())
