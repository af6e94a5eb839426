"""The movement vector in the heartbeat: bytes against accuracy, live and smoothed, without and with it.

Each seed is simulated once with every robot sending its movement vector
(``sensors.move = "all"``: its own compass and speed log integrated at 10 Hz
between its heartbeats, ``docs/simulator.md``); the log *without* the vector
is the same log with ``move`` dropped (the simulator leaves every sample and
range as it is), so the two columns of a row differ only by the vector.

Rows (``--case``):

* ``default``: the default scenario (20 robots, 30 cycles), Method 1;
* ``heading``: the default scenario without speed logs, 20 robots, 6 cycles
  (``benchmarks/accept_heading.py``), Method 2: the vector is the mean heading;
* ``sparse60`` / ``sparse200``: ``examples/sparse*.toml`` (15 / 10 cycles,
  ``benchmarks/accept_swarm.py``), the merged swarm (Method 1).

Per estimate (``smoothed``: ``shoal.solve``'s default; ``live``: its
``Solution.live``, each cycle from the heartbeats emitted before its end;
Method 2 has no smoother: its ``window`` estimate) and per column:

* ``bytes``: the mean wire frame per heartbeat (``shoal.io.wire.frame_size_bytes``
  on the run's TDMA layout); ``pending`` while the codec has no ``move`` field;
* ``rmse``: RMS horizontal error of the committed rows (robots but the
  origin, relative to it, against ``shoal.eval.metrics.truth_relative``), m;
* ``shape``: the same after each cycle's best rigid motion (``shoal.geometry.rigid_align``), m;
* ``nees``: mean over rows and axes of ``e^2 / sigma^2`` with the estimate's own sigma (1: calibrated);
* ``commits``: committed rows; ``wrong``: committed cycles more than 3 m RMS off (another candidate);
  a cycle that ends after the mission (no truth there) is left out;
* ``filt``: live only, ``--bound``: the filtering Cramer-Rao bound
  (``crlb_for_sim(mode="filtering")``) over the live rows, per axis, of each
  column's own data: ``without`` the bound without the vectors
  (``moves=False``), ``with`` the bound that takes them as displacement
  measurements; ``live/filt`` compares each column with its own.

Run:  python benchmarks/accept_move.py --case default --seeds 50 [--jobs 2] [--json OUT]
      python benchmarks/accept_move.py --case sparse60 --seeds 20 --bound
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import datetime
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

#: A committed cycle this far (RMS, m) from the truth is another candidate (benchmarks/bound_live.py).
WRONG_M = 3.0
HERE = os.path.dirname(os.path.abspath(__file__))
CASES = {
    "default": {"scenario": None, "cycles": 30, "method": "speed", "updates": {}},
    "heading": {"scenario": None, "cycles": 6, "method": "heading", "updates": {"sensors": {"speed_log": False}}},
    "sparse60": {"scenario": "examples/sparse60.toml", "cycles": 15, "method": "speed", "updates": {}},
    "sparse200": {"scenario": "examples/sparse200.toml", "cycles": 10, "method": "speed", "updates": {}},
}


def _scenario(case: str):
    from shoal.sim import default_scenario, load_scenario

    c = CASES[case]
    sc = default_scenario() if c["scenario"] is None else load_scenario(os.path.join(HERE, "..", c["scenario"]))
    upd = {k: dict(v) for k, v in c["updates"].items()}
    upd.setdefault("sensors", {})["move"] = "all"
    return sc.with_updates(duration_s=4.0 * c["cycles"], **upd)


def _frame_bytes(res, hbs) -> float | None:
    """Mean wire frame size (bytes) of the heartbeats ``hbs``; None while the codec cannot carry ``move``."""
    from shoal.io import wire

    layout = res.wire_layout()
    probe = next((h for h in hbs if h.move is not None), None)
    if probe is not None:
        try:
            a = wire.frame_size_bytes(probe, layout)
            b = wire.frame_size_bytes(replace(probe, move=None), layout)
        except (ValueError, TypeError):
            return None
        if a == b:   # the codec drops the field: its size is not known yet
            return None
    sizes = []
    for h in hbs:
        try:
            sizes.append(wire.frame_size_bytes(h, layout))
        except ValueError:   # a value the wire cannot carry (the simulator counts these as refused)
            pass
    return float(np.mean(sizes)) if sizes else None


def score(sol, res) -> dict:
    """Sums over the committed rows of ``sol`` against the truth of ``res`` (see the module docstring)."""
    from shoal.eval.metrics import truth_relative
    from shoal.geometry import rigid_align

    truth = res.truth()
    t_max = float(np.max(truth["t"]))
    oi = int(np.searchsorted(sol.ids, sol.origin))
    out = {"rows": 0, "se": 0.0, "se_shape": 0.0, "nees": 0.0, "nees_rows": 0, "wrong": 0, "cycles_committed": 0}
    for c in sol.cycles:
        if c.status != "unique" or c.t > t_max:   # a last cycle ending after the mission: no truth there
            continue
        ok = np.all(np.isfinite(c.positions), axis=1)
        ok[oi] = False
        if not ok.any():
            continue
        ids = sol.ids[ok]
        tr = truth_relative(truth, np.full(len(ids), c.t), ids, int(sol.origin))
        e = c.positions[ok] - tr
        out["rows"] += int(ok.sum())
        out["cycles_committed"] += 1
        out["se"] += float(np.sum(e ** 2))
        if np.sqrt(np.mean(np.sum(e ** 2, axis=1))) > WRONG_M:
            out["wrong"] += 1
        if ok.sum() >= 3:
            al = rigid_align(c.positions[ok], tr)
            out["se_shape"] += float(np.sum((al.apply(c.positions[ok]) - tr) ** 2))
        s = np.asarray(c.sigma, float)[ok]
        good = np.all(np.isfinite(s) & (s > 0), axis=1)
        out["nees"] += float(np.sum((e[good] / s[good]) ** 2))
        out["nees_rows"] += int(good.sum())
    return out


def run_seed(case: str, seed: int, bound: bool) -> dict:
    from shoal.sim import simulate
    from shoal.solve import solve

    res = simulate(_scenario(case), rng=seed)
    method = CASES[case]["method"]
    logs = {"without": [replace(h, move=None) for h in res.heartbeats], "with": list(res.heartbeats)}
    out = {"seed": seed, "case": case}
    for col, hbs in logs.items():
        t0 = time.perf_counter()
        sol = solve(hbs, method=method)
        dt = time.perf_counter() - t0
        live = sol.live
        est = {"smoothed" if sol.estimate == "smoothed" else sol.estimate: score(sol, res)}
        if live is not None:
            est["live"] = score(live, res)
        rejected = sorted({int(sol.ids[i]) for c in sol.cycles for i, r in enumerate(c.robot_move) if r})
        out[col] = {"estimates": est, "bytes": _frame_bytes(res, hbs), "solve_s": dt,
                    "robots_with_rejected_vectors": rejected}
        if bound and live is not None:   # each column against the bound of its own data
            from shoal.eval.crlb import calibrate_extrapolation, crlb_for_sim

            filt = crlb_for_sim(res, mode="filtering", noise=calibrate_extrapolation(res), moves=col == "with",
                                cycles=[c.cycle for c in live.cycles], query_t_s=[c.t for c in live.cycles])
            out[col]["filt"] = _bound_over_rows(filt, live, float(np.max(res.truth()["t"])))
    return out


def _bound_over_rows(b, live, t_max: float) -> dict:
    """The filtering bound ``b``'s per-axis variance summed over the live committed rows (those :func:`score` counts)."""
    q_of = {int(k): q for q, k in enumerate(b.cycle)}
    oi = int(np.searchsorted(live.ids, live.origin))
    var, rows = 0.0, 0
    for c in live.cycles:
        if c.status != "unique" or c.t > t_max or int(c.cycle) not in q_of:
            continue
        ok = np.all(np.isfinite(c.positions), axis=1)
        ok[oi] = False
        cov = b.covariance[q_of[int(c.cycle)]]
        var += float(sum(np.trace(cov[i]) for i in np.flatnonzero(ok)))
        rows += int(ok.sum())
    return {"var_sum": var, "rows": rows}


def summarise(out: list[dict]) -> dict:
    summ = {}
    for col in ("without", "with"):
        per = {}
        for name in sorted({k for r in out for k in r[col]["estimates"]}):
            parts = [r[col]["estimates"][name] for r in out if name in r[col]["estimates"]]
            rows = sum(p["rows"] for p in parts)
            nr = sum(p["nees_rows"] for p in parts)
            per[name] = {"rows": rows, "rmse_m": float(np.sqrt(sum(p["se"] for p in parts) / rows)) if rows else None,
                         "shape_rmse_m": float(np.sqrt(sum(p["se_shape"] for p in parts) / rows)) if rows else None,
                         "nees_per_axis": sum(p["nees"] for p in parts) / (2 * nr) if nr else None,
                         "wrong_cycles": int(sum(p["wrong"] for p in parts)),
                         "committed_cycles": int(sum(p["cycles_committed"] for p in parts))}
        fb = [r[col]["filt"] for r in out if "filt" in r[col]]
        if fb and sum(f["rows"] for f in fb):
            per["live"]["filtering_bound_m"] = float(np.sqrt(sum(f["var_sum"] for f in fb) / (2 * sum(f["rows"] for f in fb))))
            # live rmse per axis against the bound per axis
            per["live"]["live_over_filt"] = per["live"]["rmse_m"] / np.sqrt(2) / per["live"]["filtering_bound_m"]
        by = [r[col]["bytes"] for r in out if r[col]["bytes"] is not None]
        summ[col] = {"estimates": per, "bytes_per_heartbeat": float(np.mean(by)) if by else None,
                     "solve_s_per_seed": float(np.mean([r[col]["solve_s"] for r in out])),
                     "seeds_with_rejected_vectors": int(sum(bool(r[col]["robots_with_rejected_vectors"]) for r in out))}
    return summ


def table(case: str, n_seeds: int, summ: dict) -> str:
    lines = ["| case | estimate | vector | bytes / heartbeat | rmse (m) | shape (m) | nees / axis | commits (rows) "
             "| wrong | live / filt |", "|---|---|---|---|---|---|---|---|---|---|"]
    names = list(summ["without"]["estimates"])
    for name in names:
        for col in ("without", "with"):
            s = summ[col]["estimates"].get(name)
            if not s:
                continue
            b = summ[col]["bytes_per_heartbeat"]
            by = f"{b:.1f}" if b is not None else ("pending" if col == "with" else "-")
            if col == "without" and b is None:
                by = "-"
            f = (lambda v, d=3: "-" if v is None else f"{v:.{d}f}")
            lf = f(s.get("live_over_filt"), 2) if "live_over_filt" in s else "-"
            lines.append(f"| {case} ({n_seeds} seeds) | {name} | {col} | {by} | {f(s['rmse_m'])} | "
                         f"{f(s['shape_rmse_m'])} | {f(s['nees_per_axis'], 2)} | {s['rows']} | {s['wrong_cycles']} | {lf} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=sorted(CASES), default="default")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--bound", action="store_true", help="also the filtering bound over the live rows (slow)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    t0 = time.perf_counter()
    args = ([a.case] * len(seeds), seeds, [a.bound] * len(seeds))
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            out = list(ex.map(run_seed, *args))
    else:
        out = [run_seed(*x) for x in zip(*args)]
    summ = summarise(out)
    summ["wall_s"] = time.perf_counter() - t0
    print(table(a.case, len(seeds), summ))
    print(json.dumps(summ, indent=1))
    if a.json:
        meta = {"command": " ".join([os.path.basename(sys.executable), *sys.argv]),
                "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpus",
                "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        with open(a.json, "w") as fh:
            json.dump({"meta": meta, "summary": summ, "seeds": out}, fh, indent=1)


if __name__ == "__main__":
    main()
