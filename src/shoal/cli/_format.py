"""What the commands share for writing results to the terminal.

Cycles are numbered from 1 in everything the commands print (cycle 1 is the
first cycle of the log); files keep their documented 0-based indices (``shoal
solve --summary``'s ``first_unique_cycle``).
"""

from __future__ import annotations

import contextlib
from typing import Iterator, Sequence

import typer


def first_unique_text(index: int | None, times_s: Sequence[float]) -> str:
    """When the configuration was first unique, in the words ``shoal solve`` and ``shoal evaluate`` share.

    Both print it after the label ``first unique``.

    Parameters
    ----------
    index : int or None
        0-based index of the first unique cycle in ``times_s``; None when no
        cycle was unique.
    times_s : sequence of float
        Time of every cycle, seconds on the swarm's clock.

    >>> first_unique_text(1, [3.9, 7.9, 11.9])
    'cycle 2 of 3 (t = 7.9 s, 4.0 s after the first cycle)'
    >>> first_unique_text(None, [3.9, 7.9])
    'never, in 2 cycles'
    """
    n = len(times_s)
    if index is None:
        return f"never, in {n} cycle{'' if n == 1 else 's'}"
    t = float(times_s[index])
    return f"{cycle_text(index, n)} (t = {t:.1f} s, {t - float(times_s[0]):.1f} s after the first cycle)"


def cycle_text(index: int, n_cycles: int) -> str:
    """``cycle K of N`` for the 0-based ``index`` (cycles numbered from 1).

    >>> cycle_text(0, 30)
    'cycle 1 of 30'
    """
    return f"cycle {index + 1} of {n_cycles}"


#: what a command prints on stderr while a first run compiles the solver's numba kernels
COMPILING = "compiling the solver's kernels (first run only; it can take a minute)..."


@contextlib.contextmanager
def compile_notice() -> Iterator[None]:
    """Within the block, say on stderr (once) when the solver's kernels are compiled.

    That happens on a first run (numba's on-disk cache is empty) and takes
    tens of seconds with nothing else on screen; a run that finds the cache
    prints nothing.
    """
    from shoal.solve._kernels import on_first_compile

    with on_first_compile(lambda: typer.echo(COMPILING, err=True)):
        yield
