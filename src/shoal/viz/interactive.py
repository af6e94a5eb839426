"""The interactive view: every cycle's candidates, the committed configuration and the truth, on a time slider.

Plotly is an optional extra (``shoal[viz]``), imported inside the function.
"""

from __future__ import annotations

import numpy as np

from shoal.viz.figures import CANDIDATE_COLOUR, COMMITTED_COLOUR, ORIGIN_COLOUR, STATUS_COLOURS, TRUTH_COLOUR

__all__ = ["MAX_FRAME_CANDIDATES", "TRACE_NAMES", "slider_figure"]

#: The traces of :func:`slider_figure`, in order; every frame updates the first three.
TRACE_NAMES = ("truth", "candidates", "reported", "origin")
#: At most this many candidate configurations per frame (best first), to keep the page small.
MAX_FRAME_CANDIDATES = 64


def _xy(points: np.ndarray, ids, labels: list[str] | None = None):
    """east (x), north (y), hover text of the finite rows of an (m, 2) array."""
    p = np.asarray(points, float).reshape(-1, 2)
    ok = np.all(np.isfinite(p), axis=1)
    txt = [t for t, k in zip(labels if labels is not None else [f"robot {int(i)}" for i in ids], ok) if k]
    return [round(float(v), 3) for v in p[ok, 1]], [round(float(v), 3) for v in p[ok, 0]], txt


def _frame_traces(data, k: int) -> list[dict]:
    ids = data.ids
    tx, ty, tt = _xy(data.truth_rel[k], ids, [str(int(i)) for i in ids])
    cand = data.candidates[k][:MAX_FRAME_CANDIDATES]
    more = len(data.candidates[k]) - len(cand)
    labels = [f"candidate {c + 1}, robot {int(i)}" for c in range(len(cand)) for i in ids]
    cx, cy, ct = _xy(np.asarray(cand).reshape(-1, 2), None, labels) if len(cand) else ([], [], [])
    unique = data.status[k] == "unique"
    px, py, pt = _xy(data.positions[k], ids,
                     [f"robot {int(i)}: {data.robot_status[k][j]}" for j, i in enumerate(ids)])
    colour = COMMITTED_COLOUR if unique else STATUS_COLOURS["ambiguous"]
    return [
        dict(type="scatter", x=tx, y=ty, text=tt, mode="markers+text", textposition="top right",
             textfont=dict(size=9, color="#666666"),
             marker=dict(size=14, color=TRUTH_COLOUR, opacity=0.55), name="truth",
             hovertemplate="robot %{text} (truth)<br>east %{x:.2f} m, north %{y:.2f} m<extra></extra>"),
        dict(type="scatter", x=cx, y=cy, text=ct, mode="markers",
             marker=dict(size=7, color=CANDIDATE_COLOUR, opacity=0.35),
             name=f"candidates ({int(data.n_candidates[k])}" + (f", {len(cand)} drawn)" if more > 0 else ")"),
             hovertemplate="%{text}<br>east %{x:.2f} m, north %{y:.2f} m<extra></extra>"),
        dict(type="scatter", x=px, y=py, text=pt, mode="markers",
             marker=dict(size=9, color=colour, line=dict(width=1, color="black")),
             name="committed" if unique else "best (not committed)",
             hovertemplate="%{text}<br>east %{x:.2f} m, north %{y:.2f} m<extra></extra>"),
    ]


def _title(data, k: int) -> str:
    from shoal.solve._result import cycle_state

    msg = data.messages[k] if k < len(data.messages) else ""
    return (f"cycle {k}, t = {data.times_s[k]:.1f} s: "
            f"<b>{cycle_state(str(data.status[k]), int(data.n_candidates[k]), msg)}</b>")


def slider_figure(data, *, height: int = 640):
    """A plotly figure of every cycle with a time slider (and play / pause).

    Parameters
    ----------
    data : RunData
        The run (:mod:`shoal.viz._data`).
    height : int
        Pixels.

    Returns
    -------
    plotly.graph_objects.Figure
        Traces (:data:`TRACE_NAMES`): the truth relative to the origin (grey,
        labelled by id), every candidate configuration (faint blue), the
        reported configuration (red when committed, orange when only the
        best of several), the origin (green star).  One frame per cycle,
        named by its index, updates the first three traces and the title; the
        slider's steps are labelled with the cycle time.  x = east of the
        origin (m), y = north of the origin (m), equal scale.
    """
    import plotly.graph_objects as go

    k_n = len(data.times_s)
    if k_n == 0:
        raise ValueError("no cycles to show")
    everything = [data.truth_rel.reshape(-1, 2), data.positions.reshape(-1, 2)]
    everything += [np.asarray(c).reshape(-1, 2) for c in data.candidates if len(c)]
    allp = np.concatenate(everything)
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if allp.size == 0:
        allp = np.zeros((1, 2))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.08 * float(max(hi - lo)) + 1.0
    start = 0
    traces = _frame_traces(data, start) + [
        dict(type="scatter", x=[0.0], y=[0.0], mode="markers", name=f"origin (robot {data.origin})",
             marker=dict(size=16, symbol="star", color=ORIGIN_COLOUR, line=dict(width=1, color="black")),
             hovertemplate=f"origin, robot {data.origin}<extra></extra>"),
    ]
    frames = [go.Frame(name=str(k), data=_frame_traces(data, k), traces=[0, 1, 2],
                       layout=dict(title=dict(text=_title(data, k))))
              for k in range(k_n)]
    anim = dict(mode="immediate", frame=dict(duration=0, redraw=True), transition=dict(duration=0))
    steps = [dict(method="animate", label=f"{data.times_s[k]:.0f}", args=[[str(k)], anim]) for k in range(k_n)]
    fig = go.Figure(data=traces, frames=frames)
    fig.update_layout(
        title=dict(text=_title(data, start)),
        height=height,
        template="plotly_white",
        xaxis=dict(title="east of origin (m)", range=[float(lo[1] - pad), float(hi[1] + pad)], zeroline=False),
        yaxis=dict(title="north of origin (m)", range=[float(lo[0] - pad), float(hi[0] + pad)],
                   scaleanchor="x", scaleratio=1, zeroline=False),
        legend=dict(orientation="h", yanchor="bottom", y=1.02, x=0),
        margin=dict(t=110, b=40),
        sliders=[dict(active=start, steps=steps, currentvalue=dict(prefix="t (s) = ", visible=True, xanchor="right"),
                      pad=dict(t=50), len=0.86, x=0.14)],
        updatemenus=[dict(type="buttons", direction="left", showactive=False, x=0.0, y=0, xanchor="left",
                          yanchor="top", pad=dict(t=55, r=10),
                          buttons=[dict(label="Play", method="animate",
                                        args=[None, dict(anim, frame=dict(duration=400, redraw=True),
                                                         fromcurrent=True)]),
                                   dict(label="Pause", method="animate", args=[[None], anim])])],
    )
    return fig
