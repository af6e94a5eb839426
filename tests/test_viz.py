"""Figures, the interactive view and ``shoal report`` (src/shoal/viz, src/shoal/cli/report.py)."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from shoal.io.tables import Table


def _need(module: str):
    """Import an optional extra; under CI a missing one fails (a skip must not look like a pass)."""
    try:
        return __import__(module)
    except ImportError:
        msg = f"{module} is not installed: pip install 'shoal[viz]'"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(msg + " (CI=true: this check must run)")
        pytest.skip(msg)


@pytest.fixture(autouse=True)
def _viz_extras():
    _need("matplotlib")
    _need("plotly")


# -- a small run, shared by the tests of this module -----------------------------------

@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 6-robot, 40 s run folder (heartbeats, truth, scenario) and its solution."""
    from shoal.io.run import write_run
    from shoal.sim import default_scenario, simulate
    from shoal.solve import solve

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=40.0), rng=1)
    folder = tmp_path_factory.mktemp("run6")
    write_run(res, folder)
    sol = solve(res.heartbeats, method="speed")
    return folder, sol, Table({k: np.asarray(v) for k, v in res.truth().items()})


@pytest.fixture(scope="module")
def data(run):
    from shoal.viz import _data  # internal building block, no public route: private on purpose

    _, sol, truth = run
    return _data.from_solution(sol, truth)


def _fresh_run(run, tmp_path, *, solved: bool = False):
    """A copy of the run folder without report (and without estimate / candidates unless ``solved``)."""
    from shoal.io.tables import write_estimate

    folder = tmp_path / "run"
    folder.mkdir()
    for name in ("heartbeats.jsonl", "truth.csv", "scenario.toml", "summary.json"):
        shutil.copy(run[0] / name, folder / name)
    if solved:  # as ``shoal solve ... --candidates`` writes them
        write_estimate(folder / "estimate.csv", run[1].to_estimate_table())
        with open(folder / "candidates.jsonl", "w", encoding="utf-8") as fh:
            for rec in run[1].candidate_records():
                fh.write(json.dumps(rec) + "\n")
    return folder


# -- figures ------------------------------------------------------------------------------

def test_tracks_figure_draws_one_track_per_robot_and_the_estimate(run):
    from shoal.viz.figures import tracks_figure

    _, sol, truth = run
    n = len(sol.ids)
    fig = tracks_figure(truth)
    ax = fig.axes[0]
    assert len(ax.lines) == n                      # true tracks
    assert len(ax.collections) == 2                # start, end markers
    est = Table(sol.to_estimate_table())
    fig = tracks_figure(truth, est, origin=sol.origin)
    ax = fig.axes[0]
    assert len(ax.lines) == 2 * n                  # + committed estimate per robot
    assert len(ax.collections) == 3                # + the rows not committed
    assert ax.get_xlabel() == "east (m)" and ax.get_ylabel() == "north (m)"
    # the overlay is the estimate plus the origin's true position: committed points lie on the tracks
    committed = sum(len(l.get_xdata()) for l in ax.lines[n:])
    assert committed == int(np.sum(est["status"] == "unique"))
    assert "true position" in fig.get_supxlabel()


def test_tracks_figure_refuses_an_origin_not_in_the_truth(run):
    from shoal.viz.figures import tracks_figure

    with pytest.raises(ValueError, match="origin robot 99"):
        tracks_figure(run[2], origin=99)


def test_overlay_of_a_perfect_estimate_lies_on_the_truth():
    """Estimate = truth relative to the origin: the overlay falls exactly on the true points."""
    from shoal.viz.figures import tracks_figure

    t = np.repeat([0.0, 1.0], 3)
    ids = np.tile([1, 2, 3], 2)
    north = np.array([0.0, 5.0, 2.0, 1.0, 6.0, 4.0])
    east = np.array([0.0, 1.0, 7.0, 2.0, 2.0, 9.0])
    truth = Table({"t": t, "id": ids, "north": north, "east": east, "down": np.zeros(6)})
    on, oe = np.repeat(north[[0, 3]], 3), np.repeat(east[[0, 3]], 3)
    est = Table({"t": t, "id": ids, "north": north - on, "east": east - oe, "down": np.zeros(6),
                 "status": np.array(["unique"] * 6, dtype=object), "candidates": np.ones(6, int)})
    ax = tracks_figure(truth, est, origin=1).axes[0]
    atol_m = 1e-9  # a nanometre
    for k, line in enumerate(ax.lines[3:]):
        np.testing.assert_allclose(line.get_xdata(), east[ids == k + 1], atol=atol_m)
        np.testing.assert_allclose(line.get_ydata(), north[ids == k + 1], atol=atol_m)


def test_ghost_panel_draws_truth_every_candidate_the_committed_and_the_origin():
    from matplotlib.figure import Figure

    from shoal.viz.figures import ghost_panel

    truth = np.array([[0.0, 0.0], [3.0, 4.0], [-2.0, 6.0]])
    cands = [truth, truth * [1, -1], truth * [-1, 1]]
    ax = Figure(figsize=(4, 4)).add_subplot()
    lines = ghost_panel(ax, truth, cands, truth, ids=[1, 2, 3], status="unique", n_candidates=3)
    assert len(lines) == 1 + 3 + 1 + 1 == len(ax.lines)
    assert lines[-2].get_label() == "committed"
    assert lines[1].get_alpha() < 0.5               # ghosts are faint
    assert ax.get_title() == "unique (committed)"
    ax = Figure(figsize=(4, 4)).add_subplot()
    ghost_panel(ax, truth, cands[:2], cands[1], status="ambiguous", n_candidates=8)
    assert ax.lines[-2].get_label() == "best (not committed)"
    assert ax.get_title() == "ambiguous: 8 candidates, 2 drawn"


@pytest.mark.parametrize("status, n_cand, expected", [
    (["ambiguous", "ambiguous", "unique", "unique"], [8, 8, 1, 1], [0, 1, 2]),
    (["unique"] * 5, [1] * 5, [0]),
    (["ambiguous"] * 3, [8, 2, 2], [0, 1, 2]),
    (["unresolved", "ambiguous", "ambiguous", "ambiguous", "ambiguous", "ambiguous", "unique"],
     [1, 20, 12, 6, 4, 2, 1], [0, 1, 2, 6]),
    ([], [], []),
])
def test_choose_ghost_cycles(status, n_cand, expected):
    from shoal.viz.figures import choose_ghost_cycles

    assert choose_ghost_cycles(status, n_cand, max_panels=4) == expected


def test_ghosts_figure_has_one_panel_per_chosen_cycle(data):
    from shoal.viz.figures import choose_ghost_cycles, ghosts_figure

    fig = ghosts_figure(data.times_s, data.truth_rel, data.candidates, data.positions, data.status,
                        data.n_candidates, ids=data.ids, origin_index=data.origin_index)
    chosen = choose_ghost_cycles(data.status, data.n_candidates)
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == len(chosen) >= 2
    for ax, k in zip(visible, chosen):
        assert len(ax.lines) == 1 + len(data.candidates[k]) + 1 + 1
        assert ax.get_title().startswith(f"cycle {k},")
    fig = ghosts_figure(data.times_s, data.truth_rel, data.candidates, data.positions, data.status,
                        data.n_candidates, cycles=[0])
    assert sum(ax.get_visible() for ax in fig.axes) == 1
    with pytest.raises(ValueError, match="out of range"):
        ghosts_figure(data.times_s, data.truth_rel, data.candidates, data.positions, data.status,
                      data.n_candidates, cycles=[len(data.times_s)])


def test_cycle_errors_by_hand():
    """Two cycles, three robots (origin first): RMS over committed robots, and over every placed robot."""
    from shoal.viz.figures import cycle_errors

    truth = np.zeros((2, 3, 2))
    pos = np.zeros((2, 3, 2))
    pos[0, 1] = [3.0, 4.0]      # error 5
    pos[0, 2] = [0.0, 1.0]      # error 1
    pos[1, 1] = [0.0, 2.0]      # error 2
    pos[1, 2] = np.nan          # not placed
    st = np.array([["unique", "unique", "ambiguous"], ["unique", "unique", "unresolved"]])
    bound = np.array([[0.0, 0.3, 0.4], [0.0, 0.2, np.inf]])
    rc, ra, b = cycle_errors(pos, truth, st, origin_index=0, bound_m=bound)
    np.testing.assert_allclose(rc, [5.0, 2.0])
    np.testing.assert_allclose(ra, [np.sqrt((25 + 1) / 2), 2.0])
    np.testing.assert_allclose(b, [0.3, 0.2])
    rc, _, b = cycle_errors(pos, truth, np.full((2, 3), "ambiguous"), bound_m=bound)
    assert np.all(np.isnan(rc))
    np.testing.assert_allclose(b, [np.sqrt((0.09 + 0.16) / 2), 0.2])  # every finite bound: none committed
    assert np.all(np.isnan(cycle_errors(pos, truth, st)[2]))


def test_error_figure_lines_and_scale():
    from shoal.viz.figures import error_figure

    t = np.arange(5.0)
    fig = error_figure(t, [np.nan, 0.2, 0.15, 0.12, 0.1], [0.1] * 5, rmse_all_m=[1, 0.2, 0.15, 0.12, 0.1],
                       first_unique_s=1.0)
    ax = fig.axes[0]
    assert [l.get_label() for l in ax.lines[:3]] == ["RMSE, committed robots", "Cramer-Rao bound (RMS)",
                                                     "RMSE, every placed robot (incl. not committed)"]
    assert ax.get_yscale() == "linear"
    ax = error_figure(t, [100.0, 0.2, 0.1, 0.1, 0.1]).axes[0]
    assert len(ax.lines) == 1 and ax.get_yscale() == "log"


def test_candidate_count_figure_colours_each_status():
    from shoal.viz.figures import STATUS_COLOURS, candidate_count_figure

    ax = candidate_count_figure([0, 4, 8, 12], [20, 6, 1, 1], ["unresolved", "ambiguous", "unique", "unique"]).axes[0]
    assert [c.get_label() for c in ax.collections] == ["unresolved", "ambiguous: several candidates",
                                                       "unique (committed)"]
    import matplotlib.colors as mc
    assert mc.to_hex(ax.collections[2].get_facecolor()[0]) == STATUS_COLOURS["unique"]
    assert ax.get_yscale() == "log"


def test_candidate_count_figure_tells_the_two_non_unique_states_apart():
    """Several candidates, and one candidate whose rotation is not yet known, get different legend entries."""
    import matplotlib.colors as mc

    from shoal.viz.figures import STATUS_COLOURS, candidate_count_figure

    msgs = ["rotation not yet determined: std 9.0 deg > 2.5 deg with 1 candidate(s); waiting for more motion",
            "3 candidates fit the data", "3 candidates fit the data", ""]
    ax = candidate_count_figure([0, 4, 8, 12], [1, 3, 3, 1], ["ambiguous", "ambiguous", "ambiguous", "unique"],
                                msgs).axes[0]
    labels = [c.get_label() for c in ax.collections]
    assert labels == ["rotation not yet known (1 candidate)", "ambiguous: several candidates", "unique (committed)"]
    one, several = ax.collections[0], ax.collections[1]
    assert mc.to_hex(one.get_facecolor()[0]) == "#ffffff"                     # hollow: one candidate
    assert mc.to_hex(several.get_facecolor()[0]) == STATUS_COLOURS["ambiguous"]
    assert len(one.get_offsets()) == 1 and len(several.get_offsets()) == 2
    ax = candidate_count_figure([0, 4], [2, 1], ["ambiguous", "unique"]).axes[0]
    assert ax.get_yscale() == "linear" and len(ax.collections) == 2


def test_save_png_writes_a_png(tmp_path):
    from shoal.viz.figures import candidate_count_figure, save_png

    path = save_png(candidate_count_figure([0, 4], [2, 1], ["ambiguous", "unique"]), tmp_path / "c.png")
    blob = open(path, "rb").read()
    assert blob[:8] == b"\x89PNG\r\n\x1a\n" and len(blob) > 5000


# -- the data behind the figures: two routes, one result ----------------------------------

def test_files_and_solution_give_the_same_data(run, data, tmp_path):
    """estimate.csv + candidates.jsonl (as ``shoal solve`` writes them) read back to the solution's arrays."""
    from shoal.io.tables import write_estimate
    from shoal.viz import _data  # internal building block, no public route: private on purpose

    _, sol, truth = run
    write_estimate(tmp_path / "e.csv", sol.to_estimate_table())
    with open(tmp_path / "c.jsonl", "w") as fh:
        for rec in sol.candidate_records():
            fh.write(json.dumps(rec) + "\n")
    back = _data.from_files(_data.read_estimate_table(tmp_path / "e.csv"), _data.read_candidates(tmp_path / "c.jsonl"), truth)
    atol_m = 1e-3  # a millimetre: the files round to 0.1 mm
    np.testing.assert_array_equal(back.ids, data.ids)
    assert back.origin == data.origin
    np.testing.assert_allclose(back.times_s, data.times_s, atol=1e-5)
    np.testing.assert_array_equal(back.status, data.status)
    np.testing.assert_array_equal(back.n_candidates, data.n_candidates)
    np.testing.assert_array_equal(back.robot_status, data.robot_status)
    np.testing.assert_allclose(back.positions, data.positions, atol=atol_m)
    np.testing.assert_allclose(back.truth_rel, data.truth_rel, atol=atol_m)
    for a, b in zip(back.candidates, data.candidates):
        np.testing.assert_allclose(a, b, atol=atol_m)


def test_truth_relative_at_matches_the_evaluator(run, data):
    from shoal.eval.metrics import truth_relative

    truth = run[2]
    k = len(data.times_s)
    ref = truth_relative(truth, np.repeat(data.times_s, len(data.ids)), np.tile(data.ids, k), data.origin)
    np.testing.assert_allclose(data.truth_rel.reshape(-1, 2), ref, atol=1e-9)


def test_a_bad_candidates_file_names_its_line(tmp_path):
    from shoal.errors import LogFormatError
    from shoal.viz._data import read_candidates  # internal building block, no public route: private on purpose

    p = tmp_path / "c.jsonl"
    p.write_text('{"t": 1, "status": "unique", "n_candidates": 1, "ids": [1], "candidates": [[[0, 0]]]}\n{"t": 2}\n')
    with pytest.raises(LogFormatError, match=r"line 2.*missing key 'status'"):
        read_candidates(p)


# -- the interactive view -----------------------------------------------------------------

def test_slider_figure_has_a_frame_and_a_step_per_cycle(data):
    from shoal.viz.interactive import TRACE_NAMES, slider_figure

    fig = slider_figure(data)
    k = len(data.times_s)
    assert len(fig.data) == len(TRACE_NAMES)
    assert len(fig.frames) == k and len(fig.layout.sliders[0].steps) == k
    assert [f.name for f in fig.frames] == [str(i) for i in range(k)]
    assert fig.layout.yaxis.scaleanchor == "x"
    # frame 0: as many candidate points as cycle 0 has placed candidate positions
    n0 = int(np.all(np.isfinite(data.candidates[0].reshape(-1, 2)), axis=1).sum())
    assert len(fig.frames[0].data[1].x) == n0
    # the view changes over the run: the reported configuration differs between first and last frame
    assert fig.frames[0].data[2].x != fig.frames[-1].data[2].x
    assert fig.frames[-1].layout.title.text.startswith(f"cycle {k - 1},")


# -- the report ----------------------------------------------------------------------------

def test_write_report_solves_writes_pngs_and_one_self_contained_page(run, tmp_path):
    from shoal.viz.report import FIGURE_FILES, write_report

    folder = _fresh_run(run, tmp_path)
    page = write_report(folder)
    assert page == folder / "report" / "report.html"
    for name in FIGURE_FILES.values():
        blob = (folder / "report" / name).read_bytes()
        assert blob[:4] == b"\x89PNG" and len(blob) > 5000
    # it solved and left the files of ``shoal solve --candidates`` in the run folder
    assert (folder / "estimate.csv").is_file() and (folder / "candidates.jsonl").is_file()
    text = page.read_text(encoding="utf-8")
    assert text.count('" src="data:image/png;base64,') == len(FIGURE_FILES)
    import re
    assert not re.search(r"<script[^>]*\bsrc=", text)          # no script to fetch (a CDN)
    assert not re.search(r"<(link|img)[^>]*\b(href|src)=\"(?!data:)", text)
    assert len(text) > 3_000_000                      # plotly.js is embedded
    assert 'id="shoal-view"' in text and 'id="figures-table"' in text
    for label in ("RMSE", "95th percentile", "Cycles to unique", "Wrong commits", "Cramér–Rao bound"):
        assert f"<th>{label}</th>" in text
    # copied alone, the page still holds everything (nothing relative to fetch)
    alone = tmp_path / "alone.html"
    shutil.copy(page, alone)
    assert alone.read_text(encoding="utf-8") == text
    # second time: from the files, the same figures of merit
    page2 = write_report(folder, out=tmp_path / "again")
    t2 = page2.read_text(encoding="utf-8")
    assert "estimate.csv + candidates.jsonl" in t2

    def row(t, label):
        return t.split(f"<th>{label}</th>")[1].split("</td>")[0]

    for label in ("RMSE", "95th percentile", "Cycles to unique", "Wrong commits"):
        assert row(text, label) == row(t2, label)


def test_write_report_takes_a_solution_and_never_overwrites(run, tmp_path):
    from shoal.viz.report import write_report

    folder = _fresh_run(run, tmp_path)
    (folder / "estimate.csv").write_text("keep me")
    page = write_report(folder, solution=run[1], out=tmp_path / "r")
    assert (folder / "estimate.csv").read_text() == "keep me"
    assert (folder / "candidates.jsonl").is_file()
    assert "solution passed in" in page.read_text(encoding="utf-8")


def test_report_command_prints_the_page(run, tmp_path, capsys):
    from shoal.cli import main

    folder = _fresh_run(run, tmp_path, solved=True)
    rc = main(["report", str(folder), "--out", str(tmp_path / "out")])
    assert rc == 0
    out = capsys.readouterr().out.strip()
    assert out == str(tmp_path / "out" / "report.html")
    assert (tmp_path / "out" / "report.html").is_file()


def _write(path, text=""):
    path.write_text(text)
    return path


@pytest.mark.parametrize("make, message", [
    (lambda p: p / "nope", "no such run folder"),
    (lambda p: _write(p / "f.txt", "x"), "not a folder"),
    (lambda p: _write(p / "heartbeats.jsonl").parent, "truth.csv missing"),
    (lambda p: p, "heartbeats.jsonl and truth.csv missing"),
])
def test_report_command_one_line_error_for_a_bad_run_folder(tmp_path, capsys, make, message):
    from shoal.cli import main

    target = make(tmp_path)
    rc = main(["report", str(target)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("shoal: error: ") and err.count("\n") == 1
    assert message in err and str(target) in err


def test_report_error_is_a_shoal_error():
    from shoal.errors import ShoalError
    from shoal.viz.report import ReportError

    e = ReportError("bad", path="/x")
    assert isinstance(e, ShoalError) and str(e) == "/x: bad" and e.path == "/x"


def test_slider_figure_caps_the_candidates_drawn_per_frame():
    from shoal.viz._data import RunData  # internal building block, no public route: private on purpose
    from shoal.viz.interactive import MAX_FRAME_CANDIDATES, slider_figure

    truth = np.array([[0.0, 0.0], [3.0, 4.0], [-2.0, 6.0]])
    many = np.repeat(truth[None], MAX_FRAME_CANDIDATES + 36, axis=0)
    data = RunData(ids=np.array([1, 2, 3]), origin=1, times_s=np.array([0.0, 4.0]),
                   status=np.array(["ambiguous", "unique"]), n_candidates=np.array([len(many), 1]),
                   messages=("", ""), positions=np.stack([truth, truth]),
                   robot_status=np.array([["ambiguous"] * 3, ["unique"] * 3]),
                   candidates=(many, truth[None]), truth_rel=np.stack([truth, truth]))
    fig = slider_figure(data)
    assert len(fig.frames[0].data[1].x) == 3 * MAX_FRAME_CANDIDATES
    assert fig.frames[0].data[1].name == f"candidates ({len(many)}, {MAX_FRAME_CANDIDATES} drawn)"
    assert fig.frames[1].data[1].name == "candidates (1)"
    assert fig.frames[1].data[2].name == "committed" and fig.frames[0].data[2].name == "best (not committed)"


# -- the state of a cycle, in words -------------------------------------------------------

@pytest.mark.parametrize("status, n, message, expected", [
    ("unique", 1, "one candidate fits (chi-square 3.1, dof 5, 0 ranges rejected, rotation std 0.4 deg)",
     "unique (committed)"),
    ("ambiguous", 3, "3 candidates fit the data", "ambiguous: 3 candidates"),
    ("ambiguous", 7, "7 candidates fit the data; rotation std 6.6 deg > 2.5 deg; waiting for more motion",
     "ambiguous: 7 candidates"),
    ("ambiguous", 1, "rotation not yet determined: std 9.1 deg > 2.5 deg with 1 candidate(s); waiting for more "
     "motion", "rotation not yet known (1 candidate)"),
    ("ambiguous", 1, "the motion carries no rotation information: relative displacements spread 0.01 m over the "
     "window, below the odometry noise 0.05 m (a uniform translation); rotation std 40.0 deg, 1 candidate(s) found",
     "rotation not observable: uniform translation (1 candidate)"),
    ("ambiguous", 1, "one candidate fits but it matches none of the previous cycle's candidates",
     "1 candidate, not yet confirmed"),
    ("unresolved", 0, "no motion yet (largest displacement 0.00 m): ranges fix the shape only up to rotation",
     "no motion yet: rotation and mirror free"),
    ("unresolved", 0, "constellation incomplete: origin has full ranges to only 1 robot(s)",
     "unresolved: no candidate yet"),
])
def test_cycle_state_names_the_two_non_unique_states_apart(run, status, n, message, expected):
    from dataclasses import replace

    cycle = replace(run[1].cycles[0], status=status, n_candidates=n, message=message)
    assert cycle.state == expected


def test_cycle_estimate_state_is_cycle_state(data, run):
    from shoal.solve._result import cycle_state  # kernel-equivalence test: private on purpose

    sol = run[1]
    assert [c.state for c in sol.cycles] == [cycle_state(c.status, c.n_candidates, c.message) for c in sol.cycles]
    assert sol.cycles[-1].state == "unique (committed)"


def _overlap(a, b) -> bool:
    return not (a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0)


def test_tracks_figure_labels_of_crowded_track_ends_do_not_overlap():
    """Twelve tracks ending within a metre of each other: every id is drawn, no two labels overlap."""
    from shoal.viz.figures import tracks_figure

    rng = np.random.default_rng(0)
    n, k = 12, 30
    ends = rng.normal(0.0, 0.6, (n, 2)) + [40.0, 40.0]
    starts = rng.uniform(-20, 20, (n, 2))
    s = np.linspace(0, 1, k)[:, None, None]
    P = starts[None] + s * (ends - starts)[None]                    # (k, n, 2) north, east
    truth = Table({"t": np.repeat(np.arange(k, dtype=float), n), "id": np.tile(np.arange(1, n + 1), k),
                   "north": P[..., 0].ravel(), "east": P[..., 1].ravel(), "down": np.zeros(n * k)})
    fig = tracks_figure(truth, origin=1)
    ax = fig.axes[0]
    labels = [t for t in ax.texts if t.get_text().isdigit()]
    assert sorted(int(t.get_text()) for t in labels) == list(range(1, n + 1))
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    from matplotlib.text import Text

    boxes = [Text.get_window_extent(t, canvas.get_renderer()) for t in labels]   # the text, not its leader
    clashes = [(labels[i].get_text(), labels[j].get_text()) for i in range(n) for j in range(i + 1, n)
               if _overlap(boxes[i], boxes[j])]
    assert clashes == []


def test_write_report_draws_the_early_ghosts_when_given(run, tmp_path):
    from shoal.viz.report import EARLY_GHOSTS_FILE, FIGURE_FILES, write_report

    folder = _fresh_run(run, tmp_path)
    page = write_report(folder, solution=run[1], early=run[1])
    assert (folder / "report" / EARLY_GHOSTS_FILE).read_bytes()[:4] == b"\x89PNG"
    text = page.read_text(encoding="utf-8")
    assert 'id="figure-ghosts_heading"' in text
    assert text.count('" src="data:image/png;base64,') == len(FIGURE_FILES) + 1
    assert "First cycle" in text and "States before unique" in text
