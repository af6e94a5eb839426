"""Global search vs multi-start on random small synchronous cases (the 100-case run).

Each case (``shoal.solve.global_search.random_sync_case``, seed 2026 as in
``tests/test_global_search.py``): ``--robots`` robots (default 4), 2 intervals of
4 s, exact ranges at ``--range-epochs`` epochs per interval (default 1: at the
nodes; a 3-robot window needs 2 to have degrees of freedom), window range sigma =
the grid (default 0.2 m).  The global search prunes at ``--prune-factor`` (default
``PRUNE_FACTOR``, 2) times the acceptance limit and is polished with the multi-start's own fit,
settling and chi-square test (``refine``); the multi-start is the solver's
(``starts`` + ``multistart``, default rotations and speed guesses), without Huber
loss or outlier rejection for both.  Prints one line per case and a summary:
candidate counts, global candidates the multi-start missed, multi-start
candidates the global search did not find, which of those are not local minima
(refitted 400 iterations from their own solution they move > 1 m), and whether
each route found the truth (a candidate within 0.1 m RMS of it).

``--save-global FILE`` stores each case's grid states that the global route polishes (pickle:
``compare_routes``' ``grid_picks``); ``--load-global FILE`` reuses them instead of searching the grid
again (the polishing, settling and the multi-start are rerun: for changes to those; the file must come
from the same grid-search code and the same case arguments, which are checked).

Run:  python benchmarks/equivalence_global_search.py [--cases 100] [--first 0] [--robots 4] [--range-epochs 1]
      [--grid 0.2] [--prune-factor 2] [--generic SIGMA] [--save-global FILE | --load-global FILE]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import pickle
import time

import numpy as np


def main(argv=None):
    from shoal.solve._fit import FitOptions
    from shoal.solve._heading_options import HeadingOptions
    from shoal.solve.global_search import (PICKS_RULE, PRUNE_FACTOR, compare_routes, global_search, grid_picks,
                                          random_sync_case)

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--range-epochs", type=int, default=1, help="range epochs per interval (1: at the nodes)")
    ap.add_argument("--grid", type=float, default=0.2)
    ap.add_argument("--prune-factor", type=float, default=PRUNE_FACTOR, help="prune at this x the limit")
    ap.add_argument("--merge", type=float, default=None, help="merge lattice of the global search (m)")
    ap.add_argument("--merge-slack", action="store_true", help="compensate merging in the pruning bounds")
    ap.add_argument("--rigid", action="store_true", help="the old rigid first-node shape")
    ap.add_argument("--shape-grid", type=float, default=None, help="first-node lattice (m); default 2 x grid")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--generic", type=float, default=None, metavar="SIGMA",
                    help="instead: the generic known-answer case of tests/test_global_search.py at this window sigma")
    ap.add_argument("--save-global", metavar="FILE", help="store the grid states polished in every case (pickle)")
    ap.add_argument("--load-global", metavar="FILE", help="reuse the stored grid states (no grid search)")
    ap.add_argument("--grid-paths", action="store_true",
                    help="instead: per case, the exact solution's nearest grid path (first node snapped to the "
                         "first-node lattice and rotation grid, speeds to the speed grid; merging ignored): how "
                         "far its ranges move (D, sigmas, root sum of squares) and its chi-square")
    ap.add_argument("--grid-only", action="store_true",
                    help="with --save-global: only search the grid and store its states (no polishing, no "
                         "multi-start, nothing compared); a later --load-global run compares")
    a = ap.parse_args(argv)
    if a.grid_only and not a.save_global:
        ap.error("--grid-only needs --save-global")
    stored, key = {}, (a.robots, a.range_epochs, a.grid, a.prune_factor, a.merge, a.merge_slack, a.rigid,
                       a.shape_grid, PICKS_RULE)
    if a.load_global:
        with open(a.load_global, "rb") as fh:
            blob = pickle.load(fh)
        if blob["key"] != key:
            raise SystemExit(f"equivalence_global_search: error: {a.load_global}: stored for {blob['key']}, "
                             f"not {key}")
        stored = blob["cases"]
    opts = HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0,
                          fit=FitOptions(huber_k=None, reject_sigma=1e9))
    if a.generic is not None:
        from shoal.solve.global_search import sync_case
        p = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
        hd = np.array([[0.0, 90.0, 200.0, 300.0], [10.0, 80.0, 210.0, 290.0]])
        v = np.array([[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]])
        w = sync_case(p, hd, v, np.array([10.0, 14.0, 8.0, 20.0]), assumed_range_noise_m=a.generic)
        c = compare_routes(w, p, opts, grid_m=a.grid, prune_factor=a.prune_factor, threads=a.threads)
        print(f"generic case, window sigma {a.generic} m, grid {a.grid} m, prune factor {a.prune_factor}: global "
              f"{list(c.grid_chi2)}  multi-start {list(c.ms_chi2)}  missed {list(c.missed)}  extra {list(c.extra)}  "
              f"{c.grid_s:.1f}+{c.ms_s:.1f} s")
        return
    rng = np.random.default_rng(2026)
    if a.grid_paths:
        return _grid_paths(a, rng, opts)
    agree = settled = missed = extra = ext_uns = mis_uns = n = t_g = t_m = 0
    bad = []
    t0 = time.perf_counter()
    for case in range(a.first + a.cases):
        w, p, q = random_sync_case(rng, n=a.robots, assumed_range_noise_m=a.grid, range_epochs=a.range_epochs,
                                   return_truth=True)
        if case < a.first:
            continue
        if a.load_global and case not in stored:
            raise SystemExit(f"equivalence_global_search: error: {a.load_global}: case {case} not stored")
        if a.grid_only:
            tg = time.perf_counter()
            g = global_search(w, grid_m=a.grid, chi2_alpha=opts.fit.chi2_alpha, prune_factor=a.prune_factor,
                              merge_m=a.merge, merge_slack=a.merge_slack, rigid_shape=a.rigid,
                              shape_grid_m=a.shape_grid, threads=a.threads)
            stored[case] = (tuple(grid_picks(w, g)), g.truncated, time.perf_counter() - tg)
            with open(a.save_global, "wb") as fh:
                pickle.dump({"key": key, "cases": stored}, fh)
            print(f"case {case:3d}  grid states {g.states_per_step}  picks {len(stored[case][0])}  "
                  f"{stored[case][2]:.1f} s{'  TRUNCATED' if g.truncated else ''}", flush=True)
            continue
        c = compare_routes(w, p, opts, grid_m=a.grid, merge_m=a.merge, merge_slack=a.merge_slack,
                           rigid_shape=a.rigid, shape_grid_m=a.shape_grid, prune_factor=a.prune_factor,
                           truth=q, threads=a.threads, grid_picks=stored.get(case))
        if a.save_global:
            stored[case] = c.grid_picks
            with open(a.save_global, "wb") as fh:
                pickle.dump({"key": key, "cases": stored}, fh)
        n += 1
        agree += c.agree
        settled += c.agree_settled
        missed += len(c.missed)
        extra += len(c.extra)
        ext_uns += len(c.extra_unsettled)
        mis_uns += len(c.missed_unsettled)
        t_g += not c.truth_global
        t_m += not c.truth_ms
        if not c.agree:
            bad.append(case)
        print(f"case {case:3d}  global {len(c.grid_chi2)} {list(c.grid_chi2)}  multi-start {len(c.ms_chi2)} "
              f"{list(c.ms_chi2)}  missed {list(c.missed)}  extra {list(c.extra)}  (not minima: extra "
              f"{list(c.extra_unsettled)}, missed {list(c.missed_unsettled)})  truth found: global "
              f"{c.truth_global}, multi-start {c.truth_ms}  polished {c.n_polished}  "
              f"{c.grid_s:.1f}+{c.ms_s:.1f} s{'  TRUNCATED' if c.truncated else ''}{'' if c.agree else '  <--'}",
              flush=True)
    if a.grid_only:
        print(f"grid states of {a.cases} cases stored in {a.save_global}; {time.perf_counter() - t0:.0f} s")
        return
    print(f"{n} cases ({a.robots} robots, {a.range_epochs} range epochs per interval, grid {a.grid} m, prune factor "
          f"{a.prune_factor}): counts agree in {agree} / {n}; global candidates missed by the multi-start: {missed} "
          f"({mis_uns} of them not local minima); multi-start candidates not found by the global search: "
          f"{extra} ({ext_uns} of them not local minima); every disagreement a non-minimum in {settled} "
          f"cases; truth missed by the global search in {t_g}, by the multi-start in {t_m}; "
          f"disagreeing cases {bad}; {time.perf_counter() - t0:.0f} s")


def nearest_grid_path(w, x, grid_m: float, shape_grid_m: float):
    """The grid path of ``global_search`` (first node on its lattice, robot 1 on the +x axis, rotation
    grid of ``shape_grid_m`` at the farthest robot; speeds on the ``grid_m`` displacement grid) nearest
    to the window solution ``x``, as a solution vector.  Merging is ignored (the search may keep
    another state of the cell)."""
    from shoal.geometry import rotation_matrix

    P, U = w.unpack(x)
    X = P[:, 0] - P[w.origin, 0]
    o = w.origin
    order = [o] + [i for i in range(w.n) if i != o]
    a1 = np.arctan2(X[order[1], 1], X[order[1], 0])
    Y = X @ rotation_matrix(-a1).T
    refl = w.n > 2 and Y[order[2], 1] < 0
    Y = Y * [1.0, -1.0] if refl else Y
    Z = np.round(Y / shape_grid_m) * shape_grid_m
    Z[order[1]] = [np.round(np.hypot(*Y[order[1]]) / shape_grid_m) * shape_grid_m, 0.0]
    Z[o] = 0.0
    Z = Z * [1.0, -1.0] if refl else Z
    step = shape_grid_m / np.max(np.linalg.norm(X, axis=1))
    Xg = Z @ rotation_matrix(np.round(a1 / step) * step).T
    ds = grid_m / np.linalg.norm(w.Bf[:, :, 0], axis=2)
    Ug = U.copy()
    Ug[..., 0] = np.round(U[..., 0] / ds) * ds
    return w.pack(Xg, Ug)


def _grid_paths(a, rng, opts):
    from scipy.stats import chi2

    from shoal.solve._fit import fit_window
    from shoal.solve._heading_fit import settle_fit
    from shoal.solve.global_search import random_sync_case

    D = []
    for case in range(a.first + a.cases):
        w, p, q = random_sync_case(rng, n=a.robots, assumed_range_noise_m=a.grid, range_epochs=a.range_epochs,
                                   return_truth=True)
        if case < a.first:
            continue
        lim = float(chi2.ppf(1 - opts.fit.chi2_alpha, w.n_obs - w.n_x))
        U = np.zeros((w.n, w.M, 2))
        U[..., 0] = 0.6
        f = settle_fit(w, fit_window(w, w.pack(p - p[0], U), opts.fit), opts.fit)
        if f.chi2 > 1e-8 or np.sqrt(np.mean(np.sum((f.P[:, -1] - f.P[0, -1] - q) ** 2, axis=1))) > 1e-3:
            print(f"case {case:3d}  the fit from the truth did not reach it (chi-square {f.chi2:.3g}): skipped")
            continue
        e0 = w.residuals(f.x)[:w.n_ranges]
        eg = w.residuals(nearest_grid_path(w, f.x, a.grid, a.shape_grid or 2 * a.grid))[:w.n_ranges]
        D.append(float(np.linalg.norm(eg - e0)))
        print(f"case {case:3d}  D {D[-1]:.2f} sigmas  nearest grid path chi-square {np.sum(eg ** 2):.2f} (limit {lim:.2f})")
    D = np.array(D)
    print(f"{len(D)} exact solutions: D median {np.median(D):.2f}, 90th percentile {np.percentile(D, 90):.2f}, "
          f"max {D.max():.2f} sigmas; above sqrt(limit) = {np.sqrt(lim):.2f} (a minimum at the limit lost at prune "
          f"factor 2, to second order): {int(np.sum(D > np.sqrt(lim)))}; above sqrt(limit / 2) (factor 1.5): "
          f"{int(np.sum(D > np.sqrt(0.5 * lim)))}")


if __name__ == "__main__":
    main()
