"""The estimate at every heartbeat against the estimate at the cycles: accuracy, calibration and cost.

Per seed, the log is solved twice per estimate (``live``, ``smoothed``): at the
cycles alone, and with ``at="heartbeats"`` (:mod:`shoal.solve._at`: every
robot at every heartbeat's emission time).  Both are scored against the
simulator's truth over the committed rows (:func:`shoal.row_errors`, relative
to the origin):

* ``rmse``: RMS error per axis (m);
* ``nees``: the mean over rows and axes of ``e^2 / sigma^2`` with the row's own
  sigma (1 when calibrated);
* ``>3.5s``: the fraction of rows with an axis beyond 3.5 sigma;
* ``extra s``: the wall time writing the rows at the heartbeats adds to the
  solve (each timed after one untimed solve of the same log).

The figures of ``docs/formats.md`` ("At each heartbeat") come from
``python benchmarks/at_heartbeats.py --seeds 1``.

Usage::

    python benchmarks/at_heartbeats.py [--seeds 1] [--scenario default] [--method speed]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

def scores(rows) -> dict:
    """Rows, RMSE per axis (m), NEES per axis and the fraction beyond 3.5 sigma of a :class:`shoal.eval.metrics.RowErrors`."""
    return {"rows": len(rows), "rmse_m": rows.rmse_m / np.sqrt(2.0), "nees": rows.nees_per_axis,
            "out": rows.fraction_beyond(3.5)}


def one(scenario: str, seed: int, method: str, estimate: str) -> dict:
    import shoal
    from shoal.sim import load_scenario

    sc = shoal.default_scenario() if scenario == "default" else load_scenario(scenario)
    sim = shoal.simulate(sc, rng=seed)
    shoal.solve(sim.heartbeats, method=method, estimate=estimate, live=False)   # warm: compiled kernels, caches
    t0 = time.perf_counter()
    cyc = shoal.solve(sim.heartbeats, method=method, estimate=estimate, live=False)
    t1 = time.perf_counter()
    hb = shoal.solve(sim.heartbeats, method=method, estimate=estimate, live=False, at="heartbeats")
    t2 = time.perf_counter()
    return {"seed": seed, "estimate": estimate, "heartbeats": len(sim.heartbeats),
            "cycles": scores(shoal.row_errors(cyc, sim)),
            "at_heartbeats": scores(shoal.row_errors(hb.resampled, sim, ids=hb.ids, origin=hb.origin)),
            "extra_s": (t2 - t1) - (t1 - t0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--method", default="speed")
    a = ap.parse_args(argv)
    print(f"{a.scenario}, method {a.method}; per axis over the committed rows")
    print(f"{'seed':>4} {'estimate':<9} {'hbs':>5} | {'rows':>5} {'rmse':>6} {'nees':>5} {'>3.5s':>6} (cycles) | "
          f"{'rows':>6} {'rmse':>6} {'nees':>5} {'>3.5s':>6} (heartbeats) | {'extra s':>7}")
    for seed in range(1, a.seeds + 1):
        for estimate in ("live", "smoothed"):
            r = one(a.scenario, seed, a.method, estimate)
            c, h = r["cycles"], r["at_heartbeats"]
            print(f"{seed:>4} {estimate:<9} {r['heartbeats']:>5} | {c['rows']:>5} {c['rmse_m']:>6.3f} {c['nees']:>5.2f} "
                  f"{c['out']:>6.2%} | {h['rows']:>6} {h['rmse_m']:>6.3f} {h['nees']:>5.2f} {h['out']:>6.2%} | "
                  f"{r['extra_s']:>7.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
