"""``shoal demo``, the first hour: with no extras installed it still works, and it shows a ghost."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import shoal

#: The optional packages of every extra (``pyproject.toml``): ``pip install shoal`` has none of them.
EXTRAS = ("matplotlib", "plotly", "numba", "gsw", "sklearn", "cvxpy", "gtsam", "dask", "distributed", "pyarrow")

#: Run ``shoal demo`` as if none of EXTRAS were installed: a finder first on sys.meta_path refuses them.
BOOTSTRAP = """
import importlib.abc, json, sys
BLOCKED = set({blocked!r})
class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (refused by the test)", name=name)
        return None
sys.meta_path.insert(0, Refuse())
from shoal.cli import main
rc = main(["demo", "--out", {out!r}])
from shoal.solve.global_search import HAVE_NUMBA
print("BOOTSTRAP " + json.dumps({{"rc": rc, "have_numba": HAVE_NUMBA,
      "loaded": sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)}}))
"""


def _src_dir() -> str:
    return str(Path(shoal.__file__).resolve().parents[1])


@pytest.mark.slow
def test_demo_runs_with_no_extra_installed(tmp_path):
    out = tmp_path / "demo"
    env = dict(os.environ, PYTHONPATH=_src_dir() + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", BOOTSTRAP.format(blocked=EXTRAS, out=str(out))],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads(proc.stdout.rsplit("BOOTSTRAP ", 1)[1])
    assert info == {"rc": 0, "have_numba": False, "loaded": []}    # pure numpy, nothing optional loaded
    assert "Traceback" not in proc.stderr
    est = shoal.read_estimate(out / "estimate.csv")
    assert "unique" in set(est["status"])
    # one line says what was skipped and how to get it
    notes = [x for x in proc.stdout.splitlines() if "skipped" in x]
    assert notes == ["  note: figures and interactive view skipped: matplotlib and plotly are not installed "
                     "(pip install 'shoal[viz]')"]
    page = (out / "report" / "report.html").read_text(encoding="utf-8")
    assert 'id="figures-table"' in page and "<th>RMSE</th>" in page and 'id="viz-note"' in page
    assert "data:image/png" not in page and not list((out / "report").glob("*.png"))


@pytest.mark.slow
def test_demo_shows_a_ghost_in_its_first_hour(tmp_path, capsys):
    """Method 1 is unique from its first motion step; the demo's heading-only panel shows the ghosts."""
    pytest.importorskip("matplotlib")
    pytest.importorskip("plotly")
    from shoal.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    line = next(x for x in text.splitlines() if "without speed logs (Method 2" in x)
    n = int(re.search(r"ambiguous: (\d+) candidates", line).group(1))
    assert n >= 2
    page = (out / "report" / "report.html").read_text(encoding="utf-8")
    assert 'id="figure-ghosts_heading"' in page
    assert f"ambiguous: {n} candidates" in page.split('id="early-state"', 1)[1].split("</span>", 1)[0]
    assert (out / "report" / "ghosts_heading.png").read_bytes()[:4] == b"\x89PNG"
    # the two non-unique states are named apart: Method 1's first cycle is one candidate, rotation open
    assert "first cycle (t = " in text and "rotation not yet known (1 candidate)" in text
