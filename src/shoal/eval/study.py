"""Monte Carlo studies over scenario parameters, on Dask.

A *sweep* (TOML) names a base scenario, a grid of scenario parameters, the
methods to run and the seeds; every combination (parameters x method x seed)
is one *cell*: simulate, solve (or run a peer), score against the truth,
optionally with the Cramer-Rao bound.  Cells run on ``dask.distributed``: an
embedded :class:`~distributed.LocalCluster` by default, or a running
``dask scheduler`` when an address is given, so the same sweep moves to a real
cluster unchanged.  Each finished cell is written at once to
``OUT/cells/<cell id>.parquet`` by the client, so an interrupted study resumes
where it stopped (finished cells are not rerun; failed ones are); at the end
all cells are gathered into ``OUT/results.parquet``.

Sweep file::

    [sweep]
    methods = ["speed", "factor_graph"]   # solver methods and/or peers
    seeds = 4                             # 0..3; or a list [1, 5, 9]
    bound = true                          # also the Cramer-Rao bound
    wrong_threshold_m = 1.0
    base = "default"                      # or a scenario TOML, relative to this file

    [base]                                # overrides of the base scenario
    duration_s = 40.0

    [grid]                                # dotted scenario parameter = values
    "swarm.n_robots" = [4, 8]
    "acoustics.range_noise_m" = [0.05, 0.1, 0.3]

Dask and pyarrow are optional extras (``shoal[study]``), imported only here.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from shoal.errors import ConfigError

__all__ = ["METHOD_LABELS", "PLOT_METRICS", "Cell", "StudyInterrupted", "StudyResult", "Sweep", "load_sweep",
           "method_label", "parameter_label", "plot_study", "run_cell", "run_study", "summarise"]

_SWEEP_KEYS = {"methods", "seeds", "bound", "wrong_threshold_m", "base", "first_seed"}


@dataclass(frozen=True)
class Cell:
    """One Monte Carlo cell: scenario parameters, method, seed."""

    params: tuple[tuple[str, Any], ...]
    method: str
    seed: int

    @property
    def id(self) -> str:
        """Stable 16-hex-digit id of the cell (its parameters, method and seed)."""
        key = json.dumps([list(map(list, self.params)), self.method, self.seed], sort_keys=True, default=str)
        return hashlib.sha1(key.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep: see the module docstring.

    Attributes
    ----------
    base : dict
        The base scenario, as nested dicts (validated).
    grid : tuple of (str, tuple)
        Dotted scenario parameter and its values, in file order.
    methods : tuple of str
    seeds : tuple of int
    bound : bool
    wrong_threshold_m : float
    file : str or None
    """

    base: dict
    grid: tuple[tuple[str, tuple], ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    bound: bool = True
    wrong_threshold_m: float = 1.0
    file: str | None = None

    def cells(self) -> list[Cell]:
        """Every cell, parameters varying slowest, seeds fastest."""
        keys = [k for k, _ in self.grid]
        combos = itertools.product(*(v for _, v in self.grid)) if self.grid else [()]
        return [Cell(tuple(zip(keys, combo)), m, s) for combo in combos for m in self.methods for s in self.seeds]


def _set_dotted(data: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    d = data
    for p in parts[:-1]:
        if not isinstance(d.get(p), dict):
            d[p] = {}
        d = d[p]
    d[parts[-1]] = value


def _scenario_dict(base: dict, params: Sequence[tuple[str, Any]]) -> dict:
    data = json.loads(json.dumps(base))
    for k, v in params:
        _set_dotted(data, k, v)
    return data


def _known_methods() -> tuple[str, ...]:
    from shoal.eval.peers import PEERS

    try:
        from shoal.solve import available_methods
        solver = tuple(available_methods())
    except ImportError:
        solver = ()
    return solver + tuple(PEERS)


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and validate a sweep TOML file.

    Every grid combination is validated as a scenario up front, so a bad value
    fails before anything runs.

    Raises
    ------
    ConfigError
        Unreadable or empty file, bad TOML, unknown keys or methods, bad
        values; lists every problem found.
    """
    from shoal.sim.scenario import default_scenario, load_scenario, read_toml, scenario_from_dict

    fname = os.fspath(path)
    data = read_toml(fname)
    if not data:   # an empty file (or comments only) is a mistake, not a request for the one default cell
        raise ConfigError(f"{fname}: empty sweep file: nothing says what to run; write at least a [sweep] "
                          "table (methods, seeds), like examples/sweeps/range_noise.toml", file=fname)
    problems: list[tuple[str, str]] = []
    extra = sorted(set(data) - {"sweep", "base", "grid"})
    problems += [(k, "unknown table; expected [sweep], [base], [grid]") for k in extra]
    sw = data.get("sweep", {})
    problems += [(f"sweep.{k}", "unknown key") for k in sorted(set(sw) - _SWEEP_KEYS)]

    methods = sw.get("methods", ["speed"])
    if isinstance(methods, str):
        methods = [methods]
    known = _known_methods()
    if not (isinstance(methods, list) and all(isinstance(m, str) for m in methods)):
        methods = [str(methods)]
    bad_m = [m for m in methods if m not in known]
    if bad_m or not methods:
        problems.append(("sweep.methods", f"= {methods!r}: choose from {', '.join(known)}"))
    seeds = sw.get("seeds", 1)
    first = sw.get("first_seed", 0)
    if isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1 and isinstance(first, int):
        seeds = list(range(first, first + seeds))
    if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and s >= 0 for s in seeds)):
        problems.append(("sweep.seeds", f"= {sw.get('seeds')!r}: a count >= 1 or a list of seeds >= 0"))
        seeds = [0]
    thr = sw.get("wrong_threshold_m", 1.0)
    if not (isinstance(thr, (int, float)) and thr > 0):
        problems.append(("sweep.wrong_threshold_m", f"= {thr!r}: must be > 0 m"))
    bound = sw.get("bound", True)
    if not isinstance(bound, bool):
        problems.append(("sweep.bound", f"= {bound!r}: must be true or false"))

    base_name = sw.get("base", "default")
    try:
        if base_name == "default":
            base_sc = default_scenario()
        else:
            p = Path(base_name)
            base_sc = load_scenario(p if p.is_absolute() else Path(fname).parent / p)
        base = base_sc.model_dump()
        for k, v in data.get("base", {}).items():
            if isinstance(v, dict) and isinstance(base.get(k), dict):
                base[k] = {**base[k], **v}
            else:
                base[k] = v
        scenario_from_dict(base, file=fname)
    except ConfigError as exc:
        problems.append(("base", exc.message))
        base = {}

    grid_t = data.get("grid", {})
    grid = []
    for k, v in grid_t.items():
        vals = v if isinstance(v, list) else [v]
        if not vals:
            problems.append((f"grid.{k}", "needs at least one value"))
            continue
        grid.append((k, tuple(vals)))
    if base and not problems:
        keys = [k for k, _ in grid]
        for combo in itertools.product(*(v for _, v in grid)):
            try:
                scenario_from_dict(_scenario_dict(base, list(zip(keys, combo))), file=fname)
            except ConfigError as exc:
                where = ", ".join(f"{k}={c!r}" for k, c in zip(keys, combo))
                problems += [(f"grid[{where}] {loc}", msg) for loc, msg in exc.problems]
                break
    if problems:
        lines = [f"{loc}: {msg}" if not msg.startswith("=") else f"{loc} {msg}" for loc, msg in problems]
        raise ConfigError(f"{fname}: invalid sweep:\n  " + "\n  ".join(lines), file=fname, problems=problems)
    return Sweep(base=base, grid=tuple(grid), methods=tuple(methods), seeds=tuple(seeds),
                 bound=bound, wrong_threshold_m=float(thr), file=fname)


def run_cell(base: dict, cell: Cell, *, bound: bool = True, wrong_threshold_m: float = 1.0) -> dict:
    """Simulate, solve and score one cell; never raises (a failure is a row).

    Returns
    -------
    dict
        ``cell``, the parameters (one key each), ``method``, ``seed``,
        ``status`` ("ok" or "failed: ..."), ``rmse_m``, ``p95_m``,
        ``wrong_commit_rate``, ``committed_fraction``, ``cycles_to_unique``,
        ``time_to_unique_s``, ``crlb_m``, ``rmse_to_crlb``, ``solve_time_s``,
        ``n_cycles``.
    """
    row: dict[str, Any] = {"cell": cell.id, **{k: v for k, v in cell.params}, "method": cell.method,
                           "seed": int(cell.seed)}
    empty = dict(rmse_m=None, p95_m=None, wrong_commit_rate=None, committed_fraction=None,
                 cycles_to_unique=None, time_to_unique_s=None, crlb_m=None, rmse_to_crlb=None,
                 solve_time_s=None, n_cycles=None)
    try:
        import numpy as np

        from shoal.eval.metrics import evaluate
        from shoal.eval.peers import PEERS, compare
        from shoal.io.tables import Table
        from shoal.sim import simulate
        from shoal.sim.scenario import scenario_from_dict

        sc = scenario_from_dict(_scenario_dict(base, cell.params))
        res = simulate(sc, rng=int(cell.seed))
        hbs = res.heartbeats
        truth = Table({k: np.asarray(v) for k, v in res.truth().items()})
        origin = int(min(hb.id for hb in hbs))
        t0 = time.perf_counter()
        if cell.method in PEERS:
            pr = compare(hbs, truth, origin=origin, methods=[cell.method],
                         range_noise_m=max(sc.acoustics.range_noise_m, 1e-3), wrong_threshold_m=wrong_threshold_m)[0]
            if pr.evaluation is None:
                return {**row, **empty, "status": pr.status}
            est, spent = pr.estimate, pr.time_s
        else:
            from shoal.pipeline import run as run_log

            d = run_log(hbs, method=cell.method, origin=origin, sound_speed="off", georef=False).table
            est = d if isinstance(d, Table) else Table({k: np.asarray(v) for k, v in d.items()})
            spent = time.perf_counter() - t0
        crlb_rows = None
        if bound:
            from shoal.eval.crlb import crlb_for_log

            window = 1 if cell.method in PEERS else _solver_window()
            lb = crlb_for_log(hbs, truth, range_noise_m=max(sc.acoustics.range_noise_m, 1e-3), origin=origin,
                              window=window)
            crlb_rows = lb.at(est["t"], est["id"])
        ev = evaluate(est, truth, origin=origin, wrong_threshold_m=wrong_threshold_m, crlb_m=crlb_rows,
                      outside="drop")

        def num(v):
            return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)

        return {**row, "status": "ok", "rmse_m": num(ev.rmse_m), "p95_m": num(ev.p95_m),
                "wrong_commit_rate": num(ev.wrong_commit_rate), "committed_fraction": num(ev.committed_fraction),
                "cycles_to_unique": ev.cycles_to_unique, "time_to_unique_s": num(ev.time_to_unique_s),
                "crlb_m": num(ev.crlb_m), "rmse_to_crlb": num(ev.rmse_to_crlb), "solve_time_s": float(spent),
                "n_cycles": int(len(ev.cycle_times_s))}
    except Exception as exc:  # a cell that fails is a result, not the end of the study
        return {**row, **empty, "status": f"failed: {type(exc).__name__}: {exc}"}


def _solver_window(default: int = 3) -> int:
    try:
        from shoal.solve import SpeedOptions
    except ImportError:
        return default
    return int(getattr(SpeedOptions(), "window", default))


@dataclass(frozen=True)
class StudyResult:
    """What :func:`run_study` did.

    Attributes
    ----------
    results_path : Path
        ``OUT/results.parquet``: one row per cell.
    n_cells, n_run, n_skipped, n_failed : int
        Cells in the sweep, run now, already finished (skipped), failed.
    wall_s : float
    """

    results_path: Path
    n_cells: int
    n_run: int
    n_skipped: int
    n_failed: int
    wall_s: float


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped :func:`run_study`: the cluster is closed and every finished cell is kept.

    Attributes
    ----------
    n_finished : int
        Cells finished (now or before) and kept in ``cells_dir``; those with
        status ``ok`` are not rerun when the same study runs again.
    n_failed : int
        Of those, cells whose status is not ``ok`` (rerun on resume).
    n_cells : int
        Cells in the sweep.
    cells_dir : Path
    """

    def __init__(self, n_finished: int, n_failed: int, n_cells: int, cells_dir: Path):
        self.n_finished, self.n_failed, self.n_cells, self.cells_dir = n_finished, n_failed, n_cells, cells_dir
        failed = f" ({n_failed} of them failed and run again)" if n_failed else ""
        super().__init__(f"interrupted: {n_finished} of {n_cells} cells finished and kept in {cells_dir}{failed}; "
                         "run the same command again to resume")


def _local_cluster(workers: int):
    """An embedded LocalCluster whose worker processes ignore SIGINT.

    Ctrl-C in a terminal reaches the whole process group; the workers leave it
    to the client, which stops the study cleanly and closes them (instead of
    each worker printing its own KeyboardInterrupt traceback).  The workers
    inherit the ignored SIGINT from the client while they are started.
    """
    import signal
    import threading

    from distributed import LocalCluster

    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # no dashboard, and its HTTP endpoint on a free port (":0"): two studies at once do not collide on 8787
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, silence_logs=logging.ERROR,
                            dashboard_address=":0", scheduler_kwargs={"dashboard": False})
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def _close_quietly(client, cluster) -> None:
    """Close the client and (when embedded) the cluster with Dask's shutdown chatter silenced."""
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        client.close()
        if cluster is not None:
            cluster.close()
    finally:
        log.setLevel(level)


def _write_row(path: Path, row: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    tmp = path.with_suffix(".tmp")
    pq.write_table(pa.Table.from_pylist([row]), tmp)
    os.replace(tmp, path)


def _read_row(path: Path) -> dict | None:
    import pyarrow.parquet as pq

    try:
        rows = pq.read_table(path).to_pylist()
    except Exception:  # a torn file from an interrupted run: rerun that cell
        return None
    return rows[0] if rows else None


def run_study(sweep: Sweep, out: str | os.PathLike, *, workers: int | None = None,
              scheduler: str | None = None, progress: bool = False) -> StudyResult:
    """Run every cell of a sweep on Dask, resumably.

    Parameters
    ----------
    sweep : Sweep
    out : path
        Output folder (created): ``cells/`` holds one Parquet file per
        finished cell, ``results.parquet`` all of them, ``sweep.json`` the
        resolved sweep.
    workers : int, optional
        Worker processes of the embedded local cluster (default 2); ignored
        with ``scheduler``.
    scheduler : str, optional
        Address of a running ``dask scheduler`` (``tcp://127.0.0.1:8786``).
    progress : bool
        Show a progress bar (rich) on stderr.

    Returns
    -------
    StudyResult

    Raises
    ------
    StudyInterrupted
        On Ctrl-C (KeyboardInterrupt): the cluster is closed quietly, every
        finished cell is kept in ``OUT/cells``, and the exception says how
        many; running the same study again resumes.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq
    from distributed import Client, as_completed

    t_start = time.perf_counter()
    out = Path(out)
    cells_dir = out / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps({
        "file": sweep.file, "grid": [[k, list(v)] for k, v in sweep.grid], "methods": list(sweep.methods),
        "seeds": list(sweep.seeds), "bound": sweep.bound, "wrong_threshold_m": sweep.wrong_threshold_m,
        "base": sweep.base}, indent=2, default=str))
    cells = sweep.cells()
    rows: dict[str, dict] = {}
    todo = []
    for c in cells:
        f = cells_dir / f"{c.id}.parquet"
        prev = _read_row(f) if f.exists() else None
        if prev is not None and prev.get("status") == "ok":
            rows[c.id] = prev
        else:
            todo.append(c)
    n_failed = 0
    if todo:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1; got {workers}")
        cluster = None
        if scheduler:
            client = Client(scheduler, timeout="20s")
        else:
            cluster = _local_cluster(workers or 2)
            client = Client(cluster)
        interrupted = False
        try:
            futs = {client.submit(run_cell, sweep.base, c, bound=sweep.bound,
                                  wrong_threshold_m=sweep.wrong_threshold_m, pure=False, key=f"cell-{c.id}"): c
                    for c in todo}
            bar = None
            if progress:
                from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn
                from rich.console import Console

                bar = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                               TimeRemainingColumn(), console=Console(stderr=True), transient=False)
                bar.start()
                task = bar.add_task(f"{len(todo)} cells ({len(cells) - len(todo)} done before)", total=len(todo))
            try:
                for fut in as_completed(futs):
                    c = futs[fut]
                    try:
                        row = fut.result()
                    except Exception as exc:  # the worker died: record it, keep going
                        row = {"cell": c.id, **dict(c.params), "method": c.method, "seed": c.seed,
                               "status": f"failed: {type(exc).__name__}: {exc}"}
                    _write_row(cells_dir / f"{c.id}.parquet", row)
                    rows[c.id] = row
                    n_failed += row.get("status") != "ok"
                    if bar is not None:
                        bar.advance(task)
            finally:
                if bar is not None:
                    bar.stop()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            _close_quietly(client, cluster)
        if interrupted:
            raise StudyInterrupted(len(rows), sum(r.get("status") != "ok" for r in rows.values()), len(cells),
                                   cells_dir) from None
    ordered = [rows[c.id] for c in cells if c.id in rows]
    table = pa.Table.from_pylist(_uniform(ordered))
    res_path = out / "results.parquet"
    pq.write_table(table, res_path)
    return StudyResult(res_path, len(cells), len(todo), len(cells) - len(todo), n_failed,
                       time.perf_counter() - t_start)


def _uniform(rows: list[dict]) -> list[dict]:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    return [{k: r.get(k) for k in keys} for r in rows]


def summarise(results_path: str | os.PathLike, by: Sequence[str] | None = None) -> str:
    """A plain-text table of a study: per parameter combination and method, over seeds.

    Columns: cells, failed, mean committed fraction (%), mean RMSE (over the
    seeds that committed anything), mean wrong-commit rate (%), how many seeds
    reached a unique configuration, median cycles to unique (over those),
    mean RMSE/CRLB.
    """
    import pyarrow.parquet as pq

    rows = pq.read_table(results_path).to_pylist()
    if not rows:
        return "(no cells)"
    fixed = {"cell", "method", "seed", "status", "rmse_m", "p95_m", "wrong_commit_rate", "committed_fraction",
             "cycles_to_unique", "time_to_unique_s", "crlb_m", "rmse_to_crlb", "solve_time_s", "n_cycles"}
    if by is None:
        by = [k for k in rows[0] if k not in fixed]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in by) + (r["method"],), []).append(r)

    def mean(vals):
        v = [x for x in vals if x is not None]
        return f"{sum(v) / len(v):.3f}" if v else "-"

    def median(vals):
        v = sorted(x for x in vals if x is not None)
        return "-" if not v else f"{(v[(len(v) - 1) // 2] + v[len(v) // 2]) / 2:g}"

    head = list(by) + ["method", "cells", "failed", "committed %", "RMSE m", "wrong %", "reached unique",
                       "cycles to unique", "RMSE/CRLB"]
    body = []
    for key, rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        pct = lambda v: None if v is None else 100 * v  # noqa: E731
        body.append([str(x) for x in key] + [str(len(rs)), str(len(rs) - len(ok)),
                    mean(pct(r["committed_fraction"]) for r in ok), mean(r["rmse_m"] for r in ok),
                    mean(pct(r["wrong_commit_rate"]) for r in ok),
                    f"{sum(r['cycles_to_unique'] is not None for r in ok)}/{len(ok)}",
                    median(r["cycles_to_unique"] for r in ok), mean(r["rmse_to_crlb"] for r in ok)])
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    fmt = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([fmt(head), fmt(["-" * w for w in widths])] + [fmt(b) for b in body])


#: What the study plots show, per grid parameter: (column, axis label, title).
PLOT_METRICS = (("rmse_m", "RMSE of committed positions (m)", "Error of the committed positions"),
                ("cycles_to_unique", "cycles to a unique configuration", "Cycles until the configuration is unique"),
                ("wrong_commit_rate", "wrong-commit rate (fraction of committed rows)", "Wrong commits"))

#: How the study plots name each method in their legends.
METHOD_LABELS = {
    "speed": "Method 1 (speed log)",
    "heading": "Method 2 (compass only)",
    "auto": "auto (Method 1 with speeds, else 2)",
    "classical_mds": "classical MDS (peer)",
    "smacof": "SMACOF (peer)",
    "sdp": "SDP relaxation (peer)",
    "factor_graph": "factor graph, GTSAM (peer)",
}


def parameter_label(key: str) -> str:
    """A grid parameter's name in words, with its unit: the scenario field's description.

    ``"acoustics.range_noise_m"`` -> ``"Gaussian range noise, std (m)"``; a key
    the scenario does not describe is returned as it is.

    Examples
    --------
    >>> parameter_label("swarm.n_robots")
    'Number of robots'
    >>> parameter_label("no.such_key")
    'no.such_key'
    """
    from shoal.sim.scenario import Scenario

    model, info = Scenario, None
    for part in key.split("."):
        fields = getattr(model, "model_fields", None)
        if not fields or part not in fields:
            return key
        info = fields[part]
        model = info.annotation
    desc = getattr(info, "description", None) if info is not None else None
    if not desc:
        return key
    return desc[0].upper() + desc[1:]


def method_label(name: str) -> str:
    """A method's name for a legend (:data:`METHOD_LABELS`; the name itself when not listed)."""
    return METHOD_LABELS.get(name, name)


def plot_study(results_path: str | os.PathLike, out_dir: str | os.PathLike) -> list[Path]:
    """PNG figures of a study: each metric against each grid parameter, one line per method.

    For every grid parameter with more than one value and every metric of
    :data:`PLOT_METRICS`, the mean over seeds (line) and each seed (dots),
    the other parameters pooled; the RMSE figure also draws the mean
    Cramer-Rao bound (dashed) where the study computed it.  The x axis is
    the parameter in words with its unit (:func:`parameter_label`), the
    legend names the method (:func:`method_label`).  Needs matplotlib.

    Returns
    -------
    list of Path
        The files written, ``<out_dir>/<parameter>__<metric>.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    rows = [r for r in pq.read_table(results_path).to_pylist() if r.get("status") == "ok"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fixed = {"cell", "method", "seed", "status", "rmse_m", "p95_m", "wrong_commit_rate", "committed_fraction",
             "cycles_to_unique", "time_to_unique_s", "crlb_m", "rmse_to_crlb", "solve_time_s", "n_cycles"}
    params = [k for k in (rows[0] if rows else {}) if k not in fixed]
    n_seeds = len({r["seed"] for r in rows})
    written = []
    for p in params:
        xs = sorted({r[p] for r in rows if r[p] is not None})
        if len(xs) < 2 or not all(isinstance(x, (int, float)) for x in xs):
            continue
        xlabel = parameter_label(p)
        for metric, label, title in PLOT_METRICS:
            fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
            drew = False
            for m in sorted({r["method"] for r in rows}):
                pts = [(r[p], r[metric]) for r in rows if r["method"] == m and r[metric] is not None]
                if not pts:
                    continue
                drew = True
                means = [(x, sum(b for a, b in pts if a == x) / max(1, sum(1 for a, _ in pts if a == x)))
                         for x in xs if any(a == x for a, _ in pts)]
                (ln,) = ax.plot([a for a, _ in means], [b for _, b in means], marker="o",
                                label=f"{method_label(m)}, mean over seeds")
                ax.scatter([a for a, _ in pts], [b for _, b in pts], s=12, alpha=0.4, color=ln.get_color())
                if metric == "rmse_m":
                    cb = [(x, [r["crlb_m"] for r in rows if r["method"] == m and r[p] == x and r["crlb_m"]])
                          for x in xs]
                    cb = [(x, sum(v) / len(v)) for x, v in cb if v]
                    if cb:
                        ax.plot([a for a, _ in cb], [b for _, b in cb], ls="--", color=ln.get_color(),
                                label=f"{method_label(m)}: Cramer-Rao bound")
            if not drew:
                plt.close(fig)
                continue
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            if metric == "cycles_to_unique":
                ax.yaxis.get_major_locator().set_params(integer=True)
            ax.set_title(f"{title} vs {xlabel}\n"
                         f"(dots: each of {n_seeds} seed{'s' if n_seeds != 1 else ''}; other parameters pooled)",
                         fontsize=9.5)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7.5)
            fig.tight_layout()
            f = out / f"{p}__{metric}.png"
            fig.savefig(f)
            plt.close(fig)
            written.append(f)
    return written
