"""Acceptance study for sparse swarms: wider than the acoustic range, many seeds.

Scenarios: ``examples/sparse60.toml`` (60 robots over ~150 m) and
``examples/sparse200.toml`` (200 robots over ~250 m), pings heard to 50 m,
range noise 0.1 m, 2 % multipath outliers; ``--cycles`` cycles each.
``shoal.solve`` takes the merged-constellations path by itself (the origin
does not hear everyone).  Per seed, over the robot-cycles after the 3rd
cycle (cycle index >= 3) of every robot but the origin:

* ``committed``: fraction with status ``unique``;
* ``rmse_m``: RMS error of the committed ones against the truth, relative to
  the origin in the north frame (what the estimate CSV claims);
* ``shape_rmse_m``: the same after the best rigid motion (rotation and
  translation) per cycle -- the configuration's shape, without the common
  rotation that only the compass and speed logs can fix (and the origin's
  own error, common to every row);
* ``trans_rmse_m`` (summary ``pooled_trans_rmse_m``): the same after the best
  translation only (the origin's own error, common to every row, taken out);
  ``scaled_shape_rmse_m``: the shape after the best scale too (a range scale,
  i.e. a sound speed, off), ``scale_ppm`` the median best scale - 1 (ppm);
  ``shape_p99_m`` / ``shape_max_m``: the 99th percentile and the largest
  single row's error after the best rigid motion (a badly placed robot shows
  here, not in an RMS);
* ``mirror``: cycles where a committed configuration is a mirror image
  (the mirror-image fit to the truth beats the proper one by 1 m RMS or more);
* ``wrong``: cycles committed more than ``--wrong-m`` RMS off the truth.

A solver exception is counted, not fatal: the seed's robot-cycles count as
not committed and the summary's ``solver_errors`` names it.

Options for experiments: ``--sound-speed correct`` (estimate the range scale
from the committed windows and re-solve the rescaled log:
``shoal.solve.sound_speed.correct_sound_speed``, as ``shoal solve
--correct-sound-speed``), ``--sound-speed online`` (the default: the causal
on-board estimate inside Method 1, ``solve(online_scale=True)``, the solver's
default; one solve; the last cycle's estimate is printed), ``--sound-speed
assumed`` (the assumed 1500 m/s throughout, ``online_scale=False``), ``--opt KEY=VALUE`` (a ``solve()`` option, e.g.
``window=8``), ``--noise FIELD=VALUE`` (the solver's ``SensorNoise``),
``--set SECTION.FIELD=VALUE`` (the scenario).  docs/benchmarks/bounds.md has the table.

``--dead-reckoning`` only prints the dead-reckoning error per interval
against the solver's odometry sigma (:func:`dead_reckoning_error`).

``--common-heading`` only prints the flock's true common heading error per
interval (:func:`common_heading_error`), what the solver's common-heading
prior stands for.

Run:  python benchmarks/accept_swarm.py --scenario examples/sparse60.toml --seeds 20 [--jobs 1] [--json OUT]
      python benchmarks/accept_swarm.py --scenario examples/sparse200.toml --seeds 5 --cycles 10 --common-heading
      python benchmarks/accept_swarm.py --seeds 20 --cycles 15 --jobs 1 --opt window=8 --sound-speed correct
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _parse_kv(items) -> dict:
    """``["a.b=1", "c=x"]`` -> ``{"a": {"b": 1.0}, "c": "x"}`` (numbers and true/false parsed)."""
    out: dict = {}
    for it in items or ():
        if "=" not in it:
            raise SystemExit(f"expected KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            val = float(v)
        except ValueError:
            val = {"true": True, "false": False}.get(v.lower(), v)
        d = out
        *head, last = k.split(".")
        for h in head:
            d = d.setdefault(h, {})
        d[last] = val
    return out


def run_seed(seed: int, scenario: str, cycles: int, wrong_m: float, first_cycle: int,
             sound_speed: str = "assumed", noise: dict | None = None, updates: dict | None = None,
             opts: dict | None = None):
    from shoal.sim import load_scenario, simulate
    from shoal.solve import SensorNoise

    sc = load_scenario(scenario).with_updates(duration_s=4.0 * cycles, **(updates or {}))
    res = simulate(sc, rng=seed)
    kw = dict(opts or {})
    for k, v in kw.items():   # integer options (window, n_rotations, ...) arrive as floats
        if isinstance(v, float) and v.is_integer() and k in ("window", "constellation_size", "n_rotations",
                                                             "max_extend"):
            kw[k] = int(v)
    if noise:
        kw["noise"] = SensorNoise(**noise)
    t0 = time.perf_counter()
    try:
        sol, scale = _solve(res, sc, sound_speed, kw)
    except Exception as exc:   # a solver crash is a finding, not the end of the study: count it, go on
        n_rows = max(cycles - first_cycle, 0) * (len(res.ids) - 1)
        return {"seed": seed, "robots": len(res.ids), "cycles": 0, "clusters": 0, "rows": n_rows,
                "committed_rows": 0, "committed": 0.0, "rmse_m": float("nan"), "shape_rmse_m": float("nan"),
                "sse": 0.0, "sse_shape": 0.0, "mirror_cycles": 0, "wrong_cycles": 0,
                "solve_s": time.perf_counter() - t0, "s_per_cycle": float("nan"), "first_unique_cycle": None,
                "per_cycle": [], "range_scale": None, "error": f"{type(exc).__name__}: {exc}"}
    dt = time.perf_counter() - t0
    return _score(seed, res, sol, scale, dt, first_cycle, wrong_m)


def _solve(res, sc, sound_speed, kw):
    from shoal.solve import solve
    from shoal.solve.sound_speed import correct_sound_speed

    scale = None
    if sound_speed == "correct":   # solve, estimate the range scale, re-solve the rescaled log
        sol, est, _ = correct_sound_speed(res.heartbeats, method="speed",
                                          assumed_sound_speed_mps=sc.acoustics.assumed_sound_speed_mps,
                                          **{"online_scale": False, **kw})
        scale = {"status": est.status, "scale": est.scale, "std": est.std,
                 "true_scale": float(np.mean(res.receptions["c_true"])) / sc.acoustics.assumed_sound_speed_mps}
    elif sound_speed == "online":   # the on-board causal estimate (SpeedOptions.online_scale)
        sol = solve(res.heartbeats, method="speed", **{**kw, "online_scale": True})
        rs = next((c.range_scale for c in reversed(sol.cycles) if c.range_scale), ())
        ok = bool(rs) and np.isfinite(rs[1])
        scale = {"status": "estimated" if ok else "unobservable", "scale": rs[0] if ok else float("nan"),
                 "std": rs[1] if ok else float("nan"), "applied": rs[2] if rs else 1.0,
                 "true_scale": float(np.mean(res.receptions["c_true"])) / sc.acoustics.assumed_sound_speed_mps}
    else:   # the assumed sound speed throughout (the on-board estimate off)
        sol = solve(res.heartbeats, method="speed", **{"online_scale": False, **kw})
    return sol, scale


def _score(seed, res, sol, scale, dt, first_cycle, wrong_m):
    from shoal.geometry import reflect, rigid_align

    oi = int(np.searchsorted(sol.ids, sol.origin))
    n_rows = n_comm = 0
    se = se_shape = se_trans = se_scaled = 0.0
    scales = []
    row_shape = []   # per committed row: its error after the cycle's best rigid motion
    mirror = wrong = 0
    per_cycle = []   # (cycle, committed rows, sse north, rotation error deg, reported rotation std deg)
    for c in sol.cycles:
        if c.cycle < first_cycle:
            continue
        others = np.ones(len(sol.ids), bool)
        others[oi] = False
        n_rows += int(others.sum())
        ok = (c.robot_status == "unique") & others & np.all(np.isfinite(c.positions), axis=1)
        n_comm += int(ok.sum())
        if ok.sum() < 3:
            continue
        tr = res.positions_at(np.full(len(sol.ids), c.t), sol.ids)[:, :2]
        tr = tr - tr[oi]
        e = np.linalg.norm(c.positions[ok] - tr[ok], axis=1)
        se += float(np.sum(e ** 2))
        P, T = c.positions[ok], tr[ok]
        prop = rigid_align(P, T)           # shape: after the best rotation and translation
        se_shape += float(np.sum((prop.apply(P) - T) ** 2))
        row_shape.append(np.linalg.norm(prop.apply(P) - T, axis=1))
        se_trans += float(np.sum((P - P.mean(axis=0) - (T - T.mean(axis=0))) ** 2))   # the origin's own error out
        Q, Tc = prop.apply(P) - T.mean(axis=0), T - T.mean(axis=0)   # and the scale (a sound speed off)
        sc_ = float(np.sum(Q * Tc) / np.sum(Q * Q))
        se_scaled += float(np.sum((sc_ * Q - Tc) ** 2))
        scales.append(sc_)
        mir = rigid_align(reflect(P), T)
        if mir.rms_m + 1.0 <= prop.rms_m:
            mirror += 1
        if np.sqrt(np.mean(e ** 2)) > wrong_m:
            wrong += 1
        rot = float(np.rad2deg(np.arctan2(prop.rotation[1, 0], prop.rotation[0, 0])))
        per_cycle.append((int(c.cycle), int(ok.sum()), float(np.sum(e ** 2)), rot, float(c.rotation_std_deg)))
    return {"seed": seed, "robots": len(sol.ids), "cycles": len(sol.cycles),
            "clusters": len(sol.options.get("clusters", [])), "rows": n_rows, "committed_rows": n_comm,
            "committed": n_comm / max(n_rows, 1),
            "rmse_m": float(np.sqrt(se / n_comm)) if n_comm else float("nan"),
            "shape_rmse_m": float(np.sqrt(se_shape / n_comm)) if n_comm else float("nan"),
            "trans_rmse_m": float(np.sqrt(se_trans / n_comm)) if n_comm else float("nan"),
            "scaled_shape_rmse_m": float(np.sqrt(se_scaled / n_comm)) if n_comm else float("nan"),
            "scale_ppm": float(1e6 * (np.median(scales) - 1.0)) if scales else float("nan"),
            "shape_p99_m": float(np.percentile(np.concatenate(row_shape), 99)) if row_shape else float("nan"),
            "shape_max_m": float(np.max(np.concatenate(row_shape))) if row_shape else float("nan"),
            "sse": se, "sse_shape": se_shape, "sse_trans": se_trans, "sse_scaled": se_scaled,
            "mirror_cycles": mirror, "wrong_cycles": wrong,
            "solve_s": dt, "s_per_cycle": dt / max(len(sol.cycles), 1),
            "first_unique_cycle": sol.first_unique_cycle, "per_cycle": per_cycle, "range_scale": scale}


def common_heading_error(scenario: str, seed: int, cycles: int, updates: dict | None = None) -> dict:
    """The flock's common heading error per cycle interval: dead reckoning against the true motion.

    Per interval between consecutive cycle boundaries (from the 2nd), the rotation (deg) that best maps
    every robot's dead-reckoned displacement (``Epochs.dead_reckon``: heading and speed linear between
    heartbeats, as the solver takes them) onto its true displacement: ``abs`` on the displacements as
    they are, ``rel`` on them less their mean over the swarm (what the ranges see).  This is what the
    solver's common-heading prior (``SensorNoise.sigma_common_heading_deg``) stands for.
    """
    from shoal.sim import load_scenario, simulate
    from shoal.solve import build_epochs

    sc = load_scenario(scenario).with_updates(duration_s=4.0 * cycles, **(updates or {}))
    res = simulate(sc, rng=seed)
    ep = build_epochs(res.heartbeats)
    n = ep.n_robots
    b = ep.boundaries[1:cycles]

    def angle(u, v):
        return float(np.rad2deg(np.arctan2(np.sum(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]), np.sum(u * v))))

    out = {"abs": [], "rel": []}
    for t0, t1 in zip(b[:-1], b[1:]):
        d = ep.dead_reckon(np.arange(n)[:, None], np.array([t0, t1])[None, :])
        dd = d[:, 1] - d[:, 0]
        tr = res.positions_at(np.full(n, t1), ep.ids)[:, :2] - res.positions_at(np.full(n, t0), ep.ids)[:, :2]
        ok = np.all(np.isfinite(dd), axis=1)
        dd, tr = dd[ok], tr[ok]
        out["abs"].append(angle(dd, tr))
        out["rel"].append(angle(dd - dd.mean(axis=0), tr - tr.mean(axis=0)))
    return out


def dead_reckoning_error(scenario: str, seed: int, cycles: int, updates: dict | None = None,
                         noise=None) -> dict:
    """Per-interval dead-reckoning error against the truth, beside the solver's odometry sigma.

    Per robot and interval between consecutive cycle boundaries (from the 2nd; the log's last
    solved interval, whose end lies past the robots' last heartbeats, apart): ``err`` the true
    displacement less the dead-reckoned one (``Epochs.dead_reckon``), per axis (m); ``sig`` the
    solver's per-axis odometry sigma for it (``SensorNoise``: ``((speed_noise_frac^2 + sigma_heading^2 +
    odo_frac^2) |D|^2 + odo_floor^2) / 2``); ``D`` the dead-reckoned length (m); ``cross_deg`` the
    cross-track error over ``|D|`` (deg, where ``|D| > 0.2 m``), as pairs of consecutive intervals
    of a robot (``cross_pairs``); arrays flattened over robots and intervals.
    """
    from shoal.sim import load_scenario, simulate
    from shoal.solve import SensorNoise, build_epochs

    nz = noise or SensorNoise()
    sc = load_scenario(scenario).with_updates(duration_s=4.0 * cycles, **(updates or {}))
    res = simulate(sc, rng=seed)
    ep = build_epochs(res.heartbeats)
    n = ep.n_robots
    K = next(k for k in range(ep.n_cycles, 0, -1) if ep.boundaries[k] <= float(ep.hb_t.max()) + 0.5 * ep.period_s)
    b = ep.boundaries[1:K + 1]                                      # the last solved cycle ends at b[-1]
    k2 = nz.speed_noise_frac ** 2 + np.deg2rad(nz.compass_noise_deg) ** 2 + nz.odo_frac ** 2
    E, D, X = [], [], []
    for t0, t1 in zip(b[:-1], b[1:]):
        d = ep.dead_reckon(np.arange(n)[:, None], np.array([t0, t1])[None, :])
        dd = d[:, 1] - d[:, 0]
        tr = res.positions_at(np.full(n, t1), ep.ids)[:, :2] - res.positions_at(np.full(n, t0), ep.ids)[:, :2]
        E.append(tr - dd)
        D.append(np.linalg.norm(dd, axis=1))
        u = dd / np.maximum(D[-1], 1e-9)[:, None]
        X.append(np.where(D[-1] > 0.2, (u[:, 0] * (tr - dd)[:, 1] - u[:, 1] * (tr - dd)[:, 0]) / np.maximum(D[-1], 1e-9), np.nan))
    E, D, X = np.array(E), np.array(D), np.array(X)                 # (intervals, robots[, 2])
    sig = np.sqrt((k2 * D * D + nz.odo_floor_m ** 2) / 2.0)
    X = np.rad2deg(X[:-1])
    return {"err": E[:-1].reshape(-1, 2), "sig": sig[:-1].ravel(), "D": D[:-1].ravel(),
            "cross_pairs": np.stack([X[:-1].ravel(), X[1:].ravel()]), "last_err": E[-1]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="examples/sparse60.toml")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--cycles", type=int, default=15)
    ap.add_argument("--first-cycle", type=int, default=3, help="count robot-cycles from this cycle index on")
    ap.add_argument("--wrong-m", type=float, default=3.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--sound-speed", choices=["assumed", "correct", "online"], default="online",
                    help="online (the solver's default): the causal on-board estimate (solve(online_scale=True)); "
                         "assumed: the assumed sound speed throughout (online_scale=False); correct: "
                         "estimate the range scale (shoal.solve.sound_speed.correct_sound_speed) and "
                         "re-solve the rescaled log (online_scale=False)")
    ap.add_argument("--noise", action="append", default=[], metavar="FIELD=VALUE",
                    help="a shoal.solve.SensorNoise field for the solver (repeatable), e.g. sigma_common_heading_deg=1")
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                    help="a solve() option (repeatable), e.g. carry_prior=false or window=6")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="a scenario override (repeatable), e.g. acoustics.sound_speed_model=constant")
    ap.add_argument("--json", default=None)
    ap.add_argument("--results", default=None, metavar="FILE.json",
                    help="write the rows, summary, command line, machine and date here "
                         "(benchmarks/render_docs.py renders the docs' tables from such files)")
    ap.add_argument("--dead-reckoning", action="store_true",
                    help="only print the dead-reckoning error per interval against the solver's odometry sigma "
                         "(dead_reckoning_error)")
    ap.add_argument("--common-heading", action="store_true",
                    help="only print the flock's true common heading error per interval (common_heading_error)")
    a = ap.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    nz, up, op = _parse_kv(a.noise), _parse_kv(a.set), _parse_kv(a.opt)
    if a.dead_reckoning:
        from shoal.solve import SensorNoise
        nzo = SensorNoise(**nz) if nz else SensorNoise()
        got = [dead_reckoning_error(a.scenario, s, a.cycles, up, nzo) for s in seeds]
        E, L = (np.concatenate([g[k] for g in got]) for k in ("err", "last_err"))
        S, D = (np.concatenate([g[k] for g in got]) for k in ("sig", "D"))
        X = np.concatenate([g["cross_pairs"] for g in got], axis=1)
        X = X[:, np.all(np.isfinite(X), axis=0)]
        out = {"scenario": a.scenario, "seeds": len(seeds), "intervals": int(len(S)),
               "err_rms_per_axis_m": float(np.sqrt(np.mean(E ** 2))),
               "sigma_rms_per_axis_m": float(np.sqrt(np.mean(S ** 2))),
               "chi2_per_dof_at_truth": float(np.mean((E / S[:, None]) ** 2)),
               "last_interval_err_rms_per_axis_m": float(np.sqrt(np.mean(L ** 2))),
               "cross_lag1_corr": float(np.corrcoef(X[0], X[1])[0, 1]),
               "by_length": []}
        for lo, hi in ((0, 2), (2, 3), (3, 4), (4, 5), (5, 100)):
            m = (D >= lo) & (D < hi)
            if m.any():
                out["by_length"].append({"D_m": [lo, hi], "n": int(m.sum()), "err_m": float(np.sqrt(np.mean(E[m] ** 2))),
                                         "sigma_m": float(np.sqrt(np.mean(S[m] ** 2)))})
        print(json.dumps(out, indent=1))
        return
    if a.common_heading:
        allv = {"abs": [], "rel": []}
        for s in seeds:
            ch = common_heading_error(a.scenario, s, a.cycles, up)
            for k in allv:
                allv[k] += ch[k]
            print(f"seed {s}: abs " + " ".join(f"{v:+.2f}" for v in ch["abs"]) + " | rel "
                  + " ".join(f"{v:+.2f}" for v in ch["rel"]) + " deg", flush=True)
        print(json.dumps({"scenario": a.scenario, "seeds": len(seeds), "intervals": len(allv["abs"]),
                          "rms_abs_deg": float(np.sqrt(np.mean(np.square(allv["abs"])))),
                          "rms_rel_deg": float(np.sqrt(np.mean(np.square(allv["rel"]))))}))
        return
    args = ([a.scenario] * len(seeds), [a.cycles] * len(seeds), [a.wrong_m] * len(seeds),
            [a.first_cycle] * len(seeds), [a.sound_speed] * len(seeds), [nz] * len(seeds), [up] * len(seeds),
            [op] * len(seeds))
    rows = []
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            rows = list(ex.map(run_seed, seeds, *args))
    print(f"{'seed':>5} {'clusters':>8} {'unique@':>7} {'committed':>9} {'rmse_m':>7} {'shape_m':>7} "
          f"{'trans_m':>7} {'scl_ppm':>7} {'mirror':>6} {'wrong':>5} {'s/cycle':>7}", flush=True)

    def show(r):
        fu = "-" if r["first_unique_cycle"] is None else r["first_unique_cycle"]
        if r.get("error"):
            print(f"{r['seed']:>5} solver raised {r['error']}", flush=True)
            return
        sc = r.get("range_scale")
        extra = "" if not sc else (f"  scale {sc['scale']:.5f} +/- {sc['std']:.5f} (true {sc['true_scale']:.5f})"
                                   + (f" applied {sc['applied']:.5f}" if "applied" in sc else "")
                                   if sc["status"] == "estimated" else f"  scale {sc['status']}")
        print(f"{r['seed']:>5} {r['clusters']:>8} {fu:>7} {r['committed']:>9.3f} {r['rmse_m']:>7.3f} "
              f"{r['shape_rmse_m']:>7.3f} {r['trans_rmse_m']:>7.3f} {r['scale_ppm']:>7.0f} {r['mirror_cycles']:>6} {r['wrong_cycles']:>5} {r['s_per_cycle']:>7.3f}"
              + extra, flush=True)

    if a.jobs > 1:
        for r in rows:
            show(r)
    else:
        rows = []
        for s in seeds:
            rows.append(run_seed(s, *(x[0] for x in args)))
            show(rows[-1])
    n_rows = sum(r["rows"] for r in rows)
    n_comm = sum(r["committed_rows"] for r in rows)
    summary = {
        "scenario": a.scenario, "sound_speed": a.sound_speed, "noise": nz, "set": up, "opt": op, "seeds": len(rows), "cycles": a.cycles, "from_cycle": a.first_cycle,
        "committed_frac": n_comm / max(n_rows, 1),
        "min_seed_committed_frac": float(min(r["committed"] for r in rows)),
        "min_seed_committed_frac_no_error": float(min([r["committed"] for r in rows if not r.get("error")],
                                                      default=float("nan"))),
        "pooled_rmse_m": float(np.sqrt(sum(r["sse"] for r in rows) / max(n_comm, 1))),
        "pooled_shape_rmse_m": float(np.sqrt(sum(r["sse_shape"] for r in rows) / max(n_comm, 1))),
        "pooled_trans_rmse_m": float(np.sqrt(sum(r.get("sse_trans", 0.0) for r in rows) / max(n_comm, 1))),
        "pooled_scaled_shape_rmse_m": float(np.sqrt(sum(r.get("sse_scaled", 0.0) for r in rows) / max(n_comm, 1))),
        "shape_p99_max_m": max((r.get("shape_p99_m", float("nan")) for r in rows), default=float("nan")),
        "shape_max_m": max((r.get("shape_max_m", float("nan")) for r in rows), default=float("nan")),
        "worst_seed_rmse_m": max(((r["rmse_m"], r["seed"]) for r in rows if np.isfinite(r["rmse_m"])),
                                 default=(float("nan"), None)),
        "mirror_cycles": int(sum(r["mirror_cycles"] for r in rows)),
        "wrong_cycles": int(sum(r["wrong_cycles"] for r in rows)),
        "mean_s_per_cycle": float(np.nanmean([r["s_per_cycle"] for r in rows])),
        "solver_errors": {r["seed"]: r["error"] for r in rows if r.get("error")},
    }
    by = {}
    for r in rows:
        for k, nc, sse, rot, rs in r["per_cycle"]:
            b = by.setdefault(k, [0, 0.0, [], []])
            b[0] += nc
            b[1] += sse
            b[2].append(rot)
            b[3].append(rs)
    print(f"{'cycle':>5} {'rows':>6} {'rmse_m':>7} {'rot_err_rms_deg':>15} {'rot_std_deg':>11}")
    for k in sorted(by):
        nc, sse, rot, rs = by[k]
        print(f"{k:>5} {nc:>6} {np.sqrt(sse / max(nc, 1)):>7.3f} {np.sqrt(np.mean(np.square(rot))):>15.3f} "
              f"{np.median(rs):>11.3f}")
    summary["rmse_by_cycle_m"] = {int(k): float(np.sqrt(v[1] / max(v[0], 1))) for k, v in sorted(by.items())}
    print(json.dumps(summary, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"summary": summary, "rows": rows}, fh, indent=1)
    if a.results:
        from _results import write_results
        write_results(a.results, __file__, argv, summary, rows)


if __name__ == "__main__":
    main()
