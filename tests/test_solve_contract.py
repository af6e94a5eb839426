"""The contract every registered solver method must honour (runs over available_methods())."""

import json

import numpy as np
import pytest

from shoal.io.tables import ESTIMATE_COLUMNS, STATUSES, read_estimate, write_estimate
from shoal.solve import Solution, available_methods, exact_log, solve

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [8.0, -10.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0, 15.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.0, -0.5]])

METHODS = available_methods()


@pytest.fixture(scope="module")
def generic():
    return exact_log(P0, V, Z, n_cycles=4, range_noise_m=0.02, rng=5)


@pytest.mark.parametrize("method", METHODS)
def test_one_estimate_per_cycle_with_the_table_columns(method, generic, tmp_path):
    hbs, truth = generic
    sol = solve(hbs, method=method)
    assert isinstance(sol, Solution) and sol.method == method
    assert len(sol.cycles) == 4 and sol.origin == 1
    tab = sol.to_estimate_table()
    assert set(ESTIMATE_COLUMNS) <= set(tab)
    assert len(tab["t"]) == 4 * 5
    assert set(tab["status"]) <= set(STATUSES)
    # origin row is zero whenever placed
    o = tab["id"] == sol.origin
    placed = np.isfinite(tab["north"][o])
    assert np.all(tab["north"][o][placed] == 0) and np.all(tab["east"][o][placed] == 0)
    # round trip through the CSV writer/reader
    write_estimate(tmp_path / "e.csv", tab)
    back = read_estimate(tmp_path / "e.csv")
    assert len(back) == len(tab["t"])
    json.dumps(sol.candidate_records(), allow_nan=False)


@pytest.mark.parametrize("method", METHODS)
def test_committed_rows_are_right(method, generic):
    hbs, truth = generic
    sol = solve(hbs, method=method)
    for c in sol.cycles:
        if c.status == "unique":
            tr = truth(c.t) - truth(c.t)[0]
            ok = np.all(np.isfinite(c.positions), axis=1)
            assert np.sqrt(np.mean(np.sum((c.positions[ok] - tr[ok]) ** 2, axis=1))) < 0.5
            assert c.n_candidates == 1


@pytest.mark.parametrize("method", [pytest.param(m, marks=pytest.mark.slow) if m == "heading" else m
                                    for m in METHODS])   # Method 2 searches the free rotation for minutes
def test_uniform_translation_is_never_unique(method):
    hbs, _ = exact_log(P0, np.tile([[0.4, -0.3]], (5, 1)), Z, n_cycles=3)
    sol = solve(hbs, method=method)
    assert "unique" not in sol.status
    assert all(c.message for c in sol.cycles)


@pytest.mark.parametrize("method", METHODS)
def test_bad_input_raises_clear_errors(method, generic):
    hbs, _ = generic
    with pytest.raises(ValueError, match="robot 99 is not in the log"):
        solve(hbs, method=method, origin=99)
    with pytest.raises(TypeError, match="unexpected option"):
        solve(hbs, method=method, no_such_option=1)
    with pytest.raises(ValueError, match="unknown method"):
        solve(hbs, method="no-such-method")


def test_speed_method_refuses_a_log_without_speed(generic):
    from dataclasses import replace
    hbs, _ = generic
    with pytest.raises(ValueError, match="needs speed"):
        solve([replace(h, speed=None) for h in hbs], method="speed")


def test_cli_solve_writes_estimate_and_candidates(generic, tmp_path):
    from shoal.cli import main
    from shoal.io.log import write_log
    hbs, _ = generic
    log = tmp_path / "log.jsonl"
    write_log(log, hbs)
    out, cand = tmp_path / "est.csv", tmp_path / "cand.jsonl"
    assert main(["solve", str(log), "--method", "speed", "--out", str(out), "--candidates", str(cand)]) == 0
    tab = read_estimate(out)
    assert len(tab) == 4 * 5 and "sigma_north" in tab
    lines = cand.read_text().splitlines()
    assert len(lines) == 4 and all("candidates" in json.loads(x) for x in lines)


def test_cli_solve_errors_are_one_line(generic, tmp_path, capsys):
    from dataclasses import replace
    from shoal.cli import main
    from shoal.io.log import write_log
    hbs, _ = generic
    log = tmp_path / "log.jsonl"
    write_log(log, [replace(h, speed=None) for h in hbs])
    assert main(["solve", str(log), "--method", "speed", "--out", str(tmp_path / "e.csv")]) == 2
    assert "shoal: error:" in capsys.readouterr().err
    assert main(["solve", str(log), "--origin", "77", "--out", str(tmp_path / "e.csv")]) == 2
