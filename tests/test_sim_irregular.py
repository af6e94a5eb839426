"""Schedules without a TDMA cycle, two-way pair ranging, line of sight, robots without depth, presets."""

from __future__ import annotations

import numpy as np
import pytest

from shoal.sim import available_presets, default_scenario, preset_scenario, simulate
from shoal.sim.schedule import LineOfSight

atol_t = 1e-9   # a nanosecond


def _small(**upd):
    base = {"swarm": {"n_robots": 4}, "duration_s": 60.0}
    for k, v in upd.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    return default_scenario().with_updates(**base)


def test_random_round_robin_keeps_id_order_with_gaps_drawn_around_the_slot():
    sc = _small(schedule={"mode": "random", "cycle_period_s": 4.0, "interval_jitter": 0.5, "jitter_std_s": 0.0})
    em = simulate(sc, rng=3).emissions
    order = np.argsort(em["t_true"], kind="stable")
    np.testing.assert_array_equal(em["robot"][order], np.arange(len(order)) % 4)
    gaps = np.diff(em["t_true"][order])
    assert gaps.min() >= 0.5 - atol_t and gaps.max() <= 1.5 + atol_t
    assert gaps.std() > 0.15          # a random rate, not a cycle (uniform 0.5..1.5 s: std 0.29 s)


def test_rates_give_each_robot_its_own_period():
    sc = _small(schedule={"mode": "rates", "robot_periods_s": [1.0, 2.5], "jitter_std_s": 0.0})
    em = simulate(sc, rng=4).emissions
    for k, period in enumerate([1.0, 2.5, 1.0, 2.5]):
        t = np.sort(em["t_true"][em["robot"] == k])
        np.testing.assert_allclose(np.diff(t), period, atol=1e-9)


def test_pair_ranging_reports_several_ranges_per_neighbour_each_at_its_own_time():
    sc = _small(schedule={"mode": "rates", "cycle_period_s": 1.0}, ranging={"mode": "pairs", "report": "all",
                                                                             "pair_rate_hz": 10.0},
                acoustics={"outlier_rate": 0.0, "range_noise_m": 0.0, "loss_base": 0.0, "max_range_m": 1000.0})
    res = simulate(sc, rng=5)
    hbs = res.heartbeats
    prev = {}
    n_multi = 0
    for hb in hbs:
        ids = [rg.id for rg in hb.ranges]
        n_multi += len(ids) - len(set(ids))
        for rg in hb.ranges:
            assert prev.get(hb.id, -np.inf) - 1e-6 < rg.t <= hb.t + 1e-6
            p = res.positions_at(np.array([rg.t, rg.t]), np.array([hb.id, rg.id]))
            # two-way: the distance at the ranging time (clock offsets ~1e-5 s move it by < 1e-4 m)
            assert rg.r == pytest.approx(np.linalg.norm(p[0] - p[1]), abs=1e-3)
        prev[hb.id] = hb.t
    # 6 pairs at 10 Hz for 60 s, each range reported once
    assert sum(len(h.ranges) for h in hbs) == pytest.approx(6 * 10 * 60, rel=0.02)
    assert n_multi > 1000


def test_latest_report_keeps_one_range_per_neighbour():
    sc = _small(schedule={"mode": "rates", "cycle_period_s": 1.0}, ranging={"mode": "pairs"})
    for hb in simulate(sc, rng=6).heartbeats:
        ids = [rg.id for rg in hb.ranges]
        assert len(ids) == len(set(ids))


def test_occluded_pairs_hear_nothing_and_go_unranged_for_tens_of_seconds():
    sc = _small(ranging={"occlusion_mean_s": 20.0, "visible_mean_s": 20.0}, duration_s=300.0,
                schedule={"cycle_period_s": 2.0})
    res = simulate(sc, rng=7)
    los = LineOfSight(4, 300.0, visible_mean_s=20.0, occlusion_mean_s=20.0, rng=np.random.default_rng([7, 4]))
    rc = res.receptions
    em = res.emissions
    assert not los.occluded(rc["rx"], rc["tx"], em["t_true"][rc["emission"]]).any()
    t_pair = {}
    for k in range(len(rc["rx"])):
        if rc["reported"][k]:
            key = (min(rc["rx"][k], rc["tx"][k]), max(rc["rx"][k], rc["tx"][k]))
            t_pair.setdefault(key, []).append(rc["t_arrival"][k])
    longest = max(np.diff(np.sort(v)).max() for v in t_pair.values())
    assert longest > 20.0
    unoccluded = simulate(sc.with_updates(ranging={"occlusion_mean_s": 0.0}), rng=7)
    assert res.stats["n_received"] < 0.75 * unoccluded.stats["n_received"]


def test_robots_without_depth_sit_at_the_surface_and_report_none():
    sc = _small(sensors={"no_depth": [2]})
    res = simulate(sc, rng=8)
    for hb in res.heartbeats:
        assert (hb.depth is None) == (hb.id == 2)
    tr = res.truth()
    assert np.all(tr["down"][tr["id"] == 2] == 0.0)
    assert np.all(tr["down"][tr["id"] != 2] > 1.0)


def test_no_depth_names_robots_of_the_swarm():
    from shoal.errors import ConfigError
    with pytest.raises(ConfigError, match="sensors.no_depth names robot 9"):
        _small(sensors={"no_depth": [9]})


@pytest.mark.parametrize("name", ["acoustic-random", "intermittent", "radio", "rates"])
def test_presets_load_and_simulate(name):
    assert name in available_presets()
    sc = preset_scenario(name).with_updates(duration_s=20.0)
    res = simulate(sc, rng=1)
    assert len(res.heartbeats) > 10 and sum(len(h.ranges) for h in res.heartbeats) > 10


def test_unknown_preset_is_a_config_error():
    from shoal.errors import ConfigError
    with pytest.raises(ConfigError, match="unknown scenario preset 'nope'; presets: acoustic-random"):
        preset_scenario("nope")


def test_cli_simulate_takes_a_preset(tmp_path, capsys):
    from shoal.cli import main
    assert main(["simulate", "--preset", "rates", "--out", str(tmp_path / "run"), "--seed", "2"]) == 0
    assert 'name = "rates"' in (tmp_path / "run" / "scenario.toml").read_text()
    capsys.readouterr()
    assert main(["simulate", "--out", str(tmp_path / "run2")]) == 2
    err = capsys.readouterr().err
    assert "needs a scenario file or --preset" in err and "Traceback" not in err
    assert main(["simulate", "--preset", "nope", "--out", str(tmp_path / "run3")]) == 2
    assert "unknown scenario preset 'nope'" in capsys.readouterr().err
