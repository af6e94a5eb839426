"""The heartbeat log reader: validation, modes, round trip, and `shoal validate`."""

import json

import pytest

from shoal import Heartbeat, LogFormatError, Range, read_log, validate_log, write_log
from shoal.io.log import parse_heartbeat
from shoal.cli import main
from shoal.model import GpsFix

GOOD = {"id": 3, "t": 12.50, "depth": 21.3, "heading": 47.0, "speed": 0.8,
        "ranges": [{"id": 1, "r": 12.31, "t": 12.29}, {"id": 4, "r": 33.05}],
        "gps": {"lat": 42.14, "lon": 12.24}, "battery": 0.93}


def _write(tmp_path, lines, name="log.jsonl"):
    p = tmp_path / name
    p.write_text("\n".join(x if isinstance(x, str) else json.dumps(x) for x in lines) + "\n")
    return p


def test_design_example_reads_exactly(tmp_path):
    res = read_log(_write(tmp_path, [GOOD]))
    (hb,) = res.heartbeats
    assert hb == Heartbeat(3, 12.5, 21.3, 47.0, 0.8, (Range(1, 12.31, 12.29), Range(4, 33.05, None)),
                           GpsFix(42.14, 12.24))
    assert hb.extra == {"battery": 0.93}  # unknown keys kept and ignored
    assert hb.range_times() == (12.29, 12.5)  # a range without t is measured at the heartbeat's t
    assert res.ok and res.n_lines == 1 and res.n_rejected == 0


@pytest.mark.parametrize("line, field, words", [
    ("{not json", None, "bad JSON"),
    ([1, 2], None, "JSON object"),
    ({"t": 1.0}, "id", "missing required field 'id'"),
    ({"id": 1}, "t", "missing required field 't'"),
    ({"id": "a", "t": 1.0}, "id", "non-negative integer"),
    ({"id": True, "t": 1.0}, "id", "non-negative integer"),
    ({"id": 1, "t": "soon"}, "t", "finite number"),
    ({"id": 1, "t": 1.0, "ranges": [{"id": 2, "r": -3.1}]}, "ranges[0].r", "-3.1 m; ranges must be >= 0"),
    ('{"id": 1, "t": 1.0, "ranges": [{"id": 2, "r": NaN}]}', "ranges[0].r", "finite"),
    ('{"id": 1, "t": 1.0, "ranges": [{"id": 2, "r": Infinity}]}', "ranges[0].r", "finite"),
    ({"id": 1, "t": 1.0, "heading": 360.0}, "heading", "must be < 360"),
    ({"id": 1, "t": 1.0, "heading": -1.0}, "heading", "must be >= 0"),
    ({"id": 1, "t": 1.0, "depth": -0.5}, "depth", "must be >= 0"),
    ({"id": 1, "t": 1.0, "speed": -0.1}, "speed", "must be >= 0"),
    ({"id": 7, "t": 1.0, "ranges": [{"id": 7, "r": 3.0}]}, "ranges[0].id", "range to itself"),
    ({"id": 1, "t": 1.0, "ranges": [{"r": 3.0}]}, "ranges[0].id", "missing neighbour id"),
    ({"id": 1, "t": 1.0, "ranges": [{"id": 2}]}, "ranges[0].r", "missing range"),
    ({"id": 1, "t": 1.0, "ranges": {"id": 2}}, "ranges", "must be a list"),
    ({"id": 1, "t": 1.0, "gps": {"lat": 95.0, "lon": 0.0}}, "gps.lat", "latitude"),
])
def test_each_problem_names_file_line_and_field(tmp_path, line, field, words):
    p = _write(tmp_path, [GOOD, line])
    with pytest.raises(LogFormatError) as ei:
        read_log(p)
    err = ei.value
    assert err.file == str(p) and err.line == 2 and err.field == field
    assert words in str(err) and f"{p} line 2" in str(err)


def test_skip_mode_counts_and_writes_rejects(tmp_path):
    p = _write(tmp_path, [GOOD, {"id": 1}, "", "{oops", dict(GOOD, id=5)])
    rej = tmp_path / "out" / "rejects.jsonl"
    res = read_log(p, on_error="skip", rejects=rej)
    assert [h.id for h in res.heartbeats] == [3, 5]
    assert res.n_lines == 4 and res.n_rejected == 2 and len(res.problems) == 2
    rows = [json.loads(x) for x in rej.read_text().splitlines()]
    assert [r["line"] for r in rows] == [2, 4]
    assert rows[1]["text"] == "{oops" and "bad JSON" in rows[1]["problems"][0]


def test_every_problem_of_a_line_is_reported(tmp_path):
    p = _write(tmp_path, [{"id": 1, "t": 1.0, "heading": 400.0, "depth": -2.0, "ranges": [{"id": 1, "r": -1.0}]}])
    res = validate_log(p)
    assert sorted(x.field for x in res.problems) == ["depth", "heading", "ranges[0].id", "ranges[0].r"]


def test_round_trip(tmp_path):
    hbs = [Heartbeat(1, 0.25, 10.0, 359.5, None, (Range(2, 5.5, 0.1),)),
           Heartbeat(2, 0.5, 0.0, 0.0, 1.1, (), GpsFix(-33.9, 151.2), {"note": "x"})]
    p = tmp_path / "l.jsonl"
    n = write_log(p, hbs)
    assert n == p.stat().st_size
    assert read_log(p).heartbeats == tuple(hbs)


def test_unreadable_and_non_utf8(tmp_path):
    with pytest.raises(LogFormatError, match="cannot open"):
        read_log(tmp_path / "missing.jsonl")
    p = tmp_path / "bin.jsonl"
    p.write_bytes(json.dumps(GOOD).encode() + b"\n\xff\xfe\n")
    with pytest.raises(LogFormatError, match="UTF-8") as ei:
        read_log(p)
    assert ei.value.line == 2
    with pytest.raises(ValueError, match="on_error"):
        read_log(p, on_error="ignore")


def test_cli_validate(tmp_path, capsys):
    clean = _write(tmp_path, [GOOD, dict(GOOD, id=4, ranges=[])], "clean.jsonl")
    assert main(["validate", str(clean)]) == 0
    assert "OK, 2 heartbeats" in capsys.readouterr().out
    bad = _write(tmp_path, [GOOD, {"id": 1, "t": 2.0, "heading": 361}, "{"], "bad.jsonl")
    rej = tmp_path / "rej.jsonl"
    assert main(["validate", str(bad), "--rejects", str(rej)]) == 1
    err = capsys.readouterr().err
    assert f"{bad} line 2: heading: is 361 deg; must be < 360.0" in err
    assert f"{bad} line 3: bad JSON" in err
    assert "2 problems in 2 of 3 lines; 1 heartbeats valid" in err and str(rej) in err
    assert len(rej.read_text().splitlines()) == 2
    assert main(["validate", str(tmp_path / "nope.jsonl")]) == 2
    assert "Traceback" not in capsys.readouterr().err


# --- move: the sender's own movement estimate --------------------------------------------------

@pytest.mark.parametrize("move", [{"north": 1.5, "east": -0.3, "dt": 4.0}, {"heading": 47.5, "dt": 2.0},
                                  {"north": 0.0, "east": 0.0, "heading": 10.0, "dt": 1.0}])
def test_move_round_trips_through_the_log(tmp_path, move):
    hb, probs = parse_heartbeat({"id": 1, "t": 4.0, "move": move})
    assert probs == [] and hb.move is not None
    p = tmp_path / "m.jsonl"
    write_log(p, [hb])
    back = read_log(p).heartbeats[0]
    assert back.move == hb.move
    assert back.to_dict()["move"] == move


@pytest.mark.parametrize("move, field, words", [
    ({"north": 1.0, "east": 0.0}, "move.dt", "missing"),
    ({"north": 1.0, "east": 0.0, "dt": 0.0}, "move.dt", "> 0"),
    ({"north": 1.0, "dt": 4.0}, "move.east", "both"),
    ({"dt": 4.0}, "move", "displacement"),
    ({"north": float("nan"), "east": 0.0, "dt": 4.0}, "move.north", "finite"),
    ({"heading": 360.0, "dt": 4.0}, "move.heading", "[0, 360)"),
    ([1, 2], "move", "object"),
])
def test_bad_move_names_its_field(move, field, words):
    hb, probs = parse_heartbeat({"id": 1, "t": 4.0, "move": move}, file="x.jsonl", line=7)
    assert hb is None
    assert probs[0].field == field and words in probs[0].message
    assert str(probs[0]).startswith("x.jsonl line 7")


# --- move across lines: the interval against the previous heartbeat, the speed ------------------

def _mv(rid, t, dt, north=None, east=None, heading=None):
    m = {"dt": dt}
    if north is not None:
        m.update(north=north, east=east)
    if heading is not None:
        m["heading"] = heading
    return {"id": rid, "t": t, "move": m}


def test_move_consistent_with_the_previous_heartbeat_is_accepted(tmp_path):
    # robot 1 every 4 s (its first covers time before the log); robot 2 lost the heartbeat at t=9,
    # so its next dt (4 s) is shorter than the gap (8 s): accepted, the interval lies inside it
    lines = [_mv(1, 4.0, 4.0, 1.0, 0.5), _mv(2, 5.0, 4.0, heading=10.0), _mv(1, 8.0, 4.05, 1.0, 0.5),
             _mv(2, 13.0, 4.0, heading=12.0), _mv(1, 12.0, 3.95, -2.0, 1.0)]
    res = read_log(_write(tmp_path, lines))
    assert res.ok and len(res.heartbeats) == 5


def test_move_reaching_before_the_previous_heartbeat_names_line_and_field(tmp_path):
    p = _write(tmp_path, [_mv(1, 4.0, 4.0, 1.0, 0.0), {"id": 2, "t": 5.0}, _mv(1, 8.0, 8.0, 1.0, 0.0)])
    with pytest.raises(LogFormatError) as exc:
        read_log(p)
    e = exc.value
    assert (e.file, e.line, e.field) == (str(p), 3, "move.dt")
    assert "previous heartbeat (line 1" in e.message and "4 s earlier" in e.message
    # collected by shoal validate's mode: the line rejected, the others kept
    res = validate_log(p)
    assert [x.line for x in res.problems] == [3] and len(res.heartbeats) == 2


def test_move_dt_tolerance_is_the_larger_of_a_tenth_of_a_second_and_one_percent(tmp_path):
    ok = _write(tmp_path, [_mv(1, 0.0, 1.0, 0.0, 0.0), _mv(1, 4.0, 4.09, 0.0, 0.0),
                           _mv(1, 104.0, 100.9, 0.0, 0.0)], "ok.jsonl")
    assert read_log(ok).ok                              # 0.09 s over a 4 s gap; 0.9 s over 100 s
    bad = _write(tmp_path, [_mv(1, 0.0, 1.0, 0.0, 0.0), _mv(2, 4.0, 1.0, 0.0, 0.0), _mv(1, 4.0, 4.11, 0.0, 0.0),
                            _mv(2, 104.0, 101.1, 0.0, 0.0)], "bad.jsonl")
    assert [p.line for p in validate_log(bad).problems] == [3, 4]


def test_first_heartbeat_and_out_of_order_lines_use_the_earlier_emitted_one(tmp_path):
    # a robot's first heartbeat has no previous one: any dt; a line that arrives late is judged
    # against the heartbeat emitted before it, not the one read before it
    p = _write(tmp_path, [_mv(1, 100.0, 99.0, 0.0, 0.0), _mv(1, 108.0, 4.0, 0.0, 0.0),
                          _mv(1, 104.0, 4.0, 0.0, 0.0), _mv(1, 104.0, 4.0, 0.0, 0.0)])
    assert read_log(p).ok
    late = _write(tmp_path, [_mv(1, 100.0, 4.0, 0.0, 0.0), _mv(1, 108.0, 4.0, 0.0, 0.0),
                             _mv(1, 104.0, 6.0, 0.0, 0.0)], "late.jsonl")
    (prob,) = validate_log(late).problems
    assert prob.line == 3 and "line 1" in prob.message


def test_a_rejected_line_is_not_the_previous_heartbeat_of_the_next(tmp_path):
    p = _write(tmp_path, [_mv(1, 0.0, 1.0, 0.0, 0.0), _mv(1, 4.0, 4.0, 1.0, 0.0, heading=400.0),
                          _mv(1, 8.0, 8.0, 1.0, 0.0)])
    res = validate_log(p)
    assert [x.line for x in res.problems] == [2] and len(res.heartbeats) == 2


def test_move_faster_than_the_limit_is_refused_and_the_limit_is_overridable(tmp_path, capsys):
    at_limit = _write(tmp_path, [_mv(1, 4.0, 4.0, 12.0, 16.0)])   # 20 m in 4 s = 5 m/s, the limit itself
    assert read_log(at_limit).ok
    fast = _write(tmp_path, [_mv(1, 4.0, 4.0, 12.0, 16.01)], "fast.jsonl")
    with pytest.raises(LogFormatError) as exc:
        read_log(fast)
    assert exc.value.field == "move" and "5 m/s limit" in exc.value.message
    assert read_log(fast, move_max_speed_mps=6.0).ok
    slow = _write(tmp_path, [_mv(1, 4.0, 4.0, 2.0, 0.0)], "slow.jsonl")
    assert read_log(slow).ok and not read_log(slow, move_max_speed_mps=0.4, on_error="skip").ok
    assert main(["validate", str(slow), "--max-speed", "0.4"]) == 1
    err = capsys.readouterr().err
    assert f"{slow} line 1: move: displacement of 2 m in 4 s is 0.5 m/s, above the 0.4 m/s limit" in err
    assert main(["validate", str(slow), "--max-speed", "0"]) == 2
    assert "--max-speed must be > 0" in capsys.readouterr().err
