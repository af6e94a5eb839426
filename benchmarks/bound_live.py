"""Live, window and smoothed estimates against their Cramer-Rao bounds (filtering, smoothing, whole log).

Scenario: the default (Method 1, ``--robots`` 20, ``--cycles`` 30: the 120 s
mission), seeds ``--first-seed .. +--seeds``, as ``benchmarks/accept_speed.py``
simulates them.  Per seed:

* ``live``: ``shoal.solve(heartbeats, method="speed", estimate="live")``, each
  cycle from the heartbeats emitted before its end; ``window``: each cycle
  from its fixed-lag window and the next heartbeats (``estimate="window"``);
  ``smoothed``: the default solve, the window pass refitted over the whole
  log (``estimate="smoothed"``), against the whole-log bound (``crlb_for_sim``
  with the look-ahead reaching the end);
* wrong commits: committed cycles more than 3 m RMS from the truth, per
  estimate, and live commits whose smoothed configuration is another candidate;
* rows: the committed ones (cycle status ``unique``, finite position, robots
  but the origin), positions relative to the origin at the cycle's time
  against ``res.positions_at`` (``accept_speed.py``'s rows);
* ``filt``: ``crlb_for_sim(res, mode="filtering")`` at the live rows' times:
  the data of the heartbeats emitted before the cycle's end, the motion
  since each robot's last heartbeat unknown (the extrapolation model fitted
  to the solver's own extrapolation of the true samples:
  ``calibrate_extrapolation``); ``strict``: its part without that motion
  (the genie: the motion known but for what the samples' noise does to it);
  ``filt-o``: the filtering bound without the origin's own unpredicted
  motion (what a solver that dead-reckons the origin on board up to the
  cycle's end could reach); ``s+real``: ``strict`` plus the unpredicted
  motion this run really had (``extrapolation_errors_m``: the solver's
  extrapolation of the true samples against the truth, relative to the
  origin) in place of its stationary model, which averages over the
  mission; ``smooth``: ``crlb_for_sim(res)`` (data up to
  the next cycle, the genie) at the window rows' times;
* figures per axis (north and east pooled): ``rmse`` the RMS error, ``bound``
  the RMS over the same rows of the bound's per-axis std
  (``sqrt(trace / 2)``), ``ratio`` = rmse / bound; the live calibration:
  ``nees`` the mean over rows and axes of ``e^2 / sigma^2`` with the
  estimate's own sigma (1 when calibrated), ``>3.5s`` the fraction of rows
  with an axis beyond 3.5 sigma (0.05 % for a calibrated Gaussian).

``--own-navigation HZ`` puts the origin's own navigation records in the log
(``output.own_navigation_hz``: what the robot that computes the estimate knows
of itself between its heartbeats), on the cycle grid of the heartbeats sent
(the schedule, known on board); its live rows are then scored against
``filt-o``, the filtering bound with the origin's motion known.

``--method heading`` runs Method 2 on the same scenario without speed logs
(its finished-log estimate is the window one: the ``smoothed`` rows are
those); ``--scenario FILE.toml`` another scenario (e.g. ``examples/sparse60.toml``:
a swarm wider than the acoustic range, solved by merged constellations as
``shoal.solve`` chooses), ``--cycles`` of it; ``--preset NAME`` an embedded
preset instead (``docs/scenario.md``, "Presets"; e.g. ``radio``: pairs ranged
two-way at 10 Hz apart from the 1 Hz heartbeats, the bounds taking every
range at its own time; ``intermittent``).  ``--cycles`` counts output periods
(``--period``: the solver's ``period_s``, which the bounds' cycles follow;
default the log's cycle, or 4 s for a log without one -- ``schedule.mode =
"rates"`` -- as ``benchmarks/accept_irregular.py``); the solver's range
sigma is the scenario's range noise.

Run:  python benchmarks/bound_live.py --seeds 5 [--jobs 2] [--method heading] [--scenario FILE.toml | --preset NAME]
      [--own-navigation HZ] [--json OUT] [--results FILE.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread per process
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import datetime
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

#: A row is an outlier of its own sigma beyond this many standard deviations on an axis.
SIGMA_OUT = 3.5


def _rows(sol, res, bound):
    """Per committed row: error (2,), estimate sigma (2,), bound per-axis variance (2,), cycle, robot."""
    from shoal.eval import row_errors

    by_cycle = {int(k): q for q, k in enumerate(bound.cycle)}
    rows = row_errors(sol, res)
    out = []
    for e, s, k, t, i in zip(rows.error_m, np.sqrt(rows.variance_m2), rows.cycle, rows.t_s, rows.robot):
        q = by_cycle[int(k)]
        if abs(float(bound.t_s[q]) - float(t)) > 1e-9:
            raise SystemExit(f"cycle {k}: bound at {bound.t_s[q]} s, estimate at {t} s")
        out.append((e, s, np.diag(bound.covariance[q][i]).copy(), int(k), int(i)))
    return out


#: Output period (s) for a log without a common cycle (``schedule.mode = "rates"``: 1 Hz heartbeats of a
#: slow swarm; ``docs/concepts.md``, "Logs without a cycle").
NO_CYCLE_PERIOD_S = 4.0


def base_scenario(scenario: str | None = None, preset: str | None = None):
    """The default scenario, ``scenario`` (a TOML file) or the embedded ``preset``."""
    from shoal.sim import default_scenario, load_scenario, preset_scenario

    if scenario and preset:
        raise SystemExit("give --scenario or --preset, not both")
    return load_scenario(scenario) if scenario else preset_scenario(preset) if preset else default_scenario()


def output_period(sc, period: float | None = None) -> float | None:
    """The solver's output period (s): ``period``; else None (the log's cycle, inferred) or, without one, 4 s."""
    if period is not None:
        return float(period)
    return NO_CYCLE_PERIOD_S if sc.schedule.mode == "rates" else None


def scenario_for(n: int | None, cycles: int, method: str = "speed", scenario: str | None = None,
                 preset: str | None = None, period: float | None = None, own_navigation_hz: float = 0.0):
    """The benchmark's scenario (:func:`base_scenario`), ``n`` robots, ``cycles`` output periods long.

    ``own_navigation_hz``: the origin's own navigation records in the log (``output.own_navigation_hz``).
    """
    from shoal.sim import cycle_period

    sc = base_scenario(scenario, preset)
    p = output_period(sc, period)
    upd = {"duration_s": (cycle_period(sc) if p is None else p) * cycles}
    if n is not None:
        upd["swarm"] = {"n_robots": n}
    if method == "heading":
        upd["sensors"] = {"speed_log": False}
    if own_navigation_hz:
        upd["output"] = {"own_navigation_hz": float(own_navigation_hz)}
    return sc.with_updates(**upd)


def run_seed(seed: int, n: int | None, cycles: int, method: str = "speed", scenario: str | None = None,
             preset: str | None = None, period: float | None = None, own_navigation_hz: float = 0.0) -> dict:
    from shoal.eval.crlb import calibrate_extrapolation, crlb_for_sim, extrapolation_errors_m
    from shoal.sim import simulate
    from shoal.solve import SensorNoise, build_epochs, solve

    res = simulate(scenario_for(n, cycles, method, scenario, preset, period, own_navigation_hz), rng=seed)
    n = res.scenario.swarm.n_robots
    per = output_period(res.scenario, period)
    range_noise = max(res.scenario.acoustics.range_noise_m, 0.01)
    kw = {"period_s": per, "noise": SensorNoise(range_noise_m=range_noise)}
    log = res.heartbeats
    if own_navigation_hz:   # the schedule as the swarm runs it, known on board: the grid of the heartbeats sent
        sched = build_epochs(res.sent_heartbeats, period_s=per)
        log = build_epochs(res.heartbeats, period_s=sched.period_s, start_s=sched.start_s)
    t0 = time.perf_counter()
    live = solve(log, method=method, estimate="live", **kw)
    t_live = time.perf_counter() - t0
    t0 = time.perf_counter()
    window = solve(log, method=method, estimate="window", live=False, **kw)
    t_window = time.perf_counter() - t0
    t0 = time.perf_counter()
    smoothed = solve(log, method=method, estimate="smoothed", live=False, **kw)
    t_smoothed = time.perf_counter() - t0
    expect = ("live", "window", "smoothed" if method == "speed" else "window")
    if (live.estimate, window.estimate, smoothed.estimate) != expect:
        raise SystemExit(f"seed {seed}: estimates {live.estimate!r} / {window.estimate!r} / {smoothed.estimate!r}")
    if int(live.origin) != int(res.ids[0]) or not np.array_equal(live.ids, res.ids):
        raise SystemExit("the solver's origin is not the smallest id, as the bound assumes")
    t0 = time.perf_counter()
    noise = calibrate_extrapolation(res)
    t_cal = time.perf_counter() - t0
    t0 = time.perf_counter()
    filt = crlb_for_sim(res, mode="filtering", noise=noise, cycles=[c.cycle for c in live.cycles],
                        query_t_s=[c.t for c in live.cycles], period_s=per)
    t_filt = time.perf_counter() - t0
    t0 = time.perf_counter()
    smooth = crlb_for_sim(res, cycles=[c.cycle for c in window.cycles], query_t_s=[c.t for c in window.cycles],
                          period_s=per)
    t_smooth = time.perf_counter() - t0
    t0 = time.perf_counter()
    whole = crlb_for_sim(res, cycles=[c.cycle for c in smoothed.cycles], query_t_s=[c.t for c in smoothed.cycles],
                         lookahead_cycles=len(smoothed.cycles) + 1, period_s=per)
    t_whole = time.perf_counter() - t0
    # the filtering bound's parts: strict (no unpredicted motion) and without the origin's
    o = int(np.searchsorted(res.ids, filt.origin))
    gap = np.where(np.isfinite(filt.gap_s), filt.gap_s, 0.0)
    ext = np.diagonal(noise.extrapolation_covariance_m2(gap, o), axis1=1, axis2=2)
    gap_no_o = gap.copy()
    gap_no_o[:, o] = 0.0
    ext_no_o = np.diagonal(noise.extrapolation_covariance_m2(gap_no_o, o), axis1=1, axis2=2)
    strict_cov = filt.covariance - ext[:, :, None, None] * np.eye(2)
    no_o_cov = strict_cov + ext_no_o[:, :, None, None] * np.eye(2)
    # the realised unpredicted motion of this run (true samples, the solver's extrapolation) instead of its model
    err, _ = extrapolation_errors_m(res, filt.t_s)
    rel = np.nan_to_num(err - err[:, o:o + 1])
    realised_cov = strict_cov + rel[:, :, :, None] * np.eye(2) * rel[:, :, None, :]

    def pack(rows, extra=()):
        if not rows:
            return {"rows": 0}
        e = np.array([r[0] for r in rows])
        s = np.array([r[1] for r in rows])
        b = np.array([r[2] for r in rows])
        d = {"rows": len(rows), "se_sum": float(np.sum(e ** 2)), "bvar_sum": float(np.sum(b)),
             "nees_sum": float(np.sum(e ** 2 / s ** 2)), "out": int(np.sum(np.any(np.abs(e) > SIGMA_OUT * s, axis=1))),
             "per_cycle": {}}
        for name, cov in extra:
            d[name + "_sum"] = float(sum(np.trace(cov[q_of[r[3]], r[4]]) for r in rows))
        cyc = np.array([r[3] for r in rows])
        for k in np.unique(cyc):
            m = cyc == k
            pc = {"rows": int(m.sum()), "se_sum": float(np.sum(e[m] ** 2)), "bvar_sum": float(np.sum(b[m])),
                  "nees_sum": float(np.sum(e[m] ** 2 / s[m] ** 2))}
            for name, cov in extra:
                pc[name + "_sum"] = float(sum(np.trace(cov[q_of[r[3]], r[4]]) for r, mm in zip(rows, m) if mm))
            d["per_cycle"][int(k)] = pc
        return d

    q_of = {int(k): q for q, k in enumerate(filt.cycle)}
    live_rows = _rows(live, res, filt)
    window_rows = _rows(window, res, smooth)
    smoothed_rows = _rows(smoothed, res, whole)
    return {"seed": seed, "robots": n, "cycles": cycles,
            "smoothed": pack(smoothed_rows),
            "wrong": {name: _wrong_commits(sol, res) for name, sol in
                      (("live", live), ("window", window), ("smoothed", smoothed))},
            "live_reversed_by_smoothed": _reversed(live, smoothed),
            "live": pack(live_rows, (("strict", strict_cov), ("no_origin", no_o_cov), ("realised", realised_cov))),
            "window": pack(window_rows),
            "first_unique_live": live.first_unique_cycle, "first_unique_window": window.first_unique_cycle,
            "extrapolation": {"sigma_m": noise.extrapolation_sigma_m, "horizon_s": noise.extrapolation_horizon_s,
                              "exponent": noise.extrapolation_exponent,
                              "correlation": noise.extrapolation_correlation},
            "seconds": {"live_solve": t_live, "window_solve": t_window, "smoothed_solve": t_smoothed,
                        "calibrate": t_cal, "filtering_bound": t_filt, "smoothing_bound": t_smooth,
                        "whole_log_bound": t_whole}}


#: A committed configuration more than this RMS from the truth is a wrong candidate (mirror, ghost), m.
WRONG_M = 3.0


def _config_rms(a, b) -> float:
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    return float(np.sqrt(np.mean(np.sum((a[ok] - b[ok]) ** 2, axis=1)))) if ok.any() else 0.0


def _wrong_commits(sol, res) -> int:
    """Committed cycles whose configuration is more than WRONG_M RMS from the truth."""
    oi = int(np.searchsorted(sol.ids, sol.origin))
    bad = 0
    for c in sol.cycles:
        if c.status == "unique":
            tr = res.positions_at(np.full(len(sol.ids), c.t), sol.ids)[:, :2]
            bad += _config_rms(c.positions, tr - tr[oi]) > WRONG_M
    return int(bad)


def _reversed(live, smoothed) -> int:
    """Cycles committed live whose smoothed configuration (of a committed cycle) is another candidate."""
    by = {c.cycle: c for c in smoothed.cycles}
    return int(sum(1 for c in live.cycles if c.status == "unique" and by.get(c.cycle) is not None
                   and by[c.cycle].status == "unique" and _config_rms(c.positions, by[c.cycle].positions) > WRONG_M))


def _summary_of(parts, bound_name: str) -> dict:
    r, n = _pool(parts)
    b, _ = _pool(parts, "bvar_sum")
    return {"rows": n, "rmse_m": r, bound_name: b, "ratio": r / b if n else float("nan"),
            "nees_per_axis": sum(p.get("nees_sum", 0.0) for p in parts) / (2 * n) if n else float("nan"),
            "frac_rows_beyond_3p5_sigma": sum(p.get("out", 0) for p in parts) / n if n else float("nan")}


def _pool(parts, key="se_sum"):
    rows = sum(p.get("rows", 0) for p in parts)
    if not rows:
        return float("nan"), 0
    return float(np.sqrt(sum(p.get(key, 0.0) for p in parts) / (2 * rows))), rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--robots", type=int, default=None,
                    help="default: 20, or the scenario's with --scenario or --preset")
    ap.add_argument("--cycles", type=int, default=30, help="cycles per run (30: the default 120 s mission)")
    ap.add_argument("--method", choices=("speed", "heading"), default="speed")
    ap.add_argument("--scenario", default=None, metavar="FILE.toml", help="default: the default scenario")
    ap.add_argument("--preset", default=None, metavar="NAME", help="an embedded scenario preset (e.g. radio)")
    ap.add_argument("--period", type=float, default=None,
                    help="output period (s; default: the log's cycle, or 4 s for a log without one)")
    ap.add_argument("--own-navigation", type=float, default=0.0, metavar="HZ",
                    help="the origin's own navigation records in the log at this rate (Hz); the live estimate "
                         "is then scored against the filtering bound with the origin's motion known")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", default=None)
    ap.add_argument("--results", default=None, help="write a results file (benchmarks/_results.py) here")
    a = ap.parse_args(argv)
    if a.scenario and a.preset:
        ap.error("give --scenario or --preset, not both")
    if a.robots is None and a.scenario is None and a.preset is None:
        a.robots = 20
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    t0 = time.perf_counter()
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            out = list(ex.map(run_seed, seeds, [a.robots] * len(seeds), [a.cycles] * len(seeds),
                              [a.method] * len(seeds), [a.scenario] * len(seeds), [a.preset] * len(seeds),
                              [a.period] * len(seeds), [a.own_navigation] * len(seeds)))
    else:
        out = [run_seed(s, a.robots, a.cycles, a.method, a.scenario, a.preset, a.period, a.own_navigation)
               for s in seeds]
    wall = time.perf_counter() - t0

    def cyc_parts(est, k):
        return [r[est]["per_cycle"][k] for r in out if r[est].get("rows") and k in r[est]["per_cycle"]]

    ks = sorted({k for r in out for est in ("live", "window") if r[est].get("rows") for k in r[est]["per_cycle"]})
    print(f"{'cycle':>5} | {'live rows':>9} {'rmse':>6} {'filt':>6} {'ratio':>5} {'strict':>6} {'filt-o':>6} "
          f"{'s+real':>6} {'nees':>5} | {'win rows':>8} {'rmse':>6} {'smooth':>6} {'ratio':>5}   (m per axis)")
    per_cycle = []
    for k in ks:
        lp, wp = cyc_parts("live", k), cyc_parts("window", k)
        lr, ln = _pool(lp)
        lb, _ = _pool(lp, "bvar_sum")
        ls, _ = _pool(lp, "strict_sum")
        lo, _ = _pool(lp, "no_origin_sum")
        lx, _ = _pool(lp, "realised_sum")
        nees = sum(p["nees_sum"] for p in lp) / max(2 * ln, 1)
        wr, wn = _pool(wp)
        wb, _ = _pool(wp, "bvar_sum")
        per_cycle.append({"cycle": k, "live_rows": ln, "live_rmse_m": lr, "filtering_bound_m": lb,
                          "strict_bound_m": ls, "bound_without_origin_motion_m": lo,
                          "strict_plus_realised_m": lx, "live_nees": nees,
                          "window_rows": wn, "window_rmse_m": wr, "smoothing_bound_m": wb})
        f = (lambda x, n_: f"{x:6.3f}" if n_ else f"{'-':>6}")
        print(f"{k:>5} | {ln:>9} {f(lr, ln)} {f(lb, ln)} {(lr / lb if ln else float('nan')):5.2f} {f(ls, ln)} "
              f"{f(lo, ln)} {f(lx, ln)} {(nees if ln else float('nan')):5.2f} | {wn:>8} {f(wr, wn)} {f(wb, wn)} "
              f"{(wr / wb if wn else float('nan')):5.2f}")
    L = [r["live"] for r in out]
    W = [r["window"] for r in out]
    lr, ln = _pool(L)
    lb, _ = _pool(L, "bvar_sum")
    ls, _ = _pool(L, "strict_sum")
    lo, _ = _pool(L, "no_origin_sum")
    lx, _ = _pool(L, "realised_sum")
    wr, wn = _pool(W)
    wb, _ = _pool(W, "bvar_sum")
    own = a.own_navigation > 0
    summary = {
        "seeds": len(out), "robots": out[0]["robots"], "cycles": a.cycles, "method": a.method,
        "scenario": a.scenario or (f"preset {a.preset}" if a.preset else "default"),
        "period_s": output_period(base_scenario(a.scenario, a.preset), a.period),
        "own_navigation_hz": a.own_navigation,
        "live": {"rows": ln, "rmse_m": lr, "filtering_bound_m": lo if own else lb, "ratio": lr / (lo if own else lb),
                 "filtering_bound": ("the origin's own motion known (its navigation records)" if own
                                     else "every robot's motion since its last heartbeat unknown"),
                 "strict_bound_m": ls, "bound_without_origin_motion_m": lo, "strict_plus_realised_m": lx,
                 "nees_per_axis": sum(p.get("nees_sum", 0.0) for p in L) / (2 * ln) if ln else float("nan"),
                 "frac_rows_beyond_3p5_sigma": sum(p.get("out", 0) for p in L) / ln if ln else float("nan")},
        "window": {"rows": wn, "rmse_m": wr, "smoothing_bound_m": wb, "ratio": wr / wb,
                   "nees_per_axis": sum(p.get("nees_sum", 0.0) for p in W) / (2 * wn) if wn else float("nan"),
                   "frac_rows_beyond_3p5_sigma": sum(p.get("out", 0) for p in W) / wn if wn else float("nan")},
        "smoothed": _summary_of([r["smoothed"] for r in out], "whole_log_bound_m"),
        "wrong_commits": {k: int(sum(r["wrong"][k] for r in out)) for k in ("live", "window", "smoothed")},
        "live_commits_reversed_by_smoothed": int(sum(r["live_reversed_by_smoothed"] for r in out)),
        "extrapolation_sigma_m_median": float(np.median([r["extrapolation"]["sigma_m"] for r in out])),
        "extrapolation_exponent_median": float(np.median([r["extrapolation"]["exponent"] for r in out])),
        "extrapolation_correlation_median": float(np.median([r["extrapolation"]["correlation"] for r in out])),
        "seconds_per_seed": {k: float(np.mean([r["seconds"][k] for r in out])) for k in out[0]["seconds"]},
        "wall_s": wall,
    }
    print(json.dumps(summary, indent=1))
    if a.results:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from _results import write_results
        write_results(a.results, __file__, argv, summary, out)
    if a.json:
        meta = {"command": " ".join([os.path.basename(sys.executable), *sys.argv]),
                "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpus",
                "python": platform.python_version(),
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        with open(a.json, "w") as fh:
            json.dump({"meta": meta, "summary": summary, "per_cycle": per_cycle, "seeds": out}, fh, indent=1)


if __name__ == "__main__":
    main()
