"""Does a denser covering set of starts let the multi-start find what the global search finds?

Reads the printed output of ``benchmarks/equivalence_global_search.py`` (one ``case K  global N ...``
line per case, the global search's candidate count), regenerates the same random cases (seed 2026,
``random_sync_case``) and runs only the multi-start, with the solver's default starts
(`HeadingOptions.n_rotations` rotations x 2 reflections x the start speed guesses, plus the per-robot
speed patterns of windows of at most `small_window_robots` robots) and with denser ones, printing each count and time
next to the global count.  Only the cases listed (``--cases``; default: those the equivalence run
marked as disagreeing) are run; ``--all`` runs every case in the file.

Run:  python benchmarks/equivalence_global_search.py --cases 100 --robots 3 --range-epochs 2 --grid 0.3 > EQ.txt
      python benchmarks/starts_coverage.py EQ.txt [--robots 3 --range-epochs 2 --grid 0.3] [--all]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import re
import sys
import time
from dataclasses import replace

import numpy as np


def main() -> None:
    from shoal.solve._fit import FitOptions
    from shoal.solve._heading_options import HeadingOptions
    from shoal.solve._heading_search import multistart, starts
    from shoal.solve.global_search import random_sync_case

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("equivalence_output")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--range-epochs", type=int, default=2)
    ap.add_argument("--grid", type=float, default=0.3, help="the equivalence run's grid (= window sigma), m")
    ap.add_argument("--all", action="store_true", help="every case in the file, not only the disagreeing ones")
    a = ap.parse_args()
    glob, bad = {}, set()
    try:
        with open(a.equivalence_output, encoding="utf-8") as fh:
            for line in fh:
                m = re.match(r"case\s+(\d+)\s+global (\d+)", line)
                if m:
                    glob[int(m.group(1))] = int(m.group(2))
                    if line.rstrip().endswith("<--"):
                        bad.add(int(m.group(1)))
    except OSError as e:
        sys.exit(f"starts_coverage: error: {a.equivalence_output}: {e.strerror}")
    if not glob:
        sys.exit(f"starts_coverage: error: {a.equivalence_output}: no 'case K  global N' line")
    todo = sorted(glob) if a.all else sorted(bad)
    opts = HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0,
                          fit=FitOptions(huber_k=None, reject_sigma=1e9))
    variants = [("default", opts), ("72 rot", replace(opts, n_rotations=72)),
                ("72 rot x 3 speeds", replace(opts, n_rotations=72, start_speeds_mps=(0.3, 0.6, 0.9)))]
    agree = {name: 0 for name, _ in variants}
    secs = {name: 0.0 for name, _ in variants}
    rng = np.random.default_rng(2026)
    for case in range(max(todo) + 1):
        w, p, _ = random_sync_case(rng, n=a.robots, assumed_range_noise_m=a.grid, range_epochs=a.range_epochs,
                                   return_truth=True)
        if case not in todo:
            continue
        out = [f"case {case:3d}  global {glob[case]:2d}"]
        for name, o in variants:
            t0 = time.perf_counter()
            cands, _, _ = multistart(w, starts(w, p - p[0], o), o)
            dt = time.perf_counter() - t0
            secs[name] += dt
            agree[name] += len(cands) == glob[case]
            out.append(f"{name} {len(cands):2d} ({dt:.1f} s)")
        print("  ".join(out), flush=True)
    print(f"{len(todo)} cases: multi-start count equal to the global count: "
          + ", ".join(f"{k} {agree[k]} ({secs[k]:.0f} s)" for k in agree))


if __name__ == "__main__":
    main()
