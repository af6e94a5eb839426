"""``shoal import`` and ``shoal export``: other tools' files in and out, one-line errors on bad input."""

from __future__ import annotations

import numpy as np
import pytest

from shoal import read_log, write_log
from shoal.cli import main
from shoal.io.tables import read_truth
from shoal.solve import exact_log

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2]])


@pytest.fixture()
def log(tmp_path):
    hbs, _ = exact_log(P0, V, Z, n_cycles=5, ids=[0, 1, 2, 3])
    p = tmp_path / "log.jsonl"
    write_log(p, hbs)
    return p


def _ranges(hbs):
    return sorted((h.id, round(t, 6), r.id, round(r.r, 6)) for h in hbs for r, t in zip(h.ranges, h.range_times()))


def test_csv_export_then_import(log, tmp_path, capsys):
    assert main(["export", str(log), "--to", "csv", "--out", str(tmp_path / "r.csv"),
                 "--nav", str(tmp_path / "n.csv")]) == 0
    assert main(["import", str(tmp_path / "r.csv"), "--from", "csv", "--nav", str(tmp_path / "n.csv"),
                 "--out", str(tmp_path / "back.jsonl")]) == 0
    out = capsys.readouterr().out
    a, b = read_log(log).heartbeats, read_log(tmp_path / "back.jsonl").heartbeats
    assert f"{len(a)} heartbeats, {sum(len(h.ranges) for h in a)} ranges, 4 robots" in out
    assert _ranges(b) == _ranges(a) and [(h.id, h.t) for h in b] == sorted(((h.id, h.t) for h in a),
                                                                           key=lambda x: (x[1], x[0]))


def test_pyfg_export_then_import_with_truth(log, tmp_path, capsys):
    pyfg = tmp_path / "log.pyfg"
    assert main(["export", str(log), "--to", "pyfg", "--out", str(pyfg)]) == 0
    assert "vertices from dead reckoning" in capsys.readouterr().out
    assert main(["import", str(pyfg), "--from", "pyfg", "--period", "4", "--out", str(tmp_path / "back.jsonl"),
                 "--truth", str(tmp_path / "truth.csv")]) == 0
    out = capsys.readouterr().out
    assert "3-D; robots A=0, B=1, C=2, D=3" in out and "truth written to" in out
    back = read_log(tmp_path / "back.jsonl").heartbeats
    assert _ranges(back) == _ranges(read_log(log).heartbeats)
    tr = read_truth(tmp_path / "truth.csv")
    assert set(tr["id"].tolist()) == {0, 1, 2, 3}


@pytest.mark.parametrize("args, words", [
    (["import", "{dir}/r.csv", "--from", "xls", "--out", "{dir}/o.jsonl"], "unknown format 'xls'"),
    (["import", "{dir}/r.csv", "--from", "csv", "--out", "{dir}/o.jsonl", "--truth", "{dir}/t.csv"],
     "goes with --from pyfg"),
    (["import", "{dir}/bad.csv", "--from", "csv", "--out", "{dir}/o.jsonl"], "bad.csv line 3: r: is -4 m"),
    (["import", "{dir}/bad.pyfg", "--from", "pyfg", "--out", "{dir}/o.jsonl"],
     "bad.pyfg line 1: VERTEX_SE2 has 4 fields; expected 5"),
    (["import", "{dir}/missing.pyfg", "--from", "pyfg", "--out", "{dir}/o.jsonl"], "cannot open"),
    (["export", "{dir}/log.jsonl", "--to", "csv", "--out", "{dir}/o.csv"], "give the navigation one with --nav"),
    (["export", "{dir}/bad.jsonl", "--to", "pyfg", "--out", "{dir}/o.pyfg"], "bad.jsonl line 2: depth"),
    (["export", "{dir}/many.jsonl", "--to", "pyfg", "--out", "{dir}/o.pyfg"], "at most 25 robots"),
])
def test_bad_input_is_one_line_and_a_non_zero_exit(log, tmp_path, capsys, args, words):
    d = tmp_path
    (d / "r.csv").write_text("t,id,neighbour,r\n1,0,1,5\n")
    (d / "bad.csv").write_text("t,id,neighbour,r\n1,0,1,5\n2,0,1,-4\n")
    (d / "bad.pyfg").write_text("VERTEX_SE2 0 A0 0 0\n")
    (d / "bad.jsonl").write_text('{"id": 0, "t": 0}\n{"id": 1, "t": 1, "depth": "deep"}\n')
    (d / "many.jsonl").write_text("".join(f'{{"id": {i}, "t": {0.1 * i}}}\n{{"id": {i}, "t": {4 + 0.1 * i}}}\n'
                                          for i in range(26)))
    rc = main([a.format(dir=d) for a in args])
    err = capsys.readouterr().err
    assert rc != 0 and words in err and "Traceback" not in err
    assert len([x for x in err.splitlines() if x.startswith(("shoal: error:", "Error:"))]) == 1
