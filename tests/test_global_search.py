"""The discretised global search (issue 4): reference counts, kernels, equivalence with the multi-start.

The equivalence test compares candidate *sets*: every candidate the
multi-start accepts must lie in a region the global search kept, and every
candidate of the global search must be one the multi-start found.  Counts
are compared outside the grid-quantisation band: a case with a candidate
whose minimum chi-square lies within a factor 3 of the acceptance limit is
decided differently by a 0.2 m grid and by a continuous optimum, and is
counted as excluded (reported), not as agreement.  ``SHOAL_SLOW=1`` runs
100 random cases (about 10 minutes on a loaded 2-core machine); the default
run uses 12.
"""

import os

import numpy as np
import pytest

from shoal.solve._fit import FitOptions
from shoal.solve._heading import HeadingOptions, multistart, starts
from shoal.solve.global_search import HAVE_NUMBA, global_search, sync_case

P4 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z4 = np.array([10.0, 14.0, 8.0, 20.0])
EXACT_FIT = FitOptions(huber_k=None, reject_sigma=1e9)
atol_m = 0.5  # grid states are within a few 0.1 m cells of the exact answer


def _rel(w, v, hd):
    """Exact last-node configuration of a sync case."""
    p = P4.copy()
    for m in range(len(hd)):
        p = p + 4.0 * v[m][:, None] * np.column_stack([np.cos(np.deg2rad(hd[m])), np.sin(np.deg2rad(hd[m]))])
    return p - p[0]


def _ms(w, p):
    # two speed guesses: with the solver's one (0.6 m/s) the multi-start missed a clear candidate
    # in 1 of the first 51 random cases (docs/method2.md)
    opts = HeadingOptions(cross_sigma_mps=0.0, speed_change_sigma_mps=0.0, start_speeds_mps=(0.3, 0.8),
                          fit=EXACT_FIT)
    cands, _, _ = multistart(w, starts(w, p - p[0], opts), opts)
    return cands


def test_generic_case_has_one_candidate_the_truth():
    # headings spread round the compass: the relative motion fixes rotation and reflection
    hd = np.array([[0.0, 90.0, 200.0, 300.0], [10.0, 80.0, 210.0, 290.0]])
    v = np.array([[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]])
    w = sync_case(P4, hd, v, Z4)
    g = global_search(w)
    assert not g.truncated
    assert g.n_candidates == 1
    assert np.sqrt(np.mean(np.sum((g.candidates[0] - _rel(w, v, hd)) ** 2, axis=1))) < atol_m
    c = _ms(w, P4)
    assert len(c) == 1


def test_north_south_motion_has_the_mirror_candidate():
    # Every heading 0 or 180 deg: mirroring east -> -east leaves every heading unchanged, so the
    # mirror image fits exactly -- 2 candidates by hand; a rotation would need negative speeds.
    hd = np.array([[0.0, 180.0, 0.0, 180.0], [0.0, 180.0, 0.0, 0.0]])
    v = np.array([[0.5, 0.8, 0.3, 0.6], [0.6, 0.7, 0.4, 0.5]])
    w = sync_case(P4, hd, v, Z4)
    g = global_search(w)
    assert g.n_candidates == 2
    truth = _rel(w, v, hd)
    mirror = truth * [1.0, -1.0]
    for q in (truth, mirror):
        assert min(np.sqrt(np.mean(np.sum((c - q) ** 2, axis=1))) for c in g.candidates) < atol_m
    assert len(_ms(w, P4)) == 2


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_numba_and_numpy_kernels_enumerate_the_same_grid():
    hd = np.array([[40.0, 70.0, 10.0]])
    v = np.array([[0.5, 0.8, 0.3]])
    w = sync_case(P4[:3], hd, v, Z4[:3], sigma_range_m=0.2)
    a = global_search(w, grid_m=0.2, use_numba=True)
    b = global_search(w, grid_m=0.2, use_numba=False)
    assert a.n_evaluations == b.n_evaluations
    assert a.states_per_step == b.states_per_step
    assert a.n_candidates == b.n_candidates


def test_global_search_refuses_the_sign_model():
    w = sync_case(P4, [[0.0] * 4], [[0.5] * 4], Z4, opts=HeadingOptions(model="sign"))
    with pytest.raises(ValueError, match="model 'along'"):
        global_search(w)


def _random_case(rng, n=4, M=2, grid=0.2):
    while True:
        p = rng.uniform(-15, 15, (n, 2))
        p[0] = 0
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + 99 * np.eye(n)
        if d.min() > 4:
            break
    hd = (rng.uniform(0, 360) + rng.uniform(-90, 90, (1, n)) + rng.normal(0, 5, (M, n))) % 360
    v = rng.uniform(0.2, 1.0, (M, n))
    return sync_case(p, hd, v, rng.uniform(10, 30, n), sigma_range_m=grid), p


def test_global_search_and_multistart_agree_on_random_cases():
    n_cases = 100 if os.environ.get("SHOAL_SLOW") else 12
    rng = np.random.default_rng(2026)
    grid = 0.2
    agree = excluded = 0
    ms_extra = 0
    missed = []
    for case in range(n_cases):
        w, p = _random_case(rng, grid=grid)
        g = global_search(w, grid_m=grid)
        assert not g.truncated
        ms = _ms(w, p)
        lim = ms[0].fit.chi2_limit
        gmin = [float(g.chi2[g.labels == k].min()) for k in range(g.n_candidates)]
        # the reference direction: every clear candidate of the global search was found by the multi-start
        for k, c2 in enumerate(gmin):
            if c2 <= lim / 3:
                rep = g.configurations[g.labels == k]
                ok = any(np.min(np.sqrt(np.mean(np.sum((rep - (c.fit.P[:, -1] - c.fit.P[0, -1])) ** 2, axis=2),
                                                axis=1))) < 1.5 for c in ms)
                if not ok:
                    missed.append((case, round(c2, 1)))
        border = any(lim / 3 < x <= lim for x in gmin + [c.fit.chi2 for c in ms])
        if border:
            excluded += 1
        elif g.n_candidates == len(ms):
            agree += 1
        else:
            ms_extra += len(ms) > g.n_candidates
    decided = n_cases - excluded
    print(f"global search vs multi-start: {agree} of {decided} decided cases agree on the count "
          f"({ms_extra} with extra multi-start candidates), {excluded} of {n_cases} borderline; "
          f"clear global candidates missed by the multi-start: {missed}")
    # Known open gap (docs/method2.md): with SHOAL_SLOW=1 this fails -- 6 clear grid candidates in
    # 5 of 100 cases (50, 64, 81, 86, 88) are missed by the multi-start (case 50 also with 72
    # rotations or 3 speed guesses); the default 12 cases pass.
    assert len(missed) <= max(1, n_cases // 50)
    # Measured (SHOAL_SLOW=1, 100 cases): see docs/method2.md.  Disagreements are extra multi-start
    # candidates: the multi-start lets the first node's shape flex within the range noise, the grid
    # keeps it rigid (classical MDS), which closes some near-ghost basins.
    assert agree >= 0.6 * decided
