"""``shoal evaluate`` and ``shoal compare`` end to end on a small simulated run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shoal.cli import main
from shoal.io.log import write_log
from shoal.io.tables import read_truth, write_estimate, write_truth

NOISE_M = 0.2
SEED = 3


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from shoal.sim import default_scenario, simulate

    d = tmp_path_factory.mktemp("run")
    sc = default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=24.0)
    res = simulate(sc, rng=SEED)
    write_log(d / "log.jsonl", res.heartbeats)
    write_truth(d / "truth.csv", res.truth())
    truth = read_truth(d / "truth.csv")
    # An estimate: truth relative to robot 1 at each cycle + noise; unresolved first cycle.
    rng = np.random.default_rng(SEED)
    ids = np.unique(truth["id"])
    rows = {k: [] for k in ("t", "id", "north", "east", "down", "status", "candidates")}
    for k, t in enumerate(np.arange(2.0, 22.0, 4.0)):
        pos = {}
        for i in ids:
            sel = truth["id"] == i
            pos[i] = np.array([np.interp(t, truth["t"][sel], truth[c][sel]) for c in ("north", "east", "down")])
        for i in ids:
            rel = pos[i][:2] - pos[ids[0]][:2]
            if i != ids[0]:
                rel = rel + rng.normal(0, NOISE_M, 2)
            rows["t"].append(t); rows["id"].append(int(i)); rows["north"].append(rel[0])
            rows["east"].append(rel[1]); rows["down"].append(pos[i][2])
            rows["status"].append("unresolved" if k == 0 else "unique"); rows["candidates"].append(8 if k == 0 else 1)
    write_estimate(d / "est.csv", {k: np.array(v, dtype=object if k == "status" else None) for k, v in rows.items()})
    return d


def test_evaluate_prints_summary(run, capsys):
    rc = main(["evaluate", str(run / "est.csv"), "--truth", str(run / "truth.csv")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "RMSE" in out and "origin robot 1" in out and "cycle 2 of 5" in out


def test_evaluate_json_matches_library(run, capsys):
    from shoal.eval import evaluate
    from shoal.io.tables import read_estimate

    rc = main(["evaluate", str(run / "est.csv"), "--truth", str(run / "truth.csv"), "--json", "--threshold", "0.5"])
    d = json.loads(capsys.readouterr().out)
    ev = evaluate(read_estimate(run / "est.csv"), read_truth(run / "truth.csv"), wrong_threshold_m=0.5)
    assert rc == 0
    assert d["rmse_m"] == pytest.approx(ev.rmse_m)
    assert d["wrong_commit_rate"] == pytest.approx(ev.wrong_commit_rate)
    assert d["cycles_to_unique"] == 2 and d["origin"] == 1


def test_evaluate_with_bound(run, capsys):
    rc = main(["evaluate", str(run / "est.csv"), "--truth", str(run / "truth.csv"), "--json",
               "--log", str(run / "log.jsonl"), "--range-noise", "0.1"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert d["crlb_m"] > 0 and d["rmse_to_crlb"] == pytest.approx(d["rmse_m"] / d["crlb_m"])


def test_evaluate_bad_file_is_one_line_error(run, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,id,north,east,down,status,candidates\n1.0,2,x,0,0,unique,1\n")
    rc = main(["evaluate", str(bad), "--truth", str(run / "truth.csv")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("shoal: error: ") and "line 2" in err and "north" in err


def test_evaluate_time_outside_truth_is_one_line_error(run, tmp_path, capsys):
    late = tmp_path / "late.csv"
    late.write_text("t,id,north,east,down,status,candidates\n999.0,1,0,0,0,unique,1\n999.0,2,3,4,0,unique,1\n")
    rc = main(["evaluate", str(late), "--truth", str(run / "truth.csv"), "--strict-times"])
    err = capsys.readouterr().err
    assert rc == 2 and "outside the truth" in err and "Traceback" not in err
    rc = main(["evaluate", str(late), "--truth", str(run / "truth.csv")])
    assert rc == 2 and "no estimate row lies within" in capsys.readouterr().err


def test_evaluate_leaves_out_rows_past_the_truth(run, tmp_path, capsys):
    text = (run / "est.csv").read_text()
    (tmp_path / "longer.csv").write_text(text + "999.0,1,0,0,0,unique,1\n999.0,2,3,4,0,unique,1\n")
    rc = main(["evaluate", str(tmp_path / "longer.csv"), "--truth", str(run / "truth.csv")])
    out = capsys.readouterr().out
    assert rc == 0 and "2 rows outside the truth" in out


def test_evaluate_missing_file(run, tmp_path, capsys):
    rc = main(["evaluate", str(tmp_path / "nope.csv"), "--truth", str(run / "truth.csv")])
    assert rc == 2 and "cannot open" in capsys.readouterr().err


def test_compare_prints_table(run, capsys):
    rc = main(["compare", str(run / "log.jsonl"), "--truth", str(run / "truth.csv"),
               "--methods", "classical_mds,factor_graph"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "classical_mds" in out and "Procrustes" in out and "RMSE/CRLB" in out


def test_compare_json_and_solver_row(run, capsys):
    pytest.importorskip("shoal.solve")
    rc = main(["compare", str(run / "log.jsonl"), "--truth", str(run / "truth.csv"),
               "--methods", "classical_mds,shoal", "--json", "--no-bound"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0
    rows = {r["method"]: r for r in d["rows"]}
    assert rows["classical_mds"]["aligned"] is True and rows["classical_mds"]["rmse_m"] > 0
    assert rows["shoal"]["aligned"] is False
    assert rows["shoal"]["status"] == "ok" or rows["shoal"]["status"].startswith("failed")


def test_compare_unknown_method_is_an_error(run, capsys):
    rc = main(["compare", str(run / "log.jsonl"), "--truth", str(run / "truth.csv"), "--methods", "nope"])
    assert rc == 2 and "unknown method" in capsys.readouterr().err


def test_compare_period_and_estimate_reach_every_method(run, capsys):
    """--period puts the peers and the solver on one grid; --estimate reaches the solver."""
    pytest.importorskip("gtsam")
    base = ["compare", str(run / "log.jsonl"), "--truth", str(run / "truth.csv"), "--json", "--no-bound"]
    assert main([*base, "--methods", "classical_mds,gtsam_isam2,shoal", "--period", "8"]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)["rows"]}
    assert rows["classical_mds"]["n_cycles"] == 3            # 24 s in cycles of 8 s, not the log's 4 s
    assert rows["shoal"]["status"] == "ok" and rows["shoal"]["n_rows"] == 3 * 5   # the origin's rows left out
    assert rows["gtsam_isam2"]["as_is_rmse_m"] is not None
    assert main([*base, "--methods", "shoal", "--estimate", "live"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"][0]["status"] == "ok"


def test_compare_bad_estimate_is_one_error_line(run, capsys):
    rc = main(["compare", str(run / "log.jsonl"), "--truth", str(run / "truth.csv"), "--estimate", "later"])
    err = capsys.readouterr().err
    assert rc == 2 and "--estimate must be one of smoothed, live, window; got 'later'" in err
    assert "Traceback" not in err
