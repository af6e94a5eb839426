"""shoal.eval.study: sweeps on a local Dask cluster and on a separately started scheduler."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

from shoal.errors import ConfigError  # noqa: E402
from shoal.eval.study import Cell, load_sweep, run_cell, run_study, summarise  # noqa: E402

TINY = """
[sweep]
methods = ["classical_mds"]
seeds = 2
bound = true

[base]
duration_s = 12.0
[base.swarm]
n_robots = 4

[grid]
"acoustics.range_noise_m" = [0.05, 0.2]
"""


@pytest.fixture
def sweep_file(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(TINY)
    return p


def test_load_sweep_expands_the_grid(sweep_file):
    sw = load_sweep(sweep_file)
    cells = sw.cells()
    assert len(cells) == 2 * 1 * 2
    assert len({c.id for c in cells}) == len(cells)
    assert cells[0].params == (("acoustics.range_noise_m", 0.05),) and cells[0].seed == 0
    assert Cell(cells[0].params, cells[0].method, cells[0].seed).id == cells[0].id  # stable


@pytest.mark.parametrize("text, where", [
    (TINY.replace('"acoustics.range_noise_m" = [0.05, 0.2]', '"acoustics.range_noise_m" = [0.05, -1.0]'),
     "acoustics.range_noise_m"),
    (TINY.replace('methods = ["classical_mds"]', 'methods = ["nope"]'), "sweep.methods"),
    (TINY.replace("seeds = 2", "seeds = 0"), "sweep.seeds"),
    (TINY.replace("bound = true", "bound = true\ncolour = 3"), "sweep.colour"),
    (TINY + '"swarm.no_such" = [1]\n', "no_such"),
])
def test_bad_sweep_names_the_parameter(tmp_path, text, where):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_sweep(p)
    assert where in str(ei.value)


def test_run_cell_failure_is_a_row():
    sw_base = {"duration_s": -1.0}
    row = run_cell(sw_base, Cell((), "classical_mds", 0))
    assert row["status"].startswith("failed") and row["rmse_m"] is None


def test_local_cluster_runs_and_resumes(sweep_file, tmp_path):
    sw = load_sweep(sweep_file)
    out = tmp_path / "out"
    res = run_study(sw, out, workers=2)
    assert (res.n_cells, res.n_run, res.n_skipped, res.n_failed) == (4, 4, 0, 0)
    rows = pq.read_table(res.results_path).to_pylist()
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert {r["acoustics.range_noise_m"] for r in rows} == {0.05, 0.2}
    assert all(r["rmse_m"] > 0 and r["crlb_m"] > 0 for r in rows)
    first = {r["cell"]: r["rmse_m"] for r in rows}

    again = run_study(sw, out, workers=2)
    assert (again.n_run, again.n_skipped) == (0, 4)

    victim = sorted((out / "cells").glob("*.parquet"))[0]
    victim.unlink()
    third = run_study(sw, out, workers=1)
    assert (third.n_run, third.n_skipped) == (1, 3)
    rows3 = pq.read_table(third.results_path).to_pylist()
    assert {r["cell"]: r["rmse_m"] for r in rows3} == first  # same seeds, same numbers
    assert "classical_mds" in summarise(third.results_path)


def _wait_for(path: Path, timeout_s: float = 30.0) -> None:
    t0 = time.time()
    while not path.exists():
        if time.time() - t0 > timeout_s:
            raise TimeoutError(f"{path} did not appear")
        time.sleep(0.2)


def test_separately_started_scheduler(sweep_file, tmp_path):
    bindir = Path(sys.executable).parent
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    sched = subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", str(sched_file)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    worker = None
    try:
        _wait_for(sched_file)
        time.sleep(0.5)  # the file is written before it is complete on some platforms
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([str(bindir / "dask"), "worker", "--scheduler-file", str(sched_file),
                                   "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                   "--host", "127.0.0.1"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        from distributed import Client

        with Client(address, timeout="20s") as c:
            c.wait_for_workers(1, timeout=60)
        res = run_study(load_sweep(sweep_file), tmp_path / "out", scheduler=address)
        assert (res.n_run, res.n_failed) == (4, 0)
        assert len(pq.read_table(res.results_path)) == 4
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()


def test_cli_study(sweep_file, tmp_path, capsys):
    from shoal.cli import main

    rc = main(["study", str(sweep_file), "--out", str(tmp_path / "o"), "--workers", "1", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0 and "4 cells: 4 run now" in out and "results.parquet" in out
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep]\nmethods = 3\n")
    rc = main(["study", str(bad), "--out", str(tmp_path / "o2"), "--quiet"])
    assert rc == 2 and "sweep.methods" in capsys.readouterr().err


def test_run_cell_with_the_solver(sweep_file):
    pytest.importorskip("shoal.solve")
    sw = load_sweep(sweep_file)
    row = run_cell(sw.base, Cell((("acoustics.range_noise_m", 0.1),), "speed", 1), bound=True)
    assert row["status"] == "ok", row["status"]
    assert row["n_cycles"] >= 2 and row["solve_time_s"] > 0
    assert row["crlb_m"] is None or row["crlb_m"] > 0


def test_plots_are_written(sweep_file, tmp_path):
    pytest.importorskip("matplotlib")
    from shoal.eval.study import plot_study

    res = run_study(load_sweep(sweep_file), tmp_path / "out", workers=1)
    files = plot_study(res.results_path, tmp_path / "out" / "plots")
    names = {f.name for f in files}
    assert "acoustics.range_noise_m__rmse_m.png" in names
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 5000


@pytest.mark.parametrize("key, label", [
    ("acoustics.range_noise_m", "Gaussian range noise, std (m)"),
    ("motion.cruise_speed_mps", "Mean cruise speed (m/s)"),
    ("swarm.n_robots", "Number of robots"),
    ("acoustics.no_such_m", "acoustics.no_such_m"),
])
def test_study_plots_name_the_parameter_in_words_with_its_unit(key, label):
    from shoal.eval.study import parameter_label

    assert parameter_label(key) == label


def test_study_plots_name_the_methods():
    from shoal.eval.study import method_label

    assert method_label("speed") == "Method 1 (speed log)"
    assert method_label("heading") == "Method 2 (compass only)"
    assert method_label("factor_graph").endswith("(peer)")
    assert method_label("made_up") == "made_up"


def test_example_sweep_is_valid():
    root = Path(__file__).resolve().parents[1]
    sw = load_sweep(root / "examples" / "sweeps" / "range_noise.toml")
    assert len(sw.cells()) == 18 and "speed" in sw.methods
