"""Each robot's own residuals against their limit, over every fit the window's own test passes.

The per-robot test (``FitOptions.robot_chi2_factor``, :func:`shoal.solve._acceptance.robot_consistency`)
must pass correct fits and fail a robot placed by a wrong track.  This script solves each seed of a
scenario (Method 1, window estimate, as ``benchmarks/accept_swarm.py`` does) and records, for every fit
whose chi-square, rejection count and degrees of freedom pass, the worst robot's own chi-square over
its Gaussian limit (``robot_limit / robot_chi2_factor``).  It prints per seed the number of such fits,
the largest ratio and how many exceed 4, 6 and 8.

Usage::

    python benchmarks/robot_residual_ratios.py [--scenario examples/sparse200.toml] [--seeds 20] [--cycles 10]
"""

from __future__ import annotations

import argparse

import numpy as np


def ratios(scenario: str, seed: int, cycles: int) -> np.ndarray:
    import shoal.solve._acceptance as acc
    import shoal.solve._batch as batch
    import shoal.solve._fit as fit
    from shoal.sim import load_scenario, simulate
    from shoal.solve import solve

    out, orig = [], acc.verdict

    def spy(win, x, chi2, dof, limit, keep, nfev, converged, opts, e=None):
        f = orig(win, x, chi2, dof, limit, keep, nfev, converged, opts, e=e)
        if (f.robot_chi2 is not None and dof > 0 and chi2 <= limit
                and f.n_rejected <= opts.max_reject_frac * max(win.n_ranges, 1)):
            r = f.robot_chi2 / (f.robot_limit / opts.robot_chi2_factor)
            r = r[np.isfinite(r)]
            if r.size:
                out.append(float(r.max()))
        return f

    acc.verdict = fit.verdict = batch.verdict = spy   # every fit ends in the one verdict
    try:
        res = simulate(load_scenario(scenario).with_updates(duration_s=4.0 * cycles), rng=seed)
        solve(res.heartbeats, method="speed", estimate="window", live=False, online_scale=True)
    finally:
        acc.verdict = fit.verdict = batch.verdict = orig
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="examples/sparse200.toml")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--cycles", type=int, default=10)
    a = ap.parse_args(argv)
    print(f"{'seed':>4} {'fits':>5} {'max ratio':>9} {'> 4':>4} {'> 6':>4} {'> 8':>4}")
    worst = 0.0
    for seed in range(1, a.seeds + 1):
        r = ratios(a.scenario, seed, a.cycles)
        worst = max(worst, float(r.max()) if r.size else 0.0)
        print(f"{seed:>4} {r.size:>5} {r.max() if r.size else float('nan'):>9.2f} "
              f"{int((r > 4).sum()):>4} {int((r > 6).sum()):>4} {int((r > 8).sum()):>4}", flush=True)
    print(f"largest ratio over the seeds: {worst:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
