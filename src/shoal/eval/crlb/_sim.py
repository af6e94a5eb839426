"""The sample-level bound at every cycle of a simulation: smoothing and filtering.

:func:`crlb_for_sim` takes a :class:`shoal.sim.SimResult`'s true samples and
reported ranges to :func:`shoal.eval.crlb.crlb_sensors`' model, cycle by
cycle, summing the information of the data as it arrives.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from shoal.eval.crlb._dead_reckoning import dead_reckon_track
from shoal.eval.crlb._extrapolation import calibrate_extrapolation
from shoal.eval.crlb._noise import BoundUnknowns, scenario_noise
from shoal.noise import SensorNoise
from shoal.eval.crlb._sensors import SensorBound, _gram, _SensorModel, _sensor_bound, crlb_sensors

__all__ = ["SimBound", "crlb_for_sim"]


@dataclass(frozen=True)
class SimBound:
    """:func:`crlb_for_sim`: the sensor-model bound at the end of each cycle of a simulation.

    Attributes
    ----------
    cycle : ndarray of int, shape (n,)
        Cycle index (``shoal.solve.epochs`` numbering, 0-based).
    t_s : ndarray, shape (n,)
        Query time: the cycle's end (where the solver stamps its estimate), s.
    rms_m, rotation_std_deg, shape_rms_m : ndarray, shape (n,)
        As in :class:`SensorBound`, one value per cycle.
    per_robot_m : ndarray, shape (n, n_robots)
    ids : ndarray of int
        Robot ids (columns of ``per_robot_m``).
    origin : int
        Origin robot id.
    lookahead_cycles : int
        Cycles of data after the bounded one that were used.
    noise : SensorNoise
    unknowns : BoundUnknowns
        What the bound left unknown (:func:`crlb_sensors`).
    model_rms_m, model_rotation_deg, model_shape_m : ndarray, shape (n,)
        :attr:`SensorBound.model_rms_m` and ``model_rotation_deg``: the error
        an efficient estimator makes by taking the dead reckoning between
        samples as exact, and its RMS left after the best rigid motion
        (NaN when not computed).
    mode : {"smoothing", "filtering"}
        ``"filtering"``: from the heartbeats emitted before each query time
        only, with the motion since each robot's last one unknown
        (:func:`crlb_for_sim`).
    covariance : ndarray, shape (n, n_robots, 2, 2)
        Each robot's (north, east) covariance bound relative to the origin at
        the query time, m^2 (``inf`` on the diagonal where the data cannot
        place it; zero for the origin).
    gap_s : ndarray, shape (n, n_robots)
        Time from each robot's last sample used to the query time, s
        (negative: the query falls before it; ``inf``: no sample yet).
    extrapolation_m : ndarray, shape (n, n_robots)
        The part of ``per_robot_m`` (in quadrature) that is the unpredicted
        motion since the last samples of the robot and of the origin
        (:meth:`SensorNoise.extrapolation_covariance_m2`); zero without that model.
    strict_rms_m : ndarray, shape (n,)
        ``rms_m`` without that part: the bound with the motion past the last
        samples known but for what the samples' own noise does to it.
    """

    cycle: np.ndarray
    t_s: np.ndarray
    rms_m: np.ndarray
    rotation_std_deg: np.ndarray
    shape_rms_m: np.ndarray
    per_robot_m: np.ndarray
    ids: np.ndarray
    origin: int
    lookahead_cycles: int
    noise: SensorNoise
    unknowns: BoundUnknowns = BoundUnknowns()
    model_rms_m: np.ndarray | None = None
    model_rotation_deg: np.ndarray | None = None
    model_shape_m: np.ndarray | None = None
    mode: str = "smoothing"
    covariance: np.ndarray | None = field(default=None, repr=False)
    gap_s: np.ndarray | None = field(default=None, repr=False)
    extrapolation_m: np.ndarray | None = field(default=None, repr=False)
    strict_rms_m: np.ndarray | None = None


def _beyond_dead_reckoning(traj, s_rob, s_t, s_h, s_v, rob, t):
    """``m_i(t)``: true horizontal position minus (position at the first sample + dead reckoning), m.

    Zero for a robot without samples (it is not placed; its ranges are dropped).
    """
    out = np.zeros((len(t), 2))
    for i in np.unique(rob):
        m = np.flatnonzero(rob == i)
        sel = np.flatnonzero(s_rob == i)
        if not len(sel):
            continue
        sel = sel[np.argsort(s_t[sel], kind="stable")]
        X = dead_reckon_track(s_t[sel], np.unwrap(np.deg2rad(s_h[sel])), s_v[sel], t[m])[0]
        p0 = traj.positions_at(s_t[sel[0]], i)[:2]
        out[m] = traj.positions_at(t[m], np.full(len(m), i))[:, :2] - p0 - X
    return out


def crlb_for_sim(result, *, noise: SensorNoise | None = None, unknowns: BoundUnknowns | None = None,
                 origin: int | None = None,
                 mode: Literal["smoothing", "filtering"] = "smoothing", lookahead_cycles: int | None = None,
                 cycles=None, query_t_s=None, model_error: bool = False, window: int = 0,
                 sound_speed_error: bool = False, period_s: float | None = None, moves: bool = True) -> SimBound:
    """:func:`crlb_sensors` at every cycle of a simulation, with all the data so far.

    ``mode="smoothing"`` (default): the bound at cycle ``k`` uses every
    heartbeat sample and every range carried by a heartbeat of cycles
    ``0 .. k + lookahead_cycles`` (the solver's dead reckoning interpolates to
    the next heartbeat, so one cycle of look-ahead gives the bound at least the
    solver's data), at the true times, headings, speeds and positions of
    ``result`` (a :class:`shoal.sim.SimResult`).  Cycles as
    :func:`shoal.solve.epochs.build_epochs` cuts the log.  Each range enters
    at its own times, as many to a pair and a cycle as the log carries: a
    heartbeat ping between the transmitter at its emission and the receiver
    at the arrival, a two-way ranging (``ranging.mode = "pairs"``) between
    both ends at its ranging time; it counts from the cycle of the heartbeat
    that carries it.

    ``mode="filtering"``: the bound on what the live estimate reports
    (``shoal.solve(..., causal=True)``): at the end of cycle ``k`` from the
    heartbeats emitted before it (cycles ``0 .. k``, no look-ahead), with the
    motion since each robot's last heartbeat unknown beyond what the dead
    reckoning predicts (``noise.extrapolation_sigma_m``; by default fitted to
    ``result`` with :func:`calibrate_extrapolation`).  The part of the bound
    the data give (``strict_rms_m``) is a lower bound under the same genie as
    the smoothing bound; the added extrapolation is exact for its model and
    indicative as a model of the real motion (``docs/benchmarks/bounds.md``).

    With ``window=0`` the information of cycle ``k`` is that of cycle
    ``k - 1`` plus the rows of the data that arrived in it: a measurement
    whose dead reckoning no later sample changes (a time at or before its
    robots' samples so far) is added once; one past its robot's last sample
    (a ping whose own heartbeat was not logged) is re-linearised at every
    cycle until a later sample fixes it.  Equal to :func:`crlb_sensors` on
    the data of each cycle.

    Parameters
    ----------
    result : SimResult
    noise : SensorNoise, optional
        Default: the scenario's (:meth:`shoal.sim.Scenario.sensor_noise`)
        without an extrapolation model; with ``mode="filtering"``, the
        extrapolation model fitted (:func:`calibrate_extrapolation`).
    unknowns : BoundUnknowns, optional
        Default: speeds from the speed log (``"log"``), or unknown without one
        (``"free"``); the compass bias and the range scale known.
    origin : int, optional
        Origin robot id (default: the smallest).
    mode : {"smoothing", "filtering"}
    lookahead_cycles : int, optional
        >= 0; default 1 (smoothing) or 0 (filtering, which takes no other).
    cycles : sequence of int, optional
        Cycles to bound (default: all).
    query_t_s : sequence of float, optional
        One query time per bounded cycle (default: each cycle's end).
    model_error : bool
        Also compute the error of taking the dead reckoning as exact
        (``SimBound.model_rms_m``).
    window : int
        0 (default): all the data so far.  ``w >= 1``: only the heartbeats of
        cycles ``k - w + 1 .. k + lookahead_cycles`` -- a solver that forgets
        everything older (no prior carried over), for comparison.
    sound_speed_error : bool
        Add to the model error (``model_rms_m``) what the simulated sound
        speed does to the ranges: each is ``path * (c_assumed / c_true - 1)``
        off (about -0.25 % for Mackenzie water at 1503-1505 m/s heard at an
        assumed 1500 m/s), i.e. the error of the efficient estimator that
        takes the range scale as exact.  With ``model_error=False`` it is
        that error alone.  With ``unknowns.range_scale_sigma`` set, the bound's
        estimator has the scale as an unknown and absorbs most of it.
    period_s : float, optional
        Cycle period (s) the log is cut with, as ``shoal.solve(...,
        period_s=)`` cuts it (so that ``cycles`` are the solver's); None:
        inferred as :func:`shoal.solve.epochs.build_epochs` does.
    moves : bool
        Take the heartbeats' movement vectors (``Heartbeat.move``, the
        displacement form) as measurements of each robot's displacement
        (:func:`crlb_sensors`' ``sample_move_dt_s``); False: the bound without
        them, on the same log.

    Returns
    -------
    SimBound
    """
    from shoal.solve.epochs import build_epochs

    if mode not in ("smoothing", "filtering"):
        raise ValueError(f"mode must be 'smoothing' or 'filtering'; got {mode!r}")
    if lookahead_cycles is None:
        lookahead_cycles = 1 if mode == "smoothing" else 0
    if int(lookahead_cycles) < 0:
        raise ValueError(f"lookahead_cycles must be >= 0; got {lookahead_cycles!r}")
    if mode == "filtering" and int(lookahead_cycles) != 0:
        raise ValueError(f"a filtering bound has no look-ahead; got lookahead_cycles={lookahead_cycles!r}")
    if int(window) < 0:
        raise ValueError(f"window must be >= 0 (0: all the data so far); got {window!r}")
    sc = result.scenario
    sc_noise, sc_unknowns = scenario_noise(sc)
    if noise is None:
        noise = calibrate_extrapolation(result) if mode == "filtering" else sc_noise
    unknowns = sc_unknowns if unknowns is None else unknowns
    ids = np.asarray(result.ids)
    ep = build_epochs(result.sent_heartbeats, period_s=period_s)
    if not np.array_equal(np.asarray(ep.ids), ids):
        raise ValueError("the log's robots differ from the simulation's")
    o = 0 if origin is None else int(np.searchsorted(ids, origin))
    if origin is not None and (o >= len(ids) or ids[o] != origin):
        raise ValueError(f"origin {origin} is not a robot of the simulation")
    em, rc, tr = result.emissions, result.receptions, result.trajectory
    logged = np.asarray(result.logged)
    hb_of_em = np.full(len(em["robot"]), -1)
    hb_of_em[logged] = np.arange(len(logged))
    s_rob = em["robot"][logged]
    s_t = em["t_true"][logged]
    s_h, s_v = tr.heading_speed_at(s_t, s_rob)
    s_cyc = ep.hb_cycle
    hbs = result.sent_heartbeats
    s_mv = np.array([h.move.dt if moves and h.move is not None and h.move.north is not None else np.nan
                     for h in hbs], float)
    rep = np.flatnonzero(rc["reported"] & (hb_of_em[np.maximum(rc["carried_by"], 0)] >= 0))
    r_cyc = s_cyc[hb_of_em[rc["carried_by"][rep]]]
    r_rx, r_tx = rc["rx"][rep], rc["tx"][rep]
    r_trx = rc["t_arrival"][rep]
    # a ping's transmitter at its emission; a two-way ranging (ranging.mode = "pairs", no emission)
    # measures the distance at its own time at both ends
    r_em = rc["emission"][rep]
    r_ttx = np.where(r_em >= 0, em["t_true"][np.maximum(r_em, 0)], r_trx)
    r_sep = tr.positions_at(r_trx, r_rx) - tr.positions_at(r_ttx, r_tx)
    # what the sound speed does to each range (without noise or outliers): r_meas - path
    r_c = (np.sqrt((r_sep ** 2).sum(axis=1)) * (sc.acoustics.assumed_sound_speed_mps / rc["c_true"][rep] - 1.0)
           if sound_speed_error else None)
    ks = np.arange(ep.n_cycles) if cycles is None else np.asarray(cycles, int)
    tqs = np.asarray(ep.boundaries, float)[ks + 1] if query_t_s is None else np.asarray(query_t_s, float)
    n = len(ids)
    samples = (s_rob, s_t, s_h, s_v, s_cyc, s_mv)
    ranges = (r_rx, r_tx, r_trx, r_ttx, r_sep, r_cyc, r_c)
    if int(window) == 0:
        bounds = _cumulative_bounds(tr, samples, ranges, ks, tqs, n, o, noise, unknowns, int(lookahead_cycles),
                                    model_error)
    else:
        bounds = []
        for k, tq in zip(ks, tqs):
            last = k + int(lookahead_cycles)
            first = k - int(window) + 1
            ss = (s_cyc <= last) & (s_cyc >= first)
            rs = (r_cyc <= last) & (r_cyc >= first)
            a = (s_rob[ss], s_t[ss], s_h[ss], s_v[ss])
            last_t = np.array([s_t[ss][s_rob[ss] == i].max(initial=-np.inf) for i in range(n)])
            if not np.isfinite(last_t[o]):  # the origin not heard in the window: nothing is placed
                bounds.append((_nothing_placed(n, o), np.full(n, np.inf), False))
                continue
            kw = {}
            if model_error:
                m_rx = _beyond_dead_reckoning(tr, *a, r_rx[rs], r_trx[rs])
                m_tx = _beyond_dead_reckoning(tr, *a, r_tx[rs], r_ttx[rs])
                kw = dict(range_model_offset_m=_range_offsets(r_sep[rs], m_rx, m_tx),
                          query_model_offset_m=_query_offsets(tr, a, n, tq))
            if r_c is not None:
                kw["range_model_offset_m"] = kw.get("range_model_offset_m", 0.0) + r_c[rs]
            b = crlb_sensors(*a, r_rx[rs], r_tx[rs], r_trx[rs], r_ttx[rs], r_sep[rs], [tq],
                             tr.positions_at(np.full(n, tq), np.arange(n))[None], n_robots=n, origin=o,
                             noise=noise, unknowns=unknowns, sample_move_dt_s=s_mv[ss], **kw)
            bounds.append((b, tq - last_t, bool(kw)))
    out = {f: [] for f in ("rms", "rot", "shape", "per", "mrms", "mrot", "mshape", "cov", "gap", "ext", "strict")}
    for (b, gap, with_model), tq in zip(bounds, tqs):
        out["rms"].append(b.rms_m[0]), out["rot"].append(b.rotation_std_deg[0])
        out["shape"].append(b.shape_rms_m[0]), out["per"].append(b.per_robot_m[0])
        out["mrms"].append(b.model_rms_m[0] if with_model else np.nan)
        out["mrot"].append(b.model_rotation_deg[0] if with_model else np.nan)
        if with_model:
            Pq = tr.positions_at(np.full(n, tq), np.arange(n))[:, :2]
            keep = np.arange(n) != o
            out["mshape"].append(_rigid_residual_rms(Pq[keep], b.model_error_m[0][keep]))
        else:
            out["mshape"].append(np.nan)
        c4 = b.covariance[0].reshape(n, 2, n, 2)
        cov = np.stack([c4[i, :, i, :] for i in range(n)])
        cov[~np.isfinite(b.per_robot_m[0])] = np.diag([np.inf, np.inf])
        ext = np.sqrt(2.0 * np.diagonal(noise.extrapolation_covariance_m2(np.where(np.isfinite(gap), gap, 0.0), o)))
        keep = (np.arange(n) != o)
        strict = np.sqrt(np.mean(np.clip(b.per_robot_m[0][keep] ** 2 - ext[keep] ** 2, 0.0, None))) \
            if keep.any() else 0.0
        out["cov"].append(cov), out["gap"].append(gap), out["ext"].append(ext), out["strict"].append(strict)
    nk = len(ks)
    return SimBound(cycle=ks, t_s=tqs, rms_m=np.array(out["rms"]), rotation_std_deg=np.array(out["rot"]),
                    shape_rms_m=np.array(out["shape"]), per_robot_m=np.array(out["per"]).reshape(nk, n),
                    ids=ids, origin=int(ids[o]), lookahead_cycles=int(lookahead_cycles), noise=noise,
                    unknowns=unknowns,
                    model_rms_m=np.array(out["mrms"]), model_rotation_deg=np.array(out["mrot"]),
                    model_shape_m=np.array(out["mshape"]), mode=mode,
                    covariance=np.array(out["cov"]).reshape(nk, n, 2, 2),
                    gap_s=np.array(out["gap"]).reshape(nk, n), extrapolation_m=np.array(out["ext"]).reshape(nk, n),
                    strict_rms_m=np.array(out["strict"]))


def _range_offsets(sep, m_rx, m_tx) -> np.ndarray:
    """What the motion beyond the dead reckoning at both ends adds to each range, m."""
    ghat = sep[:, :2] / np.sqrt((sep ** 2).sum(axis=1))[:, None]
    return np.einsum("mc,mc->m", ghat, m_rx - m_tx)


def _query_offsets(tr, a, n: int, tq: float) -> np.ndarray:
    """(1, n, 2): the motion beyond the dead reckoning of samples ``a`` at ``tq`` (0 for robots without one)."""
    out = np.zeros((1, n, 2))
    have = np.unique(a[0])
    if len(have):
        out[0, have] = _beyond_dead_reckoning(tr, *a, have, np.full(len(have), tq))
    return out


def _cumulative_bounds(tr, samples, ranges, ks, tqs, n: int, o: int, noise: SensorNoise, unknowns: BoundUnknowns,
                       lookahead: int, model_error: bool):
    """``crlb_for_sim(window=0)``: the bound of each cycle from the information summed cycle by cycle.

    Returns ``[(SensorBound, gap_s (n,), with_model)]`` in the order of ``ks``.
    """
    s_rob, s_t, s_h, s_v, s_cyc, s_mv = samples
    r_rx, r_tx, r_trx, r_ttx, r_sep, r_cyc, r_c = ranges
    model = _SensorModel(s_rob, s_t, np.deg2rad(s_h), s_v, n, noise, unknowns, move_dt=s_mv)
    # per robot, in time order: the cycle by which its first j + 1 samples are all known
    known = [None if tk is None else np.maximum.accumulate(s_cyc[tk[0]]) for tk in model.tracks]

    def n_known(c):
        return np.array([0 if kn is None else int(np.searchsorted(kn, c, side="right")) for kn in known])

    def fixed_from(rob, t):
        """The cycle from which a sample at or after ``t`` is known for each range end (inf: never)."""
        out = np.full(len(rob), np.inf)
        for i in np.unique(rob):
            if known[i] is None:
                continue
            m = np.flatnonzero(rob == i)
            j = np.searchsorted(model.tracks[i][1], t[m], side="left")
            ok = j < len(known[i])
            out[m[ok]] = known[i][j[ok]]
        return out

    fin = np.maximum(r_cyc, np.maximum(fixed_from(r_rx, r_trx), fixed_from(r_tx, r_ttx)))
    fixed = np.isfinite(fin)
    with_model = model_error or r_c is not None
    off = np.zeros(len(r_rx))
    if model_error:
        a = (s_rob, s_t, s_h, s_v)
        off = _range_offsets(r_sep, _beyond_dead_reckoning(tr, *a, r_rx, r_trx),
                             _beyond_dead_reckoning(tr, *a, r_tx, r_ttx))
    if r_c is not None:
        off = off + r_c
    # every row that no later sample changes, with the cycle it arrives in
    rr, rc_, rv = model.range_rows(r_rx[fixed], r_tx[fixed], r_trx[fixed], r_ttx[fixed], r_sep[fixed])
    pr, pc, pv, need = model.prior_rows()
    row_cyc = np.r_[fin[fixed], [-np.inf if i < 0 else known[i][j] for i, j in need]]
    n_fixed = int(fixed.sum())
    rows = np.r_[rr, n_fixed + pr]
    ew = np.r_[off[fixed] / noise.range_noise_m, np.zeros(len(need))]
    targets = sorted(set(int(k) + lookahead for k in ks))
    first = min(targets) if targets else 0
    row_cyc = np.maximum(row_cyc, first)  # everything before the first bounded cycle arrives at once
    F = np.zeros((model.dim, model.dim))
    jte = np.zeros(model.dim)
    per_target = {}
    # the rows by arrival cycle; each cycle adds those that arrived since the previous one
    order = np.argsort(row_cyc, kind="stable")
    rcs = row_cyc[order]
    done_upto = -np.inf
    n_rows_all = len(row_cyc)
    for c in targets:
        lo = np.searchsorted(rcs, done_upto, side="right")
        hi = np.searchsorted(rcs, c, side="right")
        take = np.zeros(n_rows_all, bool)
        take[order[lo:hi]] = True
        sel = take[rows]
        if sel.any():
            S, J = _gram(rows[sel], np.r_[rc_, pc][sel], np.r_[rv, pv][sel], n_rows_all, model.dim)
            F += S.toarray()
            if with_model:
                jte += J.T @ np.where(take, ew, 0.0)
        done_upto = c
        per_target[c] = _bound_at(model, F, jte if with_model else None, tr, samples, ranges, c, fin,
                                  n_known(c), ks, tqs, lookahead, n, o, noise, model_error)
    return [per_target[int(k) + lookahead][int(q)] for q, k in enumerate(ks)]


def _nothing_placed(n: int, o: int) -> SensorBound:
    """The bound at one query time before the origin's first sample: no robot placed."""
    per = np.full((1, n), np.inf)
    per[0, o] = 0.0
    return SensorBound(per_robot_m=per, rms_m=np.full(1, np.inf), rotation_std_deg=np.full(1, np.inf),
                       shape_rms_m=np.full(1, np.inf), covariance=np.zeros((1, 2 * n, 2 * n)),
                       model_rms_m=np.full(1, np.nan), model_rotation_deg=np.full(1, np.nan))


def _bound_at(model, F, jte, tr, samples, ranges, c, fin, kv, ks, tqs, lookahead, n, o, noise, model_error):
    """The bounds of the cycles ``k`` with ``k + lookahead == c``, from the summed information ``F``.

    ``fin``: the cycle from which each range's rows are final (summed in
    ``F``); ``kv`` (n,): the samples of each robot known at ``c``.  Returns
    ``{query index: (SensorBound, gap_s (n,), with_model)}``.
    """
    s_rob, s_t, s_h, s_v, s_cyc, _ = samples
    r_rx, r_tx, r_trx, r_ttx, r_sep, r_cyc, r_c = ranges
    with_model = jte is not None
    res = {}
    mine = [q for q, k in enumerate(ks) if int(k) + lookahead == c]
    silent = kv == 0
    last_t = np.array([model.last_sample_t(i, kv[i]) for i in range(n)])
    if silent[o]:  # the origin not heard yet: nothing is placed
        return {q: (_nothing_placed(n, o), np.full(n, np.inf), False) for q in mine}
    fi = np.sort(np.concatenate([model.columns(i, kv[i]) for i in range(n)]
                                + ([np.array([model.scale_col])] if model.has_scale else [])))
    fi = fi[(fi < model.base[o]) | (fi >= model.base[o] + 2)]  # the gauge: the origin's first position held
    Ff = F[np.ix_(fi, fi)]
    jf = None if jte is None else jte[fi].copy()
    # the ranges still past their robot's last sample: linearised on the samples known now
    pend = np.flatnonzero((r_cyc <= c) & (fin > c) & ~silent[r_rx] & ~silent[r_tx])
    a = None
    if len(pend) or model_error:
        ss = np.zeros(len(s_rob), bool)
        for i in range(n):
            if model.tracks[i] is not None and kv[i]:
                ss[model.tracks[i][0][:kv[i]]] = True
        a = (s_rob[ss], s_t[ss], s_h[ss], s_v[ss])
    if len(pend):
        r, cc, v = model.range_rows(r_rx[pend], r_tx[pend], r_trx[pend], r_ttx[pend], r_sep[pend], k=kv)
        S, J = _gram(r, cc, v, len(pend), model.dim)
        Ff = Ff + S[fi][:, fi].toarray()
        if with_model:
            e = np.zeros(len(pend))
            if model_error:
                e = _range_offsets(r_sep[pend], _beyond_dead_reckoning(tr, *a, r_rx[pend], r_trx[pend]),
                                   _beyond_dead_reckoning(tr, *a, r_tx[pend], r_ttx[pend]))
            if r_c is not None:
                e = e + r_c[pend]
            jf += (J.T @ (e / noise.range_noise_m))[fi]
    for q in mine:
        tq = float(tqs[q])
        G = model.query_rows([tq], o, kv)[:, :, fi]
        gaps = np.where(silent, 0.0, tq - last_t)
        mq = _query_offsets(tr, a, n, tq) if model_error else None
        b = _sensor_bound(Ff, G, silent, o, noise.extrapolation_covariance_m2(gaps, o)[None],
                          tr.positions_at(np.full(n, tq), np.arange(n))[None], jf, mq)
        res[q] = (b, np.where(silent, np.inf, tq - last_t), with_model)
    return res


def _rigid_residual_rms(q: np.ndarray, d: np.ndarray) -> float:
    """RMS of small errors ``d`` (m, 2) at points ``q`` left after the best (linearised) rigid motion, m."""
    m = len(q)
    c = q - q.mean(axis=0)
    rv = np.column_stack([-c[:, 1], c[:, 0]]).ravel()
    B = np.column_stack([np.tile([1.0, 0.0], m), np.tile([0.0, 1.0], m), rv])
    Q, _ = np.linalg.qr(B)
    x = d.ravel()
    r = x - Q @ (Q.T @ x)
    return float(np.sqrt(r @ r / m))
