"""Issue 5, scale: the faster solve paths of large joint windows pinned to the old ones on a small case."""

import os

import numpy as np
import pytest
import scipy.sparse as sp


@pytest.fixture(scope="module")
def swarm30():
    """A simulated 30-robot swarm wider than its 40 m range: its epochs, robots, and the truth at a window's nodes."""
    from shoal.sim import default_scenario, simulate
    from shoal.solve import build_epochs

    sc = default_scenario().with_updates(
        swarm={"n_robots": 30, "cluster_radius_m": 45.0, "min_separation_m": 5.0}, duration_s=28.0,
        motion={"swarm_radius_m": 45.0, "wander_dps": 4.0}, acoustics={"max_range_m": 40.0})
    res = simulate(sc, rng=11)
    ep = build_epochs(res.heartbeats)

    def truth(win):
        return np.stack([res.positions_at(np.full(ep.n_robots, t), ep.ids)[:, :2] for t in win.nodes_t], axis=1)

    return ep, np.arange(ep.n_robots), truth


@pytest.fixture(scope="module")
def prior_window(swarm30):
    """A 30-robot joint window with the fixed-lag prior (dense block on node 0), its fit, and its normal matrix."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    from shoal.solve._fit import _normal_matrix, fit_window  # kernel-equivalence test: private on purpose

    ep, robots, truth = swarm30
    saved = W.SPARSE_MIN_UNKNOWNS
    W.SPARSE_MIN_UNKNOWNS = 1   # the sparse path, as for hundreds of robots
    try:
        w0 = W.make_window(ep, robots, 0, 1, 3)
        prior = W.marginal_prior(w0, w0.pack(truth(w0)), np.ones(w0.n_ranges, bool))
        win = W.prior_for(W.make_window(ep, robots, 0, 2, 4), *prior)
        tr = truth(win)
        x0 = win.pack(tr + 0.3 * np.random.default_rng(0).standard_normal(tr.shape))
        fit = fit_window(win, x0)
        H = _normal_matrix(win, fit)
    finally:
        W.SPARSE_MIN_UNKNOWNS = saved
    assert sp.issparse(H) and win.n_prior > 0
    return win, fit, H


def test_add_diagonal_keeps_explicit_zeros_and_adds_the_diagonal():
    from shoal.solve._lsq import _pattern_key, add_diagonal  # internal building block, no public route: private on purpose
    H = sp.csc_matrix((np.array([2.0, 0.0, 0.0, 3.0, 1.0]), np.array([0, 1, 0, 1, 2]), np.array([0, 2, 4, 5])),
                      shape=(3, 3))   # explicit zeros at (1, 0) and (0, 1): a rejected range's entries
    d = np.array([0.5, 0.25, 1.0])
    A = add_diagonal(H, d)
    assert A.nnz == H.nnz == 5                                       # the sparse sum would drop the zeros
    assert sp.csc_matrix(H + sp.diags(d)).nnz == 3
    assert np.array_equal(A.toarray(), (H + sp.diags(d)).toarray())
    assert _pattern_key(A) == _pattern_key(add_diagonal(H, 2 * d))   # same pattern, so the factor is reused
    assert np.array_equal(H.data, [2.0, 0.0, 0.0, 3.0, 1.0])         # H itself is left alone
    # no stored diagonal entry: falls back to the sparse sum
    B = sp.csc_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert np.array_equal(add_diagonal(B, np.ones(2)).toarray(), [[1.0, 1.0], [1.0, 1.0]])


def test_block_elimination_covariance_equals_the_sparse_factor_solves(prior_window, monkeypatch):
    """The node-by-node elimination gives the covariance of 2n solves with a sparse factor of H."""
    import shoal.solve._fit as F  # kernel-equivalence test: private on purpose
    win, fit, H = prior_window
    new = F.relative_covariance(win, fit, H)
    # the block route runs on this window (and declines a window that is not Method 1's)
    assert F._last_node_cov_blocks(win, H) is not None
    assert F._last_node_cov_blocks(object(), H) is None
    monkeypatch.setattr(F, "marginal_inverse", lambda h, c: None)       # CHOLMOD's route off: the block route
    blocks = F.relative_covariance(win, fit, H)
    monkeypatch.setattr(F, "_last_node_cov_blocks", lambda w, h: None)   # the old path
    old = F.relative_covariance(win, fit, F._normal_matrix(win, fit))
    for got in (new, blocks):
        assert np.all(np.isfinite(got)) and np.all(got[np.arange(win.n) != win.origin, 0, 0] > 0)
        assert np.allclose(got, old, rtol=1e-8, atol=1e-14)


def _need_cholmod():
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        msg = "the optional CHOLMOD factoriser is not installed (pip install -e '.[cholmod]', needs SuiteSparse)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(msg + " (CI=true: .ci/run installs it, so this check must run)")
        pytest.skip(msg)


def test_marginal_inverse_by_one_cholmod_factor_equals_the_dense_inverse(prior_window, monkeypatch):
    """``(H^-1)`` on chosen columns from the trailing block of one CHOLMOD factor (those columns ordered
    last) equals the dense inverse's block, for the last node, for scattered columns and for all of them;
    without CHOLMOD, or for a matrix that is not positive definite, it declines (None)."""
    _need_cholmod()
    import shoal.solve._fit as F  # kernel-equivalence test: private on purpose
    import shoal.solve._lsq as L  # kernel-equivalence test: private on purpose
    win, fit, H = prior_window
    Hinv = np.linalg.inv(H.toarray())
    last = F._last_node_cols(win).ravel()
    rng = np.random.default_rng(2)
    for cols in (last, rng.permutation(H.shape[0])[:37], np.arange(H.shape[0])):
        C = L.marginal_inverse(H, cols)
        ref = Hinv[np.ix_(cols, cols)]
        assert C.shape == (len(cols), len(cols)) and np.array_equal(C, C.T)
        assert np.allclose(C, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    assert L.marginal_inverse(H, np.array([3, 3])) is None              # repeated columns
    with pytest.raises(ValueError, match=r"columns must lie in \[0, "):
        L.marginal_inverse(H, np.array([-1, 0]))
    # the nested-dissection ordering (used from NESDIS_MIN_UNKNOWNS on) gives the same block
    monkeypatch.setattr(L, "NESDIS_MIN_UNKNOWNS", 1)
    assert L._ordering(H.shape[0]) == "nesdis"
    assert np.allclose(L.marginal_inverse(H, last), Hinv[np.ix_(last, last)], rtol=1e-8,
                       atol=1e-10 * np.abs(Hinv).max())
    assert isinstance(L.sparse_factor(H), L._Cholmod)
    assert L.marginal_inverse(sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]])), np.array([1])) is None
    monkeypatch.setattr(L, "USE_CHOLMOD", False)
    assert L.marginal_inverse(H, last) is None


def test_cached_prior_gram_equals_the_weighted_product(prior_window):
    """``L^T W L`` from the per-window Gram and a correction of the rows whose Huber weight is not 1."""
    win, fit, _ = prior_window
    v = win._blocks(fit.x)[-1][1]   # the prior rows as the normal equations see them (fixed columns zeroed)
    assert v.shape == win.prior_L.shape
    w = np.ones(len(v))
    w[[3, 17, 40]] = [0.3, 0.7, 0.0]
    G1 = win._prior_gram(v, np.ones(len(v)))
    G2 = win._prior_gram(v, w)
    assert np.allclose(G1, v.T @ v, rtol=1e-12, atol=1e-10)
    assert np.allclose(G2, v.T @ (v * w[:, None]), rtol=1e-12, atol=1e-10)


def test_marginal_prior_by_cholesky_equals_the_schur_complement(prior_window, monkeypatch):
    """The fixed-lag prior by Cholesky equals the one by a plain dense solve (the fallback, the old route)."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    win, fit, _ = prior_window
    robots, Lam, mu = W.marginal_prior(win, fit.x, fit.keep)

    def refuse(a):
        raise np.linalg.LinAlgError("forced")

    monkeypatch.setattr(W.np.linalg, "cholesky", refuse)
    r2, Lam2, mu2 = W.marginal_prior(win, fit.x, fit.keep)
    monkeypatch.undo()
    assert np.array_equal(robots, r2) and np.array_equal(mu, mu2)
    assert np.allclose(Lam, Lam2, rtol=1e-9, atol=1e-9 * np.abs(Lam2).max())
    assert Lam.shape == (2 * win.n, 2 * win.n) and np.allclose(Lam, Lam.T)
    # translation is not constrained: both axes' common shifts are in the null space
    for ax in (0, 1):
        t = np.zeros((win.n, 2))
        t[:, ax] = 1.0
        assert np.linalg.norm(Lam @ t.ravel()) <= 1e-6 * np.linalg.norm(Lam)
    ev = np.linalg.eigvalsh(Lam)
    assert ev.min() >= -1e-8 * ev.max()   # positive semi-definite


def test_trackable_peeling_at_once_equals_one_by_one(monkeypatch):
    """``_trackable`` removes every robot below 3 ranged members at once: the same set as the old loop."""
    import shoal.solve._speed as S  # kernel-equivalence test: private on purpose

    def one_by_one(c, robots, origin):   # the former implementation
        keep = set(int(r) for r in robots)
        changed = True
        while changed:
            changed = False
            for j in sorted(keep):
                if j != origin and sum(1 for q in keep if q != j and c[j, q] > 0) < 3:
                    keep.discard(j)
                    changed = True
        return np.array([origin] + sorted(keep - {origin}), np.int64)

    rng = np.random.default_rng(5)
    for trial in range(40):
        n = int(rng.integers(5, 40))
        c = (rng.random((n, n)) < rng.uniform(0.05, 0.4)).astype(int) * rng.integers(1, 4, (n, n))
        c = np.triu(c, 1) + np.triu(c, 1).T
        robots = np.sort(rng.choice(n, int(rng.integers(3, n + 1)), replace=False))
        origin = int(robots[rng.integers(len(robots))])
        monkeypatch.setattr(S, "_pair_ranges", lambda ep, a, b, c=c: (None, c))
        got = S._trackable(None, robots, origin, 0, 3)
        assert np.array_equal(got, one_by_one(c, robots, origin)), trial


def test_csc_pattern_equals_np_unique(prior_window):
    """The column-by-column pattern kernel gives ``np.unique``'s distinct keys and inverse (the former route)."""
    import shoal.solve._csc as C  # kernel-equivalence test: private on purpose
    win, fit, H = prior_window
    blocks = win._blocks(fit.x)
    nx = win.n_x
    keys = [(c[:, None, :] * nx + c[:, :, None]).ravel() for c, _ in blocks[:-1]]
    c0 = blocks[-1][0][0]
    keys += [(c0[None, :] * nx + c0[:, None]).ravel(), np.arange(nx) * (nx + 1)]
    keys = np.concatenate(keys)
    indptr, indices, nnz, slots = C._csc_pattern(keys, nx)
    uk, inv = np.unique(keys, return_inverse=True)
    assert nnz == len(uk) and np.array_equal(slots, inv.ravel())
    assert np.array_equal(indices, uk % nx) and np.array_equal(indptr, np.searchsorted(uk // nx, np.arange(nx + 1)))
    # H as assembled has exactly that structure
    Hc = sp.csc_matrix(H)
    assert np.array_equal(Hc.indptr, indptr) and np.array_equal(Hc.indices, indices)


def test_cholmod_factor_gives_the_superlu_fit(prior_window, monkeypatch):
    """With the optional CHOLMOD (scikit-sparse) the sparse solves give SuperLU's fit, rotation std and covariance."""
    _need_cholmod()
    import shoal.solve._fit as F  # kernel-equivalence test: private on purpose
    import shoal.solve._lsq as L  # kernel-equivalence test: private on purpose
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    win, fit, H = prior_window
    assert isinstance(L.sparse_factor(H + sp.eye(H.shape[0])), L._Cholmod)

    def run(use):
        monkeypatch.setattr(L, "USE_CHOLMOD", use)
        monkeypatch.setattr(W, "SPARSE_MIN_UNKNOWNS", 1)
        L._LAST_FACTOR.clear()
        f = F.fit_window(win, fit.x + 0.05)
        Hf = F._normal_matrix(win, f)
        return f, F.rotation_std(win, f, Hf), F.relative_covariance(win, f, Hf)

    (f1, r1, c1), (f0, r0, c0) = run(True), run(False)
    assert np.array_equal(f1.keep, f0.keep) and f1.passed == f0.passed
    assert np.max(np.abs(f1.x - f0.x)) < 1e-8
    assert abs(r1 - r0) <= 1e-8 * r0 and np.allclose(c1, c0, rtol=1e-8, atol=1e-14)
    # not positive definite: CHOLMOD declines, SuperLU reports the singular matrix as before
    S = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    assert L._cholmod_factor(S) is None
    with pytest.raises(RuntimeError):
        L.sparse_factor(S)


def test_prior_info_from_the_cached_gram_equals_the_product(prior_window):
    """``marginal_prior``'s ``L^T L`` read from the normal equations' Gram (origin's rows redone) is ``L^T L``."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    win, fit, _ = prior_window
    assert getattr(win, "_pgram", None) is not None          # the fit made it
    G = W._prior_info(win)
    ref = win.prior_L.T @ win.prior_L
    assert np.allclose(G, ref, rtol=1e-12, atol=1e-10 * np.abs(ref).max())
    o = win.origin
    assert np.abs(ref[2 * o:2 * o + 2]).max() > 0            # the origin's rows are not the zeroed ones


def test_add_diagonal_at_the_stored_diagonal_slots_equals_the_general_route(prior_window):
    """The window's normal matrix carries its diagonal's slots: adding there gives the general route's matrix."""
    from shoal.solve._lsq import _pattern_key, add_diagonal  # kernel-equivalence test: private on purpose
    win, fit, H = prior_window
    assert getattr(H, "_shoal_diag", None) is not None
    d = np.linspace(0.5, 2.0, H.shape[0])
    A = add_diagonal(H, d)
    plain = sp.csc_matrix((H.data.copy(), H.indices.copy(), H.indptr.copy()), shape=H.shape)   # no slots
    B = add_diagonal(plain, d)
    assert np.array_equal(A.indptr, B.indptr) and np.array_equal(A.indices, B.indices)
    assert np.array_equal(A.data, B.data) and _pattern_key(A) == _pattern_key(B)
    assert np.array_equal(H.diagonal() + d, A.diagonal()) and not np.shares_memory(A.data, H.data)


def test_marginalising_a_robot_the_prior_knows_nothing_about_is_exact():
    """A prior whose dropped robot has no information (singular block) marginalises by the pseudo-inverse:
    the kept block is unchanged, and a dropped robot with information gives the ordinary Schur complement."""
    from shoal.solve._window import _solve_psd  # internal building block, no public route: private on purpose

    rng = np.random.default_rng(3)
    J = rng.standard_normal((9, 6))
    Lam = J.T @ J                                   # robots 0, 1, 2 (x, y each), full rank
    Lam_blind = Lam.copy()
    Lam_blind[4:, :] = 0.0                          # robot 2: no information at all
    Lam_blind[:, 4:] = 0.0
    kv, dv = np.arange(4), np.arange(4, 6)
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(Lam_blind[np.ix_(dv, dv)], Lam_blind[np.ix_(dv, kv)])
    A = Lam_blind[np.ix_(kv, kv)] - Lam_blind[np.ix_(kv, dv)] @ _solve_psd(Lam_blind[np.ix_(dv, dv)],
                                                                           Lam_blind[np.ix_(dv, kv)])
    np.testing.assert_allclose(A, Lam_blind[np.ix_(kv, kv)], atol=1e-12)
    S = Lam[np.ix_(kv, kv)] - Lam[np.ix_(kv, dv)] @ np.linalg.inv(Lam[np.ix_(dv, dv)]) @ Lam[np.ix_(dv, kv)]
    np.testing.assert_allclose(Lam[np.ix_(kv, kv)] - Lam[np.ix_(kv, dv)] @ _solve_psd(Lam[np.ix_(dv, dv)],
                                                                                   Lam[np.ix_(dv, kv)]), S, atol=1e-9)


@pytest.fixture(scope="module")
def prior_case(swarm30):
    """Epochs of a 30-robot swarm, a fixed-lag prior from cycles 1-3 (at the truth), the next window's truth."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose

    ep, robots, truth = swarm30
    w0 = W.make_window(ep, robots, 0, 1, 3)
    prior = W.marginal_prior(w0, w0.pack(truth(w0)), np.ones(w0.n_ranges, bool))
    return ep, robots[1:], prior, truth   # the next window without robot 0: one robot marginalised out


def test_prior_root_by_cholesky_equals_the_eigendecomposition(prior_case):
    """The Cholesky square root of the prior has the eigendecomposition's rank (2c - 2 rows, the translations
    dropped) and the same information matrix; its cheap Gram is its own L^T L."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    _, _, (_, Lam, _), _ = prior_case
    A = 0.5 * (Lam + Lam.T)
    L1, G1 = W._prior_root_eigh(A)
    L2, G2 = W._prior_root(A)
    c = len(A) // 2
    assert len(L1) == len(L2) == 2 * c - 2
    scale = np.abs(A).max()
    assert np.abs(L2.T @ L2 - L1.T @ L1).max() <= 1e-9 * scale
    assert np.abs(G2 - L2.T @ L2).max() <= 1e-9 * scale
    assert np.abs(L2.reshape(len(L2), c, 2).sum(axis=1)).max() <= 1e-9 * np.abs(L2).max()   # translation free
    # not translation invariant (a robot tied to the frame) or singular: the eigendecomposition decides
    B = A.copy()
    B[0, 0] += 0.1 * scale
    assert len(W._prior_root(B)[0]) == len(W._prior_root_eigh(B)[0]) == 2 * c - 1
    o = np.r_[0:2, 4:2 * c]   # robot 1 marginalised out, left without information: rank 2c - 4
    Z = np.zeros_like(A)
    Z[np.ix_(o, o)] = A[np.ix_(o, o)] - A[o, 2:4] @ np.linalg.solve(A[2:4, 2:4], A[2:4, o])
    assert len(W._prior_root(Z)[0]) == len(W._prior_root_eigh(Z)[0]) == 2 * c - 4


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("shift_m", [0.0, 4.0])
def test_tracked_fit_is_the_same_with_either_square_root(prior_case, monkeypatch, sparse, shift_m):
    """Old (eigendecomposition) and new (Cholesky) prior rows give the same minimum, chi-square and dof, on the
    dense (compiled) and the sparse path -- also with a prior 4 m off for one robot, where prior rows are far
    beyond the Huber threshold (either basis): they keep weight 1, so the choice of basis cannot matter."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    from shoal.solve._fit import fit_window  # kernel-equivalence test: private on purpose

    ep, robots, (pr, Lam, mu), truth = prior_case
    mu = mu.copy()
    mu[5] += shift_m
    if sparse:
        monkeypatch.setattr(W, "SPARSE_MIN_UNKNOWNS", 1)
    out = []
    for root in (W._prior_root_eigh, W._prior_root):
        monkeypatch.setattr(W, "_prior_root", root)
        win = W.prior_for(W.make_window(ep, robots, 0, 2, 4), pr, Lam, mu)
        assert win.is_sparse == sparse and win.n_prior == 2 * win.n - 2
        tr = truth(win)[win.robots]
        x0 = win.pack(tr + 0.3 * np.random.default_rng(0).standard_normal(tr.shape))
        f = fit_window(win, x0)
        e = win.residuals(f.x)[-win.n_prior:]
        out.append((f, np.abs(e).max()))
    (f1, m1), (f2, m2) = out
    if shift_m:
        assert min(m1, m2) > 2.5          # prior rows outside the Huber threshold (2.5 sigma)
    assert f1.dof == f2.dof and np.array_equal(f1.keep, f2.keep)
    assert abs(f1.chi2 - f2.chi2) <= 1e-6 * f1.chi2
    assert np.abs(f1.x - f2.x).max() <= 1e-5


def test_huber_weights_leave_the_non_robust_rows_at_one():
    from shoal.solve._lsq import _rho, huber_weights  # internal building block, no public route: private on purpose
    e = np.array([0.5, -4.0, 5.0, -6.0])
    rb = np.array([True, True, False, False])
    assert np.allclose(huber_weights(e, 2.5, rb), [1.0, 2.5 / 4.0, 1.0, 1.0])
    m = np.array([True, True, True, False])
    assert np.isclose(_rho(e, 2.5, m, rb), 0.125 + (2.5 * 4.0 - 0.5 * 2.5 ** 2) + 12.5)


def test_dead_reckon_and_depth_grouped_by_robot_equal_the_per_robot_masks():
    """One sort by robot gives bit-identical values to interpolating each robot's points by a mask."""
    from shoal.sim import default_scenario, simulate
    from shoal.solve import build_epochs
    sc = default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=12.0)
    ep = build_epochs(simulate(sc, rng=3).heartbeats)
    rng = np.random.default_rng(4)
    rb = rng.integers(0, ep.n_robots, size=(40, 3))
    t = rng.uniform(ep.boundaries[0] - 2.0, ep.boundaries[-1] + 2.0, size=(40, 3))
    dr, dz = ep.dead_reckon(rb, t), ep.depth(rb, t)
    assert dr.shape == (40, 3, 2) and dz.shape == (40, 3) and np.all(np.isfinite(dr))
    ref_dr, ref_dz = np.full_like(dr, np.nan), np.zeros_like(dz)
    for i in np.unique(rb):
        sel = rb == i
        grid, cum, v0, moves = ep._dr_grid(int(i), 0.1)
        assert moves is None                   # no movement vectors in this log: the samples alone
        ref_dr[sel, 0] = np.interp(t[sel], grid, cum[:, 0])
        ref_dr[sel, 1] = np.interp(t[sel], grid, cum[:, 1])
        early = sel & (t < grid[0])   # before the robot's grid: its first velocity held, backwards
        ref_dr[early] = cum[0] + v0 * (t[early] - grid[0])[:, None]
        ts, ds = ep._series(int(i), "depth")
        ref_dz[sel] = np.interp(t[sel], ts, ds)
    assert np.array_equal(dr, ref_dr) and np.array_equal(dz, ref_dz)
    assert ep.dead_reckon(np.zeros(0, int), np.zeros(0)).shape == (0, 2)
    assert ep.depth(1, float(t[0, 0])).shape == ()


def test_marginal_prior_schur_complement_equals_the_dense_one(prior_window, monkeypatch):
    """The syrk Schur complement of node 0 equals ``Hkk - Hmk^T Hmm^-1 Hmk`` (the fallback's formula)."""
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    win, fit, _ = prior_window
    _, lam, mu = W.marginal_prior(win, fit.x, fit.keep)
    boom = lambda a: (_ for _ in ()).throw(np.linalg.LinAlgError("forced"))  # noqa: E731
    monkeypatch.setattr(W.np.linalg, "cholesky", boom)                    # the dense-solve fallback
    _, ref, mu2 = W.marginal_prior(win, fit.x, fit.keep)
    assert np.array_equal(lam, lam.T) and np.array_equal(mu, mu2)
    assert np.allclose(lam, ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())


def test_chained_syrk_downdates_equal_the_dense_products():
    """Two downdates in a row (a block two nodes from an eliminated one) read the lower triangle only."""
    from shoal.solve._fit import _mirror_lower, _spd_inverse, _sym_downdate_lower  # kernel-equivalence test: private on purpose
    rng = np.random.default_rng(5)
    X = rng.standard_normal((60, 60))
    C = X @ X.T + 60 * np.eye(60)
    B1, B2 = 0.2 * rng.standard_normal((60, 60)), 0.2 * rng.standard_normal((60, 50))
    Cu = C.copy()
    Cu[np.triu_indices(60, 1)] = 7.0                        # a stale upper triangle is ignored
    got = _mirror_lower(_sym_downdate_lower(_sym_downdate_lower(Cu, B1), B2))
    assert np.allclose(got, C - B1 @ B1.T - B2 @ B2.T, rtol=0, atol=1e-12 * np.abs(C).max())
    assert np.allclose(_spd_inverse(got), np.linalg.inv(got), rtol=1e-10, atol=1e-14)
    with pytest.raises(np.linalg.LinAlgError):
        _spd_inverse(-C)


def test_normal_operator_products_equal_the_assembled_matrix(prior_window, monkeypatch):
    """The LM's matrix-free normal matrix: same g (bit for bit), diagonal, products and pattern key as the
    assembled ``H``, and the fit through it reaches the fit through the assembled matrices."""
    import shoal.solve._fit as F  # kernel-equivalence test: private on purpose
    import shoal.solve._lsq as L  # kernel-equivalence test: private on purpose
    import shoal.solve._window as W  # kernel-equivalence test: private on purpose
    win, fit, H = prior_window
    monkeypatch.setattr(W, "SPARSE_MIN_UNKNOWNS", 1)
    x = fit.x + 0.01 * np.random.default_rng(1).standard_normal(win.n_x)
    e = win.residuals(x)
    w = L.huber_weights(e, 2.5, win.robust_rows()) * win.range_mask(fit.keep)
    Hs, g = win.normal_equations(x, e, w)
    op, g2 = win.normal_operator(x, e, w)
    assert isinstance(op, L.NormalOperator) and np.array_equal(g, g2)
    assert np.allclose(op.diagonal(), Hs.diagonal(), rtol=1e-12, atol=0)
    for v in (np.random.default_rng(2).standard_normal(win.n_x), np.eye(win.n_x)[3]):
        assert np.allclose(op @ v, Hs @ v, rtol=1e-12, atol=1e-12 * np.abs(Hs @ v).max())
    assert op.key == L._pattern_key(Hs) and op.nnz == Hs.nnz
    A = op.matrix()
    assert np.array_equal(A.data, Hs.data) and np.array_equal(A.indices, Hs.indices)
    L._LAST_FACTOR.clear()
    f1 = F.fit_window(win, fit.x + 0.05)
    monkeypatch.setattr(W.Window, "normal_operator", W.Window.normal_equations)   # assembled every iteration
    L._LAST_FACTOR.clear()
    f0 = F.fit_window(win, fit.x + 0.05)
    assert np.array_equal(f1.keep, f0.keep) and f1.nfev == f0.nfev
    assert np.max(np.abs(f1.x - f0.x)) < 1e-8


def test_mirror_lower_copies_the_lower_triangle():
    """The compiled mirror gives ``tril(A) + tril(A, -1).T`` exactly, for C and Fortran order (BLAS output)."""
    from shoal.solve._kernels import _mirror_lower_numpy, mirror_lower  # kernel-equivalence test: private on purpose
    A = np.random.default_rng(7).standard_normal((150, 150))
    for X in (A, np.asfortranarray(A), A[:1, :1]):
        S = mirror_lower(X)
        assert np.array_equal(S, _mirror_lower_numpy(X)) and np.array_equal(S, S.T)
        assert np.array_equal(np.tril(S), np.tril(X))


def test_csc_pattern_of_rows_equals_the_keys_pattern(prior_window):
    """The pattern built from the Jacobian's rows (the prior one dense row) equals ``_csc_pattern`` of the keys
    spelled out, on the window's own rows and on random rows with repeated columns."""
    import shoal.solve._csc as C  # kernel-equivalence test: private on purpose
    win, fit, _ = prior_window
    blocks = win._blocks(fit.x)
    rows = [c.ravel() for c, _ in blocks[:-1]] + [blocks[-1][0][0], np.arange(win.n_x)]
    widths = [np.full(len(c), c.shape[1]) for c, _ in blocks[:-1]] + [[blocks[-1][0].shape[1]], np.ones(win.n_x)]
    cases = [(np.concatenate([[0], np.cumsum(np.concatenate(widths))]).astype(np.int64), np.concatenate(rows), win.n_x)]
    rng = np.random.default_rng(4)
    for _ in range(5):
        nx = int(rng.integers(5, 40))
        w = rng.integers(1, 9, size=int(rng.integers(1, 30)))
        w[rng.integers(len(w))] = nx + 3          # one wide row (repeats inside)
        cases.append((np.concatenate([[0], np.cumsum(w)]).astype(np.int64), rng.integers(0, nx, w.sum()), nx))
    for row_ptr, cols, nx in cases:
        got = C._csc_pattern_rows(row_ptr, cols, nx)
        ref = C._csc_pattern(C._row_keys(row_ptr, cols, nx), nx)
        assert got[2] == ref[2] and all(np.array_equal(a, b) for a, b in zip(got, ref))
