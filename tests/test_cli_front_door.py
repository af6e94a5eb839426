"""What a new user meets first at the ``shoal`` command: help texts that read whole at 80 columns,
files saved by other tools (a byte-order mark, another encoding), output paths checked before any
work, a clean Ctrl-C on a study, and one convention for "first unique"."""

from __future__ import annotations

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
    from shoal.io._text import BOM

    dst.write_bytes(BOM + src.read_bytes())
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
