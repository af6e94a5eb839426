"""Real UWB ranges between three moving ground robots (the MURP data set) through shoal.

The MURP data (Fishberg, Quiter and How, IEEE RA-L 2024; github.com/mit-acl/murp-datasets)
are 22 trials of three ground robots in a 12 m x 12 m motion-capture room, each
robot carrying six UWB antennas; ``datasets/parsed/NN/`` holds, per trial and
per ordered pair of robots (``base-i_targ-j``), one row a second: the mean of
every antenna-pair range over that second and both robots' motion-capture
poses.  The repository states no licence, so shoal ships none of it: clone it
and point this script at a trial folder::

    git clone https://github.com/mit-acl/murp-datasets
    python examples/real/murp_to_shoal.py murp-datasets/datasets/parsed/16 --out runs/murp16

What is measured and what is derived from the motion capture (a genie):

* **ranges -- measured.**  Robot ``i``'s range to ``j`` at second ``t`` is the
  median of the 36 antenna-pair UWB ranges of the ``base-i_targ-j`` file (the
  median, not the file's mean ``r``, so that one antenna pair in non-line-of-sight
  does not drag it); both ends report it, as a two-way range.  The antennas sit
  around each robot's centre, so a range is not exactly the distance between
  the two motion-capture centres: against those it is biased by -0.12 to
  +0.17 m depending on the pair, with 0.03-0.11 m of scatter (printed by
  step 2).  Nothing corrects it.  ``--genie-ranges SIGMA`` replaces every
  range by the motion-capture distance plus ``N(0, SIGMA)``: a control, with
  the robots' real motion, that tells the data's part from the solver's.
* **heading -- genie with compass noise.**  The robots logged no compass: the
  heading is the motion-capture yaw turned to a compass heading (clockwise
  from north, north = the room's x axis, east = -y), plus a per-robot bias
  (std ``--compass-bias-std-deg``, 0.5 deg) and a per-sample error (std
  ``--compass-noise-deg``, 2 deg): shoal's simulator defaults for a cheap
  AUV compass.  The robots drive along their yaw (course over ground within
  2-4 deg of it, median), mostly forward; while one reverses (robot 2 for
  50-128 s of trials 14, 15 and 19) the heading is turned by 180 deg, since
  shoal's speed is along the heading and never negative.  The sign is what
  wheel odometry would tell; here it comes from the motion capture.
* **speed -- genie with log noise.**  No wheel odometry in the data: the speed
  is the horizontal motion-capture displacement over the neighbouring seconds
  (central difference), times ``1 + N(0, --speed-noise-frac)`` (3 %).
* **depth -- genie with sensor noise.**  Down = 2.0 m minus the height of the
  motion-capture centre (a plane 2 m above the floor, so that depths are
  positive), plus ``N(0, --depth-noise-m)`` (0.05 m).
* **truth** -- the motion-capture centres in the same frame, every second.

The story, in numbered steps:

1. read the six pair files of one trial;
2. write shoal's two-file CSV (ranges, navigation) and the truth table, and
   print the ranges' error against the motion-capture distances;
3. ``shoal import`` them into a heartbeat log (``--period 4``: one heartbeat
   per robot every 4 s, the ranges in between carried by the next), and
   print how far the solver's dead reckoning from those heartbeats drifts in
   a cycle, beside the same from every navigation row;
4. ``shoal solve`` it (Method 1, the origin robot 1 at the centre), once for
   each estimate (``smoothed``, ``window``, ``live``), timed;
5. ``shoal evaluate`` each against the truth and write ``figures.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

#: The antenna pairs of each file: ``<base antenna>_<target antenna>``, 1..6 each.
ANTENNA_PAIRS = [f"{i}_{j}" for i in range(1, 7) for j in range(1, 7)]

#: Height of the reference plane above the motion-capture floor (m): ``down = PLANE_M - z``.
PLANE_M = 2.0

ESTIMATES = ("smoothed", "window", "live")

#: The figures of ``shoal evaluate --json`` kept in ``figures.json``.
SCORES = ("n_rows", "n_committed", "committed_fraction", "rmse_m", "p95_m", "max_error_m",
          "wrong_commit_rate", "time_to_unique_s")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trial", type=Path, help="a trial folder of the data set, e.g. murp-datasets/datasets/parsed/16")
    ap.add_argument("--out", type=Path, default=Path("murp-out"), help="output folder")
    ap.add_argument("--seed", type=int, default=1, help="seed of the compass, speed and depth noise (default 1)")
    ap.add_argument("--compass-noise-deg", type=float, default=2.0, help="compass error per sample, std (deg)")
    ap.add_argument("--compass-bias-std-deg", type=float, default=0.5, help="compass bias per robot, std (deg)")
    ap.add_argument("--speed-noise-frac", type=float, default=0.03, help="speed error, std as a fraction")
    ap.add_argument("--depth-noise-m", type=float, default=0.05, help="depth error per sample, std (m)")
    ap.add_argument("--period", type=float, default=4.0,
                    help="shoal import --period: one heartbeat per robot every PERIOD s, the ranges in between "
                         "carried by the next (default 4, the solver's default cycle); 0: one per second")
    ap.add_argument("--genie-ranges", type=float, default=None, metavar="SIGMA",
                    help="control: ranges = motion-capture distance + N(0, SIGMA) (m) instead of the UWB ranges")
    ap.add_argument("--method", default="speed", help="shoal solve --method (default speed)")
    ap.add_argument("--threshold", type=float, default=1.0,
                    help="a committed position off by more than this (m) is a wrong commit (default 1, "
                         "shoal evaluate's)")
    ap.add_argument("--no-run", action="store_true", help="only convert (steps 1-2)")
    return ap.parse_args(argv)


def _number(text: str) -> float:
    """A CSV cell as a float; an empty cell is NaN."""
    return float(text) if text.strip() else float("nan")


def read_trial(folder: Path) -> tuple[dict, dict]:
    """Read the ``*_base-i_targ-j_win-1_step-1.csv`` files of one trial folder.

    Parameters
    ----------
    folder : Path
        ``datasets/parsed/NN`` of the data set.

    Returns
    -------
    pairs : dict
        ``(i, j) -> (t, r)``: times (s) and the median antenna-pair range (m) of
        robot ``i`` to robot ``j``, NaN where every antenna pair is empty.
    poses : dict
        ``i -> (t, x, y, z, yaw)``: the motion-capture pose of robot ``i``
        (m, room frame, z up; yaw in deg counter-clockwise from x).

    Raises
    ------
    FileNotFoundError
        When the folder holds no pair file.
    """
    files = sorted(folder.glob("*_base-*_targ-*_win-1_step-1.csv"))
    if not files:
        raise FileNotFoundError(f"{folder}: no *_base-i_targ-j_win-1_step-1.csv file (a MURP trial folder?)")
    pairs, poses = {}, {}
    for f in files:
        name = f.stem.split("_")
        i, j = int(name[1].split("-")[1]), int(name[2].split("-")[1])
        with f.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        t = np.array([_number(r["t"]) for r in rows])
        ant = np.array([[_number(r[k]) for k in ANTENNA_PAIRS] for r in rows])
        with np.errstate(all="ignore"):
            ok = ~np.isnan(ant).all(axis=1)
            r = np.full(len(t), np.nan)
            r[ok] = np.nanmedian(ant[ok], axis=1)
        pairs[(i, j)] = (t, r)
        for who, rid in (("A", i), ("B", j)):
            if rid not in poses:
                poses[rid] = tuple([t] + [np.array([_number(row[f"{who}_{k}"]) for row in rows])
                                          for k in ("x", "y", "z", "yaw")])
    return pairs, poses


def write_csvs(pairs: dict, poses: dict, out: Path, args: argparse.Namespace) -> dict:
    """Write ``ranges.csv``, ``nav.csv`` and ``truth.csv`` (shoal's CSV import and truth table).

    Returns
    -------
    dict
        Per ordered pair, the ranges' error against the motion-capture
        distance between the two robots' centres: mean and std (m).
    """
    rng = np.random.default_rng(args.seed)
    out.mkdir(parents=True, exist_ok=True)
    ned = {}
    for rid, (t, x, y, z, yaw) in sorted(poses.items()):
        ned[rid] = (t, x, -y, PLANE_M - z, yaw)
    with (out / "truth.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "id", "north", "east", "down"])
        for rid, (t, n, e, d, _) in ned.items():
            for k in range(len(t)):
                if np.isfinite([n[k], e[k], d[k]]).all():
                    w.writerow([f"{t[k]:.3f}", rid, f"{n[k]:.4f}", f"{e[k]:.4f}", f"{d[k]:.4f}"])
    with (out / "nav.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "id", "heading", "depth", "speed"])
        for rid, (t, n, e, d, yaw) in ned.items():
            bias = rng.normal(0.0, args.compass_bias_std_deg)
            vn, ve = np.gradient(n, t), np.gradient(e, t)
            compass = -yaw + bias + rng.normal(0.0, args.compass_noise_deg, len(t))
            # shoal's speed is >= 0 along the heading: reversing, the robot moves against its compass
            reversing = vn * np.cos(np.deg2rad(-yaw)) + ve * np.sin(np.deg2rad(-yaw)) < 0.0
            heading = np.round((compass + 180.0 * reversing) % 360.0, 2) % 360.0
            speed = np.hypot(vn, ve) * (1.0 + rng.normal(0.0, args.speed_noise_frac, len(t)))
            depth = d + rng.normal(0.0, args.depth_noise_m, len(t))
            for k in range(len(t)):
                if np.isfinite([heading[k], speed[k], depth[k]]).all():
                    w.writerow([f"{t[k]:.3f}", rid, f"{heading[k]:.2f}", f"{max(depth[k], 0.0):.3f}",
                                f"{max(speed[k], 0.0):.3f}"])
    errors = {}
    with (out / "ranges.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "id", "neighbour", "r"])
        for (i, j), (t, r) in sorted(pairs.items()):
            ti, ni, ei, di, _ = ned[i]
            tj, nj, ej, dj, _ = ned[j]
            dist = np.sqrt((np.interp(t, tj, nj) - np.interp(t, ti, ni)) ** 2
                           + (np.interp(t, tj, ej) - np.interp(t, ti, ei)) ** 2
                           + (np.interp(t, tj, dj) - np.interp(t, ti, di)) ** 2)
            if args.genie_ranges is not None:
                r = dist + rng.normal(0.0, args.genie_ranges, len(t))
            err = r - dist
            errors[f"{i}-{j}"] = {"mean_m": round(float(np.nanmean(err)), 3), "std_m": round(float(np.nanstd(err)), 3)}
            for k in range(len(t)):
                if np.isfinite(r[k]) and r[k] >= 0.0:
                    w.writerow([f"{t[k]:.3f}", i, j, f"{r[k]:.4f}"])
    return errors


def dead_reckoning_error(heartbeats, truth_csv: Path, step_s: float) -> dict:
    """RMS error (m) of each robot's dead reckoning over ``step_s``, as the solver integrates it.

    The solver's own dead reckoning (:meth:`shoal.solve.epochs.Epochs.dead_reckon`:
    speed along heading, both interpolated between heartbeats) over every
    ``step_s`` seconds of the truth table, against the motion-capture
    displacement.
    """
    import shoal
    from shoal.solve.epochs import build_epochs

    ep = build_epochs(heartbeats)
    truth = shoal.read_truth(truth_csv)
    ids, t = np.asarray(truth["id"]), np.asarray(truth["t"])
    out = {}
    for rid in ep.ids:
        sel = ids == rid
        tt, pos = t[sel], np.column_stack([np.asarray(truth["north"])[sel], np.asarray(truth["east"])[sel]])
        t0 = tt[tt + step_s <= tt[-1]]
        true = np.column_stack([np.interp(t0 + step_s, tt, pos[:, c]) - np.interp(t0, tt, pos[:, c]) for c in (0, 1)])
        k = np.full(len(t0), ep.index_of(int(rid)))
        dr = ep.dead_reckon(k, t0 + step_s) - ep.dead_reckon(k, t0)
        out[int(rid)] = round(float(np.sqrt(np.nanmean(np.sum((dr - true) ** 2, axis=1)))), 3)
    return out


def shoal(*args: str) -> str:
    """Run one ``shoal`` command in this interpreter; its output, or SystemExit with its error."""
    cmd = [sys.executable, "-m", "shoal", *args]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[2:])} failed:\n{p.stdout}{p.stderr}")
    return p.stdout


def main(argv=None) -> dict:
    args = parse_args(argv)
    out = args.out

    # 1. The six pair files of one trial.
    pairs, poses = read_trial(args.trial)
    duration_s = max(float(np.nanmax(p[0])) - float(np.nanmin(p[0])) for p in poses.values())
    print(f"1. {args.trial}: robots {sorted(poses)}, {len(pairs)} ordered pairs, {duration_s:.0f} s")

    # 2. shoal's CSV tables and the truth.
    errors = write_csvs(pairs, poses, out, args)
    print("2. ranges - motion-capture distance (m), per pair:",
          ", ".join(f"{k} {v['mean_m']:+.3f} +/- {v['std_m']:.3f}" for k, v in errors.items()))
    figures = {"trial": str(args.trial), "duration_s": duration_s, "range_error": errors,
               "noise": {"compass_noise_deg": args.compass_noise_deg, "compass_bias_std_deg": args.compass_bias_std_deg,
                         "speed_noise_frac": args.speed_noise_frac, "depth_noise_m": args.depth_noise_m,
                         "seed": args.seed}, "period_s": args.period, "genie_ranges_m": args.genie_ranges,
               "method": args.method, "threshold_m": args.threshold}
    if args.no_run:
        return figures

    # 3. Import.
    log = out / "heartbeats.jsonl"
    period = ["--period", str(args.period)] if args.period > 0 else []
    shoal("import", str(out / "ranges.csv"), "--from", "csv", "--nav", str(out / "nav.csv"), "--out", str(log), *period)
    print(f"3. shoal import -> {log}")
    import shoal as _shoal

    step = args.period if args.period > 0 else 4.0
    dr = {"heartbeats": dead_reckoning_error(_shoal.read_log(log).heartbeats, out / "truth.csv", step),
          "every_row": dead_reckoning_error(_shoal.read_csv_log(out / "ranges.csv", out / "nav.csv"),
                                            out / "truth.csv", step)}
    figures["dead_reckoning_rms_m"] = {"over_s": step, **dr}
    print(f"3. dead reckoning error over {step:g} s (m rms, per robot), from the heartbeats: "
          + ", ".join(f"{k} {v:.2f}" for k, v in dr["heartbeats"].items())
          + "; from every navigation row: " + ", ".join(f"{k} {v:.2f}" for k, v in dr["every_row"].items()))

    # 4-5. Solve each estimate, timed, and score it.
    for est in ESTIMATES:
        est_csv = out / f"est_{est}.csv"
        t0 = time.perf_counter()
        said = shoal("solve", str(log), "--method", args.method, "--estimate", est, "--out", str(est_csv))
        wall = time.perf_counter() - t0
        score = json.loads(shoal("evaluate", str(est_csv), "--truth", str(out / "truth.csv"),
                                 "--threshold", str(args.threshold), "--json"))
        score = {k: score[k] for k in SCORES}
        score["solve_wall_s"] = round(wall, 2)
        score["solve_says"] = said.strip().splitlines()[-1].split("; ", 1)[-1]
        figures[est] = score
        print(f"4. {est}: solve {wall:.1f} s for {duration_s:.0f} s of log; " + json.dumps(score))
    (out / "figures.json").write_text(json.dumps(figures, indent=2) + "\n")
    print(f"5. figures -> {out / 'figures.json'}")
    return figures


if __name__ == "__main__":
    main()
