"""shoal.eval.peers: each peer recovers an exact shape after alignment; missing packages are rows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoal.eval import peers
from shoal.eval.peers import (
    PEERS,
    classical_mds,
    compare,
    cycle_ranges,
    format_table,
    procrustes_align,
)
from shoal.io.tables import Table
from shoal.model import Heartbeat, Range

EXACT_ATOL_M = 1e-6     # closed-form routes on exact data
SOLVER_ATOL_M = 1e-3    # iterative / conic solvers on exact data (a millimetre)
PERIOD_S = 4.0


def _layout(n=6, seed=4):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-25, 25, (n, 2))
    D = rng.uniform(5, 40, n)
    return P, D


def _dist(P):
    return np.linalg.norm(P[:, None] - P[None], axis=-1)


def _static_log(P, depth, n_cycles=3, drop=()):
    """Static robots, TDMA slots 0.2 s apart, exact 3-D ranges to every other robot."""
    n = len(P)
    hbs = []
    for k in range(n_cycles):
        for i in range(n):
            t = PERIOD_S * k + 0.2 * i + 0.1
            rs = tuple(Range(j + 1, float(math.sqrt(((P[i] - P[j]) ** 2).sum() + (depth[i] - depth[j]) ** 2)),
                             t - 0.05) for j in range(n) if j != i and (i, j) not in drop and (j, i) not in drop)
            hbs.append(Heartbeat(id=i + 1, t=t, depth=float(depth[i]), heading=0.0, speed=0.0, ranges=rs))
    return hbs


def _static_truth(P, depth, t_end):
    n = len(P)
    t = np.repeat([0.0, t_end], n)
    return Table({"t": t, "id": np.tile(np.arange(1, n + 1), 2), "north": np.tile(P[:, 0], 2),
                  "east": np.tile(P[:, 1], 2), "down": np.tile(depth, 2)})


def test_procrustes_undoes_rotation_and_reflection():
    P, _ = _layout()
    Y = P - P[2]
    c, s = math.cos(1.1), math.sin(1.1)
    X = (P @ np.array([[c, -s], [s, c]])) * [1, -1] + [40.0, -7.0]
    np.testing.assert_allclose(procrustes_align(X, Y, 2), Y, atol=EXACT_ATOL_M)
    # without reflection a mirror image cannot be undone
    assert np.abs(procrustes_align(X, Y, 2, allow_reflection=False) - Y).max() > 1.0


def test_classical_mds_reproduces_distances_and_is_deterministic():
    P, _ = _layout(8)
    D = _dist(P)
    X = classical_mds(D)
    np.testing.assert_allclose(_dist(X), D, atol=EXACT_ATOL_M)
    np.testing.assert_allclose(X.mean(axis=0), 0.0, atol=EXACT_ATOL_M)  # centred
    # equivalence: classical MDS of exact distances is PCA of the centred points, up to axis signs
    C = P - P.mean(axis=0)
    _, _, Vt = np.linalg.svd(C, full_matrices=False)
    pca = C @ Vt.T
    for a in range(2):
        assert min(np.abs(X[:, a] - pca[:, a]).max(), np.abs(X[:, a] + pca[:, a]).max()) < EXACT_ATOL_M
    # deterministic sign: the same input relabelled back gives the same axes
    perm = np.random.default_rng(1).permutation(len(P))
    X2 = classical_mds(D[np.ix_(perm, perm)])
    np.testing.assert_allclose(X2[np.argsort(perm)], X, atol=EXACT_ATOL_M)


def test_classical_mds_fills_a_missing_pair():
    P, _ = _layout(7)
    D = _dist(P)
    D[0, 5] = D[5, 0] = np.nan
    X = classical_mds(D)
    err = np.abs(_dist(X) - _dist(P))
    assert np.isfinite(X).all() and np.nanmax(err) < 0.5 * np.nanmax(_dist(P))


@pytest.mark.parametrize("name", list(PEERS))
def test_each_peer_recovers_an_exact_shape(name):
    fn, module = PEERS[name]
    if module is not None:
        pytest.importorskip(module)
    P, _ = _layout(7)
    D = _dist(P)
    X = fn(D, 0, 0.1)
    Y = P - P[0]
    tol = EXACT_ATOL_M if name == "classical_mds" else SOLVER_ATOL_M
    np.testing.assert_allclose(procrustes_align(X, Y, 0), Y, atol=tol)


@pytest.mark.parametrize("name", ["sdp", "factor_graph"])
def test_peers_that_take_missing_pairs(name):
    fn, module = PEERS[name]
    pytest.importorskip(module)
    P, _ = _layout(7)
    D = _dist(P)
    D[1, 4] = D[4, 1] = np.nan  # still globally rigid: 20 of 21 pairs
    Y = P - P[0]
    np.testing.assert_allclose(procrustes_align(fn(D, 0, 0.1), Y, 0), Y, atol=SOLVER_ATOL_M)


def test_factor_graph_is_robust_to_one_outlier():
    pytest.importorskip("gtsam")
    P, _ = _layout(8)
    D = _dist(P)
    D[2, 6] = D[6, 2] = D[2, 6] + 5.0  # a late multipath arrival
    Y = P - P[0]
    err = np.abs(procrustes_align(PEERS["factor_graph"][0](D, 0, 0.1), Y, 0) - Y).max()
    plain = np.abs(procrustes_align(classical_mds(D), Y, 0) - Y).max()
    assert err < plain


def test_cycle_ranges_are_horizontal_and_symmetric():
    P, depth = _layout(5)
    cyc = cycle_ranges(_static_log(P, depth, drop={(0, 3)}))
    assert len(cyc) == 3
    c = cyc[1]
    np.testing.assert_array_equal(c.ids, np.arange(1, 6))
    H = _dist(P)
    H[0, 3] = H[3, 0] = np.nan
    np.testing.assert_allclose(c.horizontal_m, H, atol=1e-9)
    np.testing.assert_allclose(c.depth_m, depth, atol=1e-9)
    assert not c.mask[0, 3] and c.mask[0, 1]


def test_compare_on_exact_static_log_recovers_truth():
    P, depth = _layout(6)
    hbs = _static_log(P, depth)
    truth = _static_truth(P, depth, 3 * PERIOD_S + 1)
    res = compare(hbs, truth, methods=list(PEERS))
    assert [r.method for r in res] == list(PEERS)
    for r in res:
        if r.status == "not installed":
            continue
        assert r.status == "ok", r.status
        assert r.aligned
        assert r.evaluation.rmse_m < SOLVER_ATOL_M
        assert r.evaluation.wrong_commit_rate == 0
        assert r.n_cycles == 3
    text = format_table(res, ratios={r.method: 2.0 for r in res})
    assert "classical_mds" in text and "Procrustes" in text and "RMSE/CRLB" in text


def test_missing_package_is_a_row_not_a_crash(monkeypatch):
    P, depth = _layout(5)
    monkeypatch.setattr(peers, "_installed", lambda module: module is None)
    res = compare(_static_log(P, depth), _static_truth(P, depth, 20.0), methods=["classical_mds", "sdp", "smacof"])
    assert [r.status for r in res] == ["ok", "not installed", "not installed"]
    assert "not installed" in format_table(res)


def test_failing_peer_is_reported(monkeypatch):
    P, depth = _layout(5)

    def boom(D, o, s):
        raise RuntimeError("diverged")

    monkeypatch.setitem(peers.PEERS, "classical_mds", (boom, None))
    res = compare(_static_log(P, depth), _static_truth(P, depth, 20.0), methods=["classical_mds"])
    assert res[0].status.startswith("failed") and "diverged" in res[0].status


def test_unknown_method():
    P, depth = _layout(4)
    with pytest.raises(ValueError, match="unknown method"):
        compare(_static_log(P, depth), _static_truth(P, depth, 20.0), methods=["nope"])


def test_shared_rows_are_the_rows_every_method_placed(monkeypatch):
    """A peer that places no robot in the second cycle: 2 of 3 cycles placed, and every method is also
    scored on the rows of the other two cycles alone."""
    from shoal.eval.metrics import horizontal_errors

    P, depth = _layout(5)
    rng = np.random.default_rng(7)
    truth = _static_truth(P, depth, 3 * PERIOD_S + 1)
    real = peers.PEERS["classical_mds"][0]
    calls = []

    def noisy(D, o, s):                      # errors of a few decimetres, so the RMSEs differ by rows
        return real(D, o, s) + rng.normal(0, 0.3, (len(D), 2))

    def skips_second(D, o, s):
        calls.append(1)
        X = real(D, o, s)
        return np.full_like(X, np.nan) if len(calls) == 2 else X

    monkeypatch.setitem(peers.PEERS, "noisy", (noisy, None))
    monkeypatch.setitem(peers.PEERS, "skippy", (skips_second, None))
    res = {r.method: r for r in compare(_static_log(P, depth), truth, methods=["noisy", "skippy"])}
    cycles = sorted(set(np.asarray(res["noisy"].estimate["cycle"]).tolist()))
    assert len(cycles) == 3
    assert res["noisy"].placed_fraction == 1.0 and res["skippy"].placed_fraction == pytest.approx(2 / 3)
    assert res["noisy"].n_shared_rows == res["skippy"].n_shared_rows == 2 * 4      # 2 cycles x 4 robots
    est = res["noisy"].estimate
    keep = (np.asarray(est["cycle"]) != cycles[1]) & (np.asarray(est["id"]) != 1)
    sub = Table({k: np.asarray(est[k])[keep] for k in ("t", "id", "north", "east")})
    want = float(np.sqrt(np.mean(horizontal_errors(sub, truth, 1) ** 2)))
    assert res["noisy"].shared_rmse_m == pytest.approx(want, rel=1e-12)
    assert res["noisy"].shared_rmse_m != pytest.approx(res["noisy"].evaluation.rmse_m, rel=1e-6)
    text = format_table(list(res.values()))
    assert "placed %" in text and "RMSE shared m" in text and "cycles" not in text


# ---- the GTSAM track peers: the whole log as a pose graph (batch LM, ISAM2) ---------------------

def _moving():
    P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0], [3.0, -10.0]])
    V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2], [0.2, 0.5]])
    return P0, V, np.array([10.0, 14.0, 8.0, 20.0, 12.0])


@pytest.mark.parametrize("incremental", [False, True])
def test_gtsam_track_recovers_a_moving_swarm_exactly(incremental):
    pytest.importorskip("gtsam")
    from shoal.eval._gtsam import gtsam_track
    from shoal.solve import exact_log

    P0, V, Z = _moving()
    hbs, truth = exact_log(P0, V, Z, n_cycles=6)
    est = gtsam_track(hbs, incremental=incremental)
    assert est.cycle.tolist() == (list(range(2, 6)) if incremental else list(range(6)))   # ISAM2 after its warmup
    for t, X in zip(est.t_s, est.positions):
        rel = truth(t) - truth(t)[0]
        # the compass fixes the rotation: right without any alignment
        np.testing.assert_allclose(X - X[0], rel, atol=SOLVER_ATOL_M)


def test_gtsam_isam2_is_causal():
    """Changing the ranges of the last cycles changes none of ISAM2's earlier estimates (and the batch's)."""
    pytest.importorskip("gtsam")
    from dataclasses import replace

    from shoal.eval._gtsam import gtsam_track
    from shoal.solve import exact_log

    P0, V, Z = _moving()
    hbs, _ = exact_log(P0, V, Z, n_cycles=7, range_noise_m=0.05, rng=2)
    later = [replace(h, ranges=tuple(replace(r, r=r.r + 3.0) for r in h.ranges)) if h.t >= 20.0 else h
             for h in hbs]
    a, b = gtsam_track(hbs, incremental=True), gtsam_track(later, incremental=True)
    early = a.t_s < 20.0                           # estimated before the changed heartbeats were sent
    assert early.sum() >= 2
    # equal up to the solver's rounding: later poses shift the variables' numbering, so their elimination order
    np.testing.assert_allclose(a.positions[early], b.positions[early], rtol=0, atol=1e-5)
    assert np.abs(a.positions[~early] - b.positions[~early]).max() > 0.01
    c, d = gtsam_track(hbs), gtsam_track(later)
    assert np.abs(c.positions[:2] - d.positions[:2]).max() > 1e-6   # the smoothed batch sees the whole log


def _moving_log():
    """The moving swarm, 6 cycles, 5 cm range noise: (heartbeats, truth table every 0.5 s)."""
    from shoal.solve import exact_log

    P0, V, Z = _moving()
    hbs, truth = exact_log(P0, V, Z, n_cycles=6, range_noise_m=0.05, rng=1)
    ts = np.arange(0.0, 25.0, 0.5)
    pos = np.array([truth(t) for t in ts])
    tab = Table({"t": np.repeat(ts, 5), "id": np.tile(np.arange(1, 6), len(ts)),
                 "north": pos[:, :, 0].ravel(), "east": pos[:, :, 1].ravel(), "down": np.tile(Z, len(ts))})
    return hbs, tab


def test_compare_runs_the_gtsam_track_peers_aligned():
    pytest.importorskip("gtsam")
    hbs, tab = _moving_log()
    res = compare(hbs, tab, methods=["classical_mds", "gtsam_batch", "gtsam_isam2"])
    by = {r.method: r for r in res}
    assert all(r.status == "ok" and r.aligned for r in res), [r.status for r in res]
    assert by["gtsam_isam2"].n_cycles == 4 and by["gtsam_batch"].n_cycles == 6
    # odometry and each range at its own time beat the snapshot of each cycle
    assert by["gtsam_batch"].evaluation.rmse_m < 0.5 * by["classical_mds"].evaluation.rmse_m
    assert by["gtsam_isam2"].evaluation.rmse_m < 0.5 * by["classical_mds"].evaluation.rmse_m


def test_gtsam_track_peers_use_every_range_of_an_irregular_log():
    """The radio preset: 1 Hz heartbeats at each robot's own phase, every pair ranged two-way twice a second,
    several ranges to one neighbour in a heartbeat.  Each range at its own time, both GTSAM peers land within
    a few range sigmas of the truth, well under the snapshot of each cycle, on the cycle asked for."""
    pytest.importorskip("gtsam")
    from collections import Counter

    from shoal.sim import preset_scenario, simulate

    scn = preset_scenario("radio").with_updates(duration_s=30.0, ranging={"pair_rate_hz": 2.0})
    res = simulate(scn, rng=1)
    hbs = list(res.heartbeats)
    truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
    assert max(max(Counter(r.id for r in h.ranges).values()) for h in hbs if h.ranges) >= 2
    range_noise_m = scn.acoustics.range_noise_m
    out = compare(hbs, truth, methods=["classical_mds", "gtsam_batch", "gtsam_isam2"], range_noise_m=range_noise_m,
                  period_s=2.0)
    by = {r.method: r for r in out}
    assert all(r.status == "ok" for r in out), [r.status for r in out]
    for m in ("gtsam_batch", "gtsam_isam2"):
        ev = by[m].evaluation
        assert ev.rmse_m < 3 * range_noise_m and ev.wrong_commit_rate == 0.0, (m, ev.rmse_m)
        assert ev.rmse_m < 0.6 * by["classical_mds"].evaluation.rmse_m, m
        ts = np.unique(np.asarray(by[m].estimate["t"], float))
        np.testing.assert_allclose(np.diff(ts), 2.0, atol=1e-9)           # the cycle of period_s, not the log's 1 s
    assert by["gtsam_batch"].n_cycles >= 14 and by["gtsam_isam2"].n_cycles >= 13


def test_track_peers_are_also_scored_as_they_came(monkeypatch):
    """The compass fixes the GTSAM peers' frame: unaligned they are as good as aligned on a clean log, and
    a mirror image of their output is scored as the error it is, not aligned away."""
    pytest.importorskip("gtsam")
    from shoal.eval._gtsam import TrackEstimate

    hbs, tab = _moving_log()
    by = {r.method: r for r in compare(hbs, tab, methods=["classical_mds", "gtsam_batch"])}
    assert by["classical_mds"].as_is is None
    ok = by["gtsam_batch"]
    assert ok.as_is.rmse_m < 1.5 * ok.evaluation.rmse_m + SOLVER_ATOL_M and ok.as_is.wrong_commit_rate == 0
    text = format_table(list(by.values()))
    assert "as is RMSE m" in text

    def mirrored(heartbeats, origin, range_noise_m, period_s=None):
        from shoal.eval._gtsam import gtsam_track
        est = gtsam_track(heartbeats, origin=origin, range_noise_m=range_noise_m, period_s=period_s)
        return TrackEstimate(est.ids, est.cycle, est.t_s, est.positions * [1.0, -1.0], est.depth_m)

    monkeypatch.setitem(peers.TRACK_PEERS, "mirrored", (mirrored, "gtsam"))
    m, = compare(hbs, tab, methods=["mirrored"])
    assert m.evaluation.rmse_m == pytest.approx(ok.evaluation.rmse_m, rel=1e-6)   # aligned: the mirror is undone
    assert m.as_is.rmse_m > 10 * ok.as_is.rmse_m and m.as_is.wrong_commit_rate > 0.5


def test_compare_scores_the_solver_estimate_asked_for():
    """The live estimate (each cycle from the heartbeats before its end) is not the smoothed one."""
    from shoal.sim import default_scenario, simulate

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 8}, duration_s=40.0), rng=3)
    truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
    got = {est: compare(res.heartbeats, truth, methods=["shoal"], solver_estimate=est)[0].evaluation
           for est in ("smoothed", "live")}
    assert got["smoothed"].n_committed > 0 and got["live"].n_committed > 0
    assert got["smoothed"].rmse_m < got["live"].rmse_m          # the whole log beats the data up to each cycle
