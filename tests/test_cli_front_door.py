"""What a new user meets first at the ``shoal`` command: help texts that read whole at 80 columns,
files saved by other tools (a byte-order mark, another encoding), output paths checked before any
work, a clean Ctrl-C on a study, and one convention for "first unique"."""

from __future__ import annotations

import re

import pytest
import typer
from typer.testing import CliRunner

from shoal.cli import app, main

WIDTH = 80


def _commands():
    group = typer.main.get_command(app)
    return group, sorted(group.commands)


def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("name", _commands()[1])
def test_help_at_80_columns_shows_every_option_whole_and_every_bracket(name):
    group, _ = _commands()
    cmd = group.commands[name]
    res = CliRunner().invoke(app, [name, "--help"], env={"COLUMNS": str(WIDTH)}, prog_name="shoal")
    assert res.exit_code == 0, res.output
    out = res.output
    assert max(len(line) for line in out.splitlines()) <= WIDTH, out
    for p in cmd.params:
        for opt in (*getattr(p, "opts", ()), *getattr(p, "secondary_opts", ())):
            if opt.startswith("-"):
                assert re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", out), (name, opt, out)
    assert "<bool>" not in out, out
    texts = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
    for text in texts:   # nothing in square brackets eaten as markup
        for chunk in re.findall(r"\[[^\]]*\]", text):
            assert _flat(chunk) in _flat(out), (name, chunk, out)


def test_help_keeps_the_install_hint_and_the_sweep_tables():
    run = CliRunner()
    compare = _flat(run.invoke(app, ["compare", "--help"], env={"COLUMNS": str(WIDTH)}).output)
    study = _flat(run.invoke(app, ["study", "--help"], env={"COLUMNS": str(WIDTH)}).output)
    assert "pip install 'shoal[peers]'" in compare
    assert "[sweep] methods/seeds, [base], [grid]" in study
