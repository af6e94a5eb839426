"""Render the benchmark tables of ``docs/`` from the results files under ``benchmarks/results/``.

A page asks for a table with a marker pair; everything between the two
markers is replaced by the table this script makes from the named files::

    <!-- render_docs: accept_speed benchmarks/results/accept_speed_default.json ... -->
    (generated table)
    <!-- /render_docs -->

The table kind (``accept_speed``, ``accept_heading``, ``accept_swarm``, ``bench_peers``) says
which columns to take from each file's ``summary``; every table is followed by
the command, machine and date of each run.  The results files come from the
acceptance scripts' ``--results FILE.json`` option (``benchmarks/_results.py``).

Run:  python benchmarks/render_docs.py            # rewrite the pages in place
      python benchmarks/render_docs.py --check    # exit 1 when a page differs from its results
"""

from __future__ import annotations

import argparse
import math
import re
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import read_results  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"(<!-- render_docs: (?P<kind>\w+) (?P<files>[^>]*?) -->\n)(?P<body>.*?)(<!-- /render_docs -->)",
                    re.S)
# options that change how a run is executed, not what it measures: left out of the "case" column
_RUN_ONLY = {"--jobs": 1, "--results": 1, "--json": 1, "--quiet": 0}


def case_flags(command: str) -> str:
    """The options of ``command`` that define the case (``--jobs``, ``--results``, ``--json`` left out)."""
    words = shlex.split(command)[2:]
    out, i = [], 0
    while i < len(words):
        w = words[i]
        if w in _RUN_ONLY:
            i += 1 + _RUN_ONLY[w]
            continue
        out.append(w)
        i += 1
    return " ".join(out)


def _m(x, nd=3) -> str:
    """A length in metres, or '-' where nothing was measured."""
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f} m"


def _cycle(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:g}"


def _accept_speed(doc: dict) -> list[str]:
    s = doc["summary"]
    return [f"`{case_flags(doc['command'])}`", str(s["seeds"]), f"{s['unique_by_cycle_2']} / {s['seeds']}",
            _cycle(s["median_first_unique_cycle"]), _m(s["pooled_rmse_m"]), _m(s["pooled_rmse_from_cycle_5_m"]),
            str(s["wrong_candidate_seeds"]), f"{s['rows_over_1m']} of {s['committed_rows']}"]


def _accept_heading(doc: dict) -> list[str]:
    s = doc["summary"]
    return [f"`{case_flags(doc['command'])}`", str(s["robots"]), str(s["seeds"]),
            f"{s['unique_by_target']} / {s['seeds']} (cycle {s['target_cycle']})",
            _cycle(s["median_first_unique_cycle"]), str(s["wrong_candidate_seeds"]),
            _m(s["pooled_rmse_m"] if s["committed_rows"] else None), _m(s["pooled_rmse_m_but_last_cycle"])]


def _accept_swarm(doc: dict) -> list[str]:
    s = doc["summary"]
    worst = s["worst_seed_rmse_m"][0] if s["worst_seed_rmse_m"] else None
    return [f"`{case_flags(doc['command'])}`", str(s["seeds"]),
            f"{100 * s['committed_frac']:.1f} % (worst seed {100 * s['min_seed_committed_frac']:.1f} %)",
            f"{_m(s['pooled_rmse_m'])} (worst seed {_m(worst)})", _m(s["pooled_shape_rmse_m"]),
            str(s["mirror_cycles"]), str(s["wrong_cycles"]), f"{s['mean_s_per_cycle']:.2f}"]


def _bound_live(doc: dict) -> list[list[str]]:
    s = doc["summary"]
    wrong = s.get("wrong_commits", {})
    own = f", the origin's own navigation at {s['own_navigation_hz']:g} Hz" if s.get("own_navigation_hz") else ""
    out = []
    for est, bound, what in (("live", "filtering_bound_m", "filtering"), ("window", "smoothing_bound_m", "smoothing"),
                             ("smoothed", "whole_log_bound_m", "whole log")):
        e = s[est]
        what_bound = what + (", the origin's motion known" if own and est == "live" else "")
        out.append([f"{est} (`estimate=\"{est}\"`){own}", str(s["seeds"]), str(e["rows"]), _m(e["rmse_m"]),
                    f"{_m(e[bound])} ({what_bound})", f"{e['ratio']:.2f}", f"{e['nees_per_axis']:.2f}",
                    f"{100 * e['frac_rows_beyond_3p5_sigma']:.2f} %", str(wrong.get(est, "-"))])
    return out


def _live_smoothed(doc: dict) -> list[str]:
    """One bound_live run on one row: the live estimate against the filtering bound, the smoothed one against the
    whole-log bound (Method 2, which has no smoother, gives its window estimate there)."""
    s = doc["summary"]
    live, sm = s["live"], s["smoothed"]
    wrong = s.get("wrong_commits", {})
    scenario = Path(s["scenario"]).stem if s["scenario"].endswith(".toml") else s["scenario"]
    what = f"{'Method 1' if s['method'] == 'speed' else 'Method 2'}, {scenario}, {s['robots']} robots"
    if s.get("own_navigation_hz"):
        what += f", the origin's own navigation at {s['own_navigation_hz']:g} Hz (x the bound with it known)"

    def cal(e):
        return f"{e['nees_per_axis']:.2f}, {100 * e['frac_rows_beyond_3p5_sigma']:.2f} %"
    return [what, str(s["seeds"]), f"{_m(live['rmse_m'])} ({live['ratio']:.2f} x)", cal(live),
            f"{_m(sm['rmse_m'])} ({sm['ratio']:.2f} x)", cal(sm),
            f"{wrong.get('live', '-')} / {wrong.get('smoothed', '-')}", str(s.get("live_commits_reversed_by_smoothed", "-"))]


def _bench_peers(doc: dict) -> list[list[str]]:
    out = []
    for preset, by in doc["summary"]["presets"].items():
        for method, m in by.items():
            seeds = ", ".join(map(str, m["seeds"]))
            rmse = _m(m["pooled_rmse_m"]) + ("" if not m["committed_rows"] else f" ({_m(m['worst_seed_rmse_m'])})")
            as_is = "-" if m["as_is_wrong_rows"] is None or not m["aligned"] else \
                f"{_m(m['pooled_as_is_rmse_m'])}, {m['as_is_wrong_rows']} wrong"
            if method == "shoal":
                method = f"shoal ({doc['summary'].get('solver_estimate', 'smoothed')})"
            out.append([preset, method, "yes" if m["aligned"] else "no", seeds, str(m["committed_rows"]), rmse,
                        str(m["wrong_rows"]), f"{100 * m['mean_placed_fraction']:.1f} %",
                        _m(m["pooled_shared_rmse_m"]), as_is, f"{m['mean_time_s']:.1f}"])
    return out


TABLES = {
    "bench_peers": (["preset", "method", "aligned to truth", "seeds", "committed rows", "RMSE (worst seed)",
                     "wrong rows", "placed", "RMSE shared", "as is (not aligned)", "time s (mean)"], _bench_peers),
    "bound_live": (["estimate", "seeds", "committed rows", "RMSE per axis", "Cramér-Rao bound per axis",
                    "ratio", "NEES per axis", "rows beyond 3.5 sigma", "wrong commits"], _bound_live),
    "live_smoothed": (["benchmark", "seeds", "live RMSE per axis (x filtering bound)", "live NEES, beyond 3.5 sigma",
                       "smoothed RMSE per axis (x whole-log bound)", "smoothed NEES, beyond 3.5 sigma",
                       "wrong commits live / smoothed", "live commits the smoothed pass reverses"], _live_smoothed),
    "accept_speed": (["case (options)", "seeds", "unique by cycle 2", "median first unique cycle",
                      "RMSE, committed rows", "RMSE from cycle 5", "seeds with a wrong candidate",
                      "committed rows > 1 m off"], _accept_speed),
    "accept_heading": (["case (options)", "robots", "seeds", "committed by the target cycle",
                        "median first unique cycle", "seeds with a wrong commit", "pooled RMSE",
                        "pooled RMSE without the last cycle"], _accept_heading),
    "accept_swarm": (["case (options)", "seeds", "robot-cycles committed", "RMSE, north frame",
                      "shape RMSE", "mirror-image cycles", "cycles > 3 m RMS off", "wall s / cycle"],
                     _accept_swarm),
}


def render_table(kind: str, files: list[str], root: Path = ROOT) -> str:
    """The markdown table of ``kind`` over the results ``files`` (paths relative to ``root``)."""
    if kind not in TABLES:
        raise ValueError(f"unknown table kind {kind!r}; known: {', '.join(sorted(TABLES))}")
    header, row = TABLES[kind]
    docs = [read_results(root / f) for f in files]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for d in docs:
        r = row(d)
        for cells in (r if r and isinstance(r[0], list) else [r]):   # a kind may give several rows a file
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Generated by `python benchmarks/render_docs.py` from these runs:", ""]
    for d in docs:
        m = d["machine"]
        lines.append(f"* `{d['command']}` -- {d['date']}, {m['platform']}, {m['cpu_count']} CPUs, "
                     f"Python {m['python']}")
    return "\n".join(lines) + "\n"


def render_text(text: str, root: Path = ROOT) -> str:
    """``text`` with every marked table regenerated from its results files."""
    def sub(m):
        return m.group(1) + render_table(m.group("kind"), m.group("files").split(), root) + m.group(5)
    return MARKER.sub(sub, text)


def pages(root: Path = ROOT) -> list[Path]:
    """The docs pages that hold at least one marked table."""
    return sorted(p for p in (root / "docs").rglob("*.md") if MARKER.search(p.read_text()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when a page differs from its results")
    a = ap.parse_args(argv)
    stale = []
    for p in pages():
        old = p.read_text()
        new = render_text(old)
        if new != old:
            stale.append(p.relative_to(ROOT))
            if not a.check:
                p.write_text(new)
    for p in stale:
        print(f"{p}: {'differs from its results files' if a.check else 'rewritten'}")
    return 1 if (a.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
