"""Truth and estimate tables: round trip and precise errors."""

import numpy as np
import pytest

from shoal import LogFormatError, read_estimate, read_truth, write_estimate, write_truth


def test_truth_round_trip(tmp_path):
    data = {"t": np.array([0.0, 0.0, 1.5]), "id": np.array([1, 2, 1]), "north": np.array([0.0, 3.25, -1e-3]),
            "east": np.array([1.0, -2.0, 1e-6]), "down": np.array([10.0, 12.5, 10.1])}
    p = tmp_path / "truth.csv"
    write_truth(p, data)
    assert p.read_text().splitlines()[0] == "t,id,north,east,down"
    back = read_truth(p)
    for k, v in data.items():
        np.testing.assert_allclose(back[k], v, atol=1e-6)
    assert back["id"].dtype.kind == "i" and len(back) == 3


def test_estimate_round_trip_with_optional_columns(tmp_path):
    data = {"t": np.array([4.0, 4.0]), "id": np.array([1, 2]), "north": np.array([0.0, 5.0]),
            "east": np.array([0.0, -1.0]), "down": np.array([20.0, 22.0]),
            "status": np.array(["unique", "ambiguous"], dtype=object), "candidates": np.array([1, 2]),
            "sigma_north": np.array([0.0, np.nan]), "sigma_east": np.array([0.0, 0.2])}
    p = tmp_path / "est.csv"
    write_estimate(p, data)
    assert p.read_text().splitlines()[0] == "t,id,north,east,down,status,candidates,sigma_north,sigma_east"
    back = read_estimate(p)
    assert list(back["status"]) == ["unique", "ambiguous"]
    assert np.isnan(back["sigma_north"][1]) and back["sigma_east"][1] == 0.2


@pytest.mark.parametrize("body, line, field, words", [
    ("t,id,north,east\n", 1, None, "lacks column(s) down"),
    ("t,id,north,east,down\n0,1,2,3\n", 2, None, "has 4 fields"),
    ("t,id,north,east,down\n0,x,2,3,4\n", 2, "id", "must be an integer"),
    ("t,id,north,east,down\n0,1,2,3,4\n0,1,abc,3,4\n", 3, "north", "must be a number"),
    ("t,id,north,east,down\n0,1,2,nan,4\n", 2, "east", "finite"),
])
def test_truth_errors(tmp_path, body, line, field, words):
    p = tmp_path / "t.csv"
    p.write_text(body)
    with pytest.raises(LogFormatError) as ei:
        read_truth(p)
    assert ei.value.line == line and ei.value.field == field and words in str(ei.value)


def test_estimate_bad_status(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("t,id,north,east,down,status,candidates\n0,1,0,0,5,sure,1\n")
    with pytest.raises(LogFormatError, match="'sure'; must be one of unique, ambiguous, unresolved"):
        read_estimate(p)


def test_estimate_unplaced_rows_read_as_nan_but_not_when_unique(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("t,id,north,east,down,status,candidates\n0,1,0,0,5,unique,1\n0,2,,,7,unresolved,0\n")
    tab = read_estimate(p)
    assert np.isnan(tab["north"][1]) and tab["status"][1] == "unresolved"
    data = {k: tab[k] for k in tab.names}
    write_estimate(tmp_path / "back.csv", data)  # what the writer writes, the reader reads
    assert np.isnan(read_estimate(tmp_path / "back.csv")["east"][1])
    p.write_text("t,id,north,east,down,status,candidates\n0,1,0,0,5,unique,1\n\n0,2,,,7,unique,1\n")
    with pytest.raises(LogFormatError, match="'unique' but has no position") as ei:
        read_estimate(p)
    assert ei.value.line == 4


def test_method_2_recovered_speed_is_an_estimate_column(tmp_path):
    # Method 2 recovers each robot's speed (HeadingCycleEstimate.speed_mps); the estimate CSV carries it
    # (NaN where not recovered), and a Method 1 table has no such column
    from dataclasses import fields, replace

    import shoal
    from shoal.solve import HeadingCycleEstimate

    sc = shoal.default_scenario().with_updates(swarm={"n_robots": 4}, duration_s=12.0)
    sol = shoal.solve(shoal.simulate(sc, rng=3).heartbeats, method="speed")
    assert "speed_mps" not in sol.to_estimate_table()
    n = len(sol.ids)
    cyc = tuple(HeadingCycleEstimate(**{f.name: getattr(c, f.name) for f in fields(c)},
                                     speed_mps=np.full(n, np.nan) if k == 0 else 0.5 + 0.1 * k + 0.01 * np.arange(n))
                for k, c in enumerate(sol.cycles))
    tab = replace(sol, method="heading", cycles=cyc).to_estimate_table()
    p = tmp_path / "est.csv"
    write_estimate(p, tab)
    assert p.read_text().splitlines()[0].split(",")[-1] == "speed_mps"
    back = read_estimate(p)
    np.testing.assert_allclose(back["speed_mps"], np.concatenate([c.speed_mps for c in cyc]), atol=1e-6)
    assert np.isnan(back["speed_mps"]).sum() == n and len(sol.cycles) > 1
