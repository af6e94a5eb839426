"""The Cramer-Rao bound under the simulator's own sensor model (heading and speed samples).

The odometry model of :func:`shoal.eval.crlb.crlb` treats each cycle's
displacement as one independent measurement.  The logs are not made that
way: a robot reports one compass heading (and speed) per heartbeat, the dead
reckoning interpolates between consecutive samples, so one sample's error enters *both* intervals it
touches, and the compass has a per-robot bias.  The functions here bound
the configuration with the samples themselves as the measurements:

* unknowns, per robot ``i``: its horizontal position ``a_i`` at its first
  sample, the true heading ``psi_ik`` and (with a speed log or without one)
  the true speed ``s_ik`` at each of its sample times ``t_ik``, and
  optionally its compass bias ``b_i``;
* motion: ``p_i(t) = a_i + X_i(t; psi, s) + m_i(t)``, ``X_i`` the dead
  reckoning of :meth:`shoal.solve.epochs.Epochs.dead_reckon` (heading and
  speed linear between samples, held before the first and after the last),
  ``m_i`` what the true motion does beyond it (wander between samples, a
  current).  ``m_i`` is taken as KNOWN: a genie that can only help the
  estimator, so the bound stays a lower bound on the real data;
* measurements: headings ``h_ik = psi_ik + b_i + N(0, heading_sigma^2)``;
  speeds ``s_ik (1 + N(0, f^2))`` (the simulator's multiplicative noise;
  its Fisher information ``1 / (f s)^2 + 2 / s^2`` includes the variance
  term); 3-D ranges between ``p_rx(t_rx)`` and ``p_tx(t_tx)`` at their own
  times, known depths, ``N(0, sigma_r^2)``, no outliers (all in the
  estimator's favour).

Translation is the only gauge (headings are absolute): it is fixed by holding
the origin robot's ``a``, which no configuration (relative to the origin)
depends on.

:func:`crlb_sensors` is the bound from given samples and ranges;
:func:`shoal.eval.crlb.crlb_for_sim` feeds it a simulation, cycle by cycle.
See ``docs/benchmarks/bounds.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from shoal.eval.crlb._dead_reckoning import dead_reckon_track
from shoal.eval.crlb._nodes import EIG_RTOL
from shoal.eval.crlb._noise import BoundUnknowns, check_bound_noise
from shoal.noise import SensorNoise

__all__ = ["SensorBound", "crlb_sensors"]

#: Speeds below this (m/s) count as this in the speed log's Fisher information.
MIN_SPEED_MPS = 1e-3

#: The default sensors with no extrapolation model: a bound that knows the motion past each last sample.
NO_EXTRAPOLATION = SensorNoise(extrapolation_sigma_m=0.0)


@dataclass(frozen=True)
class SensorBound:
    """:func:`crlb_sensors`: the bound on the north-frame configuration at query times.

    Attributes
    ----------
    per_robot_m : ndarray, shape (n_query, n_robots)
        ``sqrt(trace)`` of each robot's 2x2 covariance bound relative to the
        origin at the query time, metres (0 for the origin, ``inf`` where the
        data cannot place it).
    rms_m : ndarray, shape (n_query,)
        RMS of ``per_robot_m`` over the robots but the origin: the bound on
        the north-frame RMSE.
    rotation_std_deg : ndarray, shape (n_query,)
        Bound on the std of the best-fit rotation of the configuration (about
        its centroid, robots but the origin) to the truth, degrees.
    shape_rms_m : ndarray, shape (n_query,)
        Bound on the RMSE left after the best rigid motion (rotation and
        translation), metres: the shape alone.
    covariance : ndarray, shape (n_query, 2 * n_robots, 2 * n_robots)
        Joint covariance bound of the relative positions ``(robot, north/east)``, m^2.
    n_parameters : int
        Unknowns in the Fisher matrix (after the gauge).
    model_error_m : ndarray, shape (n_query, n_robots, 2) or None
        With the model offsets given: the (linearised) error of the efficient
        estimator that takes the dead reckoning as exact, i.e. ignores the
        motion between samples, relative to the origin, metres.  Not part of
        the bound: the price of the dead-reckoning model.
    model_rms_m, model_rotation_deg : ndarray, shape (n_query,) or None
        Its RMS over the robots but the origin, and its best-fit rotation.
    """

    per_robot_m: np.ndarray
    rms_m: np.ndarray
    rotation_std_deg: np.ndarray
    shape_rms_m: np.ndarray
    covariance: np.ndarray = field(repr=False)
    n_parameters: int = 0
    model_error_m: np.ndarray | None = field(default=None, repr=False)
    model_rms_m: np.ndarray | None = None
    model_rotation_deg: np.ndarray | None = None


class _SensorModel:
    """The parameters and whitened measurement rows of :func:`crlb_sensors`' model.

    One block of columns per robot over ALL its samples given here: ``a``
    (2), the headings (K), the speeds (K, unless known), the compass bias
    (1, if modelled), the process steps (2K, if modelled); the common range
    scale last.  A view of the first ``n`` samples of each robot (what was
    known at some time) uses a subset of these columns, so the information of
    measurements whose rows do not change as later samples arrive can be
    summed once (:func:`crlb_for_sim`).
    """

    def __init__(self, rob, ts, hd_rad, sp, n: int, noise: SensorNoise, unknowns: BoundUnknowns, move_dt=None):
        check_bound_noise(noise, unknowns)
        self.n, self.noise, self.unknowns = n, noise, unknowns
        # each sample's movement vector interval (s), NaN where it carries none
        move_dt = np.full(len(ts), np.nan) if move_dt is None else np.asarray(move_dt, float)
        self.keep_speed = unknowns.speed != "known"
        self.has_bias = unknowns.compass_bias_std_deg is not None
        self.has_proc = unknowns.process_sigma_m is not None
        self.tracks, self.moves, self.base, nxt = [], [], np.zeros(n, np.int64), 0
        for i in range(n):
            sel = np.flatnonzero(rob == i)
            sel = sel[np.argsort(ts[sel], kind="stable")]
            K = len(sel)
            self.base[i] = nxt
            if K == 0:  # never heard from: cannot be dead-reckoned, so it is not placed (its ranges dropped)
                self.tracks.append(None)
                self.moves.append(None)
                nxt += 2
                continue
            self.tracks.append((sel, ts[sel], np.unwrap(hd_rad[sel]), sp[sel], K))
            self.moves.append(move_dt[sel])
            nxt += 2 + K + (K if self.keep_speed else 0) + (1 if self.has_bias else 0) + (2 * K if self.has_proc else 0)
        self.has_scale = unknowns.range_scale_sigma is not None
        self.scale_col = nxt  # the common range scale, last (one column for the whole log)
        self.dim = nxt + (1 if self.has_scale else 0)

    def n_samples(self, i: int) -> int:
        return 0 if self.tracks[i] is None else self.tracks[i][4]

    def _offsets(self, i: int):
        """Column offsets of robot i's headings, speeds, bias and process steps (from its base)."""
        K = self.n_samples(i)
        o_s = 2 + K
        o_b = o_s + (K if self.keep_speed else 0)
        o_w = o_b + (1 if self.has_bias else 0)
        return 2, o_s, o_b, o_w

    def columns(self, i: int, k: int) -> np.ndarray:
        """Columns of robot i's parameters that exist with its first ``k`` samples."""
        if self.tracks[i] is None or k == 0:
            return np.zeros(0, np.int64)
        o_h, o_s, o_b, o_w = self._offsets(i)
        c = [np.arange(2), o_h + np.arange(k)]
        if self.keep_speed:
            c.append(o_s + np.arange(k))
        if self.has_bias:
            c.append(np.array([o_b]))
        if self.has_proc:
            c.append(o_w + np.arange(2 * k))
        return self.base[i] + np.concatenate(c)

    def last_sample_t(self, i: int, k: int | None = None) -> float:
        """Time of robot i's k-th sample (its last one with ``k=None``), s; -inf without samples."""
        if self.tracks[i] is None or k == 0:
            return -math.inf
        t_i = self.tracks[i][1]
        return float(t_i[-1] if k is None else t_i[k - 1])

    def position_rows(self, i: int, t_at, k: int | None = None):
        """(m, 2, cols) Jacobian of robot i's positions at times ``t_at`` and the column indices.

        From robot i's first ``k`` samples (all with ``None``): positions past
        the k-th sample are extrapolated as :func:`dead_reckon_track` does.
        """
        t_at = np.asarray(t_at, float)
        if self.tracks[i] is None:
            return np.broadcast_to(np.eye(2), (len(t_at), 2, 2)).copy(), self.base[i] + np.arange(2)
        _, t_i, psi_i, s_i, K = self.tracks[i]
        k = K if k is None else int(k)
        t_i, psi_i, s_i = t_i[:k], psi_i[:k], s_i[:k]
        _, dX = dead_reckon_track(t_i, psi_i, s_i, t_at)
        if not self.keep_speed:
            dX = dX[:, :, :k]
        J = np.concatenate([np.broadcast_to(np.eye(2), (len(t_at), 2, 2)), dX], axis=2)
        o_h, o_s, o_b, o_w = self._offsets(i)
        cols = [np.arange(2), o_h + np.arange(k)] + ([o_s + np.arange(k)] if self.keep_speed else [])
        if self.has_proc:
            # process steps: w_j moves the robot over its interval j (linear in time), and after it
            T_last = float(np.median(np.diff(t_i))) if k > 1 else 4.0
            ends = np.r_[t_i[1:], t_i[-1] + T_last]
            frac = np.clip((t_at[:, None] - t_i[None, :]) / (ends - t_i)[None, :], 0.0, None)
            frac[:, :-1] = np.minimum(frac[:, :-1], 1.0)
            W = np.zeros((len(t_at), 2, 2 * k))
            W[:, 0, 0::2] = frac
            W[:, 1, 1::2] = frac
            J = np.concatenate([J, W], axis=2)
            cols.append(o_w + np.arange(2 * k))
        return J, self.base[i] + np.concatenate(cols)

    def range_rows(self, rx, tx, trx, ttx, sep, k=None):
        """COO ``(rows, cols, vals)`` of the whitened range rows, row ``m`` for range ``m``.

        ``k`` (n_robots,): samples of each robot to dead-reckon from (all with
        ``None``); no end may be a robot without samples.
        """
        rows_i, cols_i, vals = [], [], []
        if len(rx):
            h = sep[:, :2]
            rr = np.sqrt((sep ** 2).sum(axis=1))
            g = np.where(rr[:, None] > 0, h / np.where(rr > 0, rr, 1.0)[:, None], 0.0) / self.noise.range_noise_m
            for end, t_end, sign in ((rx, trx, 1.0), (tx, ttx, -1.0)):
                for i in np.unique(end):
                    m = np.flatnonzero(end == i)
                    J, cols = self.position_rows(int(i), t_end[m], None if k is None else k[i])
                    v = sign * np.einsum("mc,mcp->mp", g[m], J)
                    rows_i.append(np.repeat(m, len(cols)))
                    cols_i.append(np.tile(cols, len(m)))
                    vals.append(v.ravel())
            if self.has_scale:  # r = (1 + kappa) |sep|: d r / d kappa = |sep| at kappa = 0
                rows_i.append(np.arange(len(rx))), cols_i.append(np.full(len(rx), self.scale_col))
                vals.append(rr / self.noise.range_noise_m)
        return _coo(rows_i, cols_i, vals)

    def prior_rows(self):
        """COO ``(rows, cols, vals)`` of the sample and prior rows, and each row's ``(robot, sample)``.

        A row needs robot ``robot``'s samples up to index ``sample``
        (``(-1, -1)``: none, the range-scale prior).
        """
        noise, unk = self.noise, self.unknowns
        rows_i, cols_i, vals, need = [], [], [], []
        r0 = 0

        def put(r, c, v, i, j):
            nonlocal r0
            rows_i.append(r0 + r), cols_i.append(c), vals.append(v)
            need.append(np.column_stack([np.full(len(j), i), j]))
            r0 += len(j)

        if self.has_scale:
            put(np.array([0]), np.array([self.scale_col]), np.array([1.0 / unk.range_scale_sigma]), -1, np.array([-1]))
        sh = math.radians(noise.compass_noise_deg)
        for i in range(self.n):
            if self.tracks[i] is None:
                continue
            _, t_i, psi_i, s_i, K = self.tracks[i]
            b = self.base[i]
            o_h, o_s, o_b, o_w = self._offsets(i)
            k = np.arange(K)
            if self.has_bias:  # h_k = psi_k + bias + noise: two entries per row
                put(np.r_[k, k], np.r_[b + o_h + k, np.full(K, b + o_b)], np.full(2 * K, 1.0 / sh), i, k)
                need[-1] = need[-1][:K]
            else:
                put(k, b + o_h + k, np.full(K, 1.0 / sh), i, k)
            if unk.speed == "log":
                sv = np.maximum(s_i, MIN_SPEED_MPS)
                info = 1.0 / (noise.speed_noise_frac * sv) ** 2 + 2.0 / sv ** 2
                put(k, b + o_s + k, np.sqrt(info), i, k)
            if self.keep_speed and unk.speed_change_sigma_mps is not None and K > 1:
                k1 = np.arange(K - 1)
                w = 1.0 / unk.speed_change_sigma_mps
                put(np.r_[k1, k1], np.r_[b + o_s + k1, b + o_s + 1 + k1],
                    np.r_[np.full(K - 1, -w), np.full(K - 1, w)], i, k1 + 1)
                need[-1] = need[-1][:K - 1]
            if self.has_bias:
                put(np.array([0]), np.array([b + o_b]), np.array([1.0 / math.radians(unk.compass_bias_std_deg)]),
                    i, np.array([0]))
            if self.has_proc:
                put(np.arange(2 * K), b + o_w + np.arange(2 * K), np.full(2 * K, 1.0 / unk.process_sigma_m),
                    i, np.repeat(k, 2))
            mv = np.flatnonzero(np.isfinite(self.moves[i]) & (self.moves[i] > 0))
            if mv.size:
                r, c, v = self.move_rows(i, mv)
                put(r, c, v, i, np.repeat(mv, 2))
        r, c, v = _coo(rows_i, cols_i, vals)
        return r, c, v, (np.concatenate(need) if need else np.zeros((0, 2), np.int64))

    def move_rows(self, i: int, mv: np.ndarray):
        """COO ``(rows, cols, vals)`` of robot i's movement vectors at its samples ``mv``: two rows each (north, east).

        The vector of sample ``k`` measures ``p_i(t_k) - p_i(t_k - dt_k)``
        (the motion beyond the dead reckoning known, as everywhere here),
        rotated by the compass bias where it is modelled.
        """
        noise = self.noise
        _, t_i, psi_i, s_i, K = self.tracks[i]
        t1 = t_i[mv]
        t0 = t1 - self.moves[i][mv]
        J, cols = self.position_rows(i, np.r_[t1, t0])
        m = len(mv)
        dJ = J[:m] - J[m:]                                         # (m, 2, cols): the first position cancels
        X, _ = dead_reckon_track(t_i, psi_i, s_i, np.r_[t1, t0])
        D = X[:m] - X[m:]                                          # (m, 2) the displacement, metres
        sd = np.sqrt((noise.move_frac ** 2 * np.sum(D ** 2, axis=1) + noise.move_floor_m ** 2) / 2.0)
        vals = dJ / sd[:, None, None]
        rows = np.repeat(np.arange(2 * m), len(cols))
        cc = np.tile(cols, 2 * m)
        vv = vals.reshape(2 * m, len(cols)).ravel()
        if self.has_bias:   # R(b) D: d/db at b = 0 is (-east, north)
            o_b = self._offsets(i)[2]
            rows = np.r_[rows, np.arange(2 * m)]
            cc = np.r_[cc, np.full(2 * m, self.base[i] + o_b)]
            vv = np.r_[vv, (np.column_stack([-D[:, 1], D[:, 0]]) / sd[:, None]).ravel()]
        return rows, cc, vv

    def query_rows(self, tq, origin: int, k=None) -> np.ndarray:
        """(Q, 2n, dim) Jacobian of every robot's position relative to the origin at times ``tq``."""
        tq = np.asarray(tq, float)
        G = np.zeros((len(tq), 2 * self.n, self.dim))
        Jo, co = self.position_rows(origin, tq, None if k is None else k[origin])
        for i in range(self.n):
            if i == origin or (k is not None and k[i] == 0):
                continue  # a robot without samples yet has no rows (it is not placed)
            Ji, ci = self.position_rows(i, tq, None if k is None else k[i])
            G[:, 2 * i:2 * i + 2, ci] += Ji
            G[:, 2 * i:2 * i + 2, co] -= Jo
        return G


def _coo(rows_i, cols_i, vals):
    if not vals:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(rows_i).astype(np.int64), np.concatenate(cols_i).astype(np.int64), np.concatenate(vals)


def _gram(rows, cols, vals, n_rows: int, dim: int):
    """``J^T J`` of the COO rows (sparse, ``dim`` x ``dim``)."""
    import scipy.sparse

    J = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(n_rows, dim))
    return (J.T @ J).tocsr(), J


def crlb_sensors(sample_robot, sample_t_s, sample_heading_deg, sample_speed_mps,
                 range_rx, range_tx, range_t_rx_s, range_t_tx_s, range_separation_m,
                 query_t_s, query_positions_m=None, *, n_robots: int, origin: int = 0,
                 noise: SensorNoise = NO_EXTRAPOLATION, unknowns: BoundUnknowns = BoundUnknowns(),
                 range_model_offset_m=None,
                 query_model_offset_m=None, sample_move_dt_s=None) -> SensorBound:
    """Cramer-Rao bound on the north-frame configuration from the raw samples.

    The model is in this module's docstring (:mod:`shoal.eval.crlb._sensors`)
    and in ``docs/benchmarks/bounds.md``: one compass heading (and
    speed) per heartbeat, dead reckoning between samples, ranges at their own
    times, the true motion beyond the dead reckoning known (genie), outliers
    absent.  Evaluated at the true values.  With
    ``noise.extrapolation_sigma_m`` > 0, a query time past a robot's last
    sample adds the unpredicted motion since that sample
    (:meth:`SensorNoise.extrapolation_covariance_m2`, independent of the data) to
    the bound: the filtering bound.

    Parameters
    ----------
    sample_robot : ndarray of int, shape (S,)
        Robot index of each heartbeat sample.
    sample_t_s, sample_heading_deg, sample_speed_mps : ndarray, shape (S,)
        Its time (s), TRUE heading (deg clockwise from north) and TRUE speed
        (m/s) at that time.
    range_rx, range_tx : ndarray of int, shape (R,)
        Receiver and transmitter of each range.
    range_t_rx_s, range_t_tx_s : ndarray, shape (R,)
        Arrival and emission times of each ping, seconds.
    range_separation_m : ndarray, shape (R, 3)
        TRUE NED vector from the transmitter at ``t_tx`` to the receiver at
        ``t_rx``, metres (its horizontal part over its length is the range's
        gradient; depths known).
    query_t_s : ndarray, shape (Q,)
        Times at which the configuration is bounded.
    query_positions_m : ndarray, shape (Q, n_robots, 2 or 3), optional
        True positions at the query times (NED, metres), for the rotation and
        shape parts; without them those are ``inf``.
    range_model_offset_m : ndarray, shape (R,), optional
        What the motion beyond the dead reckoning (``m`` above) adds to each
        true range, metres; with ``query_model_offset_m`` (Q, n_robots, 2),
        ``m`` at the query times, it gives ``model_error_m``.
    n_robots, origin : int
        Robot count and the origin's index.
    noise : SensorNoise
        The sensors (range, compass, speed-log and movement-vector noise) and
        the extrapolation model; default :data:`NO_EXTRAPOLATION`, the
        defaults without one (the genie past the last sample too).
    unknowns : BoundUnknowns
        What the bound leaves unknown beyond the positions (default: speeds
        from a speed log, the rest known).
    sample_move_dt_s : ndarray, shape (S,), optional
        The interval (s) of each sample's movement vector (``Heartbeat.move``,
        a displacement), NaN where it carries none: a measurement of the
        robot's displacement over ``[t - dt, t]`` (``noise.move_frac``,
        ``move_floor_m``).

    Returns
    -------
    SensorBound
    """
    rob = np.asarray(sample_robot, np.int64)
    ts = np.asarray(sample_t_s, float)
    hd = np.deg2rad(np.asarray(sample_heading_deg, float))
    sp = np.asarray(sample_speed_mps, float)
    rx, tx = np.asarray(range_rx, np.int64), np.asarray(range_tx, np.int64)
    trx, ttx = np.asarray(range_t_rx_s, float), np.asarray(range_t_tx_s, float)
    sep = np.asarray(range_separation_m, float).reshape(-1, 3)
    tq = np.atleast_1d(np.asarray(query_t_s, float))
    n = int(n_robots)
    if not (0 <= origin < n):
        raise ValueError(f"origin must be a robot index in [0, {n}); got {origin}")
    for nm, a in (("sample_robot", rob), ("range_rx", rx), ("range_tx", tx)):
        if len(a) and (a.min() < 0 or a.max() >= n):
            raise ValueError(f"{nm} must hold robot indices in [0, {n})")
    if not (len(rx) == len(tx) == len(trx) == len(ttx) == len(sep)):
        raise ValueError("the range arrays must have one length")

    model = _SensorModel(rob, ts, hd, sp, n, noise, unknowns, move_dt=sample_move_dt_s)
    if model.tracks[origin] is None:
        raise ValueError(f"the origin (robot {origin}) has no heartbeat sample: it cannot be dead-reckoned")
    silent = np.array([tr_ is None for tr_ in model.tracks])
    if silent.any():
        ok = ~(silent[rx] | silent[tx])
        rx, tx, trx, ttx, sep = rx[ok], tx[ok], trx[ok], ttx[ok], sep[ok]
        if range_model_offset_m is not None:
            range_model_offset_m = np.asarray(range_model_offset_m, float)[ok]
    r1, c1, v1 = model.range_rows(rx, tx, trx, ttx, sep)
    r2, c2, v2, _ = model.prior_rows()
    F, J = _gram(np.r_[r1, len(rx) + r2], np.r_[c1, c2], np.r_[v1, v2],
                 len(rx) + (int(r2.max()) + 1 if len(r2) else 0), model.dim)
    free = np.ones(model.dim, bool)
    free[model.base[origin]:model.base[origin] + 2] = False  # the gauge: the origin's first position held
    for i in np.flatnonzero(silent):
        free[model.base[i]:model.base[i] + 2] = False
    fi = np.flatnonzero(free)
    jte = None
    if range_model_offset_m is not None:
        # linearised efficient estimate with m = 0 assumed: d_theta = F^-1 J^T W (range offsets)
        ew = np.zeros(J.shape[0])
        ew[:len(rx)] = np.asarray(range_model_offset_m, float) / noise.range_noise_m
        jte = (J.T @ ew)[fi]
    gaps = np.array([[0.0 if silent[i] else t - model.last_sample_t(i) for i in range(n)] for t in tq])
    return _sensor_bound(F[fi][:, fi].toarray(), model.query_rows(tq, origin)[:, :, fi], silent, origin,
                         noise.extrapolation_covariance_m2(gaps.reshape(len(tq), n), origin), query_positions_m, jte,
                         query_model_offset_m)


def _sensor_bound(F, G, silent, origin: int, extra_cov_m2, query_positions_m=None, jte=None,
                  query_model_offset_m=None) -> SensorBound:
    """The bound at the query times from the information ``F`` over the free parameters.

    ``G`` (Q, 2n, p): the relative positions' rows; ``extra_cov_m2`` (Q, n, n):
    per-axis covariance of the robots' unpredicted motion since their last
    samples relative to the origin (independent of the data), added to the bound; ``jte`` (p,):
    ``J^T W e`` of the range model offsets, for the model error.
    """
    nq, w2 = G.shape[0], G.shape[1]
    n = w2 // 2
    Gf = G.reshape(nq * w2, -1)
    try:
        cf = scipy.linalg.cho_factor(F, lower=True, check_finite=False)
        Y = scipy.linalg.cho_solve(cf, Gf.T, check_finite=False)
        unplaced = np.zeros(w2 * nq, bool)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(F)
        ok = w > EIG_RTOL * max(w.max(initial=0.0), 1e-300)
        Y = V[:, ok] @ ((V[:, ok].T @ Gf.T) / w[ok, None])
        unplaced = np.abs(Gf @ V[:, ~ok]).max(axis=1, initial=0.0) > 1e-9 * max(np.abs(Gf).max(), 1.0)
    cov = np.stack([Gf[q * w2:(q + 1) * w2] @ Y[:, q * w2:(q + 1) * w2] for q in range(nq)]).reshape(nq, w2, w2)
    others = np.arange(n) != origin
    # the unpredicted motion: robot i's relative position moves by e_i - e_origin
    cov = cov + np.kron(np.asarray(extra_cov_m2, float).reshape(nq, n, n), np.eye(2))
    model_err = None
    if jte is not None:
        dtheta = Y.T @ jte  # = G F^-1 J^T W e, by the symmetry of F
        mq = np.zeros((nq, n, 2)) if query_model_offset_m is None else \
            np.asarray(query_model_offset_m, float).reshape(nq, n, 2)
        model_err = dtheta.reshape(nq, n, 2) - (mq - mq[:, origin:origin + 1])
        model_err[:, origin] = 0.0
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    unplaced = unplaced.reshape(nq, n, 2).any(axis=2) | silent[None, :]
    per = np.sqrt(np.clip(np.einsum("qicic->qi", cov.reshape(nq, n, 2, n, 2)), 0.0, None))
    per[unplaced] = np.inf
    per[:, origin] = 0.0
    rms = np.sqrt(np.mean(per[:, others] ** 2, axis=1)) if others.any() else np.zeros(nq)

    # rotation about the centroid (robots but the origin) and the shape left after a rigid motion
    rot = np.full(nq, np.inf)
    shape = np.full(nq, np.inf)
    idx = np.flatnonzero(others)
    if query_positions_m is not None and len(idx) >= 2:
        Pq = np.asarray(query_positions_m, float).reshape(nq, n, -1)[:, :, :2]
        for q in range(nq):
            iq = idx[~unplaced[q, idx]]
            if len(iq) < 2:
                continue
            cq = np.ravel(np.column_stack([2 * iq, 2 * iq + 1]))
            rot[q], shape[q] = _rotation_and_shape(cov[q][np.ix_(cq, cq)], Pq[q, iq] - Pq[q, origin])
    m_rms = m_rot = None
    if model_err is not None:
        m_rms = np.sqrt(np.mean(np.sum(model_err[:, others & ~silent] ** 2, axis=2), axis=1))
        m_rot = np.full(nq, np.nan)
        if query_positions_m is not None and len(idx) >= 2:
            for q in range(nq):
                iq = idx[~silent[idx]]
                if len(iq) < 2:
                    continue
                c = Pq[q, iq] - Pq[q, iq].mean(axis=0)
                d = model_err[q, iq]
                m_rot[q] = math.degrees(float(np.sum(c[:, 0] * d[:, 1] - c[:, 1] * d[:, 0]) / np.sum(c ** 2)))
    return SensorBound(per_robot_m=per, rms_m=rms, rotation_std_deg=rot, shape_rms_m=shape,
                       covariance=cov, n_parameters=int(F.shape[0]), model_error_m=model_err,
                       model_rms_m=m_rms, model_rotation_deg=m_rot)


def _rotation_and_shape(cov: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """Bound on the best-fit rotation (deg) and on the RMS left after the best rigid motion (m).

    ``cov`` (2m, 2m): covariance bound of the relative positions ``q`` (m, 2).
    Linearised Procrustes: the rotation about the centroid is
    ``sum(c x d) / sum(|c|^2)`` for errors ``d``, ``c = q - mean(q)``; the
    residual is the error projected off the translations and that rotation.
    """
    m = len(q)
    c = q - q.mean(axis=0)
    rv = np.column_stack([-c[:, 1], c[:, 0]]).ravel()
    g = rv / float(c.ravel() @ c.ravel())
    rot = math.degrees(math.sqrt(max(float(g @ cov @ g), 0.0)))
    B = np.column_stack([np.tile([1.0, 0.0], m), np.tile([0.0, 1.0], m), rv])
    Q, _ = np.linalg.qr(B)
    Pi = np.eye(2 * m) - Q @ Q.T
    shape = math.sqrt(max(float(np.trace(Pi @ cov @ Pi)) / m, 0.0))
    return rot, shape
