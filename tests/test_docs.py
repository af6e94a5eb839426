"""Docs that cannot drift: the scenario reference, the annotated example, the README."""

from pathlib import Path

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
