"""Live estimates (``causal=True``): each cycle from what the origin knew at its end.

The property, for Method 1, Method 2 and the merged swarm: the rows of cycle
``k`` of the whole log's causal solve equal the last cycle of the causal solve
of the log cut just after cycle ``k`` (the heartbeats emitted before
``boundaries[k + 1]``, on the same cycle grid), at cuts chosen by a seeded rng
plus the first committed cycle.
"""

from dataclasses import replace

import numpy as np
import pytest

from shoal.sim import default_scenario, simulate
from shoal.solve import EXACT_HEADING_OPTIONS, HeadingOptions, build_epochs, exact_log, solve

ATOL_M = 1e-9          # 1 nanometre: positions and sigma of the two routes

#: a swarm wider than its acoustic range: robots 35 m around the centre, heard to 30 m
SPARSE = dict(swarm={"n_robots": 14, "cluster_radius_m": 35.0, "min_separation_m": 5.0},
              motion={"swarm_radius_m": 35.0, "wander_dps": 4.0}, acoustics={"max_range_m": 30.0})
#: a cheaper Method 2 multi-start (the property holds for any options; the default one takes seconds a cycle)
QUICK = dict(n_rotations=12, small_window_robots=0)


def _cut(hbs, ep, k):
    """The log as it stood at the end of cycle ``k`` of ``ep``, on ``ep``'s cycle grid."""
    return build_epochs([h for h in hbs if h.t < ep.boundaries[k + 1]], period_s=ep.period_s, start_s=ep.start_s)


def _assert_live(hbs, *, seed: int, n_cuts: int = 2, cuts=(), **kw):
    """Cycle k of the whole causal solve == the last cycle of the log cut after k; returns the solve.

    At ``n_cuts`` cycles drawn with ``seed``, the first committed one and ``cuts``.
    """
    ep = build_epochs(hbs)
    whole = solve(ep, causal=True, **kw)
    n = len(whole.cycles)
    ks = set(np.random.default_rng(seed).choice(n, size=min(n_cuts, n), replace=False).tolist()) | set(cuts)
    if whole.first_unique_cycle is not None:
        ks.add(whole.first_unique_cycle)
    for k in sorted(ks):
        part = solve(_cut(hbs, ep, k), causal=True, **kw)
        assert len(part.cycles) == k + 1
        a, b = whole.cycles[k], part.cycles[-1]
        ia = np.searchsorted(whole.ids, part.ids)     # a cut need not have heard every robot yet
        assert np.array_equal(whole.ids[ia], part.ids)
        assert (a.status, a.n_candidates, a.message) == (b.status, b.n_candidates, b.message), k
        assert list(a.robot_status[ia]) == list(b.robot_status)
        np.testing.assert_allclose(a.positions[ia], b.positions, rtol=0, atol=ATOL_M)
        np.testing.assert_allclose(a.sigma[ia], b.sigma, rtol=0, atol=ATOL_M)
        assert np.all(np.isnan(np.delete(a.positions, ia, axis=0)))
    return whole


def _sim(seed, n, duration_s, **upd):
    return list(simulate(default_scenario().with_updates(swarm={"n_robots": n}, duration_s=duration_s, **upd),
                         rng=seed).heartbeats)


# ---------------------------------------------------------------------------------------- Method 1

@pytest.mark.parametrize("seed, n, duration_s", [(1, 10, 32.0), (4, 8, 40.0)])
def test_method_1_live_cycle_equals_the_log_cut_after_it(seed, n, duration_s):
    whole = _assert_live(_sim(seed, n, duration_s), seed=seed, method="speed", clusters="off")
    assert whole.first_unique_cycle is not None      # the tracking path is among the cuts


def test_the_smoothed_cycle_reads_past_its_end_so_the_property_can_fail():
    """Without ``causal`` a cycle reads the heartbeats after its end (dead reckoning to its last node)."""
    hbs = _sim(1, 10, 32.0)
    ep = build_epochs(hbs)
    sol = solve(ep, method="speed", clusters="off")
    k = sol.first_unique_cycle
    last = solve(_cut(hbs, ep, k), method="speed", clusters="off").cycles[-1]
    assert np.nanmax(np.abs(sol.cycles[k].positions - last.positions)) > 1e-6


# ---------------------------------------------------------------------------------------- Method 2

def test_method_2_live_cycle_equals_the_log_cut_after_it_synthetic():
    P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [8.0, -10.0]])
    Z = np.array([10.0, 14.0, 8.0, 20.0, 15.0])
    V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.0, -0.5]])
    hbs, _ = exact_log(P0, V, Z, n_cycles=5, range_noise_m=0.02, rng=2)
    whole = _assert_live([replace(h, speed=None) for h in hbs], seed=2, method="heading", **EXACT_HEADING_OPTIONS, **QUICK)
    assert whole.first_unique_cycle is not None


def test_method_2_live_cycle_equals_the_log_cut_after_it_simulated():
    hbs = _sim(3, 4, 20.0, sensors={"speed_log": False})
    whole = _assert_live(hbs, seed=3, method="heading", **QUICK)
    assert any(c.status != "unresolved" for c in whole.cycles)


def test_causal_must_be_a_bool():
    with pytest.raises(TypeError, match="'causal' parameter of solve must be a bool"):
        HeadingOptions(causal="yes")


# ---------------------------------------------------------------------------------------- merged swarm

@pytest.mark.parametrize("seed, upd, n, duration_s", [(11, SPARSE, 14, 24.0), (2, {}, 12, 32.0)])
def test_merged_swarm_live_cycle_equals_the_log_cut_after_it(seed, upd, n, duration_s):
    upd = {**upd, "swarm": {**upd.get("swarm", {}), "n_robots": n}}
    hbs = list(simulate(default_scenario().with_updates(duration_s=duration_s, **upd), rng=seed).heartbeats)
    whole = _assert_live(hbs, seed=seed, n_cuts=3, method="speed", clusters="on")
    assert whole.options["causal"] is True and "swarm" in whole.options    # solve() took the swarm path
    assert whole.first_unique_cycle is not None
    if upd.get("acoustics"):
        assert len(whole.options["clusters"]) > 1


def test_a_robot_heard_late_is_in_no_live_cluster_before_it_is_heard():
    """Robot 3 silent (no heartbeat, nobody ranging it) for the first 3 cycles: the live clusters of
    cycle 1 come from what was heard by then, fewer than the whole log's range graph gives."""
    hbs = list(simulate(default_scenario().with_updates(duration_s=24.0, **SPARSE), rng=11).heartbeats)
    t3 = build_epochs(hbs).boundaries[3]
    late = [replace(h, ranges=tuple(g for g in h.ranges if g.id != 3 or h.t >= t3)) for h in hbs
            if h.id != 3 or h.t >= t3]
    whole = _assert_live(late, seed=1, n_cuts=1, cuts=(1, 2), method="speed", clusters="on")
    n_live = int(whole.cycles[1].message.split(" constellations")[0])
    assert n_live < len(whole.options["clusters"])


def test_a_live_cluster_run_solves_the_last_cycle_of_a_cut_where_its_robots_spoke_early():
    """The cluster of the first robots of the TDMA schedule: in a log cut at a cycle's end its last
    heartbeat is most of a period before the cut, yet the cycle is one the swarm solves."""
    from shoal.solve import SpeedOptions
    from shoal.solve.constellations import Cluster
    from shoal.solve.swarm import SwarmStepper  # internal building block, no public route: private on purpose
    hbs = _sim(11, 14, 24.0)
    ep = build_epochs(hbs)
    k = 3
    cut = _cut(hbs, ep, k)
    cl = Cluster(0, np.arange(5, dtype=np.int64))
    spoke = np.isin(cut.hb_robot, cl.robots)
    assert cut.boundaries[k + 1] - cut.hb_t[spoke].max() > 0.5 * cut.period_s    # what makes it a case
    opts = SpeedOptions(causal=True)
    st = SwarmStepper(cut, 0, opts)
    st._cluster_solution(cl, 0, k)
    run = st._runs[(int(cut.ids[0]), cut.ids[cl.robots].tobytes())][0][0]
    assert run.next_cycle == k + 1


def test_the_live_flip_risk_reads_the_pairs_known_at_the_cycles_end():
    """Four robots, every pair ranged; the range of pair 1-4 is reported by robot 1 only, in its next
    cycle's heartbeat.  Seen at the cycle's end robot 4 hangs on two ranges (it can flip across the
    2-3 line); with the whole log's pairs it is braced."""
    from shoal.model import Heartbeat, Range
    from shoal.solve import CycleEstimate, Solution
    from shoal.solve.flip_risk import annotate_flip_risk
    P = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [11.0, 12.0]])
    c_mps, n_cycles = 1500.0, 3

    def rng_(i, j, t_tx):
        r = float(np.linalg.norm(P[i] - P[j]))
        return Range(j + 1, r, t_tx + r / c_mps)

    hbs = []
    for c in range(n_cycles):
        for j in range(4):
            rs = [rng_(j, i, 4.0 * c + 0.5 * i) for i in range(j) if (i, j) != (0, 3)]
            if j == 0 and c > 0:
                rs.append(rng_(0, 3, 4.0 * (c - 1) + 1.5))      # robot 4's ping of the previous cycle
            hbs.append(Heartbeat(id=j + 1, t=4.0 * c + 0.5 * j, ranges=tuple(rs)))
    ep = build_epochs(hbs)
    assert ep.n_cycles == n_cycles
    nan = np.full((4, 2), np.nan)
    cycles = tuple(CycleEstimate(cycle=k, t=float(ep.boundaries[k + 1]), status="unique", message="",
                                 positions=P - P[0], robot_status=np.full(4, "unique", dtype=object),
                                 depth=np.zeros(4), sigma=nan, covariance=np.full((4, 2, 2), np.nan),
                                 candidates=(P - P[0],), n_candidates=1, cost=0.0, dof=1, nfev=0, n_rejected=0,
                                 rotation_std_deg=0.1) for k in range(1, n_cycles - 1))
    sol = Solution("speed", ep.ids.copy(), 1, ep.period_s, cycles)
    smoothed = annotate_flip_risk(sol, ep, window=1)
    live = annotate_flip_risk(sol, ep, window=1, causal=True)
    for s, c in zip(smoothed.cycles, live.cycles):
        assert not s.robot_flip_risk.any() and list(s.robot_status) == ["unique"] * 4
        assert c.robot_flip_risk[3] and c.robot_status[3] == "ambiguous" and not c.robot_flip_risk[0]
