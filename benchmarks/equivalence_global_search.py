"""Global search vs multi-start on random small synchronous cases (issue 4, the 100-case run).

Each case: 4 robots, 2 intervals of 4 s, exact ranges, window range sigma 0.2 m
(``shoal.solve.global_search.random_sync_case``, seed 2026 as in
``tests/test_global_search.py``).  The global search (0.2 m grid) is polished with
the multi-start's own fit and chi-square test (``refine``); the multi-start is the
solver's (``starts`` + ``multistart``, default rotations and speed guesses), without
Huber loss or outlier rejection for both.  Prints one line per case and a summary:
candidate counts, global candidates the multi-start missed, multi-start candidates
the global search did not find.

Run:  python benchmarks/equivalence_global_search.py [--cases 100] [--first 0]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np


def main(argv=None):
    from shoal.solve._fit import FitOptions
    from shoal.solve._heading import HeadingOptions
    from shoal.solve.global_search import compare_routes, random_sync_case

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--grid", type=float, default=0.2)
    ap.add_argument("--merge", type=float, default=None, help="merge lattice of the global search (m)")
    ap.add_argument("--merge-slack", action="store_true", help="compensate merging in the pruning bounds")
    ap.add_argument("--rigid", action="store_true", help="the old rigid first-node shape")
    ap.add_argument("--shape-grid", type=float, default=None, help="first-node lattice (m); default 2 x grid")
    a = ap.parse_args(argv)
    opts = HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0,
                          fit=FitOptions(huber_k=None, reject_sigma=1e9))
    rng = np.random.default_rng(2026)
    agree = settled = missed = extra = ext_uns = mis_uns = n = 0
    t0 = time.perf_counter()
    for case in range(a.first + a.cases):
        w, p = random_sync_case(rng, sigma_range_m=a.grid)
        if case < a.first:
            continue
        c = compare_routes(w, p, opts, grid_m=a.grid, merge_m=a.merge, merge_slack=a.merge_slack,
                           rigid_shape=a.rigid, shape_grid_m=a.shape_grid)
        n += 1
        agree += c.agree
        settled += c.agree_settled
        missed += len(c.missed)
        extra += len(c.extra)
        ext_uns += len(c.extra_unsettled)
        mis_uns += len(c.missed_unsettled)
        print(f"case {case:3d}  global {len(c.grid_chi2)} {list(c.grid_chi2)}  multi-start {len(c.ms_chi2)} "
              f"{list(c.ms_chi2)}  missed {list(c.missed)}  extra {list(c.extra)}  (not minima: extra "
              f"{list(c.extra_unsettled)}, missed {list(c.missed_unsettled)})  polished {c.n_polished}  "
              f"{c.grid_s:.1f}+{c.ms_s:.1f} s{'  TRUNCATED' if c.truncated else ''}{'' if c.agree else '  <--'}",
              flush=True)
    print(f"{n} cases: counts agree in {agree}; global candidates missed by the multi-start: {missed} "
          f"({mis_uns} of them not local minima); multi-start candidates not found by the global search: "
          f"{extra} ({ext_uns} of them not local minima); every disagreement a non-minimum in {settled} "
          f"cases; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
