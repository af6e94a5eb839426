"""What a new user meets first at the ``shoal`` command: help texts that read whole at 80 columns,
files saved by other tools (a byte-order mark, another encoding), output paths checked before any
work, a clean Ctrl-C on a study, and one convention for "first unique"."""

from __future__ import annotations

import codecs
import re

import pytest
import typer
from typer.testing import CliRunner

from shoal.cli import app, main

WIDTH = 80


def _commands():
    group = typer.main.get_command(app)
    return group, sorted(group.commands)


def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("name", _commands()[1])
def test_help_at_80_columns_shows_every_option_whole_and_every_bracket(name):
    group, _ = _commands()
    cmd = group.commands[name]
    res = CliRunner().invoke(app, [name, "--help"], env={"COLUMNS": str(WIDTH)}, prog_name="shoal")
    assert res.exit_code == 0, res.output
    out = res.output
    assert max(len(line) for line in out.splitlines()) <= WIDTH, out
    for p in cmd.params:
        for opt in (*getattr(p, "opts", ()), *getattr(p, "secondary_opts", ())):
            if opt.startswith("-"):
                assert re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", out), (name, opt, out)
    assert "<bool>" not in out, out
    texts = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
    for text in texts:   # nothing in square brackets eaten as markup
        for chunk in re.findall(r"\[[^\]]*\]", text):
            assert _flat(chunk) in _flat(out), (name, chunk, out)


def test_help_keeps_the_install_hint_and_the_sweep_tables():
    run = CliRunner()
    compare = _flat(run.invoke(app, ["compare", "--help"], env={"COLUMNS": str(WIDTH)}).output)
    study = _flat(run.invoke(app, ["study", "--help"], env={"COLUMNS": str(WIDTH)}).output)
    assert "pip install 'shoal[peers]'" in compare
    assert "[sweep] methods/seeds, [base], [grid]" in study


# ------------------------------------------------------------------ files saved by other tools


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A small simulated run (5 robots, 24 s), solved."""
    from shoal.io.run import write_run
    from shoal.sim import default_scenario, simulate

    d = tmp_path_factory.mktemp("front_door")
    res = simulate(default_scenario().with_updates(swarm={"n_robots": 5}, duration_s=24.0), rng=3)
    write_run(res, d / "run")
    assert main(["solve", str(d / "run" / "heartbeats.jsonl"), "--out", str(d / "run" / "estimate.csv"),
                 "--candidates", str(d / "run" / "candidates.jsonl"), "--no-sound-speed"]) == 0
    return d


def _with_bom(src, dst):
    dst.write_bytes(codecs.BOM_UTF8 + src.read_bytes())
    return dst


def _error_line(capsys, rc, *words):
    cap = capsys.readouterr()
    assert rc == 2, (rc, cap.err)
    assert "Traceback" not in cap.err + cap.out
    assert cap.err.startswith("shoal: error: ") and cap.err.count("\n") == 1, cap.err
    for w in words:
        assert w in cap.err, (w, cap.err)
    return cap.err


def test_evaluate_reads_tables_saved_with_a_byte_order_mark(run, tmp_path, capsys):
    r = run / "run"
    assert main(["evaluate", str(r / "estimate.csv"), "--truth", str(r / "truth.csv"), "--json"]) == 0
    plain = capsys.readouterr().out
    est = _with_bom(r / "estimate.csv", tmp_path / "estimate.csv")
    truth = _with_bom(r / "truth.csv", tmp_path / "truth.csv")
    assert main(["evaluate", str(est), "--truth", str(truth), "--json"]) == 0
    bom = capsys.readouterr().out
    strip = lambda s: re.sub(r'"(estimate|truth)": "[^"]*"', "", s)  # noqa: E731
    assert strip(bom) == strip(plain)


def test_compare_and_solve_read_a_truth_and_a_log_with_a_byte_order_mark(run, tmp_path, capsys):
    r = run / "run"
    truth = _with_bom(r / "truth.csv", tmp_path / "truth.csv")
    log = _with_bom(r / "heartbeats.jsonl", tmp_path / "log.jsonl")
    assert main(["compare", str(log), "--truth", str(truth), "--methods", "classical_mds", "--no-bound"]) == 0
    assert "classical_mds" in capsys.readouterr().out
    assert main(["solve", str(log), "--out", str(tmp_path / "e.csv"), "--no-sound-speed"]) == 0
    assert (tmp_path / "e.csv").read_text() == (r / "estimate.csv").read_text()


def test_a_scenario_toml_with_a_byte_order_mark_loads(run, tmp_path):
    from shoal.sim import load_scenario

    sc = _with_bom(run / "run" / "scenario.toml", tmp_path / "scenario.toml")
    assert load_scenario(sc) == load_scenario(run / "run" / "scenario.toml")


@pytest.mark.parametrize("command, which", [("evaluate", "truth"), ("evaluate", "estimate"), ("compare", "truth")])
def test_a_table_not_in_utf8_is_one_error_line_naming_file_and_line(run, tmp_path, capsys, command, which):
    r = run / "run"
    lines = (r / f"{which}.csv").read_bytes().split(b"\n")
    lines[3] = lines[3].replace(b",", b",caf\xe9", 1)      # latin-1 e-acute on file line 4
    bad = tmp_path / f"{which}_latin1.csv"
    bad.write_bytes(b"\n".join(lines))
    paths = {"truth": str(r / "truth.csv"), "estimate": str(r / "estimate.csv"), which: str(bad)}
    argv = (["evaluate", paths["estimate"], "--truth", paths["truth"]] if command == "evaluate" else
            ["compare", str(r / "heartbeats.jsonl"), "--truth", paths["truth"], "--methods", "classical_mds"])
    _error_line(capsys, main(argv), f"{bad.name} line 4", "not UTF-8")


def test_a_utf16_truth_is_one_error_line(run, tmp_path, capsys):
    bad = tmp_path / "truth16.csv"
    bad.write_bytes((run / "run" / "truth.csv").read_text().encode("utf-16"))
    _error_line(capsys, main(["evaluate", str(run / "run" / "estimate.csv"), "--truth", str(bad)]),
                "truth16.csv line 1", "not UTF-8")


def test_report_with_a_latin1_estimate_is_one_error_line(run, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    pytest.importorskip("plotly")
    import shutil

    d = tmp_path / "run"
    shutil.copytree(run / "run", d)
    lines = (d / "estimate.csv").read_bytes().split(b"\n")
    lines[2] += b"\xe9"
    (d / "estimate.csv").write_bytes(b"\n".join(lines))
    _error_line(capsys, main(["report", str(d), "--out", str(tmp_path / "r")]), "estimate.csv line 3", "not UTF-8")


# ------------------------------------------------------------------ output paths, before any work


def _no_work(monkeypatch):
    """Make every expensive step fail loudly: an output check must come before all of them."""
    import shoal.io.log
    import shoal.sim

    def boom(*a, **k):
        raise AssertionError("work started before the output paths were checked")

    monkeypatch.setattr(shoal.io.log, "read_log", boom)
    monkeypatch.setattr(shoal.sim, "simulate", boom)
    monkeypatch.setattr(shoal.sim, "load_scenario", boom)


OUT_CASES = {
    # name: (argv, words of the one error line); {d} fixture folder, {t} tmp folder
    "solve --out missing folder": (["solve", "{d}/run/heartbeats.jsonl", "--out", "{t}/shoal-x/est.csv"],
                                   ["--out {t}/shoal-x/est.csv: folder {t}/shoal-x does not exist"]),
    "solve --out a folder": (["solve", "{d}/run/heartbeats.jsonl", "--out", "{t}"], ["--out {t}: is a directory"]),
    "solve --candidates missing folder": (["solve", "{d}/run/heartbeats.jsonl", "--out", "{t}/e.csv",
                                           "--candidates", "{t}/no/c.jsonl"], ["--candidates", "does not exist"]),
    "solve --summary under a file": (["solve", "{d}/run/heartbeats.jsonl", "--out", "{t}/e.csv", "--summary",
                                      "{d}/run/truth.csv/s.json"], ["--summary", "truth.csv is a file, not a folder"]),
    "solve --rejects missing folder": (["solve", "{d}/run/heartbeats.jsonl", "--out", "{t}/e.csv", "--rejects",
                                        "{t}/no/r.jsonl"], ["--rejects", "does not exist"]),
    "solve --out is the log": (["solve", "{d}/run/heartbeats.jsonl", "--out", "{d}/run/heartbeats.jsonl"],
                               ["--out", "input", "overwritten"]),
    "solve --out twice": (["solve", "{d}/run/heartbeats.jsonl", "--out", "{t}/e.csv", "--candidates", "{t}/e.csv"],
                          ["--candidates", "same file as --out"]),
    "simulate --out a file": (["simulate", "{d}/run/scenario.toml", "--out", "{d}/run/truth.csv"],
                              ["--out {d}/run/truth.csv: exists and is a file, not a folder"]),
    "demo --out a file": (["demo", "--out", "{d}/run/truth.csv"], ["exists and is a file, not a folder"]),
    "study --out a file": (["study", "{d}/run/scenario.toml", "--out", "{d}/run/truth.csv"],
                           ["exists and is a file, not a folder"]),
    "report --out a file": (["report", "{d}/run", "--out", "{d}/run/truth.csv"], ["exists and is a file"]),
    "encode --out missing folder": (["encode", "{d}/run/heartbeats.jsonl", "--out", "{t}/no/f.bin"],
                                    ["--out", "does not exist"]),
    "decode --out missing folder": (["decode", "{d}/run/heartbeats.jsonl", "--out", "{t}/no/h.jsonl"],
                                    ["--out", "does not exist"]),
    "validate --rejects a folder": (["validate", "{d}/run/heartbeats.jsonl", "--rejects", "{t}"],
                                    ["--rejects", "is a directory"]),
    "link --rejects missing folder": (["link", "{d}/run/heartbeats.jsonl", "--rejects", "{t}/no/r"],
                                      ["--rejects", "does not exist"]),
    "evaluate --rejects missing folder": (["evaluate", "{d}/run/estimate.csv", "--truth", "{d}/run/truth.csv",
                                           "--rejects", "{t}/no/r"], ["--rejects", "does not exist"]),
    "compare --rejects missing folder": (["compare", "{d}/run/heartbeats.jsonl", "--truth", "{d}/run/truth.csv",
                                          "--rejects", "{t}/no/r"], ["--rejects", "does not exist"]),
}


@pytest.mark.parametrize("case", sorted(OUT_CASES))
def test_an_unusable_output_path_is_one_clear_line_before_any_work(run, tmp_path, capsys, monkeypatch, case):
    argv, words = OUT_CASES[case]
    fmt = lambda s: s.format(d=run, t=tmp_path)  # noqa: E731
    _no_work(monkeypatch)
    err = _error_line(capsys, main([fmt(a) for a in argv]), *map(fmt, words))
    assert "Errno" not in err


def test_folder_outputs_are_made_with_their_parents(run, tmp_path, capsys):
    out = tmp_path / "a" / "b"
    assert main(["simulate", str(run / "run" / "scenario.toml"), "--out", str(out)]) == 0
    assert (out / "heartbeats.jsonl").is_file()


def test_a_write_the_file_system_refuses_names_the_file_without_the_errno(capsys, monkeypatch):
    from shoal import cli

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied", "/x/estimate.csv")

    monkeypatch.setattr(cli, "app", refuse)
    assert main(["solve"]) == 2
    assert capsys.readouterr().err == "shoal: error: /x/estimate.csv: Permission denied\n"


# ------------------------------------------------------------------ shoal study: Ctrl-C, an empty sweep

MANY_CELLS = """
[sweep]
methods = ["classical_mds"]
seeds = 400
bound = false

[base]
duration_s = 12.0
[base.swarm]
n_robots = 4
"""


def test_ctrl_c_on_study_stops_cleanly_says_what_is_kept_and_exits_130(tmp_path):
    """SIGINT to the whole process group (what a terminal's Ctrl-C does) after the first cell is written."""
    pytest.importorskip("distributed")
    pytest.importorskip("pyarrow")
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    (tmp_path / "sweep.toml").write_text(MANY_CELLS)
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]))
    cells = tmp_path / "out" / "cells"
    p = subprocess.Popen([sys.executable, "-c", "import sys; from shoal.cli import main; sys.exit(main())", "study", "sweep.toml", "--out", "out", "--quiet",
                          "--no-plots"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True,
                         # SIGINT as a terminal delivers it: a test run started in the background by a
                         # non-interactive shell (``cmd &``) would hand the study an ignored SIGINT
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        t_end = time.monotonic() + 90
        while time.monotonic() < t_end and p.poll() is None and not (cells.is_dir() and any(cells.glob("*.parquet"))):
            time.sleep(0.05)
        assert p.poll() is None, p.communicate()
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    kept = len(list(cells.glob("*.parquet")))
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines() == [f"interrupted: {kept} of 400 cells finished and kept in "
                                        f"{Path('out') / 'cells'}; run the same command again to resume"], err
    assert 1 <= kept < 400


def test_an_empty_sweep_file_is_an_error_naming_it(tmp_path, capsys):
    pytest.importorskip("distributed")
    pytest.importorskip("pyarrow")
    sw = tmp_path / "empty.toml"
    sw.write_text("# nothing here yet\n\n")
    _error_line(capsys, main(["study", str(sw), "--out", str(tmp_path / "o"), "--quiet", "--no-plots"]),
                f"{sw}: empty sweep file")
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ authenticated frames without --key


@pytest.mark.parametrize("command", ["decode", "decode --strict", "solve", "solve --skip-bad"])
def test_tagged_frames_without_a_key_are_one_line_with_the_hint(run, tmp_path, capsys, command):
    key = tmp_path / "swarm.key"
    key.write_bytes(bytes(range(16)))
    frames = tmp_path / "f.bin"
    assert main(["encode", str(run / "run" / "heartbeats.jsonl"), "--out", str(frames), "--key", str(key)]) == 0
    n = int(re.search(r"(\d+) frames", capsys.readouterr().out).group(1))
    name, *flags = command.split()
    out = tmp_path / ("back.jsonl" if name == "decode" else "e.csv")
    err = _error_line(capsys, main([name, str(frames), "--out", str(out), *flags]))
    assert err == (f"shoal: error: {frames}: frames are authenticated (a tag on {n} of {n} frames) and no key "
                   "was given; pass --key KEYFILE\n")
    assert main([name, str(frames), "--out", str(out), "--key", str(key), *flags]) == 0


# ------------------------------------------------------------------ one convention for "first unique"


def test_solve_and_evaluate_say_first_unique_the_same_way(tmp_path, capsys):
    import json

    from shoal.io.run import write_run
    from shoal.sim import default_scenario, simulate

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 8}, duration_s=40.0), rng=3)
    write_run(res, tmp_path)
    est, summ = tmp_path / "estimate.csv", tmp_path / "s.json"
    assert main(["solve", str(tmp_path / "heartbeats.jsonl"), "--out", str(est), "--summary", str(summ),
                 "--no-sound-speed"]) == 0
    solve_out = capsys.readouterr().out
    assert main(["evaluate", str(est), "--truth", str(tmp_path / "truth.csv")]) == 0
    eval_out = capsys.readouterr().out
    pat = r"first unique:? +(cycle (\d+) of (\d+) \(t = ([\d.]+) s, ([\d.]+) s after the first cycle\))"
    a, b = re.search(pat, solve_out), re.search(pat, eval_out)
    assert a and b, (solve_out, eval_out)
    assert a.group(1) == b.group(1)
    rec = json.loads(summ.read_text())
    assert int(a.group(2)) == rec["first_unique_cycle"] + 1 and int(a.group(3)) == rec["cycles"]
    times = sorted({float(line.split(",")[0]) for line in est.read_text().splitlines()[1:]})
    k = rec["first_unique_cycle"]
    assert a.group(4) == f"{times[k]:.1f}" and a.group(5) == f"{times[k] - times[0]:.1f}"


# ------------------------------------------------------------------ progress on stderr; compare on shared rows


def test_compare_says_which_method_is_working_and_scores_all_on_shared_rows(run, capsys):
    import json

    argv = ["compare", str(run / "run" / "heartbeats.jsonl"), "--truth", str(run / "run" / "truth.csv"),
            "--methods", "classical_mds,shoal"]
    assert main(argv + ["--no-bound"]) == 0
    cap = capsys.readouterr()
    assert cap.err.splitlines() == ["solving 1/2: classical_mds ...", "solving 2/2: shoal ..."]
    head = cap.out.splitlines()[1]
    assert "placed %" in head and "RMSE shared m" in head and "cycles" not in head
    assert main(argv + ["--json"]) == 0
    cap = capsys.readouterr()
    assert "computing the Cramer-Rao bound" in cap.err
    rows = {r["method"]: r for r in json.loads(cap.out)["rows"]}
    assert rows["classical_mds"]["n_shared_rows"] == rows["shoal"]["n_shared_rows"]
    assert rows["classical_mds"]["placed_fraction"] == 1.0


def test_a_first_run_says_the_kernels_are_compiling_and_stdout_is_unchanged(run, tmp_path, capsys, monkeypatch):
    """A compile during the solve (a fresh numba function stands in for the cache miss) is said once on stderr."""
    numba = pytest.importorskip("numba")
    import sys

    COMPILING = "compiling the solver's kernels"   # the line `shoal solve` prints on stderr

    argv = ["solve", str(run / "run" / "heartbeats.jsonl"), "--out", str(tmp_path / "e.csv"), "--no-sound-speed"]
    assert main(argv) == 0
    warm = capsys.readouterr()
    assert COMPILING not in warm.err
    mod = sys.modules["shoal.solve"]
    real = mod.solve

    def cold(*a, **k):
        @numba.njit
        def fresh(x):
            return x + 1

        fresh(1)
        fresh(2.5)          # a second signature: a second compile, said no second time
        return real(*a, **k)

    monkeypatch.setattr(mod, "solve", cold)
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert cap.err.count(COMPILING) == 1 and cap.out == warm.out
