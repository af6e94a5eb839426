"""Docs that cannot drift: the scenario reference, the annotated example, the README, the docs site.

The README's first-hour commands and every ```python block of the README and
``docs/`` run here; the benchmark tables of ``docs/benchmarks/`` must equal what
``benchmarks/render_docs.py`` makes from the committed results files.  A block
that cannot run on its own is marked by a ``<!-- norun -->`` line right above
its fence.
"""

import contextlib
import datetime as dt
import importlib.util
import io
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from shoal.cli import main
from shoal.sim import load_scenario
from shoal.sim.scenario import scenario_reference_markdown

ROOT = Path(__file__).resolve().parents[1]


def test_scenario_reference_matches_the_code():
    doc = (ROOT / "docs" / "scenario.md").read_text()
    assert scenario_reference_markdown().strip() in doc, "regenerate: python -m shoal.sim.scenario"


def test_annotated_example_is_valid_and_uses_non_defaults():
    sc = load_scenario(ROOT / "examples" / "scenario.toml")
    assert sc.swarm.n_robots == 12 and sc.motion.current_north_mps == 0.05
    assert [w.robot for w in sc.faults.surface] == [3]


def test_readme_quick_start_is_two_commands_and_names_real_commands():
    text = (ROOT / "README.md").read_text()
    block = text.split("## Quick start", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    lines = [x for x in block.strip().splitlines() if x.strip()]
    assert len(lines) == 2 and "shoal demo" in lines[0] and lines[1] == "python -m pytest"
    ci = (ROOT / ".ci" / "run").read_text()
    assert "python -m pytest" in ci and 'pip install --quiet -e ".[dev]"' in ci


def test_demo_writes_its_folder_and_summary(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--seed", "3"]) == 0
    text = capsys.readouterr().out
    assert "simulated 20 robots" in text and "range error vs truth" in text and str(out) in text
    for name in ("heartbeats.jsonl", "truth.csv", "scenario.toml", "summary.json"):
        assert (out / name).stat().st_size > 0
    assert main(["validate", str(out / "heartbeats.jsonl")]) == 0


# ---- code blocks --------------------------------------------------------------------------------

FENCE = re.compile(r"^```(?P<info>[^\n]*)\n(?P<body>.*?)^```[ \t]*$", re.M | re.S)


def code_blocks(text: str, lang: str) -> list[tuple[int, str, bool]]:
    """``(line, code, runnable)`` of every fenced block of ``lang`` in ``text``.

    A block is not runnable when the line above its fence is ``<!-- norun -->``
    or its info string carries attributes (e.g. ``python title="..."``).
    """
    out = []
    for m in FENCE.finditer(text):
        info = m.group("info").strip()
        if info.split(" ")[0] != lang:
            continue
        before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1].strip()
        runnable = before != "<!-- norun -->" and info == lang
        out.append((text.count("\n", 0, m.start()) + 1, m.group("body"), runnable))
    return out


def _section(text: str, heading: str) -> str:
    """The text of the ``## heading`` section (up to the next ``## ``)."""
    return text.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]


def _first_hour_commands() -> list[list[str]]:
    """The ``shoal ...`` lines of the README's first-hour bash blocks, in order, as argv lists."""
    text = _section((ROOT / "README.md").read_text(), "The first hour")
    cmds = []
    for _, body, runnable in code_blocks(text, "bash"):
        assert runnable, "the first hour's commands must all run"
        for line in body.splitlines():
            if line.strip():
                argv = shlex.split(line)
                assert argv[0] == "shoal", f"not a shoal command: {line!r}"
                cmds.append(argv[1:])
    return cmds


@pytest.fixture(scope="module")
def first_hour(tmp_path_factory):
    """A folder where the README's first-hour commands ran (``examples/`` linked in), and their output."""
    work = tmp_path_factory.mktemp("first-hour")
    (work / "examples").symlink_to(ROOT / "examples")
    ran = []
    cwd = os.getcwd()
    os.chdir(work)
    try:
        for argv in _first_hour_commands():
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                rc = main(argv)
            ran.append((argv, rc, buf.getvalue()))
    finally:
        os.chdir(cwd)
    return work, ran


@pytest.mark.slow
def test_readme_first_hour_commands_run_and_show_ghosts(first_hour):
    work, ran = first_hour
    assert [a[0] for a, _, _ in ran] == ["demo", "simulate", "solve", "report", "validate", "solve"]
    for argv, rc, _ in ran:
        assert rc == 0, f"shoal {' '.join(argv)} exited {rc}"
    assert (work / "shoal-demo" / "report" / "report.html").stat().st_size > 0
    assert (work / "heading4" / "report" / "ghosts.png").stat().st_size > 0
    assert (work / "my-estimate.csv").stat().st_size > 0
    # the heading-only run shows what the README says: several candidates, then one not yet committed
    cycles = [json.loads(x) for x in (work / "heading4" / "candidates.jsonl").read_text().splitlines()]
    counts = [c["n_candidates"] for c in cycles]
    assert counts[0] == 5 and counts[1] == 2, counts
    assert any(c["status"] == "ambiguous" and c["n_candidates"] > 1 for c in cycles)
    assert any(c["status"] == "ambiguous" and c["n_candidates"] == 1 for c in cycles)
    assert not any(c["status"] == "unique" for c in cycles)


@pytest.mark.slow
def test_quoted_demo_scores_are_what_the_demo_prints(first_hour):
    _, ran = first_hour
    printed = {line.strip() for line in ran[0][2].splitlines()}
    page = (ROOT / "docs" / "getting-started.md").read_text()
    quoted = code_blocks(_section(page, "The demo"), "")[0][1]
    keys = ("committed", "RMSE", "95th percentile", "max error", "wrong commits")
    lines = [x.strip() for x in quoted.splitlines() if x.strip().startswith(keys)]
    assert len(lines) == len(keys)
    for line in lines:
        assert line in printed, f"docs/getting-started.md quotes {line!r}; shoal demo prints otherwise"


def _python_blocks():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    for f in files:
        for line, body, runnable in code_blocks(f.read_text(), "python"):
            if runnable:
                yield pytest.param(body, id=f"{f.relative_to(ROOT)}:{line}")


@pytest.mark.slow
@pytest.mark.parametrize("code", list(_python_blocks()))
def test_python_blocks_of_the_docs_run(code, first_hour, monkeypatch):
    """Each block runs in the folder of the first hour (shoal-demo/, heading4/ are there)."""
    monkeypatch.chdir(first_hour[0])
    with contextlib.redirect_stdout(io.StringIO()):
        exec(compile(code, "<docs>", "exec"), {"__name__": "__docs__"})


def test_code_block_parser_sees_norun_and_attributes():
    text = "```python\nx = 1\n```\n<!-- norun -->\n```python\ny\n```\n```python title=\"a\"\nz\n```\n"
    assert [(b, r) for _, b, r in code_blocks(text, "python")] == [("x = 1\n", True), ("y\n", False), ("z\n", False)]
    assert len(list(_python_blocks())) >= 4


# ---- the README's links and commands -----------------------------------------------------------

def test_readme_links_point_at_files_that_exist():
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    local = [x for x in links if not x.startswith(("http:", "https:", "mailto:"))]
    assert len(local) >= 10
    missing = [x for x in local if not (ROOT / x).exists()]
    assert not missing, f"README links to missing files: {missing}"


def test_readme_command_table_is_the_cli():
    from shoal.cli import app
    import typer

    commands = set(typer.main.get_command(app).commands)
    table = _section((ROOT / "README.md").read_text(), "Commands")
    rows = [line.split("|")[1] for line in table.splitlines() if line.startswith("| `shoal ")]
    named = {w for cell in rows for w in re.findall(r"`shoal (\w+)", cell)}
    assert named == commands


def test_readme_is_a_front_door():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert "### Live" not in text or "Tracker" in text   # no section promising what does not exist
    assert (ROOT / "docs" / "img" / "ghosts_heading_only.png").stat().st_size > 10_000


HISTORY = re.compile(r"\b(this|last|previous|earlier) (session|round)\b|\bsessions?\b|\brounds? of (work|changes)\b"
                     r"|\bissues? #?\d|\bearlier code\b|\bprevious version\b|\btarget (met|not met)\b", re.I)


def test_docs_describe_the_software_not_its_history():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    hits = [f"{f.relative_to(ROOT)}:{n}: {line.strip()}" for f in files
            for n, line in enumerate(f.read_text().splitlines(), 1) if HISTORY.search(line)]
    assert not hits, "\n".join(hits)


# ---- the API reference and the site -------------------------------------------------------------

def test_api_page_documents_every_public_name():
    import shoal

    api = (ROOT / "docs" / "api.md").read_text()
    shown = set(re.findall(r"^::: [\w.]*?(\w+)$", api, re.M)) | set(re.findall(r"^\s+- (\w+)$", api, re.M))
    missing = sorted(set(shoal.__all__) - shown)
    assert not missing, f"docs/api.md lacks {missing}"


def test_api_page_paths_are_the_public_objects_not_modules():
    """As mkdocstrings reads them (griffe): ``shoal.sim.simulate`` is the module, not the function."""
    _mkdocs()
    import griffe
    import shoal

    pkg = griffe.load("shoal", search_paths=[str(ROOT / "src")])
    paths = re.findall(r"^::: ([\w.]+)$", (ROOT / "docs" / "api.md").read_text(), re.M)
    assert len(paths) >= 30
    for path in paths:
        obj = pkg[path.removeprefix("shoal.")]
        if path == "shoal.errors":
            continue
        assert obj.kind.value != "module", f"docs/api.md: ::: {path} documents a module, not shoal.{obj.name}"
        assert obj.name in shoal.__all__, f"docs/api.md: {path} is not a public name of shoal"


def _mkdocs():
    try:
        import mkdocs  # noqa: F401
        import mkdocstrings  # noqa: F401
        import material  # noqa: F401
        import mkdocs_click  # noqa: F401
    except ImportError as exc:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"the docs cannot build: {exc} (pip install 'shoal[docs]')")
        pytest.skip(f"the docs cannot build: {exc} (pip install 'shoal[docs]')")


def build_site(out: Path) -> Path:
    """``mkdocs build --strict`` into ``out``; the site's folder (fails the test on any warning)."""
    _mkdocs()
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1",
               PYTHONPATH=os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"mkdocs build --strict failed:\n{r.stdout}\n{r.stderr}"
    return out


@pytest.mark.slow
def test_site_builds_strict_with_generated_references(tmp_path):
    site = build_site(tmp_path / "site")
    cli = (site / "cli" / "index.html").read_text()
    for command in ("simulate", "solve", "validate", "report", "--candidates", "--skip-bad"):
        assert command in cli, f"the CLI reference lacks {command}"
    api = (site / "api" / "index.html").read_text()
    for name in ("Solution", "CycleEstimate", "read_log", "n_candidates"):
        assert name in api, f"the API reference lacks {name}"
    assert ":func:" not in api and ":class:" not in api, "Sphinx roles leak into the API pages"


# ---- benchmark tables rendered from results files ----------------------------------------------

def _render_docs():
    spec = importlib.util.spec_from_file_location("render_docs", ROOT / "benchmarks" / "render_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_tables_equal_what_their_results_files_render():
    rd = _render_docs()
    pages = rd.pages()
    assert {p.name for p in pages} >= {"method1.md", "method2.md", "swarm.md"}
    for page in pages:
        text = page.read_text()
        assert rd.render_text(text) == text, f"{page}: stale table; run python benchmarks/render_docs.py"


def test_results_files_name_command_machine_date_and_are_shown():
    rd = _render_docs()
    shown = "".join(p.read_text() for p in rd.pages())
    files = sorted((ROOT / "benchmarks" / "results").glob("*.json"))
    assert len(files) >= 3
    for f in files:
        doc = json.loads(f.read_text())
        assert re.match(r"python benchmarks/\w+\.py ", doc["command"]), f
        assert doc["machine"]["platform"] and doc["machine"]["cpu_count"] >= 1, f
        assert dt.datetime.fromisoformat(doc["date"]).tzinfo is not None, f
        assert doc["rows"] and doc["summary"]["seeds"] == len(doc["rows"]), f
        assert f"benchmarks/results/{f.name}" in shown, f"{f.name} is not rendered on any page"


def test_render_docs_follows_the_results_and_refuses_incomplete_ones(tmp_path):
    rd = _render_docs()
    src = ROOT / "benchmarks" / "results" / "accept_speed_default.json"
    doc = json.loads(src.read_text())
    (tmp_path / "r.json").write_text(json.dumps(doc))
    page = "<!-- render_docs: accept_speed r.json -->\nold\n<!-- /render_docs -->\n"
    first = rd.render_text(page, root=tmp_path)
    assert "old" not in first and doc["command"] in first and doc["date"] in first
    doc["summary"]["wrong_candidate_seeds"] = 7
    (tmp_path / "r.json").write_text(json.dumps(doc))
    assert "| 7 |" in rd.render_text(page, root=tmp_path) and rd.render_text(page, root=tmp_path) != first
    del doc["machine"]
    (tmp_path / "r.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="machine"):
        rd.render_text(page, root=tmp_path)


@pytest.mark.slow
def test_status_messages_quoted_in_concepts_are_the_solvers(first_hour):
    work, _ = first_hour
    said = {json.loads(x)["message"] for f in ("shoal-demo/candidates.jsonl", "heading4/candidates.jsonl")
            for x in (work / f).read_text().splitlines()}
    table = _section((ROOT / "docs" / "concepts.md").read_text(), "Ambiguity: how many configurations fit")
    quoted = [m for m in re.findall(r"\| `([^`|]+)` \|$", table, re.M) if "..." not in m]
    assert len(quoted) >= 3
    for m in quoted:
        # (a smoothed cycle's message quotes its window pass's: "smoothed: ...; window: <message>")
        assert any(m == x or x.endswith(": " + m) for x in said), \
            f"docs/concepts.md quotes a message the solver did not print: {m!r}"
