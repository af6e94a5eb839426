"""Bad input on every command that reads a user file: one ``shoal: error:`` line naming file, line and
field, a non-zero exit, no traceback; and ``--skip-bad`` / ``--rejects`` wherever a heartbeat log is read.

Each case feeds a file with ONE malformed line, row or field into a command.
"""

from __future__ import annotations

import json
import shutil

import pytest

from shoal.cli import main
from shoal.io.log import read_log

BAD_LINE = 3          # the log line made malformed in every bad log


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A small simulated run folder (5 robots, 24 s) plus one bad copy of each input file."""
    from shoal.io.run import write_run
    from shoal.sim import default_scenario, simulate

    d = tmp_path_factory.mktemp("bad_input")
    res = simulate(default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=24.0), rng=3)
    write_run(res, d / "run")
    lines = (d / "run" / "heartbeats.jsonl").read_text().splitlines()
    obj = json.loads(lines[BAD_LINE - 1])
    obj["depth"] = "deep"
    bad = list(lines)
    bad[BAD_LINE - 1] = json.dumps(obj)
    (d / "bad.jsonl").write_text("\n".join(bad) + "\n")
    (d / "clean_without_bad_line.jsonl").write_text("\n".join(lines[:BAD_LINE - 1] + lines[BAD_LINE:]) + "\n")
    truth = (d / "run" / "truth.csv").read_text().splitlines()
    row = truth[4].split(",")
    row[2] = "x"
    (d / "bad_truth.csv").write_text("\n".join(truth[:4] + [",".join(row)] + truth[5:]) + "\n")
    scen = (d / "run" / "scenario.toml").read_text()
    (d / "bad_scenario.toml").write_text(scen.replace("n_robots = 5", 'n_robots = "five"'))
    (d / "bad_syntax.toml").write_text(scen.replace("n_robots = 5", "n_robots = = 5"))
    (d / "binary.toml").write_bytes(b"\xff\xfe[swarm]\n")
    (d / "bad_sweep.toml").write_text('[sweep]\nmethods = ["speed"]\nseeds = 1\n\n[base]\nduration_s = "long"\n')
    # a solved copy of the run (estimate + candidates), and one bad copy of each of its files
    assert main(["solve", str(d / "run" / "heartbeats.jsonl"), "--out", str(d / "run" / "estimate.csv"),
                 "--candidates", str(d / "run" / "candidates.jsonl"), "--no-sound-speed"]) == 0
    est = (d / "run" / "estimate.csv").read_text().splitlines()
    (d / "bad_est.csv").write_text("\n".join(est[:3] + [est[3].replace(",unique,", ",sure,").replace(
        ",ambiguous,", ",sure,").replace(",unresolved,", ",sure,")] + est[4:]) + "\n")
    for name, what, text in (("log", "heartbeats.jsonl", (d / "bad.jsonl").read_text()),
                             ("truth", "truth.csv", (d / "bad_truth.csv").read_text()),
                             ("est", "estimate.csv", (d / "bad_est.csv").read_text()),
                             ("cand", "candidates.jsonl", None),
                             ("summary", "summary.json", '{"seed": 3,\n "robots": }\n'),
                             ("scenario", "scenario.toml", (d / "bad_scenario.toml").read_text())):
        shutil.copytree(d / "run", d / f"run_{name}")
        if text is None:
            c = (d / "run" / "candidates.jsonl").read_text().splitlines()
            text = "\n".join(c[:1] + ["{\"cycle\": 1, \"t\": "] + c[2:]) + "\n"
        (d / f"run_{name}" / what).write_text(text)
    return d


def _one_line_error(capsys, rc, *words):
    cap = capsys.readouterr()
    err = cap.err
    assert rc == 2, (rc, err)
    assert "Traceback" not in err + cap.out
    assert err.startswith("shoal: error: ") and err.count("\n") == 1, err
    for w in words:
        assert w in err, (w, err)
    return err


# (argv, words the one error line must hold); {d}: the fixture folder
CASES = {
    "solve log": (["solve", "{d}/bad.jsonl", "--out", "{d}/o.csv"], ["bad.jsonl line 3", "depth"]),
    "evaluate estimate": (["evaluate", "{d}/bad_est.csv", "--truth", "{d}/run/truth.csv"],
                          ["bad_est.csv line 4", "status", "'sure'"]),
    "evaluate truth": (["evaluate", "{d}/run/estimate.csv", "--truth", "{d}/bad_truth.csv"],
                       ["bad_truth.csv line 5", "north", "'x'"]),
    "evaluate --log": (["evaluate", "{d}/run/estimate.csv", "--truth", "{d}/run/truth.csv", "--log", "{d}/bad.jsonl",
                        "--range-noise", "0.1"], ["bad.jsonl line 3", "depth"]),
    "compare log": (["compare", "{d}/bad.jsonl", "--truth", "{d}/run/truth.csv", "--methods", "classical_mds"],
                    ["bad.jsonl line 3", "depth"]),
    "compare truth": (["compare", "{d}/run/heartbeats.jsonl", "--truth", "{d}/bad_truth.csv", "--methods",
                       "classical_mds"], ["bad_truth.csv line 5", "north"]),
    "report log": (["report", "{d}/run_log", "--out", "{d}/r"], ["heartbeats.jsonl line 3", "depth"]),
    "report truth": (["report", "{d}/run_truth", "--out", "{d}/r"], ["truth.csv line 5", "north"]),
    "report estimate": (["report", "{d}/run_est", "--out", "{d}/r"], ["estimate.csv line 4", "status"]),
    "report candidates": (["report", "{d}/run_cand", "--out", "{d}/r"], ["candidates.jsonl line 2"]),
    "report summary.json": (["report", "{d}/run_summary", "--out", "{d}/r"], ["summary.json line 2", "bad JSON"]),
    "report scenario.toml": (["report", "{d}/run_scenario", "--out", "{d}/r"],
                             ["scenario.toml line", "swarm.n_robots", "'five'", "--range-noise"]),
    "encode": (["encode", "{d}/bad.jsonl", "--out", "{d}/f.bin"], ["bad.jsonl line 3", "depth"]),
    "link": (["link", "{d}/bad.jsonl"], ["bad.jsonl line 3", "depth"]),
    "decode": (["decode", "{d}/bad.jsonl", "--out", "{d}/back.jsonl"], ["bad.jsonl", "not a shoal frame file"]),
    "simulate value": (["simulate", "{d}/bad_scenario.toml", "--out", "{d}/s"],
                       ["bad_scenario.toml line 8", "swarm.n_robots", "'five'"]),
    "simulate syntax": (["simulate", "{d}/bad_syntax.toml", "--out", "{d}/s"], ["bad_syntax.toml line 8", "bad TOML"]),
    "simulate not UTF-8": (["simulate", "{d}/binary.toml", "--out", "{d}/s"], ["binary.toml", "not UTF-8"]),
    "study sweep": (["study", "{d}/bad_sweep.toml", "--out", "{d}/st", "--quiet", "--no-plots"],
                    ["bad_sweep.toml line 6", "base.duration_s", "'long'"]),
    "study not UTF-8": (["study", "{d}/binary.toml", "--out", "{d}/st", "--quiet", "--no-plots"],
                        ["binary.toml", "not UTF-8"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_one_malformed_line_is_one_error_line(run, capsys, case):
    argv, words = CASES[case]
    if argv[0] == "study":
        pytest.importorskip("distributed")
        pytest.importorskip("pyarrow")
    if argv[0] == "report":
        pytest.importorskip("matplotlib")
        pytest.importorskip("plotly")
    rc = main([a.format(d=run) for a in argv])
    _one_line_error(capsys, rc, *words)


def test_validate_lists_the_problem_with_file_line_field_and_exits_1(run, capsys):
    rc = main(["validate", str(run / "bad.jsonl")])
    cap = capsys.readouterr()
    assert rc == 1 and "Traceback" not in cap.err
    assert f"bad.jsonl line {BAD_LINE}: depth: must be a finite number" in cap.err
    empty = run / "empty.jsonl"
    empty.write_text("\n\n")
    assert main(["validate", str(empty)]) == 1           # nothing wrong in it, but not a usable log
    assert "no heartbeats" in capsys.readouterr().err


def test_several_config_problems_one_line_each(run, tmp_path, capsys):
    scen = (run / "run" / "scenario.toml").read_text()
    bad = tmp_path / "two.toml"
    bad.write_text(scen.replace("n_robots = 5", 'n_robots = "five"').replace("duration_s = 24.0", "duration_s = -3"))
    rc = main(["simulate", str(bad), "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 2
    assert err[0].startswith(f"shoal: error: {bad} line 3: duration_s = -3") and "(and 1 more problem, below)" in err[0]
    assert err[1].startswith(f"  {bad} line 8: swarm.n_robots = 'five'")


def test_toml_key_lines_find_tables_keys_and_quoted_keys():
    from shoal.cli._input import toml_key_lines  # internal building block, no public route: private on purpose

    text = ('# c\n[sweep]\nmethods = ["speed"]\n\n[base.swarm]\nn_robots = 4  # x\n'
            '[grid]\n"acoustics.range_noise_m" = [1]\n')
    lines = toml_key_lines(text)
    assert lines[("sweep",)] == 2 and lines[("sweep", "methods")] == 3
    assert lines[("base", "swarm", "n_robots")] == 6 and lines[("grid", "acoustics.range_noise_m")] == 8


# ------------------------------------------------------------------------ --skip-bad / --rejects, like solve


def _skipped(capsys, run, rej, rc):
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "Traceback" not in cap.err
    assert f"refused bad_line 1; written to {rej}" in cap.err
    rows = [json.loads(s) for s in rej.read_text().splitlines()]
    assert [r["line"] for r in rows] == [BAD_LINE] and "depth" in rows[0]["problems"][0]
    return cap.out


def test_encode_skip_bad_encodes_the_other_lines_and_writes_the_bad_one_aside(run, tmp_path, capsys):
    rej = tmp_path / "rej.jsonl"
    rc = main(["encode", str(run / "bad.jsonl"), "--out", str(tmp_path / "a.bin"), "--skip-bad", "--rejects", str(rej)])
    _skipped(capsys, run, rej, rc)
    assert main(["encode", str(run / "clean_without_bad_line.jsonl"), "--out", str(tmp_path / "b.bin")]) == 0
    assert (tmp_path / "a.bin").read_bytes() == (tmp_path / "b.bin").read_bytes()
    assert main(["decode", str(tmp_path / "a.bin"), "--out", str(tmp_path / "back.jsonl")]) == 0
    assert len(read_log(tmp_path / "back.jsonl").heartbeats) == len(read_log(run / "clean_without_bad_line.jsonl",
                                                                             ).heartbeats)


def test_encode_names_the_right_line_after_a_skipped_one(run, tmp_path, capsys):
    # line 6 holds a depth the wire cannot carry (11 bits of 0.1 m); line 3 is skipped: the error must
    # still name line 6, not the 5th heartbeat's line
    lines = (run / "bad.jsonl").read_text().splitlines()
    obj = json.loads(lines[5])
    obj["depth"] = 500.0
    lines[5] = json.dumps(obj)
    log = tmp_path / "deep.jsonl"
    log.write_text("\n".join(lines) + "\n")
    rc = main(["encode", str(log), "--out", str(tmp_path / "f.bin"), "--skip-bad"])
    err = capsys.readouterr().err
    assert rc == 2 and f"shoal: error: {log} line 6: depth:" in err and "Traceback" not in err


def test_link_skip_bad(run, tmp_path, capsys):
    rej = tmp_path / "rej.jsonl"
    out = _skipped(capsys, run, rej, main(["link", str(run / "bad.jsonl"), "--skip-bad", "--rejects", str(rej)]))
    assert main(["link", str(run / "clean_without_bad_line.jsonl")]) == 0
    clean = capsys.readouterr().out
    assert out.splitlines()[1:] == clean.splitlines()[1:] and "29 heartbeats" in out


def test_compare_skip_bad(run, tmp_path, capsys):
    rej = tmp_path / "rej.jsonl"
    args = ["--truth", str(run / "run" / "truth.csv"), "--methods", "classical_mds", "--json"]
    out = _skipped(capsys, run, rej, main(["compare", str(run / "bad.jsonl"), *args, "--skip-bad", "--rejects",
                                           str(rej)]))
    assert main(["compare", str(run / "clean_without_bad_line.jsonl"), *args]) == 0
    a, b = json.loads(out), json.loads(capsys.readouterr().out)
    drop_time = lambda rows: [{k: v for k, v in r.items() if k != "time_s"} for r in rows]  # noqa: E731
    assert drop_time(a["rows"]) == drop_time(b["rows"]) and a["crlb_m"] == b["crlb_m"]


def test_evaluate_log_skip_bad(run, tmp_path, capsys):
    rej = tmp_path / "rej.jsonl"
    est = tmp_path / "est.csv"       # the solver's rows taken as committed, so that the bound is scored
    est.write_text((run / "run" / "estimate.csv").read_text().replace(",ambiguous,", ",unique,"))
    args = [str(est), "--truth", str(run / "run" / "truth.csv"), "--range-noise", "0.1", "--json"]
    out = _skipped(capsys, run, rej, main(["evaluate", *args, "--log", str(run / "bad.jsonl"), "--skip-bad",
                                           "--rejects", str(rej)]))
    assert main(["evaluate", *args, "--log", str(run / "clean_without_bad_line.jsonl")]) == 0
    a, b = json.loads(out), json.loads(capsys.readouterr().out)
    assert a["crlb_m"] == b["crlb_m"] and a["crlb_m"] > 0


def test_report_skip_bad_solves_the_other_lines(run, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    pytest.importorskip("plotly")
    folder = tmp_path / "run"
    shutil.copytree(run / "run_log", folder)
    for f in ("estimate.csv", "candidates.jsonl"):
        (folder / f).unlink()                          # the report solves the log it kept
    rej = tmp_path / "rej.jsonl"
    out = _skipped(capsys, run, rej, main(["report", str(folder), "--skip-bad", "--rejects", str(rej)]))
    assert out.strip().endswith("report.html") and (folder / "report" / "report.html").is_file()
    assert (folder / "estimate.csv").is_file()


def test_a_log_with_every_line_bad_is_an_error_even_when_skipping(run, tmp_path, capsys):
    log = tmp_path / "all_bad.jsonl"
    log.write_text("not json\n[1, 2]\n")
    for argv in (["encode", str(log), "--out", str(tmp_path / "f.bin")], ["link", str(log)],
                 ["compare", str(log), "--truth", str(run / "run" / "truth.csv")]):
        rc = main([*argv, "--skip-bad"])
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err and "refused bad_line 2" in err
        assert err.splitlines()[-1] == f"shoal: error: {log}: no valid heartbeats (every line was rejected)"


def test_report_with_a_bad_scenario_runs_when_the_range_noise_is_given(run, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    pytest.importorskip("plotly")
    rc = main(["report", str(run / "run_scenario"), "--out", str(tmp_path / "r"), "--range-noise", "0.1"])
    assert rc == 0 and (tmp_path / "r" / "report.html").is_file()
    capsys.readouterr()
