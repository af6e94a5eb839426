"""Scale benchmark for whole-swarm solving: sparse normal equations, 200 and 1000 robots.

Targets: 200 robots under 1 s per cycle, 1000 robots (sparse,
range-limited) over 10 cycles under 60 s, memory under 4 GiB.  Printed:

1. ``joint fit``: one joint window refinement of the whole swarm (all robots,
   ``--window`` cycles, every range and odometry term, Huber loss, outlier
   rounds, then rotation std and per-robot covariance) -- the work of one
   tracking cycle -- started 0.3 m off the truth, with the normal matrix
   dense (Cholesky) and sparse (SuperLU, fill-reducing ordering); both must
   reach the same minimum.
2. ``driver``: the merge / joint refinement / tracking loop alone, per
   cycle (the clusters' Method 1 solutions memoised): what a cycle costs
   once every cluster is committed.
3. ``full solve``: ``shoal.solve`` on the whole log (clusters searched by
   Method 1, merged, tracked): CPU seconds per cycle (the driver's own
   per-cycle timer switched to CPU time), the cycles over 1 s, and the CPU
   of the clusters' Method 1 searches per cycle in which they ran
   (``--full`` robots; none skips).  ``--save`` / ``--compare`` keep the
   estimates and compare them with another checkout's (same minimum?).
4. ``driver ... replaced by the truth`` (``--oracle``): the same driver with
   the clusters' Method 1 solutions taken from the truth, for swarms where
   Method 1 on every cluster is too slow to benchmark (1000 robots), over
   ``--oracle-cycles`` cycles: the cost of merging, refining and tracking.
5. ``normal matrix ... prior`` (``--prior-cost``): non-zeros of one joint
   window's normal matrix and of its factor, and the factorisation CPU,
   without and with the fixed-lag prior (a dense block on node 1); then
   the prior kept apart: conjugate-gradient iterations on the full matrix
   preconditioned with the factor of the sparse part alone, against a
   factor of the full matrix at another damping (what LM's later steps use).
6. Peak resident memory of the process (``ru_maxrss``), and which sparse factorisation ran
   (``sparse_factor``: ``cholmod`` when the optional extra scikit-sparse is installed, else ``superlu``).

Wall-clock seconds (``_s``) and CPU seconds of this process (``_cpu_s``) are
both printed: on a shared, loaded machine the CPU figure is the one to
compare (one BLAS thread, one core).

Scenarios: ``examples/sparse200.toml`` scaled to ``n`` robots at the same
density (disk radius ``125 m * sqrt(n / 200)``), pings heard to 50 m.

Run:  python benchmarks/bench_swarm.py [--fit 200 1000] [--track 200] [--oracle 1000] [--prior-cost 1000]
      [--full 200 1000] [--full-cycles 8] [--save NPZ | --compare NPZ] [--superlu] [--json OUT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import resource
import time
import warnings

import numpy as np


def _scenario(n: int, cycles: int):
    from shoal.sim import load_scenario
    here = os.path.dirname(os.path.abspath(__file__))
    sc = load_scenario(os.path.join(here, "..", "examples", "sparse200.toml"))
    r = 125.0 * np.sqrt(n / 200.0)
    return sc.with_updates(swarm={"n_robots": n, "cluster_radius_m": r}, motion={"swarm_radius_m": r},
                           duration_s=4.0 * cycles)


def _simulate(n, cycles, seed):
    from shoal.sim import simulate
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # TDMA slots shorter than a frame: not modelled, not relevant here
        return simulate(_scenario(n, cycles), rng=seed)


def joint_fit(n: int, window: int, seed: int, modes=("dense", "sparse")) -> list[dict]:
    import shoal.solve._window as W
    from shoal.solve import build_epochs
    from shoal.solve._fit import _normal_matrix, fit_window, relative_covariance, rotation_std

    res = _simulate(n, window + 2, seed)
    ep = build_epochs(res.heartbeats)
    robots = np.arange(ep.n_robots)
    k0, k1 = 1, window
    rng = np.random.default_rng(seed)
    rows, ref = [], None
    for mode in modes:
        saved = W.SPARSE_MIN_UNKNOWNS
        W.SPARSE_MIN_UNKNOWNS = 1 if mode == "sparse" else 10 ** 12
        try:
            c0 = time.process_time()
            t0 = time.perf_counter()
            win = W.make_window(ep, robots, 0, k0, k1)
            tr = np.stack([res.positions_at(np.full(ep.n_robots, t), ep.ids)[:, :2] for t in win.nodes_t], axis=1)
            x0 = win.pack(tr + 0.3 * np.random.default_rng(seed).standard_normal(tr.shape))
            t1 = time.perf_counter()
            c1 = time.process_time()
            f = fit_window(win, x0)
            t2 = time.perf_counter()
            c2 = time.process_time()
            H = _normal_matrix(win, f)
            rs = rotation_std(win, f, H)
            cv = relative_covariance(win, f, H)
            t3 = time.perf_counter()
            c3 = time.process_time()
        finally:
            W.SPARSE_MIN_UNKNOWNS = saved
        same = None if ref is None else float(np.max(np.abs(f.x - ref)))
        ref = f.x if ref is None else ref
        rows.append({"case": f"joint fit {n} robots", "mode": mode, "unknowns": win.n_x, "ranges": win.n_ranges,
                     "build_s": round(t1 - t0, 3), "fit_s": round(t2 - t1, 3), "cov_s": round(t3 - t2, 3),
                     "cycle_s": round(t3 - t0, 3), "cycle_cpu_s": round(c3 - c0, 3),
                     "fit_cpu_s": round(c2 - c1, 3), "cov_cpu_s": round(c3 - c2, 3), "nfev": f.nfev, "chi2": round(f.chi2, 3), "passed": f.passed,
                     "rotation_std_deg": round(float(np.rad2deg(rs)), 3),
                     "finite_cov": bool(np.isfinite(cv).all()),
                     "max_dx_vs_dense_m": same})
    _ = rng
    return rows


def tracking_cpu(n: int, cycles: int, seed: int) -> dict:
    """CPU seconds per cycle of the merge / joint refinement / tracking driver alone.

    The clusters' Method 1 solutions are computed once and memoised, then the
    driver runs again over the same log: its per-cycle CPU time is what a
    cycle costs once every cluster is committed.
    """
    import shoal.solve.swarm as S
    from shoal.solve import build_epochs
    from threadpoolctl import threadpool_limits
    res = _simulate(n, cycles, seed)
    ep = build_epochs(res.heartbeats)
    orig, memo = S.SwarmStepper._cluster_solution, {}

    def cached(self, cl, k0, k1):
        key = (int(cl.origin), k0, k1)
        if key not in memo:
            memo[key] = orig(self, cl, k0, k1)
        return memo[key]

    S.SwarmStepper._cluster_solution = cached
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            S.solve_swarm(ep, 0)
            c0 = time.process_time()
            sol = S.solve_swarm(ep, 0)
            cpu = time.process_time() - c0
    finally:
        S.SwarmStepper._cluster_solution = orig
    n_track = sum("tracking the merged swarm" in c.message for c in sol.cycles)
    return {"case": f"driver {n} robots (clusters memoised)", "cycles": len(sol.cycles), "tracking_cycles": n_track,
            "driver_cpu_s": round(cpu, 2), "cpu_per_cycle_s": round(cpu / max(len(sol.cycles), 1), 3)}


def tracking_oracle_cpu(n: int, cycles: int, seed: int) -> dict:
    """CPU seconds of the merge / joint refinement / tracking driver with the clusters' Method 1 replaced by the truth.

    For swarms where running Method 1 on every cluster once is itself too
    slow for a benchmark (1000 robots: ~90 clusters), the clusters'
    committed configurations are taken from the simulation's truth (every
    cycle, each cluster's robots at the cycle end).  Everything after that
    -- merge, joint refinement on the data, tracking cycle by cycle with the
    fixed-lag prior, rotation std, covariance (``SwarmOptions.covariance_every``)
    and flip risk -- is the real driver on the simulated log.
    """
    import shoal.solve.swarm as S
    from shoal.solve import build_epochs
    from threadpoolctl import threadpool_limits
    res = _simulate(n, cycles, seed)
    ep = build_epochs(res.heartbeats)
    orig = S.SwarmStepper._cluster_solution

    def oracle(self, cl, k0, k1):
        ep_ = self.ep
        out = {}
        for k in range(k0, k1 + 1):
            X = np.full((ep_.n_robots, 2), np.nan)
            X[cl.robots] = res.positions_at(np.full(len(cl.robots), ep_.boundaries[k + 1]), ep_.ids[cl.robots])[:, :2]
            out[k] = X
        return out

    S.SwarmStepper._cluster_solution = oracle
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            c0 = time.process_time()
            t0 = time.perf_counter()
            sol = S.solve_swarm(ep, 0)
            cpu = time.process_time() - c0
            wall = time.perf_counter() - t0
    finally:
        S.SwarmStepper._cluster_solution = orig
    n_track = sum("tracking the merged swarm" in c.message for c in sol.cycles)
    n_cov = sum("covariance from cycle" not in c.message for c in sol.cycles if c.status == "unique")
    return {"case": f"driver {n} robots (clusters' Method 1 replaced by the truth)", "cycles": len(sol.cycles),
            "tracking_cycles": n_track, "unique_cycles": sum(c.status == "unique" for c in sol.cycles),
            "covariance_computed_cycles": n_cov,
            "unique_rows_last_cycle": int(np.sum(sol.cycles[-1].robot_status == "unique")),
            "driver_cpu_s": round(cpu, 2), "driver_wall_s": round(wall, 2),
            "cpu_per_cycle_s": round(cpu / max(len(sol.cycles), 1), 3),
            "per_cycle_s": [round(c.solve_time_s, 2) for c in sol.cycles]}


def prior_cost(n: int, window: int, seed: int) -> list[dict]:
    """Size and factorisation CPU of one joint window's normal matrix without and with the fixed-lag prior."""
    import scipy.sparse as sp
    import shoal.solve._window as W
    from shoal.solve import build_epochs
    from shoal.solve._lsq import pcg_iterate, sparse_factor
    res = _simulate(n, window + 3, seed)
    ep = build_epochs(res.heartbeats)
    robots = np.arange(ep.n_robots)

    def truth(win):
        return win.pack(np.stack([res.positions_at(np.full(ep.n_robots, t), ep.ids)[:, :2] for t in win.nodes_t],
                                 axis=1))

    w0 = W.make_window(ep, robots, 0, 1, window)
    prior = W.marginal_prior(w0, truth(w0), np.ones(w0.n_ranges, bool))
    rows, mats = [], {}
    for name, win in (("no prior", W.make_window(ep, robots, 0, 2, window + 1)),
                      ("fixed-lag prior", W.prior_for(W.make_window(ep, robots, 0, 2, window + 1), *prior))):
        x = truth(win)
        e = win.residuals(x)
        H = sp.csc_matrix(win.normal_equations(x, e, np.ones(e.size))[0])
        c0 = time.process_time()
        lu = sparse_factor(H + sp.diags(1e-6 * H.diagonal()))
        mats[name] = (H, lu)
        nnz_l = lu.nnz_L if hasattr(lu, "nnz_L") else lu.L.nnz   # CHOLMOD's L, or SuperLU's L
        rows.append({"case": f"normal matrix {n} robots, {name}", "nnz_H": int(H.nnz), "nnz_L": int(nnz_l),
                     "factor_cpu_s": round(time.process_time() - c0, 2)})
    # the prior kept apart: CG on the full matrix preconditioned with the factor of the sparse part alone,
    # against CG preconditioned with a factor of the full matrix at another damping (what LM's later steps do)
    (S, lu_s), (Hp, lu_p) = mats["no prior"], mats["fixed-lag prior"]
    A = Hp + sp.diags(5e-6 * Hp.diagonal())
    b = np.random.default_rng(seed).standard_normal(A.shape[0])
    for name, M in (("sparse part's factor (prior apart)", lu_s), ("full factor, other damping", lu_p)):
        c0 = time.process_time()
        _, it, ok = pcg_iterate(A, b, M, max_iter=500)
        it = it if ok else None
        rows.append({"case": f"CG on the prior-including matrix {n} robots, preconditioner: {name}",
                     "iterations_to_1e-10": it, "cg_cpu_s": round(time.process_time() - c0, 2)})
    return rows


class _CpuClock:
    """Stands in for the ``time`` module inside ``shoal.solve.swarm``: its per-cycle timer reads CPU seconds.

    The driver reads the timer twice per cycle (start, end), so ``cycle`` counts the cycles begun.
    """

    def __init__(self):
        self.calls = 0

    @property
    def cycle(self) -> int:
        return (self.calls - 1) // 2

    def perf_counter(self) -> float:
        self.calls += 1
        return time.process_time()


def full_solve(n: int, cycles: int, seed: int, save: str | None = None, compare: str | None = None) -> dict:
    """``shoal.solve`` on the whole simulated log (the window pass), with per-cycle CPU seconds.

    ``smoother_cpu_s``: the whole-log smoother run on it after (what ``estimate="smoothed"``,
    the default, adds).

    ``per_cycle_cpu_s`` is each cycle's ``solve_time_s`` with the swarm
    driver's timer switched to process CPU time (on a loaded machine the
    wall clock mostly measures the other processes); ``cluster_search_cpu_s``
    is the part spent in the clusters' Method 1 (``SwarmStepper._cluster_solution``),
    per cycle in which it ran.  Wall seconds of the whole solve are printed too.
    """
    import shoal.solve.swarm as S
    from shoal.solve import solve
    from threadpoolctl import threadpool_limits
    res = _simulate(n, cycles, seed)
    orig = S.SwarmStepper._cluster_solution
    orig_time = S.time
    spent: dict[int, float] = {}
    clock = _CpuClock()

    def timed(self, cl, k0, k1):
        c = time.process_time()
        out = orig(self, cl, k0, k1)
        spent[clock.cycle] = spent.get(clock.cycle, 0.0) + time.process_time() - c
        return out

    S.SwarmStepper._cluster_solution, S.time = timed, clock
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            c0 = time.process_time()
            t0 = time.perf_counter()
            sol = solve(res.heartbeats, method="speed", estimate="window", live=False)
            total = time.perf_counter() - t0
            cpu = time.process_time() - c0
            from shoal.solve import build_epochs
            from shoal.solve.smoother import smooth
            c1 = time.process_time()
            smooth(build_epochs(res.heartbeats), sol)
            smooth_cpu = time.process_time() - c1
    finally:
        S.SwarmStepper._cluster_solution, S.time = orig, orig_time
    per = [c.solve_time_s for c in sol.cycles]
    track = [c.solve_time_s for c in sol.cycles if "tracking the merged swarm" in c.message]
    est = {"positions": np.stack([c.positions for c in sol.cycles]), "sigma": np.stack([c.sigma for c in sol.cycles]),
           "status": np.stack([c.robot_status.astype(str) for c in sol.cycles]),
           "rotation_std_deg": np.array([c.rotation_std_deg for c in sol.cycles])}
    same = None
    if compare:   # the estimates of another checkout (saved by --save): are they the same?
        ref = np.load(compare)
        same = {"status_equal": bool(np.array_equal(ref["status"], est["status"])),
                "max_position_diff_m": float(np.nanmax(np.abs(ref["positions"] - est["positions"]))),
                "max_sigma_diff_m": float(np.nanmax(np.abs(ref["sigma"] - est["sigma"]))),
                "max_rotation_std_diff_deg": float(np.nanmax(np.abs(np.where(
                    np.isfinite(ref["rotation_std_deg"]), ref["rotation_std_deg"] - est["rotation_std_deg"], 0.0))))}
    if save:
        np.savez(save, **est)
    return {"case": f"full solve {n} robots", "cycles": len(sol.cycles), "clusters": len(sol.options["clusters"]),
            "same_as_compared": same,
            "total_s": round(total, 2), "total_cpu_s": round(cpu, 2), "smoother_cpu_s": round(smooth_cpu, 2),
            "per_cycle_cpu_s": [round(x, 2) for x in per],
            "cycles_over_1s_cpu": [c.cycle for c in sol.cycles if c.solve_time_s > 1.0],
            "cluster_search_cpu_s": {str(k): round(v, 2) for k, v in sorted(spent.items())},
            "tracking_median_cpu_s": round(float(np.median(track)), 3) if track else None,
            "unique_rows_last_cycle": int(np.sum(sol.cycles[-1].robot_status == "unique"))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", type=int, nargs="*", default=[200, 1000], help="robots of the joint-fit cases")
    ap.add_argument("--dense-max", type=int, default=400, help="largest swarm also fitted dense")
    ap.add_argument("--window", type=int, default=4)
    ap.add_argument("--full", type=int, nargs="*", default=[200], help="robots of the full-solve cases")
    ap.add_argument("--track", type=int, nargs="*", default=[200],
                    help="robots of the driver-only cases (clusters memoised)")
    ap.add_argument("--oracle", type=int, nargs="*", default=[1000],
                    help="robots of the driver cases with the clusters' Method 1 replaced by the truth")
    ap.add_argument("--oracle-cycles", type=int, default=10)
    ap.add_argument("--prior-cost", type=int, nargs="*", default=[1000],
                    help="robots of the normal-matrix size cases without / with the fixed-lag prior")
    ap.add_argument("--full-cycles", type=int, default=8)
    ap.add_argument("--save", default=None, help="save the full solve's estimates (npz; one --full case)")
    ap.add_argument("--compare", default=None,
                    help="compare the full solve's estimates with a --save of another checkout")
    ap.add_argument("--superlu", action="store_true",
                    help="factorise with SuperLU even when CHOLMOD (the optional extra) is installed")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.superlu:
        import shoal.solve._lsq as L
        L.USE_CHOLMOD = False
    rows = []
    for n in a.fit:
        modes = ("dense", "sparse") if n <= a.dense_max else ("sparse",)
        for r in joint_fit(n, a.window, a.seed, modes):
            rows.append(r)
            print(json.dumps(r))
    for n in a.track:
        r = tracking_cpu(n, a.full_cycles, a.seed)
        rows.append(r)
        print(json.dumps(r))
    for n in a.prior_cost:
        for r in prior_cost(n, a.window, a.seed):
            rows.append(r)
            print(json.dumps(r))
    for n in a.oracle:
        r = tracking_oracle_cpu(n, a.oracle_cycles, a.seed)
        rows.append(r)
        print(json.dumps(r))
    for n in a.full:
        r = full_solve(n, a.full_cycles, a.seed, a.save, a.compare)
        rows.append(r)
        print(json.dumps(r))
    from shoal.solve._lsq import sparse_backend
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # KiB on Linux
    print(json.dumps({"peak_rss_mib": round(peak, 1), "sparse_factor": sparse_backend()}))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"rows": rows, "peak_rss_mib": peak}, fh, indent=1)


if __name__ == "__main__":
    main()
