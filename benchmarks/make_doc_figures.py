"""Make the figures the README and the docs show, from the project's own commands.

``docs/img/ghosts_heading_only.png``: the candidate ghosts of a 4-robot swarm
without speed logs (``examples/heading_only.toml``, seed 4), as ``shoal
report`` draws them -- several configurations fit the first cycles, then one.

Run:  python benchmarks/make_doc_figures.py
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    from shoal.cli import main as shoal

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "heading4"
        steps = [["simulate", str(ROOT / "examples" / "heading_only.toml"), "--out", str(run), "--seed", "4"],
                 ["solve", str(run / "heartbeats.jsonl"), "--method", "heading", "--out", str(run / "estimate.csv"),
                  "--candidates", str(run / "candidates.jsonl")],
                 ["report", str(run)]]
        for argv in steps:
            if shoal(argv) != 0:
                print(f"shoal {' '.join(argv)} failed", file=sys.stderr)
                return 1
        out = ROOT / "docs" / "img" / "ghosts_heading_only.png"
        shutil.copyfile(run / "report" / "ghosts.png", out)
        print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
