"""How honest the sigma of a robot placed from its track is: the intermittent preset, by time since its last placement.

Per seed, ``shoal simulate --preset intermittent`` (five robots at 1 Hz
heartbeats whose pairs lose sight of each other for tens of seconds) is solved
as ``shoal.run(..., method=..., period_s=4, estimate=...)`` (Method 2 by
default, ``--method speed`` Method 1, from the preset's speed logs) with the
sound-speed scale off, and every committed row is scored against the truth
(:func:`shoal.row_errors`, relative to the origin).  A row whose
``robot_reason`` says ``dead-reckoned since t=T`` is *carried* (placed from its
track, not by the fit); its gap is the cycle's time minus ``T``.  Per group:

* ``rmse``: RMS error per axis (m);
* ``sigma``: RMS of the reported sigma per axis (m);
* ``nees``: the mean over rows and axes of ``e^2 / sigma^2`` (1 when calibrated);
* ``>3.5s``: the fraction of rows with an axis beyond 3.5 sigma.

The figures of ``HeadingOptions.carry_speed_sigma_mps`` and
``docs/method2.md`` come from ``python benchmarks/carried_calibration.py
--seeds 20 --jobs 2``.

Usage::

    python benchmarks/carried_calibration.py [--seeds 20] [--first 1] [--jobs 2] [--method heading] [--estimate window] [--opt key=value ...]
"""

from __future__ import annotations

import argparse
import re
from concurrent.futures import ProcessPoolExecutor

import numpy as np

BINS_S = (0.0, 4.5, 8.5, 12.5, 20.5, 40.5, 80.5, np.inf)
_SINCE = re.compile(r"^dead-reckoned since t=([-0-9.]+) s")


def one(seed: int, method: str, estimate: str, opts: dict):
    """Seed ``seed``'s committed rows (:class:`shoal.eval.metrics.RowErrors`) and each one's gap (s; NaN: placed by the fit)."""
    import shoal
    from shoal.sim.scenario import preset_scenario

    sim = shoal.simulate(preset_scenario("intermittent"), rng=seed)
    sol = shoal.run(sim.heartbeats, method=method, period_s=4.0, estimate=estimate, sound_speed="off",
                    georef=False, **opts).solution
    rows = shoal.row_errors(sol, sim)
    by_cycle = {c.cycle: c for c in sol.cycles}
    gap = np.full(len(rows), np.nan)
    for k, (cy, rb) in enumerate(zip(rows.cycle, rows.robot)):
        c = by_cycle[int(cy)]
        m = _SINCE.match(str(c.robot_reason[rb])) if c.robot_reason else None
        if m:
            gap[k] = c.t - float(m.group(1))
    return rows, gap


def line(label: str, rows) -> str:
    if not len(rows):
        return f"{label:<14} {0:>5}"
    return (f"{label:<14} {len(rows):>5} {rows.rmse_m / np.sqrt(2.0):>7.3f} "
            f"{np.sqrt(np.mean(rows.variance_m2)):>7.3f} {rows.nees_per_axis:>5.2f} {rows.fraction_beyond(3.5):>6.1%}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--method", default="heading", choices=("heading", "speed"))
    ap.add_argument("--estimate", default="window", choices=("window", "live", "smoothed"))
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                    help="a method option, e.g. carry_speed_sigma_mps=0.2 (HeadingOptions)")
    a = ap.parse_args(argv)
    opts = {}
    for o in a.opt:
        key, _, value = o.partition("=")
        try:
            opts[key] = float(value)
        except ValueError:
            ap.error(f"--opt {o!r}: expected KEY=NUMBER")
    from shoal.eval.metrics import RowErrors

    seeds = range(a.first, a.first + a.seeds)
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(one, seeds, [a.method] * len(seeds), [a.estimate] * len(seeds), [opts] * len(seeds)))
    rows = RowErrors.concatenate(r for r, _ in res)
    g = np.concatenate([gap for _, gap in res])
    print(f"intermittent, {'Method 2' if a.method == 'heading' else 'Method 1'}, {a.estimate}, "
          f"seeds {a.first}-{a.first + a.seeds - 1}" + (f", {' '.join(a.opt)}" if a.opt else "")
          + "; per axis over the committed rows")
    print(f"{'rows':<14} {'n':>5} {'rmse':>7} {'sigma':>7} {'nees':>5} {'>3.5s':>6}")
    fit = np.isnan(g)
    print(line("placed by fit", rows.subset(fit)))
    print(line("carried", rows.subset(~fit)))
    for lo, hi in zip(BINS_S[:-1], BINS_S[1:]):
        print(line(f"  gap {lo:g}-{hi:g} s", rows.subset(~fit & (g > lo) & (g <= hi))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
