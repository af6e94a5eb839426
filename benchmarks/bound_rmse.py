"""Are the RMSE targets reachable?  The Cramer-Rao bound per cycle against the solver.

For the same simulated logs the acceptance scripts use (same scenarios, seeds
``1..N``), per cycle index:

* ``achieved``: the solver's RMSE over its committed rows, relative to the
  origin in the north frame (``benchmarks/accept_swarm.py`` /
  ``accept_heading.py`` rows), with ``--solve``;
* ``bound``: the Cramer-Rao bound on the north-frame RMSE over the same rows
  (all robots but the origin without ``--solve``), from ALL data so far --
  every heartbeat sample and range up to the next cycle's heartbeats -- under
  the simulator's own sensor model (``shoal.eval.crlb.crlb_sensors``): one
  compass/speed sample per heartbeat entering the dead reckoning of both
  intervals it touches, speed log 3 %, ranges 0.1 m at their own times.  In
  the estimator's favour: the motion between samples is known (genie),
  compass biases known, no outliers, depths and clocks exact;
* ``model``: the error of an efficient estimator that takes the dead
  reckoning between samples as exact (heading and speed linear between
  heartbeats, as the solver does), from the true motion it ignores -- not
  part of the bound; ``b+m`` = sqrt(bound^2 + model^2);
* ``rot_err``: the solver's best-fit rotation error (RMS over seeds), and
  ``rot_bnd``: the bound on the rotation std (RMS over seeds; ``rb_med`` its
  median over seeds), degrees; ``shape`` / ``shp_bnd``: the RMSE left after
  the best rigid motion, achieved and bound; ``bnd_all``: the bound over all
  robots but the origin (not only the committed rows).

Variants (``--variants``): ``bias`` the compass bias unknown with its 0.5 deg
prior (hybrid bound); ``prior`` (method 2) a speed-change prior at the std of
the simulated speed changes between samples; ``known`` (method 2) speeds known
exactly; ``now`` no look-ahead (only heartbeats up to the bounded cycle);
``w4`` only the last 4 cycles of data (a solver that carried nothing older);
``proc`` the motion between samples NOT known but a random walk at the
simulated per-interval size (``motion_residual_sigma_m``) -- indicative, not
a strict bound (the real steps are neither Gaussian nor independent);
``scale`` the range scale (sound speed) one unknown for the whole log (5 %
prior); ``c`` the model error with the simulated sound-speed error added (the
logged ranges are ``c_assumed / c_true`` times the paths: ~0.25 % short for
Mackenzie water heard at 1500 m/s) -- printed as ``c_mod`` / ``c_mrot``;
``scalec`` both (the scale unknown, facing the real ranges).

Cases: ``sparse60`` and ``sparse200`` (``examples/sparse*.toml``, Method 1,
default 15 and 10 cycles as ``accept_swarm.py`` runs them), ``--scenario FILE``
(any Method 1 scenario), ``--preset NAME`` (an embedded preset, Method 1, e.g.
``radio``: pairs ranged two-way at 10 Hz, every range at its own time),
``heading`` (Method 2 on the default scenario).  Cycles are 4 s: a log without
a common cycle (``schedule.mode = "rates"``) is solved and bounded at
``period_s=4.0``; the solver's range sigma is the scenario's range noise.

Run (the tables of docs/benchmarks/bounds.md):
  python benchmarks/bound_rmse.py --case sparse60 --cycles 15 --seeds 20 --solve
  python benchmarks/bound_rmse.py --case sparse60 --cycles 15 --seeds 5 --variants bias,now,w4,proc
  python benchmarks/bound_rmse.py --case sparse60 --cycles 15 --seeds 5 --variants scale,c,scalec
  python benchmarks/bound_rmse.py --case sparse200 --cycles 10 --seeds 10 --solve --variants scale,c,proc
  python benchmarks/bound_rmse.py --case heading --robots 20 --cycles 6 --seeds 20 --solve \
      --variants prior,known,bias,now,w4,proc
  python benchmarks/bound_rmse.py --case heading --robots 4 --cycles 7 --seeds 20 --variants prior,known
  python benchmarks/bound_rmse.py --case heading --robots 3 --cycles 9 --seeds 20 --variants prior,known
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import time

import numpy as np

TARGET_M = {"sparse60": 0.3, "sparse200": 0.3, "scenario": 0.3, "preset": 0.3, "heading": 0.25}
#: The sparse-swarm cases (Method 1, merged constellations), as accept_swarm.py runs them.
SCENARIOS = {"sparse60": "examples/sparse60.toml", "sparse200": "examples/sparse200.toml"}
#: Default cycles per case (accept_swarm.py: 15 for sparse60, 10 for sparse200).
DEFAULT_CYCLES = {"sparse60": 15, "sparse200": 10, "scenario": 15, "preset": 15, "heading": 6}
#: Cycle (and output) period of every case, s.
PERIOD_S = 4.0
#: The range-scale prior of the ``scale`` variants: 5 %, i.e. effectively unknown (the data fix it to ~0.01 %).
SCALE_SIGMA = 0.05


def simulate_case(case: str, seed: int, cycles: int, robots: int, scenario: str | None = None,
                  preset: str | None = None):
    """The acceptance scripts' simulation for this case and seed."""
    from shoal.sim import default_scenario, load_scenario, preset_scenario, simulate

    if case == "preset":
        sc = preset_scenario(preset).with_updates(duration_s=PERIOD_S * cycles)
    elif case != "heading":
        sc = load_scenario(scenario or SCENARIOS[case]).with_updates(duration_s=PERIOD_S * cycles)
    else:
        sc = default_scenario().with_updates(swarm={"n_robots": robots}, duration_s=PERIOD_S * cycles,
                                             sensors={"speed_log": False})
    return simulate(sc, rng=seed)


def period_of(res) -> float | None:
    """The period the log is cut with: None (its own cycle, inferred) or, without one, ``PERIOD_S``."""
    return PERIOD_S if res.scenario.schedule.mode == "rates" else None


def solve_case(case: str, res):
    """Per cycle: query time, committed-row mask (robots), positions, rotation std, as the accept scripts count."""
    from shoal.solve import SensorNoise, solve

    range_noise = max(res.scenario.acoustics.range_noise_m, 0.01)
    sol = solve(res.heartbeats, method="heading" if case == "heading" else "speed", period_s=period_of(res),
                noise=SensorNoise(range_noise_m=range_noise))
    if int(sol.origin) != int(res.ids[0]) or not np.array_equal(sol.ids, res.ids):
        raise SystemExit(f"solver origin {sol.origin} is not the smallest id, as the bound assumes")
    oi = int(np.searchsorted(sol.ids, sol.origin))
    out = {}
    for c in sol.cycles:
        fin = np.all(np.isfinite(c.positions), axis=1)
        if case != "heading":
            ok = (c.robot_status == "unique") & fin
        else:
            ok = fin & (c.status == "unique")
        ok[oi] = False
        out[int(c.cycle)] = (float(c.t), ok, np.asarray(c.positions, float),
                             float(getattr(c, "rotation_std_deg", np.nan)))
    return sol, out


def speed_change_std(res) -> float:
    """Std of the true speed change between a robot's consecutive heartbeats (m/s)."""
    em, tr = res.emissions, res.trajectory
    d = []
    for i in range(len(res.ids)):
        t = np.sort(em["t_true"][em["robot"] == i])
        _, v = tr.heading_speed_at(t, np.full(len(t), i))
        d.append(np.diff(v))
    d = np.concatenate(d)
    return float(np.sqrt(np.mean(d ** 2)))


def _finite_mean(x) -> float:
    """Mean over the robots the data place (a robot with no heartbeat in a window is ``inf``)."""
    x = np.asarray(x, float)
    return float(np.mean(x[np.isfinite(x)])) if np.isfinite(x).any() else float("inf")


def run_seed(seed: int, a) -> dict:
    import functools

    from shoal.eval.crlb import crlb_for_sim, motion_residual_sigma_m
    from shoal.geometry import rigid_align

    res = simulate_case(a.case, seed, a.cycles, a.robots, a.scenario, a.preset)
    bound = functools.partial(crlb_for_sim, res, period_s=period_of(res))  # cycles cut as the solver cuts them
    n = len(res.ids)
    cycles = list(range(a.from_cycle, a.cycles))
    row = {"seed": seed, "robots": n, "cycles": {}}
    q_t = None
    solved = {}
    t0 = time.perf_counter()
    if a.solve:
        sol, solved = solve_case(a.case, res)
        cycles = [k for k in cycles if k in solved]
        q_t = [solved[k][0] for k in cycles]
    row["solve_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    main = bound(cycles=cycles, query_t_s=q_t, model_error=True)
    row["bound_s"] = time.perf_counter() - t0
    base = main.unknowns
    variants = {}
    for v in [x for x in a.variants.split(",") if x]:
        if v in ("scale", "c", "scalec"):
            # the sound speed: ``scale`` the range scale unknown (bound); ``c`` the model error with
            # the simulated sound-speed error added (scale taken as exact, as the solver does);
            # ``scalec`` both (the estimator with the scale unknown facing the real ranges)
            uk = dataclasses.replace(base, range_scale_sigma=SCALE_SIGMA) if v != "c" else base
            variants[v] = bound(cycles=cycles, query_t_s=q_t, unknowns=uk, model_error=v != "scale",
                                sound_speed_error=v != "scale")
            continue
        if v == "bias":
            uk, la = dataclasses.replace(base, compass_bias_std_deg=0.5), 1
        elif v == "prior":
            uk, la = dataclasses.replace(base, speed_change_sigma_mps=speed_change_std(res)), 1
        elif v == "known":
            uk, la = dataclasses.replace(base, speed="known"), 1
        elif v == "now":
            uk, la = base, 0
        elif v == "proc":
            uk, la = dataclasses.replace(base, process_sigma_m=motion_residual_sigma_m(res)), 1
        elif v == "w4":
            variants[v] = bound(cycles=cycles, query_t_s=q_t, window=4)
            continue
        else:
            raise SystemExit(f"unknown variant {v!r}")
        variants[v] = bound(cycles=cycles, query_t_s=q_t, unknowns=uk, lookahead_cycles=la)
    oi = int(np.searchsorted(res.ids, main.origin))
    others = np.arange(n) != oi
    for j, k in enumerate(cycles):
        per = main.per_robot_m[j]
        rec = {"bound_all_mse": _finite_mean(per[others] ** 2),
               "model_mse": float(main.model_rms_m[j] ** 2),
               "rot_bound_deg": float(main.rotation_std_deg[j]),
               "shape_bound_mse": float(main.shape_rms_m[j] ** 2),
               "model_rot_deg": float(main.model_rotation_deg[j])}
        for v, b in variants.items():
            rec[f"{v}_mse"] = _finite_mean(b.per_robot_m[j][others] ** 2)
            rec[f"{v}_rot_deg"] = float(b.rotation_std_deg[j])
            if b.model_rms_m is not None and np.isfinite(b.model_rms_m[j]):
                rec[f"{v}_model_mse"] = float(b.model_rms_m[j] ** 2)
                rec[f"{v}_model_rot_deg"] = float(b.model_rotation_deg[j])
        if k in solved:
            t, ok, P, rstd = solved[k]
            rec["rows"] = int(ok.sum())
            if ok.sum():
                tr = res.positions_at(np.full(n, t), res.ids)[:, :2]
                tr = tr - tr[oi]
                e2 = np.sum((P[ok] - tr[ok]) ** 2, axis=1)
                rec["sse"] = float(e2.sum())
                rec["bound_sse"] = float(np.sum(per[ok] ** 2))
                for v, b in variants.items():
                    rec[f"{v}_sse"] = float(np.sum(b.per_robot_m[j][ok] ** 2))
                if ok.sum() >= 3:
                    fit = rigid_align(P[ok], tr[ok])
                    rec["rot_err_deg"] = float(np.rad2deg(np.arctan2(fit.rotation[1, 0], fit.rotation[0, 0])))
                    rec["shape_sse"] = float(np.sum((fit.apply(P[ok]) - tr[ok]) ** 2))
                rec["rot_std_deg"] = rstd
        row["cycles"][k] = rec
    return row


def _rms(x):
    x = [v for v in x if v is not None and np.isfinite(v)]
    return float(np.sqrt(np.mean(np.square(x)))) if x else float("nan")


def summarise(rows, a) -> dict:
    ks = sorted({k for r in rows for k in r["cycles"]})
    variants = [x for x in a.variants.split(",") if x]
    table = []
    for k in ks:
        recs = [r["cycles"][k] for r in rows if k in r["cycles"]]
        t = {"cycle": k, "seeds": len(recs),
             "bound_all_m": float(np.sqrt(np.mean([c["bound_all_mse"] for c in recs]))),
             "model_m": float(np.sqrt(np.mean([c["model_mse"] for c in recs]))),
             "rot_bound_deg": _rms([c["rot_bound_deg"] for c in recs]),
             "rot_bound_median_deg": float(np.median([c["rot_bound_deg"] for c in recs])),
             "model_rot_deg": _rms([c["model_rot_deg"] for c in recs]),
             "shape_bound_m": float(np.sqrt(np.mean([c["shape_bound_mse"] for c in recs])))}
        for v in variants:
            t[f"{v}_all_m"] = float(np.sqrt(np.mean([c[f"{v}_mse"] for c in recs])))
            t[f"{v}_rot_deg"] = _rms([c[f"{v}_rot_deg"] for c in recs])
            if all(f"{v}_model_mse" in c for c in recs):
                t[f"{v}_model_m"] = float(np.sqrt(np.mean([c[f"{v}_model_mse"] for c in recs])))
                t[f"{v}_model_rot_deg"] = _rms([c[f"{v}_model_rot_deg"] for c in recs])
        com = [c for c in recs if c.get("rows")]
        if com:
            nrows = sum(c["rows"] for c in com)
            t["committed_seeds"] = len(com)
            t["achieved_m"] = float(np.sqrt(sum(c["sse"] for c in com) / nrows))
            t["bound_m"] = float(np.sqrt(sum(c["bound_sse"] for c in com) / nrows))
            for v in variants:
                t[f"{v}_m"] = float(np.sqrt(sum(c[f"{v}_sse"] for c in com) / nrows))
            t["rot_err_deg"] = _rms([c.get("rot_err_deg") for c in com])
            t["rot_std_deg"] = float(np.nanmedian([c.get("rot_std_deg", np.nan) for c in com]))
            sh = [c["shape_sse"] for c in com if "shape_sse" in c]
            t["achieved_shape_m"] = float(np.sqrt(sum(sh) / nrows)) if sh else float("nan")
        table.append(t)
    # pooled over every committed row of every cycle, as the acceptance scripts pool; and without
    # each log's last cycle (half its ranges are reported in a next cycle the log does not have)
    pooled = {}
    for name, keep in (("all", lambda k: True), ("but_last_cycle", lambda k: int(k) != a.cycles - 1)):
        allc = [c for r in rows for k, c in r["cycles"].items() if c.get("rows") and keep(k)]
        if not allc:
            continue
        nrows = sum(c["rows"] for c in allc)
        p = {"rows": nrows, "achieved_m": float(np.sqrt(sum(c["sse"] for c in allc) / nrows)),
             "bound_m": float(np.sqrt(sum(c["bound_sse"] for c in allc) / nrows)),
             "model_m": float(np.sqrt(sum(c["model_mse"] * c["rows"] for c in allc) / nrows))}
        p["bound_plus_model_m"] = float(np.hypot(p["bound_m"], p["model_m"]))
        for v in variants:
            p[f"{v}_m"] = float(np.sqrt(sum(c[f"{v}_sse"] for c in allc) / nrows))
            if all(f"{v}_model_mse" in c for c in allc):
                p[f"{v}_model_m"] = float(np.sqrt(sum(c[f"{v}_model_mse"] * c["rows"] for c in allc) / nrows))
                p[f"{v}_plus_model_m"] = float(np.hypot(p[f"{v}_m"], p[f"{v}_model_m"]))
        pooled[name] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in p.items()}
    return {"table": table, "pooled": pooled}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=["sparse60", "sparse200", "scenario", "preset", "heading"], default="sparse60",
                    help="sparse60 / sparse200: examples/sparse*.toml (Method 1); scenario: --scenario FILE; "
                         "preset: --preset NAME; heading: the default scenario without speed logs (Method 2)")
    ap.add_argument("--scenario", default=None, help="a scenario TOML (Method 1) instead of the case's file")
    ap.add_argument("--preset", default=None, metavar="NAME", help="an embedded scenario preset (Method 1, e.g. radio)")
    ap.add_argument("--robots", type=int, default=20, help="heading case: swarm size")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--cycles", type=int, default=None, help="default 15 (sparse60), 6 (heading)")
    ap.add_argument("--from-cycle", type=int, default=None, help="first cycle index (default 3 / 0)")
    ap.add_argument("--solve", action="store_true", help="also run the solver for the achieved RMSE")
    ap.add_argument("--variants", default="", help="comma list of bias, prior, known, now, w4, proc, scale, c, scalec")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.scenario and a.preset:
        ap.error("give --scenario or --preset, not both")
    if a.preset:
        a.case = "preset"
    if a.scenario and a.case == "sparse60":
        a.case = "scenario"
    if a.case == "scenario" and not a.scenario:
        raise SystemExit("--case scenario needs --scenario FILE")
    if a.case == "preset" and not a.preset:
        raise SystemExit("--case preset needs --preset NAME")
    if a.cycles is None:
        a.cycles = DEFAULT_CYCLES[a.case]
    if a.from_cycle is None:
        a.from_cycle = 0 if a.case == "heading" else 3
    rows = []
    for s in range(a.first_seed, a.first_seed + a.seeds):
        r = run_seed(s, a)
        rows.append(r)
        print(f"seed {s}: solve {r['solve_s']:.1f} s, bound {r['bound_s']:.1f} s", flush=True)
    sm = summarise(rows, a)
    variants = [x for x in a.variants.split(",") if x]
    target = TARGET_M[a.case]
    hdr = (f"{'cycle':>5} {'seeds':>5} {'achieved':>8} {'bound':>6} {'model':>6} {'mod_rot':>7} {'b+m':>6} {'target':>6} "
           f"{'rot_err':>7} {'rot_std':>7} {'rot_bnd':>7} {'rb_med':>7} {'shape':>6} {'shp_bnd':>7} {'bnd_all':>7}"
           + "".join(f" {v + '_m':>8} {v + '_rot':>8}" for v in variants)
           + "".join(f" {v + '_mod':>8} {v + '_mrot':>8}" for v in variants if v in ("c", "scalec")))
    print(hdr)
    for t in sm["table"]:
        g = lambda key, f="{:>6.3f}": (f.format(t[key]) if key in t and np.isfinite(t[key]) else f"{'-':>{len(f.format(0.0))}}")
        bm = float(np.hypot(t.get("bound_m", t["bound_all_m"]), t["model_m"]))
        print(f"{t['cycle']:>5} {t.get('committed_seeds', t['seeds']):>5} {g('achieved_m', '{:>8.3f}')} "
              f"{g('bound_m') if 'bound_m' in t else g('bound_all_m')} {g('model_m')} {g('model_rot_deg', '{:>7.3f}')} {bm:>6.3f} {target:>6.2f} "
              f"{g('rot_err_deg', '{:>7.3f}')} {g('rot_std_deg', '{:>7.3f}')} {g('rot_bound_deg', '{:>7.3f}')} {g('rot_bound_median_deg', '{:>7.3f}')} "
              f"{g('achieved_shape_m')} {g('shape_bound_m', '{:>7.3f}')} {g('bound_all_m', '{:>7.3f}')}"
              + "".join(f" {g(v + '_m' if v + '_m' in t else v + '_all_m', '{:>8.3f}')} {g(v + '_rot_deg', '{:>8.3f}')}"
                        for v in variants)
              + "".join(f" {g(v + '_model_m', '{:>8.3f}')} {g(v + '_model_rot_deg', '{:>8.3f}')}"
                        for v in variants if v in ("c", "scalec")))
    for name, p in sm["pooled"].items():
        print(f"pooled over committed rows ({name}):", json.dumps(p))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"args": vars(a), "summary": sm, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
