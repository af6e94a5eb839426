"""Matplotlib figures of a run: tracks, candidate ghosts, error, candidate count.

Every function takes arrays (or tables) and returns a
:class:`matplotlib.figure.Figure`; :func:`save_png` writes one to a file.
Matplotlib is an optional extra (``shoal[viz]``): it is imported inside the
functions, with the ``Agg`` backend, so importing this module costs nothing
and needs no display.

Conventions (as everywhere in shoal): local NED metres; maps are drawn with
east to the right and north up, equal scale on both axes; a *configuration*
is each robot's (north, east) minus the origin robot's at the same time.
Colours follow the paper (figures 5, 6 and 8): grey = the true positions,
green = the origin robot, blue = candidate ("ghost") configurations, red =
the committed configuration.  Status colours: green ``unique`` (committed),
orange ``ambiguous``, grey ``unresolved``.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np

__all__ = [
    "STATUS_COLOURS",
    "candidate_count_figure",
    "choose_ghost_cycles",
    "cycle_errors",
    "error_figure",
    "ghost_panel",
    "ghosts_figure",
    "label_points",
    "save_png",
    "tracks_figure",
]

#: Colour of each per-cycle / per-robot status.
STATUS_COLOURS = {"unique": "#2ca02c", "ambiguous": "#ff7f0e", "unresolved": "#7f7f7f"}
TRUTH_COLOUR = "#9a9a9a"
ORIGIN_COLOUR = "#1a9e1a"
CANDIDATE_COLOUR = "#1f5fd6"
COMMITTED_COLOUR = "#d62728"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure


def _new_figure(figsize):
    Figure = _pyplot()
    return Figure(figsize=figsize, dpi=100, layout="constrained")


def _label_axes(ax, xlabel: str, ylabel: str, title: str, **legend) -> None:
    """A figure's axis labels and title, the house grid and a small legend (``legend``: more ``ax.legend`` options)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, lw=0.3, alpha=0.6)
    ax.legend(loc="best", fontsize=7, **legend)


def save_png(fig, path: str | os.PathLike, *, dpi: int = 110) -> str:
    """Write ``fig`` as a PNG file; returns the path written."""
    path = os.fspath(path)
    fig.savefig(path, format="png", dpi=dpi)
    return path


def _robot_colours(n: int) -> list:
    import matplotlib

    # the qualitative palettes without their greens: green is the origin's colour
    if n > 8:
        cmap, skip = matplotlib.colormaps["tab20"], {4, 5}
    else:
        cmap, skip = matplotlib.colormaps["tab10"], {2}
    palette = [cmap(i) for i in range(cmap.N) if i not in skip]
    return [palette[i % len(palette)] for i in range(n)]


def _densify(xy, step: int = 1):
    """Every ``step``-th point of ``xy`` (shape (m, 2)); keeps the obstacle list of :func:`label_points` short."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    return xy[::max(1, int(step))]


def label_points(ax, xy, texts: Sequence[str], *, fontsize: float = 7.0, color: str = "#333333",
                 leader_pt: float = 9.0, avoid=None) -> list:
    """Label points so that no two labels overlap, nor a label a labelled point.

    Each label is tried at growing offsets around its point (right, above,
    left, below, the diagonals, out to 4 label heights) and put at the first
    free one, the points taken from the most crowded first; a label placed
    farther than ``leader_pt`` from its point gets a thin leader line.  The
    axes' limits must be final (the function draws the figure once, without
    rendering, to know them).

    Parameters
    ----------
    ax : matplotlib Axes
    xy : array_like, shape (n, 2)
        The points, in data coordinates (x, y).
    texts : sequence of str, length n
    fontsize : float
        Points.
    color : str
    leader_pt : float
        Offsets longer than this (points) get a leader line.
    avoid : array_like, shape (m, 2), optional
        Further points (data coordinates) no label may cover, e.g. the ends
        of the lines near the labelled points.

    Returns
    -------
    list of Annotation
        One per point, in the order given.
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) == 0:
        return []
    fig = ax.figure
    fig.draw_without_rendering()
    pt = 72.0 / fig.dpi
    P = ax.transData.transform(xy) * pt                       # the points, in points
    h = 1.25 * fontsize
    w = np.array([0.62 * fontsize * max(len(t), 1) + 2.0 for t in texts])
    mark = 3.5                                                # half size of the marker at each point
    boxes = [np.column_stack([P - mark, P + mark])]           # obstacles: (x0, y0, x1, y1) rows
    if avoid is not None and len(avoid):
        A = ax.transData.transform(np.asarray(avoid, float).reshape(-1, 2)) * pt
        A = A[np.all(np.isfinite(A), axis=1)]
        boxes.append(np.column_stack([A - 1.0, A + 1.0]))
    boxes = np.concatenate(boxes)
    d = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=-1)
    crowd = np.sum(d < 4 * h, axis=1)
    dirs = [(1, 0.2), (0, 1), (-1, 0.2), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1)]
    offsets = [None] * len(P)

    def free(b):
        o = boxes
        return bool(np.all((b[2] <= o[:, 0]) | (b[0] >= o[:, 2]) | (b[3] <= o[:, 1]) | (b[1] >= o[:, 3])))

    for i in np.argsort(-crowd, kind="stable"):
        px, py = P[i]
        chosen = None
        for r in (1.0, 2.0, 3.0, 4.0):
            for dx, dy in dirs:
                # box anchored on the side facing the point
                ox, oy = dx * (mark + 1.5 + (r - 1) * h), dy * (mark + 1.0 + (r - 1) * h)
                x0 = px + ox if dx > 0 else (px + ox - w[i] if dx < 0 else px - w[i] / 2)
                y0 = py + oy if dy > 0 else (py + oy - h if dy < 0 else py - h / 2)
                b = (x0, y0, x0 + w[i], y0 + h)
                if free(b):
                    chosen = b
                    break
            if chosen is not None:
                break
        if chosen is None:                                    # nowhere free: the first place, overlapping
            chosen = (px + mark + 1.5, py - h / 2 + 0.2 * h, px + mark + 1.5 + w[i], py + h / 2 + 0.2 * h)
        boxes = np.vstack([boxes, chosen])
        offsets[i] = (chosen[0] - px, chosen[1] - py)
    from matplotlib import patheffects

    halo = [patheffects.withStroke(linewidth=2.2, foreground="white", alpha=0.9)]
    out = []
    for i, (t, (ox, oy)) in enumerate(zip(texts, offsets)):
        far = np.hypot(ox + w[i] / 2, oy + h / 2) > leader_pt + max(w[i], h) / 2
        out.append(ax.annotate(t, tuple(xy[i]), textcoords="offset points", xytext=(ox + 1.0, oy + 0.15 * h),
                               ha="left", va="bottom", fontsize=fontsize, color=color, annotation_clip=False,
                               path_effects=halo, zorder=6,
                               arrowprops=dict(arrowstyle="-", lw=0.4, color="#888888", shrinkA=0, shrinkB=2)
                               if far else None))
    return out


# -- tracks (the paper's figure 7) -------------------------------------------------


def tracks_figure(truth, estimate=None, *, origin: int | None = None, title: str | None = None):
    """Every robot's true track, with the estimate overlaid (the paper's figure 7).

    Parameters
    ----------
    truth : Table or mapping
        Truth table: columns ``t, id, north, east`` (absolute NED, metres).
    estimate : Table or mapping, optional
        Estimate table: ``t, id, north, east, status``, north/east relative to
        the origin robot at ``t`` (metres).  To draw it on the truth's absolute
        frame, the origin's *true* position at each ``t`` (interpolated) is
        added: the overlay shows the shape the solver found, not an absolute
        fix (the solver never knows where the origin is).
    origin : int, optional
        Origin robot id (default: the smallest id of the truth).
    title : str, optional

    Returns
    -------
    Figure
        One axes, x = east (m), y = north (m).  Its lines: one per robot for the
        true track, then (with an estimate) one per robot for its committed
        estimate (dots in the robot's colour); non-committed estimate rows are
        one scatter collection of hollow markers; start and end of each track
        are one scatter collection each.
    """
    tt = np.asarray(truth["t"], float)
    tid = np.asarray(truth["id"])
    tn, te = np.asarray(truth["north"], float), np.asarray(truth["east"], float)
    ids = np.unique(tid)
    o = int(ids[0]) if origin is None else int(origin)
    if o not in ids:
        raise ValueError(f"origin robot {o} is not in the truth table (ids {', '.join(map(str, ids))})")
    cols = _robot_colours(len(ids))
    fig = _new_figure((8.0, 7.0))
    ax = fig.add_subplot()
    starts, ends, tails = [], [], []
    for k, rid in enumerate(ids):
        sel = tid == rid
        order = np.argsort(tt[sel], kind="stable")
        n_, e_ = tn[sel][order], te[sel][order]
        lw = 2.4 if rid == o else 1.2
        ax.plot(e_, n_, "-", color=ORIGIN_COLOUR if rid == o else cols[k], lw=lw, alpha=0.85,
                label=f"robot {int(rid)} (origin)" if rid == o else None)
        starts.append((e_[0], n_[0]))
        ends.append((e_[-1], n_[-1]))
        tails.append(np.column_stack([e_, n_])[-max(2, len(e_) // 4):])   # the last quarter of the track
    starts, ends = np.array(starts), np.array(ends)
    ax.scatter(starts[:, 0], starts[:, 1], s=18, marker="o", facecolors="white", edgecolors="#555555",
               linewidths=0.8, zorder=3, label="start")
    ax.scatter(ends[:, 0], ends[:, 1], s=22, marker="s", color="#555555", zorder=3, label="end")
    caption = "Lines: true tracks (absolute NED)."
    if estimate is not None:
        et = np.asarray(estimate["t"], float)
        eid = np.asarray(estimate["id"])
        en, ee = np.asarray(estimate["north"], float), np.asarray(estimate["east"], float)
        est_status = np.asarray(estimate["status"]).astype(str)
        osel = tid == o
        oorder = np.argsort(tt[osel], kind="stable")
        ots = tt[osel][oorder]
        on = np.interp(et, ots, tn[osel][oorder], left=np.nan, right=np.nan)
        oe = np.interp(et, ots, te[osel][oorder], left=np.nan, right=np.nan)
        an, ae = en + on, ee + oe
        committed = est_status == "unique"
        for k, rid in enumerate(ids):
            m = (eid == rid) & committed & np.isfinite(an) & np.isfinite(ae)
            ax.plot(ae[m], an[m], linestyle="none", marker="o", ms=3.2,
                    color=ORIGIN_COLOUR if rid == o else cols[k], markeredgecolor="black",
                    markeredgewidth=0.3, zorder=4, label="estimate, committed" if k == 0 else None)
        m = ~committed & np.isfinite(an) & np.isfinite(ae)
        ax.scatter(ae[m], an[m], s=16, marker="o", facecolors="none", edgecolors=STATUS_COLOURS["ambiguous"],
                   linewidths=0.8, zorder=4, label="estimate, not committed")
        caption = (f"Lines: true tracks (absolute NED). Dots: the estimate, which is relative to robot {o}; "
                   f"it is placed by adding robot {o}'s true position at each t.")
    ax.set_aspect("equal", adjustable="datalim")
    _label_axes(ax, "east (m)", "north (m)", title or "Tracks of every robot (cf. paper figure 7)", framealpha=0.8)
    fig.supxlabel(caption, fontsize=7, color="#444444")
    label_points(ax, ends, [str(int(r)) for r in ids], fontsize=7.5, color="#222222",
                 avoid=_densify(np.concatenate(tails), step=4))
    return fig


# -- candidate ghosts (figures 5, 6, 8) ----------------------------------------------


def ghost_panel(ax, truth_rel, candidates, committed=None, *, ids=None, origin_index: int = 0,
                status: str = "ambiguous", n_candidates: int | None = None, message: str = "",
                title: str | None = None):
    """Draw one cycle's candidate configurations on ``ax``.

    Parameters
    ----------
    ax : matplotlib Axes
    truth_rel : ndarray, shape (n_robots, 2)
        True (north, east) relative to the origin at this cycle, metres; NaN
        rows are left out.
    candidates : sequence of ndarray, shape (n_robots, 2) each
        Every candidate configuration (north, east relative to the origin).
    committed : ndarray, shape (n_robots, 2), optional
        The configuration the solver reports (committed when ``status`` is
        ``unique``, else its best candidate).
    ids : sequence of int, optional
        Robot ids, for labels.
    origin_index : int
        Row of the origin robot.
    status : str
        The cycle's status.
    n_candidates : int, optional
        How many configurations fit (may exceed ``len(candidates)``).
    message : str
        The solver's reason for the status; with the status and the count it
        names the state in the default title (:func:`shoal.solve._result.cycle_state`).
    title : str, optional

    Returns
    -------
    list of Line2D
        In order: the truth (grey), one per candidate (faint blue), the
        committed / best (bold red, or orange when not committed), the origin
        (green).
    """
    from shoal.solve._result import cycle_state

    truth_rel = np.asarray(truth_rel, float)
    lines = []
    lines += ax.plot(truth_rel[:, 1], truth_rel[:, 0], linestyle="none", marker="o", ms=11,
                     color=TRUTH_COLOUR, alpha=0.6, label="truth", zorder=1)
    for j, cand in enumerate(candidates):
        c = np.asarray(cand, float)
        lines += ax.plot(c[:, 1], c[:, 0], linestyle="none", marker="o", ms=5, color=CANDIDATE_COLOUR,
                         alpha=0.3, label="candidates" if j == 0 else None, zorder=2)
    if committed is not None:
        c = np.asarray(committed, float)
        unique = status == "unique"
        lines += ax.plot(c[:, 1], c[:, 0], linestyle="none", marker="o", ms=6.5,
                         color=COMMITTED_COLOUR if unique else STATUS_COLOURS["ambiguous"],
                         markeredgecolor="black", markeredgewidth=0.6,
                         label="committed" if unique else "best (not committed)", zorder=3)
    lines += ax.plot([0.0], [0.0], linestyle="none", marker="*", ms=13, color=ORIGIN_COLOUR,
                     markeredgecolor="black", markeredgewidth=0.5, label="origin", zorder=4)
    if ids is not None:
        for rid, p in zip(ids, truth_rel):
            if np.all(np.isfinite(p)):
                ax.annotate(str(int(rid)), (p[1], p[0]), textcoords="offset points", xytext=(5, 4),
                            fontsize=6, color="#555555")
    n = len(candidates) if n_candidates is None else int(n_candidates)
    shown = "" if n == len(candidates) else f", {len(candidates)} drawn"
    ax.set_title(title or f"{cycle_state(status, n, message)}{shown}", fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east of origin (m)", fontsize=8)
    ax.set_ylabel("north of origin (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3, alpha=0.6)
    return lines


def choose_ghost_cycles(status: Sequence[str], n_candidates: Sequence[int], *, max_panels: int = 4) -> list[int]:
    """Cycles worth showing as ghost panels: the first, where the count changes, the first unique.

    Returns sorted cycle indices, at most ``max_panels`` (the first and the
    first unique one are always kept when they exist).
    """
    status = list(status)
    nc = np.asarray(n_candidates, int)
    if len(status) == 0:
        return []
    first_unique = next((k for k, s in enumerate(status) if s == "unique"), None)
    must = [0] + ([first_unique] if first_unique is not None else [len(status) - 1])
    changes = [k for k in range(1, len(status)) if nc[k] != nc[k - 1] or status[k] != status[k - 1]]
    picked = sorted(set(must))
    for k in changes:
        if len(picked) >= max_panels:
            break
        if k not in picked:
            picked.append(k)
    if len(picked) < max_panels and first_unique is not None and first_unique > 0 \
            and first_unique - 1 not in picked:
        picked.append(first_unique - 1)  # the last ambiguous step before the survivor
    return sorted(set(picked))[:max_panels]


def ghosts_figure(times_s, truth_rel, candidates, committed, status, n_candidates, *, ids=None,
                  origin_index: int = 0, cycles: Sequence[int] | None = None, max_panels: int = 4,
                  messages: Sequence[str] | None = None, title: str | None = None):
    """Candidate ghosts at chosen cycles, and the survivor (paper figures 5, 6 and 8).

    Parameters
    ----------
    times_s : ndarray, shape (n_cycles,)
        Cycle times, seconds.
    truth_rel : ndarray, shape (n_cycles, n_robots, 2)
        True (north, east) relative to the origin at each cycle, metres.
    candidates : sequence (n_cycles) of sequences of ndarray, shape (n_robots, 2)
        Every candidate configuration of each cycle.
    committed : ndarray, shape (n_cycles, n_robots, 2)
        The configuration reported at each cycle.
    status : sequence of str, shape (n_cycles,)
    n_candidates : sequence of int, shape (n_cycles,)
    ids : sequence of int, optional
    origin_index : int
    cycles : sequence of int, optional
        Which cycles to draw (default :func:`choose_ghost_cycles`).
    max_panels : int
    messages : sequence of str, shape (n_cycles,), optional
        The solver's message of each cycle (names the state in the panel titles).
    title : str, optional
        The figure's title.

    Returns
    -------
    Figure
        One axes per chosen cycle, each drawn by :func:`ghost_panel` and
        titled ``cycle k, t = ... s: <state>`` (:func:`shoal.solve._result.cycle_state`).
    """
    from shoal.solve._result import cycle_state

    times_s = np.asarray(times_s, float)
    if len(times_s) == 0:
        raise ValueError("no cycles to draw")
    cycles = list(choose_ghost_cycles(status, n_candidates, max_panels=max_panels) if cycles is None else cycles)
    for k in cycles:
        if not 0 <= k < len(times_s):
            raise ValueError(f"cycle {k} is out of range: the run has {len(times_s)} cycles")
    npan = len(cycles)
    ncol = min(npan, 2) if npan != 3 else 3
    nrow = int(np.ceil(npan / ncol))
    fig = _new_figure((4.6 * ncol, 4.4 * nrow))
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    for ax, k in zip(axes, cycles):
        msg = "" if messages is None else str(messages[k])
        ghost_panel(ax, truth_rel[k], candidates[k], committed[k], ids=ids, origin_index=origin_index,
                    status=str(status[k]), n_candidates=int(n_candidates[k]), message=msg,
                    title=f"cycle {k}, t = {times_s[k]:.1f} s: {cycle_state(str(status[k]), int(n_candidates[k]), msg)}"
                    + ("" if len(candidates[k]) == int(n_candidates[k]) else f" ({len(candidates[k])} drawn)"))
    for ax in axes[npan:]:
        ax.set_visible(False)
    axes[0].legend(loc="best", fontsize=7, framealpha=0.8)
    fig.suptitle(title or "Candidate configurations (blue ghosts) and the survivor (red); truth grey, origin green",
                 fontsize=10)
    return fig


# -- error over time --------------------------------------------------------------


def cycle_errors(positions, truth_rel, robot_status, *, origin_index: int = 0, bound_m=None):
    """Per-cycle RMS horizontal error, of committed robots and of every placed robot.

    Parameters
    ----------
    positions : ndarray, shape (n_cycles, n_robots, 2)
        Estimated (north, east) relative to the origin, metres (NaN unplaced).
    truth_rel : ndarray, shape (n_cycles, n_robots, 2)
        True (north, east) relative to the origin, metres.
    robot_status : ndarray of str, shape (n_cycles, n_robots)
    origin_index : int
        The origin's column, left out (its error is zero by construction).
    bound_m : ndarray, shape (n_cycles, n_robots), optional
        Cramer-Rao bound per robot and cycle (metres, inf where unplaced).

    Returns
    -------
    rmse_committed, rmse_all, bound_rms : ndarray, shape (n_cycles,) each
        Metres; NaN where a cycle has no such robot.  ``bound_rms`` is the RMS
        of the bound over the robots ``rmse_committed`` uses (over every robot
        with a finite bound where none is committed); all NaN without a bound.
    """
    P = np.asarray(positions, float)
    T = np.asarray(truth_rel, float)
    st = np.asarray(robot_status).astype(str)
    err2 = np.sum((P - T) ** 2, axis=-1)
    others = np.ones(P.shape[1], bool)
    others[origin_index] = False
    placed = np.isfinite(err2) & others[None, :]
    comm = placed & (st == "unique")

    def rms(values, mask):
        out = np.full(values.shape[0], np.nan)
        cnt = mask.sum(axis=1)
        ok = cnt > 0
        out[ok] = np.sqrt(np.where(mask, values, 0.0).sum(axis=1)[ok] / cnt[ok])
        return out

    rc, ra = rms(err2, comm), rms(err2, placed)
    if bound_m is None:
        return rc, ra, np.full(P.shape[0], np.nan)
    B = np.asarray(bound_m, float)
    fin = np.isfinite(B) & others[None, :]
    use = np.where(comm.any(axis=1)[:, None], comm & fin, fin)
    return rc, ra, rms(np.where(fin, B, 0.0) ** 2, use)


def error_figure(times_s, rmse_committed_m, bound_m=None, *, rmse_all_m=None, first_unique_s=None):
    """RMS error of the committed robots per cycle, with its Cramer-Rao bound.

    Parameters
    ----------
    times_s : ndarray, shape (n_cycles,)
    rmse_committed_m : ndarray, shape (n_cycles,)
        RMS horizontal error of the committed robots (origin excluded), metres.
    bound_m : ndarray, shape (n_cycles,), optional
        RMS Cramer-Rao bound at each cycle, metres.
    rmse_all_m : ndarray, shape (n_cycles,), optional
        The same over every placed robot, committed or not (best candidate).
    first_unique_s : float, optional
        Time of the first unique cycle, drawn as a vertical line.

    Returns
    -------
    Figure
        Lines, in order: committed RMSE, then the bound, then all-robot RMSE
        (each where given).  The y axis is logarithmic when the values span
        more than a factor 30.
    """
    t = np.asarray(times_s, float)
    fig = _new_figure((8.0, 3.8))
    ax = fig.add_subplot()
    ax.plot(t, rmse_committed_m, "o-", color=COMMITTED_COLOUR, lw=1.6, ms=3.5, label="RMSE, committed robots")
    vals = [np.asarray(rmse_committed_m, float)]
    if bound_m is not None:
        ax.plot(t, bound_m, "--", color="black", lw=1.2, label="Cramer-Rao bound (RMS)")
        vals.append(np.asarray(bound_m, float))
    if rmse_all_m is not None:
        ax.plot(t, rmse_all_m, ":", color=STATUS_COLOURS["ambiguous"], lw=1.2,
                label="RMSE, every placed robot (incl. not committed)")
        vals.append(np.asarray(rmse_all_m, float))
    if first_unique_s is not None:
        ax.axvline(first_unique_s, color=STATUS_COLOURS["unique"], lw=0.8, alpha=0.7)
        ax.annotate("first unique", (first_unique_s, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(3, -12), textcoords="offset points", fontsize=7, color=STATUS_COLOURS["unique"])
    v = np.concatenate(vals)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() / v.min() > 30:
        ax.set_yscale("log")
    else:
        ax.set_ylim(bottom=0)
    _label_axes(ax, "time (s)", "horizontal error (m)",
                "Error of the configuration over time (robots other than the origin)")
    return fig


# -- candidate count over time ------------------------------------------------------


def candidate_count_figure(times_s, n_candidates, status, messages=None):
    """How many configurations fit the data at each cycle, coloured by the cycle's state.

    Parameters
    ----------
    times_s : ndarray, shape (n_cycles,)
    n_candidates : ndarray of int, shape (n_cycles,)
    status : sequence of str, shape (n_cycles,)
    messages : sequence of str, shape (n_cycles,), optional
        The solver's message of each cycle: with it the two non-unique states
        are told apart (several candidates, or one whose rotation is not yet
        known; :func:`shoal.solve._result.cycle_state`).

    Returns
    -------
    Figure
        One step line (grey) and one scatter collection per state present
        (``ambiguous: N candidates`` pooled as ``ambiguous: several
        candidates``), in the order unresolved, one candidate not yet
        committed, several candidates, unique.  The y axis is logarithmic
        when the count exceeds 10.
    """
    from shoal.solve._result import cycle_state

    t = np.asarray(times_s, float)
    nc = np.asarray(n_candidates, float)
    st = np.asarray(status).astype(str)
    msgs = [""] * len(st) if messages is None else [str(m) for m in messages]
    kinds = []
    for s_, n_, m_ in zip(st, nc, msgs):
        label = cycle_state(s_, int(n_), m_)
        kinds.append("ambiguous: several candidates" if label.startswith("ambiguous:") else label)
    kinds = np.array(kinds, dtype=object)
    fig = _new_figure((8.0, 3.2))
    ax = fig.add_subplot()
    ax.step(t, nc, where="mid", color="#bbbbbb", lw=1.0)

    def rank(kind):
        s_ = st[np.flatnonzero(kinds == kind)[0]]
        return {"unresolved": 0, "ambiguous": 2 if kind.startswith("ambiguous:") else 1, "unique": 3}.get(s_, 0)

    for kind in sorted(set(kinds), key=rank):
        m = kinds == kind
        colour = STATUS_COLOURS.get(st[m][0], STATUS_COLOURS["unresolved"])
        several = kind.startswith("ambiguous:") or st[m][0] == "unique"
        ax.scatter(t[m], nc[m], s=28, marker="o", facecolors=colour if several else "white",
                   edgecolors=colour if not several else "black", linewidths=0.4 if several else 1.4,
                   label=kind, zorder=3)
    if nc.size and np.nanmax(nc) > 10:
        from matplotlib.ticker import FuncFormatter

        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    else:
        ax.set_ylim(0, max(2.0, float(np.nanmax(nc)) + 1 if nc.size else 2.0))
        ax.yaxis.get_major_locator().set_params(integer=True)
    _label_axes(ax, "time (s)", "candidate configurations", "Candidates per cycle (1 and green = unique, committed)")
    return fig
