"""How far each robot's dead reckoning misses past its last heartbeat: from its navigation alone, and against the truth.

Per scenario and seed (``--cycles`` cycles), two figures per axis (m) at the
extrapolation model's horizon (``SensorNoise.extrapolation_horizon_s``, 4 s)
and growth exponent (``extrapolation_exponent``, 1.8):

* ``misses``: the RMS over robots of
  :func:`shoal.solve.extrapolation.extrapolation_misses_m` on the whole log -- each
  heartbeat extrapolated to the next against the dead reckoning through
  both, what the live covariance's per-robot term
  (``SensorNoise.extrapolation_gain``) reads without ranges or truth;
* ``truth``: ``shoal.eval.crlb.calibrate_extrapolation``'s
  ``extrapolation_sigma_m``: the solver's extrapolation of the true samples
  against the true positions, at one cycle period.

``gain`` is the solver's fixed model (0.14 m) over ``misses``: the share
``extrapolation_gain`` (0.65) stands for on the default flock.

Usage::

    python benchmarks/extrapolation_misses.py [--seeds 2] [--cycles 20] [--scenarios default examples/sparse60.toml ...]
"""

from __future__ import annotations

import argparse

import numpy as np


def one(scenario: str, seed: int, cycles: int) -> dict:
    import shoal
    from shoal.eval.crlb._extrapolation import calibrate_extrapolation
    from shoal.sim import load_scenario
    from shoal.solve import SensorNoise, build_epochs
    from shoal.solve.extrapolation import extrapolation_misses_m

    sc = shoal.default_scenario() if scenario == "default" else load_scenario(scenario)
    res = shoal.simulate(sc.with_updates(duration_s=4.0 * cycles), rng=seed)
    ep = build_epochs(res.heartbeats)
    noise = SensorNoise()
    miss = extrapolation_misses_m(ep, np.arange(len(ep.ids)), horizon_s=noise.extrapolation_horizon_s,
                                  exponent=noise.extrapolation_exponent)
    truth = calibrate_extrapolation(res).extrapolation_sigma_m
    return {"scenario": scenario, "seed": seed, "misses_m": float(np.sqrt(np.nanmean(miss ** 2))),
            "truth_m": float(truth)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--cycles", type=int, default=20)
    ap.add_argument("--scenarios", nargs="+",
                    default=["default", "examples/sparse60.toml", "examples/sparse200.toml"])
    a = ap.parse_args(argv)
    print(f"{'scenario':<26} {'seed':>4} {'misses m':>9} {'truth m':>8} {'0.14 / misses':>13}")
    for scenario in a.scenarios:
        for seed in range(1, a.seeds + 1):
            r = one(scenario, seed, a.cycles)
            print(f"{scenario:<26} {seed:>4} {r['misses_m']:>9.3f} {r['truth_m']:>8.3f} "
                  f"{0.14 / r['misses_m']:>13.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
