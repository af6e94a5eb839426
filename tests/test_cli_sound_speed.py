"""``shoal solve --online-scale/--no-online-scale``: the on-board (causal) sound-speed scale from the shell.

The flag must reach Method 1 whichever way the CLI runs it (``--method speed``,
``--method auto`` that picks it, the merged-swarm path of a wide swarm), the
printed line and the ``--summary`` JSON must report what the solver applied,
and Method 2 must say that it does not apply instead of failing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from shoal.cli import main
from shoal.io.log import write_log
from shoal.io.tables import read_estimate, write_estimate

WATER_MPS = 1515.0     # 1 % faster than the 1500 m/s the robots assume: ranges 1 % short


@pytest.fixture(scope="module")
def fast_water(tmp_path_factory):
    """20 robots, 40 s (10 cycles), water at a constant 1515 m/s: the on-board scale is applied early."""
    from shoal.sim import default_scenario, simulate

    d = tmp_path_factory.mktemp("fast_water")
    sc = default_scenario().with_updates(swarm={"n_robots": 20}, duration_s=40.0,
                                         acoustics={"sound_speed_model": "constant",
                                                    "sound_speed_mps": WATER_MPS})
    res = simulate(sc, rng=3)
    write_log(d / "log.jsonl", res.heartbeats)
    return d, res


def _solve(d, name, *extra):
    out, summ = d / f"{name}.csv", d / f"{name}.json"
    rc = main(["solve", str(d / "log.jsonl"), "--out", str(out), "--summary", str(summ), *extra])
    return rc, out, json.loads(summ.read_text())


def test_no_online_scale_keeps_the_assumed_sound_speed_and_the_default_applies_the_estimate(fast_water, capsys):
    d, res = fast_water
    rc_on, est_on, on = _solve(d, "on")                       # default: --method auto, online scale on
    out_on = capsys.readouterr().out
    rc_off, est_off, off = _solve(d, "off", "--no-online-scale")
    out_off = capsys.readouterr().out
    assert rc_on == rc_off == 0
    assert on["method"] == off["method"] == "auto (speed)"
    n = on["cycles"]
    assert len(on["online_range_scale"]) == len(off["online_range_scale"]) == n

    # off: no cycle carries an on-board scale, every range as logged
    assert off["online_scale"] is False and off["online_range_scale"] == [None] * n
    assert "on-board sound speed: off (--no-online-scale)" in out_off

    # on: the applied scale moves from 1.0 to about the water's 1.01, causally (an earlier cycle's estimate)
    board = on["online_range_scale"]
    assert on["online_scale"] is True and all(r is not None for r in board)
    assert board[0]["applied"] == 1.0 and board[0]["estimate"] is None and board[0]["std"] is None
    applied = [r["applied"] for r in board]
    first = next(i for i, a in enumerate(applied) if a != 1.0)
    assert applied[first] == board[first - 1]["estimate"]
    last = board[-1]
    true_k = WATER_MPS / 1500.0
    assert abs(last["applied"] - true_k) < 3e-3 and abs(last["estimate"] - true_k) < max(4 * last["std"], 2e-3)
    assert 0 < last["std"] < 1e-3
    line = next(s for s in out_on.splitlines() if s.startswith("on-board sound speed:"))
    assert f"range scale {last['estimate']:.5f} +- {last['std']:.5f} at the last cycle" in line
    assert f"x {last['applied']:.5f} (applied from cycle {first + 1} of {len(board)})" in line

    # and it changes the estimate: the off positions are shrunk by the short ranges
    a, b = read_estimate(est_on), read_estimate(est_off)
    assert np.array_equal(a["id"], b["id"]) and not np.allclose(a["north"], b["north"], equal_nan=True)
    # the post-hoc estimate is still printed beside it (--sound-speed, on by default)
    assert "sound speed: range scale" in out_on and "sound speed: range scale" in out_off


def test_the_cli_gives_the_library_solution_with_and_without_the_online_scale(fast_water, tmp_path, capsys):
    # the CLI passes the flag to shoal.solve, whose "auto" hands it to Method 1 when it picks it:
    # each CLI estimate must be exactly the library's with the same option, and off must differ from on
    from shoal.io.ingest import load_heartbeats
    from shoal.solve import solve

    d, _ = fast_water
    hbs = load_heartbeats(d / "log.jsonl").heartbeats      # what the CLI solves: the log as read and screened
    got = {}
    for args, kw in (([], {"method": "auto"}),
                     (["--no-online-scale"], {"method": "auto", "online_scale": False}),
                     (["--method", "speed", "--no-online-scale"], {"method": "speed", "online_scale": False})):
        out = tmp_path / "cli.csv"
        assert main(["solve", str(d / "log.jsonl"), "--out", str(out), "--no-sound-speed", *args]) == 0
        lib = tmp_path / "lib.csv"
        write_estimate(lib, solve(hbs, **kw).to_estimate_table())
        assert out.read_bytes() == lib.read_bytes(), args
        got[tuple(args)] = out.read_bytes()
    assert got[()] != got[("--no-online-scale",)]          # the option reached Method 1 through auto
    assert got[("--no-online-scale",)] == got[("--method", "speed", "--no-online-scale")]
    capsys.readouterr()


def test_the_flag_reaches_the_merged_swarm_path(tmp_path, capsys):
    # a swarm wider than the acoustic range: shoal.solve takes the merged-constellations path
    from shoal.sim import default_scenario, simulate
    from shoal.solve import build_epochs
    from shoal.solve.constellations import needs_clusters

    sc = default_scenario().with_updates(
        swarm={"n_robots": 30, "cluster_radius_m": 45.0, "min_separation_m": 5.0}, duration_s=28.0,
        motion={"swarm_radius_m": 45.0, "wander_dps": 4.0}, acoustics={"max_range_m": 40.0})
    res = simulate(sc, rng=11)
    assert needs_clusters(build_epochs(res.heartbeats), 0)
    write_log(tmp_path / "log.jsonl", res.heartbeats)
    rc_on, _, on = _solve(tmp_path, "on", "--no-sound-speed")
    rc_off, _, off = _solve(tmp_path, "off", "--no-sound-speed", "--no-online-scale")
    capsys.readouterr()
    assert rc_on == rc_off == 0 and on["method"] == "auto (speed)"
    assert off["online_range_scale"] == [None] * off["cycles"]
    assert all(r is not None for r in on["online_range_scale"])
    assert np.isfinite(on["online_range_scale"][-1]["estimate"])


def test_method_2_says_the_online_scale_does_not_apply(tmp_path, capsys):
    from shoal.sim import default_scenario, simulate

    sc = default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=6.0)
    write_log(tmp_path / "log.jsonl", simulate(sc, rng=3).heartbeats)
    rc, _, rec = _solve(tmp_path, "m2", "--method", "heading", "--no-online-scale", "--no-sound-speed")
    out = capsys.readouterr().out
    assert rc == 0
    assert "on-board sound speed: does not apply to Method 2 (heading: no speed log); --no-online-scale ignored" \
        in out
    assert rec["online_scale"] is None and rec["online_range_scale"] is None


def test_before_a_first_block_the_line_says_no_estimate_yet(tmp_path, capsys):
    from shoal.sim import default_scenario, simulate

    sc = default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=10.0)
    write_log(tmp_path / "log.jsonl", simulate(sc, rng=3).heartbeats)
    rc, _, rec = _solve(tmp_path, "m1", "--method", "speed", "--no-sound-speed")
    out = capsys.readouterr().out
    assert rc == 0 and "unique" not in rec["status"]       # nothing committed: no block measured
    assert "on-board sound speed: no estimate by the last cycle" in out
    assert all(r == {"estimate": None, "std": None, "applied": 1.0} for r in rec["online_range_scale"])


def test_help_tells_the_two_sound_speed_estimates_apart():
    import typer

    from shoal.cli import app

    cmd = typer.main.get_command(app).commands["solve"]
    helps = {name: p.help for p in cmd.params for name in (*p.opts, *p.secondary_opts)}
    assert "--online-scale" in helps and "--no-online-scale" in helps
    assert helps["--online-scale"].startswith("On board, causal") and "Method 2" in helps["--online-scale"]
    assert helps["--sound-speed"].startswith("Post-hoc") and helps["--correct-sound-speed"].startswith("Post-hoc")
    assert "On board" in cmd.help and "Post-hoc" in cmd.help
