"""Reproducibility, the ``shoal simulate`` command, and scenario validation messages."""

from __future__ import annotations

import numpy as np
import pytest

from shoal.cli import main
from shoal.errors import ConfigError
from shoal.sim import default_scenario, load_scenario, scenario_to_toml, simulate


def _small(**kw):
    return default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=40.0, **kw)


# ---------------------------------------------------------------- reproducibility

def test_same_seed_same_heartbeats_different_seed_different():
    a = simulate(_small(), rng=123)
    b = simulate(_small(), rng=123)
    c = simulate(_small(), rng=124)
    assert a.heartbeats == b.heartbeats
    np.testing.assert_array_equal(a.trajectory.pos, b.trajectory.pos)
    assert a.heartbeats != c.heartbeats
    assert not np.array_equal(a.trajectory.pos, c.trajectory.pos)


def test_seed_written_into_scenario_reproduces_the_run():
    a = simulate(_small())  # a fresh seed
    assert a.scenario.seed is not None and a.seed == a.scenario.seed
    b = simulate(a.scenario)
    assert a.heartbeats == b.heartbeats
    # also through the TOML text
    from shoal.sim import scenario_from_dict
    import tomllib

    c = simulate(scenario_from_dict(tomllib.loads(scenario_to_toml(a.scenario))))
    assert c.heartbeats == a.heartbeats


def test_generator_rng_is_accepted_and_recorded():
    a = simulate(_small(), rng=np.random.default_rng(5))
    b = simulate(a.scenario)
    assert a.heartbeats == b.heartbeats


def test_no_heartbeat_after_the_mission_ends():
    """Regression: emissions ran to trajectory.times[-1] = (floor(duration_s / dt_s) + 1) * dt_s,
    past the mission end (9 heartbeats after 10 s with dt_s = 4)."""
    for dt in (0.5, 4.0):
        res = simulate(default_scenario().with_updates(duration_s=10.0, motion={"dt_s": dt}), rng=1)
        assert res.emissions["t_true"].max() <= 10.0
        assert res.emissions["t_true"].max() > 10.0 - 4.0  # but it runs to the end


def test_cli_simulate_writes_outputs_and_rerun_is_identical(tmp_path, capsys):
    scen = tmp_path / "scenario.toml"
    scen.write_text('duration_s = 30.0\n[swarm]\nn_robots = 5\n', encoding="utf-8")
    out1 = tmp_path / "run1"
    assert main(["simulate", str(scen), "--out", str(out1), "--seed", "7"]) == 0
    for name in ("heartbeats.jsonl", "truth.csv", "scenario.toml"):
        assert (out1 / name).stat().st_size > 0, name
    written = load_scenario(out1 / "scenario.toml")
    assert written.seed == 7 and written.swarm.n_robots == 5 and written.duration_s == 30.0
    out2 = tmp_path / "run2"
    assert main(["simulate", str(out1 / "scenario.toml"), "--out", str(out2)]) == 0
    assert (out2 / "heartbeats.jsonl").read_bytes() == (out1 / "heartbeats.jsonl").read_bytes()
    assert (out2 / "truth.csv").read_bytes() == (out1 / "truth.csv").read_bytes()
    # the log is the Python API's log, to the 1e-6 the writer keeps (1 microsecond, 1 micrometre)
    from shoal.io.log import read_log

    log = read_log(out1 / "heartbeats.jsonl")
    got = tuple(log.heartbeats if hasattr(log, "heartbeats") else log)
    want = simulate(load_scenario(scen), rng=7).heartbeats
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert (g.id, [r.id for r in g.ranges]) == (w.id, [r.id for r in w.ranges])
        np.testing.assert_allclose([g.t, g.depth, g.heading, g.speed, *(r.r for r in g.ranges)],
                                   [w.t, w.depth, w.heading, w.speed, *(r.r for r in w.ranges)], atol=1e-6)
    capsys.readouterr()


# ---------------------------------------------------------------- validation

BAD = {
    "negative noise": ("[acoustics]\nrange_noise_m = -0.5\n",
                       ["acoustics.range_noise_m", "-0.5", "[0, 100]"]),
    "unknown key": ("[acoustics]\nrange_nosie_m = 0.1\n", ["acoustics.range_nosie_m", "unknown"]),
    "bad TOML": ("[acoustics\nrange_noise_m = 0.1\n", ["bad TOML", "line 1"]),
    "inconsistent depths": ("[swarm]\ndepth_min_m = 50.0\ndepth_max_m = 20.0\n",
                            ["depth_max_m", "20.0", "depth_min_m", "50.0"]),
    "fault robot not in swarm": ("[swarm]\nn_robots = 4\n[[faults.lost]]\nrobot = 9\nstart_s = 10.0\n",
                                 ["faults.lost", "robot 9", "1..4"]),
    "out of range count": ("[swarm]\nn_robots = 1\n", ["swarm.n_robots", "1", "[2, 100000]"]),
    "wrong type": ("duration_s = \"long\"\n", ["duration_s", "long"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_invalid_scenario_names_parameter_value_and_range(case, tmp_path):
    text, needles = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    for needle in needles:
        assert needle in msg, (needle, msg)
    assert str(path) in msg


@pytest.mark.parametrize("case", list(BAD))
def test_cli_invalid_scenario_exit_2_no_traceback(case, tmp_path, capsys):
    text, needles = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    code = main(["simulate", str(path), "--out", str(tmp_path / "d")])
    err = capsys.readouterr().err
    assert code == 2
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not (tmp_path / "d" / "heartbeats.jsonl").exists()


def test_every_problem_is_listed():
    with pytest.raises(ConfigError) as exc:
        default_scenario().with_updates(acoustics={"range_noise_m": -1.0, "outlier_rate": 2.0})
    locs = [p[0] for p in exc.value.problems]
    assert "acoustics.range_noise_m" in locs and "acoustics.outlier_rate" in locs
