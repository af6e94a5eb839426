"""shoal.eval.metrics: scores agree with a separate, loop-based computation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoal.eval.metrics import evaluate
from shoal.io.tables import Table, read_estimate, read_truth, write_estimate, write_truth

ATOL_M = 1e-9  # a nanometre: same arithmetic, different route
RNG_SEED = 20261212


def _truth(rng, ids=(0, 1, 2, 3, 4), t_end=40.0, dt=1.0):
    """Robots on gently curving tracks, sampled every dt seconds (absolute NED)."""
    ts = np.arange(0.0, t_end + dt / 2, dt)
    rows = []
    for i in ids:
        p0 = rng.uniform(-30, 30, 2)
        v = rng.uniform(-1, 1, 2)
        w = rng.uniform(-0.05, 0.05)
        for t in ts:
            rows.append((t, i, p0[0] + v[0] * t + 3 * math.sin(w * t), p0[1] + v[1] * t, 10.0 + i))
    rows.sort(key=lambda r: (r[0], r[1]))
    a = np.array(rows)
    return Table({"t": a[:, 0], "id": a[:, 1].astype(int), "north": a[:, 2], "east": a[:, 3],
                  "down": a[:, 4]})


def _slow_truth_at(truth, robot, t):
    """Linear interpolation written out: find the bracketing samples by a loop."""
    samples = sorted((truth["t"][k], truth["north"][k], truth["east"][k])
                     for k in range(len(truth)) if truth["id"][k] == robot)
    for (t0, n0, e0), (t1, n1, e1) in zip(samples, samples[1:]):
        if t0 <= t <= t1:
            w = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
            return (n0 + w * (n1 - n0), e0 + w * (e1 - e0))
    raise AssertionError("time outside truth")


def _slow_percentile(values, q):
    """The 'linear' percentile definition, written out."""
    v = sorted(values)
    pos = (len(v) - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (pos - lo) * (v[hi] - v[lo])


def _estimate(truth, rng, origin=2, cycle_times=None, noise_m=0.3, mirror_cycle=3):
    """An estimate: truth relative to origin + noise; ambiguous early, one mirrored commit cycle."""
    if cycle_times is None:
        cycle_times = 0.37 + 2.5 * np.arange(14)
    ids = sorted(set(truth["id"].tolist()))
    rows = []
    for k, t in enumerate(cycle_times):
        o = _slow_truth_at(truth, origin, t)
        for i in ids:
            p = _slow_truth_at(truth, i, t)
            rel = np.array([p[0] - o[0], p[1] - o[1]])
            if i == origin:
                est = np.zeros(2)
            else:
                est = rel + rng.normal(0, noise_m, 2)
            if k == mirror_cycle:
                est = np.array([est[0], -est[1]])  # mirror image about north
            if k < 2:
                status, c = "unresolved", 8
            elif k == 2 and i % 2:
                status, c = "ambiguous", 3
            else:
                status, c = "unique", 1 if k != 2 else 3
            rows.append((t, i, est[0], est[1], 10.0 + i, status, c))
    return Table({
        "t": np.array([r[0] for r in rows]), "id": np.array([r[1] for r in rows]),
        "north": np.array([r[2] for r in rows]), "east": np.array([r[3] for r in rows]),
        "down": np.array([r[4] for r in rows]),
        "status": np.array([r[5] for r in rows], dtype=object),
        "candidates": np.array([r[6] for r in rows])})


def _slow_scores(est, truth, origin, threshold):
    errs, committed = [], []
    for k in range(len(est)):
        i = int(est["id"][k])
        if i == origin:
            continue
        t = est["t"][k]
        p, o = _slow_truth_at(truth, i, t), _slow_truth_at(truth, origin, t)
        d = math.hypot(est["north"][k] - (p[0] - o[0]), est["east"][k] - (p[1] - o[1]))
        errs.append(d)
        if est["status"][k] == "unique":
            committed.append(d)
    rmse = math.sqrt(sum(d * d for d in committed) / len(committed))
    wrong = sum(1 for d in committed if d > threshold) / len(committed)
    times = sorted(set(est["t"].tolist()))
    first = None
    for n, t in enumerate(times):
        sts = [est["status"][k] for k in range(len(est)) if est["t"][k] == t and est["id"][k] != origin]
        if all(s == "unique" for s in sts):
            first = n
            break
    cands = [max(est["candidates"][k] for k in range(len(est)) if est["t"][k] == t) for t in times]
    return dict(errs=errs, rmse=rmse, p95=_slow_percentile(committed, 95), wrong=wrong,
                frac=len(committed) / len(errs), first=first, times=times, cands=cands)


@pytest.fixture
def case():
    rng = np.random.default_rng(RNG_SEED)
    truth = _truth(rng)
    est = _estimate(truth, rng)
    return truth, est


def test_scores_agree_with_loop_computation(case):
    truth, est = case
    threshold = 1.5
    ev = evaluate(est, truth, wrong_threshold_m=threshold)
    ref = _slow_scores(est, truth, origin=2, threshold=threshold)
    assert ev.origin == 2  # found from the all-zero rows
    np.testing.assert_allclose(ev.errors_m, ref["errs"], atol=ATOL_M)
    assert ev.rmse_m == pytest.approx(ref["rmse"], abs=ATOL_M)
    assert ev.p95_m == pytest.approx(ref["p95"], abs=ATOL_M)
    assert ev.wrong_commit_rate == pytest.approx(ref["wrong"], abs=1e-12)
    assert ev.committed_fraction == pytest.approx(ref["frac"], abs=1e-12)
    assert ev.cycles_to_unique == ref["first"] + 1
    assert ev.time_to_unique_s == pytest.approx(ref["times"][ref["first"]] - ref["times"][0])
    np.testing.assert_array_equal(ev.candidates_per_cycle, ref["cands"])
    np.testing.assert_allclose(ev.cycle_times_s, ref["times"])


def test_mirror_commit_is_a_wrong_commit(case):
    truth, est = case
    ev = evaluate(est, truth, wrong_threshold_m=1.5)
    # the mirrored cycle (4 robots, all committed) and nothing else is far off at 0.3 m noise
    mirrored = np.isclose(est["t"][est["id"] != 2], est["t"][0] + 3 * 2.5)
    far = ev.errors_m > 1.5
    assert np.all(far[~mirrored] == False)  # noqa: E712
    assert far[mirrored].sum() >= 3  # a robot near the north axis may survive a mirror
    assert ev.wrong_commit_rate > 0


def test_without_mirror_no_wrong_commits_and_rmse_near_noise():
    rng = np.random.default_rng(RNG_SEED + 1)
    truth = _truth(rng)
    est = _estimate(truth, rng, noise_m=0.2, mirror_cycle=-1)
    ev = evaluate(est, truth, wrong_threshold_m=1.5)
    assert ev.wrong_commit_rate == 0
    # 2-D Gaussian with sigma 0.2 per axis: RMS horizontal error 0.2*sqrt(2)
    assert ev.rmse_m == pytest.approx(0.2 * math.sqrt(2), rel=0.25)


def test_explicit_origin_wins_and_changes_the_scores(case):
    truth, est = case
    ev2 = evaluate(est, truth)
    ev0 = evaluate(est, truth, origin=0)
    assert ev0.origin == 0
    assert ev0.rmse_m > 3 * ev2.rmse_m  # relative to the wrong robot, the error is large


def test_default_origin_is_smallest_id_when_no_row_is_all_zero(case):
    truth, est = case
    shifted = Table({**est.columns, "north": est["north"] + 1.0})
    assert evaluate(shifted, truth).origin == 0


def test_invariant_to_truth_row_order(case):
    truth, est = case
    perm = np.random.default_rng(5).permutation(len(truth))
    shuffled = Table({k: v[perm] for k, v in truth.columns.items()})
    a, b = evaluate(est, truth), evaluate(est, shuffled)
    np.testing.assert_allclose(a.errors_m, b.errors_m, atol=ATOL_M)


def test_rigid_motion_of_truth_does_not_change_errors(case):
    """Translating the whole truth (same at every t) leaves the configuration alone."""
    truth, est = case
    moved = Table({**truth.columns, "north": truth["north"] + 123.0, "east": truth["east"] - 45.0})
    np.testing.assert_allclose(evaluate(est, moved).errors_m, evaluate(est, truth).errors_m, atol=1e-8)


def test_crlb_ratio(case):
    truth, est = case
    ev = evaluate(est, truth, crlb_m=0.25)
    assert ev.rmse_to_crlb == pytest.approx(ev.rmse_m / 0.25)
    assert evaluate(est, truth).rmse_to_crlb is None


def test_never_unique():
    rng = np.random.default_rng(RNG_SEED + 2)
    truth = _truth(rng)
    est = _estimate(truth, rng, cycle_times=np.array([0.5, 1.5]))  # both cycles unresolved
    ev = evaluate(est, truth)
    assert ev.cycles_to_unique is None and ev.time_to_unique_s is None
    assert ev.n_committed == 0 and math.isnan(ev.rmse_m) and ev.committed_fraction == 0
    d = ev.to_dict()
    assert d["rmse_m"] is None and d["cycles_to_unique"] is None


def test_time_outside_truth_raises(case):
    truth, est = case
    late = Table({**est.columns, "t": est["t"] + 100.0})
    with pytest.raises(ValueError, match="outside the truth"):
        evaluate(late, truth)


def test_robot_missing_from_truth_raises(case):
    truth, est = case
    other = Table({**est.columns, "id": np.where(est["id"] == 4, 9, est["id"])})
    with pytest.raises(ValueError, match="robot 9"):
        evaluate(other, truth)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_bad_threshold_raises(case, bad):
    truth, est = case
    with pytest.raises(ValueError, match="wrong_threshold_m"):
        evaluate(est, truth, wrong_threshold_m=bad)


def test_round_trip_through_csv(case, tmp_path):
    truth, est = case
    write_truth(tmp_path / "t.csv", truth.columns)
    write_estimate(tmp_path / "e.csv", est.columns)
    a = evaluate(read_estimate(tmp_path / "e.csv"), read_truth(tmp_path / "t.csv"))
    b = evaluate(est, truth)
    assert a.rmse_m == pytest.approx(b.rmse_m, abs=1e-5)  # CSV keeps micrometres


def test_crlb_per_row_uses_committed_rows(case):
    truth, est = case
    per_row = np.where(est["status"] == "unique", 0.2, 50.0)
    per_row[np.flatnonzero(est["status"] == "unique")[0]] = np.inf  # an unplaced row is ignored
    ev = evaluate(est, truth, crlb_m=per_row)
    assert ev.crlb_m == pytest.approx(0.2)
    with pytest.raises(ValueError, match="shape"):
        evaluate(est, truth, crlb_m=np.ones(3))


def test_outside_drop_leaves_rows_out_and_counts_them(case):
    truth, est = case
    late_t = est["t"].max() + 100.0
    extra = {k: np.concatenate([v, v[-5:]]) for k, v in est.columns.items()}
    extra["t"][-5:] = late_t
    longer = Table(extra)
    with pytest.raises(ValueError, match="outside the truth"):
        evaluate(longer, truth)
    ev = evaluate(longer, truth, outside="drop")
    assert ev.n_outside == 5
    assert ev.rmse_m == pytest.approx(evaluate(est, truth).rmse_m, abs=ATOL_M)


def test_unplaced_rows_do_not_hide_the_origin_nor_count_as_commits(case):
    truth, est = case
    north, east = est["north"].copy(), est["east"].copy()
    first = est["t"] == est["t"][0]
    north[first], east[first] = np.nan, np.nan  # nobody placed in the first cycle
    status = est["status"].copy()
    status[first] = "unique"  # even if (wrongly) marked unique
    ev = evaluate(Table({**est.columns, "north": north, "east": east, "status": status}), truth)
    assert ev.origin == 2
    assert ev.n_committed == evaluate(est, truth).n_committed
    assert ev.cycles_to_unique == evaluate(est, truth).cycles_to_unique


def test_public_surface_is_pinned():
    import shoal.eval

    assert shoal.eval.__all__ == sorted(shoal.eval.__all__)
    import types

    public = {n for n in dir(shoal.eval) if not n.startswith("_")
              and not isinstance(getattr(shoal.eval, n), types.ModuleType)}
    assert public == set(shoal.eval.__all__)
    assert callable(shoal.eval.crlb)  # the function, not the module of the same name


def test_row_errors_calibration_figures_subsets_and_concatenation():
    from shoal.eval.metrics import RowErrors
    rng = np.random.default_rng(5)
    m = 20_000
    sig = rng.uniform(0.1, 2.0, (m, 2))                     # each row's own sigma per axis
    cov = np.zeros((m, 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = sig[:, 0] ** 2, sig[:, 1] ** 2
    honest = RowErrors(np.arange(m), np.zeros(m, int), np.zeros(m), rng.normal(size=(m, 2)) * sig, cov)
    assert honest.nees_per_axis == pytest.approx(1.0, abs=0.03)
    assert honest.fraction_beyond(3.5) < 0.003              # 0.09 % for two Gaussian axes
    assert honest.fraction_beyond(1.0) == pytest.approx(1 - 0.6827 ** 2, abs=0.01)
    bold = RowErrors(honest.cycle, honest.robot, honest.t_s, 2.0 * honest.error_m, cov)   # sigmas half the truth
    assert bold.nees_per_axis == pytest.approx(4.0, rel=0.03)
    sel = honest.cycle < 100
    part = honest.subset(sel)
    assert len(part) == 100 and np.array_equal(part.error_m, honest.error_m[:100])
    both = RowErrors.concatenate([part, honest.subset(~sel)])
    assert len(both) == m and both.nees_per_axis == pytest.approx(honest.nees_per_axis)
    empty = honest.subset(np.zeros(m, bool))
    assert math.isnan(empty.nees_per_axis) and math.isnan(empty.fraction_beyond())
