"""Results files of the benchmark scripts: the rows, the command line, the machine and the date.

Every acceptance script takes ``--results FILE.json`` and writes one of these;
``benchmarks/render_docs.py`` renders the tables of ``docs/benchmarks/*.md``
from the files committed under ``benchmarks/results/``.  A results file is a
JSON object::

    {"benchmark": "accept_speed",            # the script's name
     "command": "python benchmarks/accept_speed.py --seeds 3 ...",
     "machine": {"platform": ..., "python": ..., "cpu_count": 2, "processor": ...},
     "date": "2026-12-22T01:00:00+00:00",    # UTC, when the run finished
     "summary": {...},                       # the script's summary (what the tables show)
     "rows": [...]}                          # one entry per seed
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shlex
import sys
from pathlib import Path

REQUIRED_KEYS = ("benchmark", "command", "machine", "date", "summary", "rows")


def machine() -> dict:
    """The machine a benchmark ran on: platform string, Python version, CPU count, processor."""
    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine()}


def command_line(script: str, argv: list[str] | None) -> str:
    """The shell command that reran this benchmark: ``python benchmarks/<script> <args>``."""
    args = sys.argv[1:] if argv is None else list(argv)
    return " ".join(["python", f"benchmarks/{Path(script).name}", *map(shlex.quote, args)])


def write_results(path: str | os.PathLike, script: str, argv: list[str] | None, summary: dict,
                  rows: list) -> dict:
    """Write a results file for ``script`` run with ``argv`` (``None``: ``sys.argv[1:]``); return it."""
    doc = {"benchmark": Path(script).stem, "command": command_line(script, argv), "machine": machine(),
           "date": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
           "summary": summary, "rows": rows}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=1, default=_jsonable)
        fh.write("\n")
    return doc


def read_results(path: str | os.PathLike) -> dict:
    """Read a results file; ``ValueError`` naming the file when a required key is missing."""
    with open(path) as fh:
        doc = json.load(fh)
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise ValueError(f"{path}: not a benchmark results file, missing {', '.join(missing)}")
    return doc


def _jsonable(x):
    """numpy scalars and arrays as plain JSON values."""
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
