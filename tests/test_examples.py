"""Every script in examples/ runs, on a small swarm, and does what its story says."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

import shoal

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: Committed positions of these small runs are within this of the truth (m); the solver gets ~0.1-0.3 m.
RMSE_OK_M = 0.6


def _load(name: str):
    """The example module ``examples/<name>.py`` (examples/ is not a package; ``name`` may hold a folder)."""
    spec = importlib.util.spec_from_file_location(f"example_{name.replace('/', '_')}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _steps(text: str) -> list[int]:
    return [int(m) for m in re.findall(r"^(\d+)\. ", text, flags=re.M)]


def test_every_example_script_has_main_and_a_test_here():
    """An example without a smoke test rots: each examples/*.py has main() and is named in this file."""
    this = Path(__file__).read_text(encoding="utf-8")
    scripts = sorted(p.relative_to(EXAMPLES).with_suffix("").as_posix() for p in EXAMPLES.rglob("*.py"))
    assert scripts, "no example scripts"
    for name in scripts:
        assert callable(getattr(_load(name), "main", None)), f"examples/{name}.py has no main()"
        assert f'_load("{name}")' in this, f"examples/{name}.py has no smoke test in tests/test_examples.py"


def test_simulate_solve_plot(tmp_path, capsys):
    out = tmp_path / "run"
    assert _load("simulate_solve_plot").main(["--robots", "6", "--duration", "40", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert _steps(text) == [1, 2, 3, 4, 5, 6]
    assert "unique (committed)" in text                    # the story reaches a committed configuration
    # the files it says it wrote, and an estimate that matches the truth
    est = shoal.read_estimate(out / "estimate.csv")
    truth = shoal.read_truth(out / "truth.csv")
    assert shoal.validate_log(out / "heartbeats.jsonl").ok
    ev = shoal.evaluate(est, truth, origin=int(np.min(est["id"])), outside="drop")
    assert ev.committed_fraction > 0 and ev.rmse_m < RMSE_OK_M and ev.wrong_commit_rate == 0
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "6. figure skipped (matplotlib is not installed" in text
    else:
        assert (out / "configuration.png").read_bytes()[:4] == b"\x89PNG"


def test_own_log(tmp_path, capsys):
    out = tmp_path / "own"
    assert _load("own_log").main(["--robots", "6", "--cycles", "10", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert _steps(text) == [1, 2, 3, 4, 5, 6]
    # the hand-written log is valid, every heartbeat of it read
    check = shoal.validate_log(out / "heartbeats.jsonl")
    assert check.ok and len(check.heartbeats) == 6 * 10
    # the broken copy is reported with file, line and field
    assert re.search(r"broken\.jsonl line 4: ranges\[0\]\.r: .*-3\.1 m", text)
    # the estimate has committed rows, close to the made-up robots' tracks
    est = shoal.read_estimate(out / "estimate.csv")
    assert (np.asarray(est["status"]) == "unique").any()
    rmse = float(re.search(r"RMSE ([0-9.]+) m over (\d+) robot-cycles", text).group(1))
    assert rmse < RMSE_OK_M


def test_own_log_heartbeats_follow_the_design_format(tmp_path):
    """The exported lines are the documented heartbeat: id, t, depth, heading, speed, ranges [{id, r, t}]."""
    import json

    mod = _load("own_log")
    nav, pings = mod.vehicle_logs(4, 3, np.random.default_rng(0))
    path = tmp_path / "hb.jsonl"
    assert mod.export_heartbeats(nav, pings, path, n_robots=4, n_cycles=3) == 12
    rows = [json.loads(x) for x in path.read_text(encoding="utf-8").splitlines()]
    assert {tuple(sorted(r)) for r in rows} == {("depth", "heading", "id", "ranges", "speed", "t")}
    later = [r for r in rows if r["t"] >= 4.0]
    assert later and all(len(r["ranges"]) == 3 for r in later)     # each hears the 3 others every cycle
    assert all(0.0 <= r["heading"] < 360.0 for r in rows)
    # a range is the distance between the two robots when the sender's ping left
    r0 = later[0]
    for rg in r0["ranges"]:
        i, j, t = rg["id"], r0["id"], rg["t"]
        p = [np.array([np.interp(t, nav["t"], nav[k][c]) for c in ("north", "east", "depth")]) for k in (i, j)]
        assert rg["r"] == pytest.approx(np.linalg.norm(p[0] - p[1]), abs=0.3)   # 0.05 m noise, 6 sigma


def test_live_tracker(capsys):
    out = _load("live_tracker").main(["--robots", "8", "--seconds", "64", "--seed", "3"])
    text = capsys.readouterr().out
    assert _steps(text)[0] == 1 and {2, 3, 4} <= set(_steps(text))
    assert "3. restarted from a" in text and "4. live estimate" in text
    assert out["cycles"] >= 10 and out["committed"] >= 1 and out["rmse_m"] < 2.0


def _murp_trial(folder: Path, duration_s: int = 30) -> dict:
    """Write a made-up trial in the MURP data set's parsed layout; return the robots' tracks.

    Robot 1 stands at the room's centre (yaw 10 deg), robot 2 drives along +x at
    0.4 m/s (yaw 0), robot 3 backwards along +y at 0.3 m/s (yaw -90,
    counter-clockwise from x, z up: facing -y).  Each antenna pair's range is the centre distance plus 1 cm per
    antenna index, antenna pair 1_1 reads 2 m long (a reflection) and 6_6 is empty.
    """
    t = np.arange(duration_s + 1, dtype=float)
    one = np.ones_like(t)
    tracks = {1: (0 * t, 0 * t, 1.75 * one, 10.0 * one),
              2: (3.0 + 0.4 * t, 0 * t, 0.5 * one, 0 * t),
              3: (-3.0 * one, -4.0 + 0.3 * t, 0.5 * one, -90.0 * one)}
    antennas = [f"{a}_{b}" for a in range(1, 7) for b in range(1, 7)]
    folder.mkdir(parents=True)
    for i in tracks:
        for j in tracks:
            if i == j:
                continue
            pi, pj = (np.array(tracks[k][:3]) for k in (i, j))
            d = np.linalg.norm(pj - pi, axis=0)
            cols = ["t"] + [f"{w}_{k}" for w in "AB" for k in ("x", "y", "z", "roll", "pitch", "yaw")] + antennas
            lines = [",".join(cols)]
            for k in range(len(t)):
                pose = [tracks[i][0][k], tracks[i][1][k], tracks[i][2][k], 0, 0, tracks[i][3][k],
                        tracks[j][0][k], tracks[j][1][k], tracks[j][2][k], 0, 0, tracks[j][3][k]]
                ranges = [d[k] + 0.01 * (n % 7 - 3) for n in range(36)]
                ranges[0] += 2.0
                cells = [f"{t[k]:.1f}"] + [f"{v:.6f}" for v in pose + ranges]
                cells[-1] = ""
                lines.append(",".join(cells))
            (folder / f"99_base-{i}_targ-{j}_win-1_step-1.csv").write_text("\n".join(lines) + "\n")
    return tracks


def test_murp_to_shoal_frames_and_ranges(tmp_path, capsys):
    """The MURP converter's compass, speed, depth and truth follow shoal's frame; a range is the antennas' median.

    Made-up files in the data set's layout (its repository states no licence,
    so none of it is shipped): noise off, every figure is known exactly.
    """
    mod = _load("real/murp_to_shoal")
    _murp_trial(tmp_path / "99")
    out = tmp_path / "out"
    quiet = ["--compass-noise-deg", "0", "--compass-bias-std-deg", "0", "--speed-noise-frac", "0",
             "--depth-noise-m", "0", "--no-run"]
    figures = mod.main([str(tmp_path / "99"), "--out", str(out), *quiet])
    assert _steps(capsys.readouterr().out) == [1, 2]
    nav = np.genfromtxt(out / "nav.csv", delimiter=",", names=True)
    atol_deg, atol_mps, atol_m = 0.01, 1e-3, 1e-3
    for rid, heading, speed, depth in ((1, 350.0, 0.0, 0.25), (2, 0.0, 0.4, 1.5), (3, 270.0, 0.3, 1.5)):
        row = nav[nav["id"] == rid]
        assert len(row) == 31
        assert np.allclose(row["heading"], heading, atol=atol_deg)     # +y is west (east = -y), reversing or not
        assert np.allclose(row["speed"], speed, atol=atol_mps)
        assert np.allclose(row["depth"], depth, atol=atol_m)            # down = 2 m - z
    truth = shoal.read_truth(out / "truth.csv")
    east3 = np.asarray(truth["east"])[np.asarray(truth["id"]) == 3]
    assert east3[0] == pytest.approx(4.0) and east3[-1] == pytest.approx(4.0 - 9.0)
    # the median of the antenna pairs ignores the 2 m reflection and the empty cell
    assert all(abs(e["mean_m"]) < 0.006 and e["std_m"] < 1e-3 for e in figures["range_error"].values())
    # and the tables import: one heartbeat per robot every 4 s, every range kept
    log = tmp_path / "hb.jsonl"
    from shoal.cli import main

    assert main(["import", str(out / "ranges.csv"), "--from", "csv", "--nav", str(out / "nav.csv"),
                 "--period", "4", "--out", str(log)]) == 0
    hbs = shoal.read_log(log)
    hbs = getattr(hbs, "heartbeats", hbs)
    assert sum(len(h.ranges) for h in hbs) == 6 * 31
    assert {h.id for h in hbs} == {1, 2, 3}
