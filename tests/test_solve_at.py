"""The estimate at each heartbeat (``solve(..., at="heartbeats")``, ``shoal solve --at heartbeats``).

* every heartbeat time has a row for every robot;
* live rows are causal: the rows at heartbeat ``h`` of the whole log equal those of the log cut just
  after ``h`` (same cycle grid), to a nanometre, and extrapolate the cycle the tracker holds then;
* smoothed rows at the cycle ends are the cycle output;
* the rows are about as close to the truth as the cycle rows (simulated log, truth interpolated);
* a bad ``--at`` is one error line from the CLI.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from shoal.cli import main
from shoal.eval.metrics import evaluate
from shoal.io.tables import Table, read_estimate
from shoal.sim import default_scenario, simulate
from shoal.solve import EXACT_HEADING_OPTIONS, Tracker, build_epochs, solve

ATOL_M = 1e-9          # 1 nanometre: positions and sigma of the two routes


@pytest.fixture(scope="module")
def mission():
    """Eight robots, 60 s, Method 1 data: 15 cycles, 120 heartbeats."""
    res = simulate(default_scenario().with_updates(swarm={"n_robots": 8}, duration_s=60.0), rng=3)
    hbs = list(res.heartbeats)
    return res, hbs, build_epochs(hbs)


@pytest.fixture(scope="module")
def live(mission):
    _, _, ep = mission
    return solve(ep, method="speed", clusters="off", estimate="live", at="heartbeats")


@pytest.fixture(scope="module")
def smoothed(mission):
    _, _, ep = mission
    return solve(ep, method="speed", clusters="off", live=False, at="heartbeats")


def _rows_at(table, t):
    m = np.abs(np.asarray(table["t"]) - t) <= 1e-12
    return {k: np.asarray(v)[m] for k, v in table.items()}


@pytest.mark.parametrize("which", ["live", "smoothed"])
def test_every_heartbeat_time_has_a_row_for_every_robot(mission, which, request):
    _, hbs, ep = mission
    sol = request.getfixturevalue(which)
    tab = sol.to_estimate_table()
    times = np.unique([h.t for h in hbs])
    assert np.array_equal(np.unique(tab["t"]), times)
    assert len(tab["t"]) == len(times) * len(ep.ids)
    for t in times[[0, len(times) // 2, -1]]:
        assert sorted(_rows_at(tab, t)["id"].tolist()) == ep.ids.tolist()
    # the cycles stay as they were beside the rows
    assert len(sol.to_estimate_table(cycles=True)["t"]) == len(sol.cycles) * len(ep.ids)
    assert any(c == "unique" for c in tab["status"])


def test_live_rows_at_a_heartbeat_equal_those_of_the_log_cut_just_after_it(mission, live):
    _, hbs, ep = mission
    times = np.unique(ep.hb_t)
    first = next(c.t for c in live.cycles if c.status == "unique")
    picks = set(np.random.default_rng(5).choice(len(times), size=2, replace=False).tolist())
    picks |= {0, int(np.searchsorted(times, first)), int(np.searchsorted(times, first)) + 1}
    whole = live.to_estimate_table()
    for q in sorted(picks):
        t = times[q]
        cut = build_epochs([h for h in hbs if h.t <= t], period_s=ep.period_s, start_s=ep.start_s)
        part = solve(cut, method="speed", clusters="off", estimate="live", at="heartbeats")
        a, b = _rows_at(whole, t), _rows_at(part.to_estimate_table(), t)
        ia = np.searchsorted(a["id"], b["id"])           # a cut need not have heard every robot yet
        assert np.array_equal(a["id"][ia], b["id"])
        assert list(a["status"][ia]) == list(b["status"]), t
        assert np.array_equal(a["candidates"][ia], b["candidates"])
        for col in ("north", "east", "sigma_north", "sigma_east", "down"):
            np.testing.assert_allclose(a[col][ia], b[col], rtol=0, atol=ATOL_M, err_msg=f"{col} at {t}")


def test_live_rows_extrapolate_the_cycle_the_tracker_holds_once_the_heartbeat_is_in(mission, live):
    """After ``push(h)`` the tracker's estimate is the cycle the live rows at ``h.t`` came from."""
    _, hbs, ep = mission
    tr = Tracker(method="speed", origin=int(ep.ids[0]), period_s=ep.period_s, start_s=ep.start_s,
                 ids=ep.ids.tolist())
    by_t = {round(r.t, 9): r for r in live.resampled}
    for h in sorted(hbs, key=lambda h: h.t):
        tr.push(h)
        held, row = tr.estimate(), by_t[round(h.t, 9)]
        assert row.cycle == (-1 if held is None else held.cycle)
        if held is not None:
            assert row.status == held.status
            c = live.cycles[row.cycle]
            np.testing.assert_allclose(c.positions, held.positions, rtol=0, atol=ATOL_M)


def test_smoothed_rows_at_the_cycle_ends_are_the_cycle_output(mission):
    _, _, ep = mission
    sol = solve(ep, method="speed", clusters="off", live=False)
    at = solve(ep, method="speed", clusters="off", live=False, at=sol.times)
    a, b = sol.to_estimate_table(), at.to_estimate_table()
    assert sorted(a) == sorted(b)
    for col in a:
        if a[col].dtype == object:
            assert list(a[col]) == list(b[col]), col
        else:
            np.testing.assert_array_equal(a[col], b[col], err_msg=col)


def test_smoothed_rows_between_cycle_ends_follow_the_track(mission, smoothed):
    """Between two committed cycle ends a row lies near the straight line between the nodes (tracks bend a little)."""
    _, _, ep = mission
    ct = smoothed.times
    for r in smoothed.resampled:
        j = int(np.searchsorted(ct, r.t))
        if not (0 < j < len(ct)) or r.status != "unique" or smoothed.cycles[j - 1].status != "unique":
            continue
        w = (r.t - ct[j - 1]) / (ct[j] - ct[j - 1])
        line = (1 - w) * smoothed.cycles[j - 1].positions + w * smoothed.cycles[j].positions
        assert np.nanmax(np.abs(r.positions - line)) < 0.5
        assert r.cycle == j and r.status == smoothed.cycles[j].status


@pytest.mark.parametrize("which, ratio", [("live", 1.6), ("smoothed", 1.2)])
def test_heartbeat_rows_are_about_as_close_to_the_truth_as_the_cycle_rows(mission, which, ratio, request):
    res, _, _ = mission
    sol = request.getfixturevalue(which)
    truth = Table(res.truth())
    per_hb = evaluate(Table(sol.to_estimate_table()), truth, outside="drop")
    per_cycle = evaluate(Table(sol.to_estimate_table(cycles=True)), truth, outside="drop")
    assert per_hb.n_committed > 5 * per_cycle.n_committed
    assert per_hb.wrong_commit_rate == 0.0
    assert per_hb.rmse_m < ratio * per_cycle.rmse_m, (per_hb.rmse_m, per_cycle.rmse_m)


def test_bad_at_is_named():
    from shoal.model import Heartbeat
    with pytest.raises(ValueError, match="'at' parameter of solve"):
        solve([Heartbeat(id=1, t=0.0, speed=0.0, heading=0.0)], method="speed", at="hourly")
    with pytest.raises(ValueError, match="'at' parameter of solve"):
        solve([Heartbeat(id=1, t=0.0, speed=0.0, heading=0.0)], method="speed", at=[])


def test_cli_writes_a_row_per_heartbeat_and_evaluates_it(tmp_path, capsys):
    from shoal.io.run import write_run

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=24.0), rng=3)
    write_run(res, tmp_path / "run")
    log, out = tmp_path / "run" / "heartbeats.jsonl", tmp_path / "est.csv"
    assert main(["solve", str(log), "--out", str(out), "--at", "heartbeats", "--no-sound-speed"]) == 0
    said = capsys.readouterr().out
    n_hb = len(np.unique([h.t for h in res.heartbeats]))
    assert f"{n_hb} heartbeat times x 5 robots" in said, said
    tab = read_estimate(out)
    assert len(tab["t"]) == 5 * n_hb
    assert main(["evaluate", str(out), "--truth", str(tmp_path / "run" / "truth.csv")]) == 0
    said = capsys.readouterr().out
    assert re.search(r"truth +interpolated linearly per robot", said), said


@pytest.mark.parametrize("args", [["--at", "hourly"], ["--at", "heartbeat"], ["--at", ""]])
def test_cli_bad_at_is_one_error_line(tmp_path, capsys, args):
    from shoal.io.run import write_run

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=12.0), rng=1)
    write_run(res, tmp_path / "run")
    rc = main(["solve", str(tmp_path / "run" / "heartbeats.jsonl"), "--out", str(tmp_path / "e.csv"),
               *args])
    err = capsys.readouterr().err
    assert rc != 0
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("shoal: error: --at must be"), err
    assert not (tmp_path / "e.csv").exists()


# ---------------------------------------------------------------------------------------- Method 2

#: a cheaper Method 2 multi-start (as tests/test_causal.py)
QUICK = dict(n_rotations=12, small_window_robots=0)


@pytest.fixture(scope="module")
def heading_log():
    """Five robots on straight tracks, no speed logs (Method 2 recovers the speeds), and its truth table."""
    from dataclasses import replace

    from shoal.solve import exact_log

    P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [8.0, -10.0]])
    Z = np.array([10.0, 14.0, 8.0, 20.0, 15.0])
    V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.0, -0.5]])
    hbs, truth = exact_log(P0, V, Z, n_cycles=5, range_noise_m=0.02, rng=2)
    hbs = [replace(h, speed=None) for h in hbs]
    tg = np.arange(0.0, 25.0, 0.2)
    P = np.array([truth(t) for t in tg]).reshape(-1, 2)
    table = Table({"t": np.repeat(tg, 5), "id": np.tile(np.arange(1, 6), len(tg)), "north": P[:, 0],
                   "east": P[:, 1], "down": np.zeros(len(P))})
    return hbs, build_epochs(hbs), table


def test_method_2_window_rows_between_cycles_follow_the_recovered_speeds(heading_log):
    hbs, ep, truth = heading_log
    sol = solve(ep, method="heading", estimate="window", live=False, at="heartbeats", **EXACT_HEADING_OPTIONS, **QUICK)
    assert "speed_mps" in sol.to_estimate_table()
    per_hb = evaluate(Table(sol.to_estimate_table()), truth)
    per_cycle = evaluate(Table(sol.to_estimate_table(cycles=True)), truth)
    assert per_hb.n_committed > 3 * per_cycle.n_committed
    assert per_hb.rmse_m < 1.2 * per_cycle.rmse_m, (per_hb.rmse_m, per_cycle.rmse_m)


def test_method_2_live_rows_are_causal(heading_log):
    hbs, ep, _ = heading_log
    kw = dict(method="heading", estimate="live", at="heartbeats", **EXACT_HEADING_OPTIONS, **QUICK)
    # "the whole log": its first four cycles, enough to commit and solve a cycle after that (whose
    # recovered speeds the rows before it must not read)
    whole = solve(build_epochs([h for h in hbs if h.t < ep.boundaries[4]], period_s=ep.period_s,
                               start_s=ep.start_s), **kw)
    k = whole.first_unique_cycle
    assert k is not None and k + 1 < len(whole.cycles), whole.status
    times = np.unique(ep.hb_t)
    t = times[int(np.searchsorted(times, whole.cycles[k].t)) + 1]   # the speeds recovered by then, not later
    cut = build_epochs([h for h in hbs if h.t <= t], period_s=ep.period_s, start_s=ep.start_s)
    a, b = _rows_at(whole.to_estimate_table(), t), _rows_at(solve(cut, **kw).to_estimate_table(), t)
    assert list(a["status"]) == list(b["status"]) and "unique" in list(a["status"])
    for col in ("north", "east", "sigma_north", "sigma_east", "speed_mps"):
        np.testing.assert_allclose(a[col], b[col], rtol=0, atol=ATOL_M, err_msg=col)
