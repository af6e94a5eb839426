"""What the commands share for reading user files (heartbeat logs with ``--skip-bad`` / ``--rejects``,
configuration errors located to their line) and for checking their output paths before any work.

Every command that reads a heartbeat log goes through :func:`read_heartbeats`,
which is the reader ``shoal solve`` uses for a JSON Lines log
(:func:`shoal.io.log.read_log`, as :func:`shoal.io.ingest.load_heartbeats`
calls it): stop at the first malformed line (default, ``shoal: error: FILE
line N: FIELD: ...``), or with ``--skip-bad`` skip each malformed line, count
it, say so on stderr and, with ``--rejects FILE``, write it aside.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import typer

# ---------------------------------------------------------------------------------------- output paths


def _error_type():
    from shoal.errors import ShoalError

    class OutputPathError(ShoalError):
        """An output path a command was given cannot be written (checked before any work)."""

    return OutputPathError


OutputPathError = _error_type()


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_outputs(*files: tuple[str, Path | None], folders: tuple[tuple[str, Path | None], ...] = (),
                  inputs: tuple[Path | None, ...] = ()) -> None:
    """Check every output path of a command before it does any work; an unusable one is an OutputPathError.

    Parameters
    ----------
    *files : (option, path)
        Files the command writes (``None``: not asked for).  The folder a
        file goes into must exist and be writable, the path must not be a
        folder, no two outputs may be the same file, and none may be one of
        ``inputs`` (it would be overwritten).
    folders : sequence of (option, path)
        Folders the command writes into; made (with their parents) when
        missing, so only an existing non-folder on the way is refused.
    inputs : sequence of Path
        The files the command reads.

    Raises
    ------
    OutputPathError
        ``--out shoal-x/est.csv: folder shoal-x does not exist``, ``... is a
        directory``, ``... exists and is a file, not a folder`` and the like.
    """
    import os

    seen: dict[Path, str] = {}
    ins = {Path(p).resolve() for p in inputs if p is not None}
    for opt, path in files:
        if path is None:
            continue
        path = Path(path)
        where = f"{opt} {path}"
        if path.is_dir():
            raise OutputPathError(f"{where}: is a directory; give a file name")
        parent = path.parent
        if not parent.exists():
            up = _first_existing(parent)
            if up.exists() and not up.is_dir():
                raise OutputPathError(f"{where}: {up} is a file, not a folder")
            raise OutputPathError(f"{where}: folder {parent} does not exist")
        if not parent.is_dir():
            raise OutputPathError(f"{where}: {parent} is a file, not a folder")
        if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
            raise OutputPathError(f"{where}: not writable" if path.exists() else f"{where}: folder {parent} "
                                  "is not writable")
        real = path.resolve()
        if real in ins:
            raise OutputPathError(f"{where}: is an input of this command; it would be overwritten")
        if real in seen:
            raise OutputPathError(f"{where}: the same file as {seen[real]}")
        seen[real] = opt
    for opt, path in folders:
        if path is None:
            continue
        path = Path(path)
        where = f"{opt} {path}"
        if path.exists() and not path.is_dir():
            raise OutputPathError(f"{where}: exists and is a file, not a folder")
        up = _first_existing(path)
        if not up.is_dir():
            raise OutputPathError(f"{where}: {up} is a file, not a folder")
        if not os.access(up, os.W_OK | os.X_OK):
            raise OutputPathError(f"{where}: folder {up} is not writable")


SKIP_BAD_HELP = "Skip malformed lines instead of stopping (counted and reported, like shoal solve --skip-bad)."
REJECTS_HELP = "Write every rejected line here, one JSON object a line (with --skip-bad)."


def read_heartbeats(log: Path, *, skip_bad: bool = False, rejects: Path | None = None,
                    what: str | None = None) -> tuple[tuple[Any, ...], list[int]]:
    """The heartbeats of a JSON Lines log, in file order, and the line number of each.

    Malformed lines stop the command (a :class:`~shoal.errors.LogFormatError`
    naming file, line and field) unless ``skip_bad``; skipped lines are
    counted by kind on stderr (``LOG: N heartbeats from M lines; refused
    bad_line K; written to REJECTS``) and written to ``rejects``.  A log with
    no valid heartbeat is an error either way.
    """
    from shoal.errors import LogFormatError
    from shoal.io.ingest import Ingested
    from shoal.io.log import read_log
    from shoal.io.screen import ScreenResult

    res = read_log(log, on_error="skip" if skip_bad else "raise", rejects=rejects)
    if res.n_rejected:
        acc = Ingested(res.heartbeats, "log", res.n_lines, {"bad_line": res.n_rejected},
                       ScreenResult((), (), None), tuple(res.problems))
        for p in res.problems[:5]:
            typer.echo(f"  {p}", err=True)
        if len(res.problems) > 5:
            typer.echo(f"  ... and {len(res.problems) - 5} more problems", err=True)
        typer.echo(f"{what or log}: {acc.summary()}" + (f"; written to {res.rejects_path}" if res.rejects_path
                                                        else "; --rejects FILE writes them aside"), err=True)
    if not res.heartbeats:
        raise LogFormatError("no valid heartbeats" + (" (every line was rejected)" if res.n_rejected else ""),
                             file=str(log))
    return res.heartbeats, list(res.line_numbers)


# ---------------------------------------------------------------------------------------- TOML problems

_HEADER = re.compile(r'^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$')
_KEY = re.compile(r'^\s*((?:"[^"]*"|\'[^\']*\'|[A-Za-z0-9_-]+)(?:\s*\.\s*(?:"[^"]*"|\'[^\']*\'|[A-Za-z0-9_-]+))*)\s*=')
_PART = re.compile(r'"([^"]*)"|\'([^\']*)\'|([A-Za-z0-9_-]+)')


def _parts(dotted: str) -> tuple[str, ...]:
    return tuple(next(g for g in m.groups() if g is not None) for m in _PART.finditer(dotted))


def toml_key_lines(text: str) -> dict[tuple[str, ...], int]:
    """1-based line of every table header and key of a TOML text, by its full key path.

    A light scan (no multi-line values are followed): good enough to point a
    problem at its line, and a key not found simply has no line.

    >>> toml_key_lines('[swarm]\\nn_robots = 5\\n[grid]\\n"a.b" = [1]\\n')[("grid", "a.b")]
    4
    """
    out: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    for k, raw in enumerate(text.splitlines(), 1):
        m = _HEADER.match(raw)
        if m:
            table = _parts(m.group(1))
            out.setdefault(table, k)
            continue
        m = _KEY.match(raw)
        if m:
            out.setdefault(table + _parts(m.group(1)), k)
    return out


def _key_path(param: str) -> tuple[str, ...]:
    m = re.match(r'^grid\[(.+?)=.*\]\s', param)          # the sweep loader's "grid[KEY=VALUE] KEY"
    if m:
        return ("grid", m.group(1))
    return tuple(param.split("."))


def config_problem_lines(exc) -> list[str]:
    """A :class:`~shoal.errors.ConfigError` as one line per problem: ``FILE line N: PARAM: message``.

    The line is found by the parameter's key in the file (none when the key is
    not written there, e.g. a missing one).  A scenario nested in a sweep's
    ``[base]`` is unpacked to its own parameters.
    """
    file = getattr(exc, "file", None)
    problems = list(getattr(exc, "problems", []) or [])
    if not problems or not file:
        text = "; ".join(s.strip() for s in str(exc).splitlines() if s.strip())
        m = re.match(r"^(.*?): bad TOML: (.*) \(at line (\d+), column (\d+)\)$", text)   # tomllib's position
        return [f"{m.group(1)} line {m.group(3)}: bad TOML: {m.group(2)} (column {m.group(4)})" if m else text]
    flat: list[tuple[str, str, tuple[str, ...]]] = []     # (file, "param sep message", key path)
    for param, msg in problems:
        nested = str(msg).split("\n")
        if len(nested) > 1 and nested[0].rstrip().endswith(":"):
            for sub in nested[1:]:
                sub = sub.strip()
                m = re.match(r"^(.+?): ([A-Za-z0-9_.\[\]'\"=-]+?)(:? .*|:.*)$", sub)
                if not m:
                    flat.append((file, f"{param}: {sub}", _key_path(param)))
                    continue
                sfile, sparam, rest = m.groups()
                prefix = (param,) if Path(sfile) == Path(file) and param == "base" else ()
                flat.append((sfile, f"{'.'.join(prefix + (sparam,))}{rest if rest.startswith(':') else rest}",
                             prefix + tuple(sparam.split("."))))
            continue
        sep = " " if str(msg).startswith("=") else ": "
        flat.append((file, f"{param}{sep}{msg}", _key_path(param)))
    cache: dict[str, dict] = {}
    lines = []
    for f, text, key in flat:
        if f not in cache:
            try:
                cache[f] = toml_key_lines(Path(f).read_text(encoding="utf-8-sig"))
            except (OSError, UnicodeDecodeError):
                cache[f] = {}
        n = cache[f].get(key)
        lines.append(f"{f}{'' if n is None else f' line {n}'}: {text}")
    return lines
