"""``shoal report``: the figures of a run and one self-contained HTML page.

:func:`write_report` reads a run folder (``shoal simulate`` / ``shoal demo``
output: ``heartbeats.jsonl``, ``truth.csv``, ``scenario.toml``), takes the
solver's ``estimate.csv`` + ``candidates.jsonl`` from it (``shoal solve
--candidates``), or solves the log itself when either is missing, then writes
into the output folder:

* ``tracks.png``, ``ghosts.png``, ``error.png``, ``candidates.png``
  (:mod:`shoal.viz.figures`);
* ``report.html``: the table of figures, an interactive plotly view with a
  time slider (:func:`shoal.viz.interactive.slider_figure`) and the PNGs.  The
  page embeds plotly.js and the PNGs (base64 data URIs), so the one file works
  offline and when copied alone.

matplotlib and plotly are the ``shoal[viz]`` extra.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import math
import os
from pathlib import Path

import numpy as np

from shoal.errors import ShoalError
from shoal.io._text import read_utf8

__all__ = ["EARLY_GHOSTS_FILE", "FIGURE_FILES", "ReportError", "early_ghosts_figure", "viz_note", "write_report"]

#: The PNGs the report writes, by figure name.
FIGURE_FILES = {"tracks": "tracks.png", "ghosts": "ghosts.png", "error": "error.png",
                "candidates": "candidates.png"}
#: The PNG of the heading-only ghosts of the first cycles (``early=`` of :func:`write_report`).
EARLY_GHOSTS_FILE = "ghosts_heading.png"
#: Range noise assumed for the bound when the run has no readable scenario (m).
DEFAULT_SIGMA_R_M = 0.1


class ReportError(ShoalError):
    """A run folder cannot be reported on: missing, not a folder, a file missing, or the solve failed.

    ``path`` is the offending file or folder.
    """

    def __init__(self, message: str, *, path: str | os.PathLike | None = None):
        self.path = None if path is None else os.fspath(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


def _installed(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def viz_note() -> str | None:
    """One line saying which parts of the report are skipped for want of the ``viz`` extra; None when none is.

    Without matplotlib the PNG figures are skipped, without plotly the
    interactive view; the page with the table of figures of merit is always
    written.
    """
    parts = [(what, mod) for what, mod in (("figures", "matplotlib"), ("interactive view", "plotly"))
             if not _installed(mod)]
    if not parts:
        return None
    what = " and ".join(w for w, _ in parts)
    mods = " and ".join(m for _, m in parts)
    return (f"{what} skipped: {mods} {'is' if len(parts) == 1 else 'are'} not installed "
            "(pip install 'shoal[viz]')")


def _check_run_dir(run_dir: Path) -> None:
    if not run_dir.exists():
        raise ReportError("no such run folder (write one with: shoal simulate SCENARIO --out DIR, or shoal demo)",
                          path=run_dir)
    if not run_dir.is_dir():
        raise ReportError("not a folder; shoal report takes the run folder that shoal simulate / shoal demo "
                          "wrote", path=run_dir)
    missing = [f for f in ("heartbeats.jsonl", "truth.csv") if not (run_dir / f).is_file()]
    if missing:
        raise ReportError(f"not a run folder: {' and '.join(missing)} missing (a run folder holds "
                          "heartbeats.jsonl and truth.csv, as shoal simulate writes them)", path=run_dir)


def _scenario_info(run_dir: Path) -> tuple[float, str]:
    """Range noise (m) for the bound, and where it came from.

    No ``scenario.toml``: the default, said so on the page.  A malformed one is
    an error (it is bad input, not an absent file), naming the file; the
    message says that ``range_noise_m`` (``--range-noise``) makes the report without it.
    """
    path = run_dir / "scenario.toml"
    if not path.is_file():
        return DEFAULT_SIGMA_R_M, "default (no scenario.toml)"
    from shoal.errors import ConfigError
    from shoal.sim import load_scenario

    try:
        return float(load_scenario(path).acoustics.range_noise_m), "scenario.toml"
    except ConfigError as exc:
        exc.hint = "give the range noise with --range-noise to report without it"
        raise


def _run_summary(path: Path) -> dict:
    """The run's ``summary.json`` (for the seed), {} when there is none; a malformed one is an error."""
    if not path.is_file():
        return {}
    try:
        meta = json.loads(read_utf8(path))
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path} line {exc.lineno}: bad JSON: {exc.msg} at column {exc.colno}") from None
    return meta if isinstance(meta, dict) else {}


def _solver_window(solution) -> int:
    opts = getattr(solution, "options", None) or {}
    if "window" in opts:
        return int(opts["window"])
    try:
        from shoal.solve import SpeedOptions

        return int(SpeedOptions().window)
    except (ImportError, AttributeError):
        return 4


def _one_blas_thread():
    """One BLAS thread while the bound is computed (many small eigh/svd: multi-threaded
    OpenBLAS was 35x slower on a loaded 2-core machine); a no-op without threadpoolctl."""
    import contextlib

    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _png_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _fmt(v, unit: str = "", digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, (int, np.integer)):
        return f"{int(v)}{unit}"
    return f"{v:.{digits}f}{unit}"


def _figures_rows(ev, data, bound_note: str | None, method: str) -> list[tuple[str, str, str]]:
    """(figure, value, how to read it) for the page's table."""
    from shoal.solve._result import cycle_state

    nc = data.n_candidates
    states = [cycle_state(s, n, m) for s, n, m in zip(data.status, nc, data.messages)]
    not_unique = sorted({x for x in states if not x.startswith("unique")},
                        key=lambda x: (not x.startswith("ambiguous:"), x))
    rows = [
        ("Method", html.escape(method or "?"), "solver method (speed = Method 1, paper section 8)"),
        ("Robots, cycles", f"{len(data.ids)}, {len(data.times_s)}", f"origin robot {data.origin}"),
        ("RMSE", _fmt(ev.rmse_m, " m"), "committed positions vs truth, robots other than the origin"),
        ("95th percentile", _fmt(ev.p95_m, " m"), "of the same horizontal errors"),
        ("Max error", _fmt(ev.max_error_m, " m"), ""),
        ("Cycles to unique", "never" if ev.cycles_to_unique is None else str(ev.cycles_to_unique),
         "cycles up to the first with every robot committed (minus 1 = motion steps)"),
        ("Time to unique", "never" if ev.time_to_unique_s is None else _fmt(ev.time_to_unique_s, " s", 1),
         "after the first cycle"),
        ("Wrong commits", _fmt(100 * ev.wrong_commit_rate, " %", 1) if math.isfinite(ev.wrong_commit_rate)
         else "–", f"committed rows off by more than {ev.wrong_threshold_m:g} m (0 is the goal)"),
        ("Committed", _fmt(100 * ev.committed_fraction, " %", 1), "fraction of robot-cycles committed"),
        ("Candidates per cycle", f"first {int(nc[0])}, max {int(nc.max())}, last {int(nc[-1])}" if len(nc) else "–",
         "configurations that fit the data"),
        ("First cycle", html.escape(states[0]) if states else "–",
         "the state before the swarm has moved much"),
        ("States before unique", html.escape(", ".join(not_unique)) if not_unique else "–",
         "several candidates fit (ambiguous), or one does but its rotation / mirror is not yet known"),
    ]
    if ev.crlb_m is not None:
        rows.append(("Cramér–Rao bound", _fmt(ev.crlb_m, " m"), html.escape(bound_note or "")))
        rows.append(("RMSE / bound", _fmt(ev.rmse_to_crlb, "", 2), "1 = as good as any unbiased estimator"))
    else:
        rows.append(("Cramér–Rao bound", "–", html.escape(bound_note or "not computed")))
    return rows


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto; max-width: 1100px;
       padding: 1em 1.5em 3em; color: #222; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } h2 { font-size: 1.2em; margin-top: 1.8em; }
.meta { color: #555; font-size: 0.9em; }
table.figures { border-collapse: collapse; font-size: 0.92em; }
table.figures td, table.figures th { border-bottom: 1px solid #ddd; padding: 0.3em 0.8em; text-align: left; }
table.figures td.v { font-variant-numeric: tabular-nums; font-weight: 600; white-space: nowrap; }
table.figures td.n { color: #666; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.88em; color: #444; max-width: 60em; }
"""


def _html_page(*, title: str, meta: str, rows, plot_div: str, figures: list[tuple[str, str, str, str]],
               note: str | None = None) -> str:
    trs = "\n".join(f'<tr><th>{a}</th><td class="v">{b}</td><td class="n">{c}</td></tr>' for a, b, c in rows)
    figs = "\n".join(
        f'<h2>{html.escape(h)}</h2>\n<figure id="figure-{name}"><img id="img-{name}" alt="{html.escape(h)}" '
        f'src="{uri}">\n<figcaption>{cap}</figcaption></figure>'
        for name, h, uri, cap in figures)
    note_p = f'<p class="meta" id="viz-note">{html.escape(note)}</p>' if note else ""
    view = (f"""<h2>Interactive view: candidates, reported configuration and truth at each cycle</h2>
<p class="meta">Positions relative to the origin robot (green star), metres: east to the right, north up.
Grey: truth; faint blue: every candidate configuration that fits the data; red: the committed configuration
(orange: the best candidate while still ambiguous). Move the slider (cycle time, s) or press Play.</p>
{plot_div}""" if plot_div else "")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_CSS}</style></head>
<body>
<h1>{html.escape(title)}</h1>
<p class="meta">{meta}</p>
{note_p}
<h2>Figures</h2>
<table class="figures" id="figures-table">
{trs}
</table>
{view}
{figs}
</body></html>
"""


def early_ghosts_figure(early, truth, *, max_panels: int = 2):
    """The ghost panels of a heading-only solve of a log's first cycles.

    Parameters
    ----------
    early : Solution
        E.g. ``solve(first_cycles, method="heading")``.
    truth : Table or mapping
        Truth table (``t, id, north, east``), absolute NED metres.
    max_panels : int
        The cycle with the most candidates first, then the first unique one.

    Returns
    -------
    Figure
        :func:`shoal.viz.figures.ghosts_figure` of the chosen cycles.
    """
    from shoal.viz import _data, figures as F

    d = _data.from_solution(early, truth)
    nc = np.asarray(d.n_candidates, int)
    most = int(np.argmax(nc)) if len(nc) else 0
    cycles = [most]
    fu = d.first_unique
    if fu is not None and fu != most and max_panels > 1:
        cycles.append(fu)
    return F.ghosts_figure(d.times_s, d.truth_rel, d.candidates, d.positions, d.status, d.n_candidates,
                           ids=d.ids, origin_index=d.origin_index, cycles=sorted(cycles), messages=d.messages,
                           title="Without speed logs (Method 2, compass only): the candidate ghosts (blue) of "
                                 "the first cycles; truth grey, origin green")


def write_report(run_dir: str | os.PathLike, solution=None, out: str | os.PathLike | None = None, *,
                 method: str = "auto", range_noise_m: float | None = None, wrong_threshold_m: float = 1.0,
                 heartbeats=None, early=None) -> Path:
    """Write the figures and the HTML page of a run; return the page's path.

    Parameters
    ----------
    run_dir : path-like
        The run folder: ``heartbeats.jsonl`` and ``truth.csv`` (and
        ``scenario.toml``, for the range noise of the bound).
    solution : Solution, optional
        The solver's result for this log (``shoal demo`` passes its own).
        Without it the report reads ``estimate.csv`` + ``candidates.jsonl``
        from ``run_dir``; if either is missing it solves the log and writes
        the missing file(s) there (never overwriting one).
    out : path-like, optional
        Folder for the PNGs and ``report.html`` (default ``run_dir/report``).
    method : str
        Solver method when it has to solve: ``"auto"`` (Method 1 ``speed``
        when the log has speeds) or a registered name.
    range_noise_m : float, optional
        Range noise (m) for the Cramér–Rao bound; default the scenario's
        ``acoustics.range_noise_m``.
    wrong_threshold_m : float
        A committed position off by more than this (m) is a wrong commit.
    heartbeats : sequence of Heartbeat, optional
        The run's log when already read (``shoal report --skip-bad`` passes
        the lines it kept); default: ``run_dir/heartbeats.jsonl``, read
        strictly (the first malformed line is an error).
    early : Solution, optional
        A heading-only (Method 2) solve of the log's first cycles
        (``shoal demo`` passes one): drawn as one more figure,
        ``ghosts_heading.png``, the candidate ghosts a swarm without speed
        logs sees before it has moved enough.

    Returns
    -------
    Path
        ``out/report.html``.  Without matplotlib the PNG figures are left
        out, without plotly the interactive view; the page says so
        (:func:`viz_note`).

    Raises
    ------
    ReportError
        Missing or invalid run folder, or the log cannot be solved.
    LogFormatError
        A malformed log, table or candidates file.
    """
    from shoal.eval.metrics import evaluate
    from shoal.io.log import read_log
    from shoal.io.tables import Table, read_truth, write_estimate
    from shoal.viz import _data, figures as F

    run = Path(run_dir)
    _check_run_dir(run)
    note = viz_note()
    have_mpl, have_plotly = _installed("matplotlib"), _installed("plotly")
    out_dir = run / "report" if out is None else Path(out)
    meta = _run_summary(run / "summary.json")    # before any work: a malformed one fails fast
    sig, sig_src = (float(range_noise_m), "given") if range_noise_m is not None else _scenario_info(run)
    truth = read_truth(run / "truth.csv")
    heartbeats = read_log(run / "heartbeats.jsonl").heartbeats if heartbeats is None else tuple(heartbeats)
    if not heartbeats:
        raise ReportError("no heartbeats in the log", path=run / "heartbeats.jsonl")
    est_path, cand_path = run / "estimate.csv", run / "candidates.jsonl"
    source = "solution passed in"
    if solution is None and est_path.is_file() and cand_path.is_file():
        estimate = _data.read_estimate_table(est_path)
        data = _data.from_files(estimate, _data.read_candidates(cand_path), truth, source=str(cand_path))
        source = f"{est_path.name} + {cand_path.name}"
        method_name = "from files"
    else:
        if solution is None:
            from shoal.pipeline import run as run_log

            try:   # the same screening, method choice and solve as shoal solve
                ran = run_log(heartbeats, method=method, sound_speed="off", georef=False)
            except ShoalError:
                raise
            except ValueError as exc:
                raise ReportError(f"cannot solve the log with method {method!r}: {exc}",
                                  path=run / "heartbeats.jsonl") from None
            solution, method_name = ran.solution, ran.method_ran
            source = f"solved here (method {method_name}, {solution.estimate} estimate)"
        table = solution.to_estimate_table()
        if not est_path.exists():
            write_estimate(est_path, table)
        if not cand_path.exists():
            with open(cand_path, "w", encoding="utf-8") as fh:
                for rec in solution.candidate_records():
                    fh.write(json.dumps(rec, allow_nan=False) + "\n")
        estimate = Table(table)
        data = _data.from_solution(solution, truth)
        method_name = str(solution.method)
    if len(data.times_s) == 0:
        raise ReportError("the solve produced no cycles: nothing to report", path=run)

    # bound and figures of merit
    bound_rows, bound_cycle, bound_note = None, None, None
    try:
        from shoal.eval.crlb import crlb_for_log

        with _one_blas_thread():
            lb = crlb_for_log(heartbeats, truth, range_noise_m=sig, origin=data.origin,
                              window=_solver_window(solution))
        bound_rows = lb.at(estimate["t"], estimate["id"])
        k_n, n = len(data.times_s), len(data.ids)
        bound_cycle = lb.at(np.repeat(data.times_s, n), np.tile(data.ids, k_n)).reshape(k_n, n)
        bound_note = (f"σ_r = {sig:g} m ({sig_src}), " + ("all cycles so far, " if lb.window == 0
                                                          else f"window {lb.window} cycles, ")
                      + ("ranges only" if lb.motion is None else
                         "ranges + compass" + (" + speed" if lb.motion.speed_noise_frac else "")))
    except (ValueError, ImportError) as exc:
        bound_note = f"not computed: {exc}"
    ev = evaluate(estimate, truth, origin=data.origin, wrong_threshold_m=wrong_threshold_m, crlb_m=bound_rows,
                  outside="drop")

    out_dir.mkdir(parents=True, exist_ok=True)
    o = data.origin
    captions = {
        "tracks": ("Tracks (cf. paper figure 7)",
                   "Lines: every robot's true track, absolute NED metres (east right, north up); circle = start, "
                   f"square = end, labelled with the robot's id; green, thick: the origin robot {o}. Dots: the "
                   f"committed estimate, which is relative to robot {o}: it is drawn by adding robot {o}'s "
                   "<em>true</em> position at each t, so it shows the shape the solver found, not an absolute fix. "
                   "Hollow orange: rows not committed."),
        "ghosts": ("Candidate ghosts and the survivor (cf. paper figures 5, 6 and 8)",
                   "Each panel is one cycle, positions relative to the origin (green star) in metres. Grey: truth; "
                   "faint blue: every candidate configuration that fits the ranges so far (the ghosts); red: the "
                   "committed configuration, orange while not committed. The panel title names the state: "
                   "<em>ambiguous: N candidates</em> (several configurations fit) or <em>rotation not yet known "
                   "(1 candidate)</em> (one fits, but the swarm has not moved enough to fix its rotation and "
                   "mirror image). Panels: the first cycle, where the candidate count or state changes, and the "
                   "first unique cycle."),
        "ghosts_heading": ("Without speed logs: the ghosts of the first cycles (Method 2, compass only)",
                           "The same log's first cycles solved with compass heading and depth only, as a swarm "
                           "without speed logs would (paper section 9): ranges and headings alone leave several "
                           "mirror and rotation candidates (faint blue) until the motion rules them out. "
                           "With speed logs (Method 1, the figures above) the first motion step decides."),
        "error": ("Error over time, with its Cramér–Rao bound",
                  "Red: RMS horizontal error of the committed robots at each cycle (origin excluded), metres, "
                  "truth interpolated at the cycle time and made relative to the origin. Dashed: the RMS "
                  "Cramér–Rao bound for the same robots (" + html.escape(bound_note or "") + "). Dotted orange: "
                  "every placed robot, committed or not. An error near the bound is as good as the data allow."),
        "candidates": ("Candidate count over time",
                       "How many configurations fit the data at each cycle (log scale above 10), coloured by the "
                       "cycle's state: green unique (committed), orange filled <em>ambiguous: several "
                       "candidates</em>, orange hollow one candidate not yet committed (e.g. <em>rotation not yet "
                       "known</em>), grey unresolved."),
    }
    figure_files = dict(FIGURE_FILES)
    if early is not None and early.cycles:
        figure_files["ghosts_heading"] = EARLY_GHOSTS_FILE
        most = max(early.cycles, key=lambda c: c.n_candidates)
        name, cap = captions["ghosts_heading"]
        captions["ghosts_heading"] = (name, cap + f' <span id="early-state">Here: cycle {most.cycle} '
                                      f"(t = {most.t:.1f} s), {html.escape(most.state)}.</span>")
    paths = {}
    if have_mpl:
        oi = data.origin_index
        rc, ra, bc = F.cycle_errors(data.positions, data.truth_rel, data.robot_status, origin_index=oi,
                                    bound_m=bound_cycle)
        fu = data.first_unique
        makers = {
            "tracks": lambda: F.tracks_figure(truth, estimate, origin=data.origin),
            "ghosts": lambda: F.ghosts_figure(data.times_s, data.truth_rel, data.candidates, data.positions,
                                              data.status, data.n_candidates, ids=data.ids, origin_index=oi,
                                              messages=data.messages),
            "ghosts_heading": lambda: early_ghosts_figure(early, truth),
            "error": lambda: F.error_figure(data.times_s, rc, None if bound_cycle is None else bc, rmse_all_m=ra,
                                            first_unique_s=None if fu is None else float(data.times_s[fu])),
            "candidates": lambda: F.candidate_count_figure(data.times_s, data.n_candidates, data.status,
                                                           data.messages),
        }
        for name in figure_files:
            paths[name] = out_dir / figure_files[name]
            F.save_png(makers[name](), paths[name])
    plot_div = ""
    if have_plotly:
        from shoal.viz.interactive import slider_figure

        plot = slider_figure(data)
        plot_div = plot.to_html(full_html=False, include_plotlyjs=True, div_id="shoal-view", auto_play=False,
                                config={"responsive": True, "displaylogo": False})
    meta_line = (f"Run folder <code>{html.escape(str(run))}</code>; {len(data.ids)} robots, "
                 f"{len(data.times_s)} cycles; estimate: {html.escape(source)}"
                 + (f"; seed {html.escape(str(meta.get('seed')))}" if isinstance(meta, dict) and "seed" in meta
                    else "")
                 + f". Written {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}. "
                 "Units: metres, seconds; frame NED (north, east), configuration relative to the origin robot.")
    page = _html_page(title=f"shoal report: {run.resolve().name}", meta=meta_line,
                      rows=_figures_rows(ev, data, bound_note, method_name), plot_div=plot_div,
                      figures=[(name, captions[name][0], _png_uri(paths[name]), captions[name][1])
                               for name in figure_files if name in paths], note=note)
    page_path = out_dir / "report.html"
    page_path.write_text(page, encoding="utf-8")
    return page_path
