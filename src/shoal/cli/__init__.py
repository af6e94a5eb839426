"""The ``shoal`` command.

Each group of commands lives in its own module and registers itself on
:data:`app`; heavy imports happen inside the command functions so that
``shoal --help`` stays fast.  Errors shoal raises on purpose
(:class:`~shoal.errors.ShoalError`) are printed as one line to stderr with
exit status 2, never as a traceback.
"""

from __future__ import annotations

import importlib
import sys

from shoal.cli._app import app

# Command modules register themselves on `app` when imported.  Each group of
# commands has its own module; a module named here that is not yet written is
# skipped (and only that: an ImportError inside an existing module is raised).
_COMMAND_MODULES = ("data", "solve", "wire", "evaluate", "study", "report", "live", "convert")
for _name in _COMMAND_MODULES:
    try:
        importlib.import_module(f"shoal.cli.{_name}")
    except ModuleNotFoundError as _exc:
        if _exc.name != f"shoal.cli.{_name}":
            raise

__all__ = ["app", "main"]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    from shoal.errors import ShoalError

    try:
        app(args=argv, prog_name="shoal")
    except SystemExit as exc:  # click exits here after usage errors, --help, typer.Exit
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except ShoalError as exc:
        for line in _error_lines(exc):
            print(line, file=sys.stderr)
        return 2
    except OSError as exc:   # the file system refused a read or write: say which file and why, not the errno
        what = f"{exc.filename}: {exc.strerror}" if exc.filename and exc.strerror else str(exc)
        print(f"shoal: error: {what}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("shoal: interrupted", file=sys.stderr)
        return 130
    return 0


def _error_lines(exc) -> list[str]:
    """``shoal: error: ...`` for an error shoal raised on purpose: the first line stands alone.

    A configuration error lists its problems one a line, each as ``FILE line
    N: PARAMETER: message`` (the line found by the parameter's key); the first
    is on the ``shoal: error:`` line, the others (if any) follow, indented.
    """
    from shoal.errors import ConfigError, KeyRequiredError

    if isinstance(exc, ConfigError):
        from shoal.cli._input import config_problem_lines

        probs = config_problem_lines(exc)
    else:
        probs = [s.strip() for s in str(exc).splitlines() if s.strip()] or [type(exc).__name__]
    hint = getattr(exc, "hint", None) or ("pass --key KEYFILE" if isinstance(exc, KeyRequiredError) else None)
    more = len(probs) - 1
    first = probs[0] + (f" (and {more} more problem{'' if more == 1 else 's'}, below)" if more else "")
    first += f"; {hint}" if hint else ""
    return [f"shoal: error: {first}"] + [f"  {p}" for p in probs[1:]]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
