"""Write a simulation run to a folder: log, truth, resolved scenario, summary."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from shoal.io.log import write_log
from shoal.io.tables import write_truth

__all__ = ["range_error_summary", "write_run"]


def range_error_summary(result) -> dict[str, float]:
    """Measured ranges against the true travel path (m): all receptions that were reported.

    ``bias_m`` is the mean signed error, which includes the sound-speed scale
    error (assumed / true speed) and late multipath arrivals; ``mean_abs_m`` the
    mean absolute error; ``scale_predicted`` the mean of assumed / true speed.
    """
    rc = result.receptions
    sel = rc["reported"]
    err = rc["r"][sel] - rc["path_m"][sel]
    if err.size == 0:
        return {"n": 0, "bias_m": float("nan"), "mean_abs_m": float("nan"), "rms_m": float("nan"),
                "scale_predicted": float("nan")}
    assumed = result.scenario.acoustics.assumed_sound_speed_mps
    return {
        "n": int(err.size),
        "bias_m": float(err.mean()),
        "mean_abs_m": float(np.abs(err).mean()),
        "rms_m": float(np.sqrt(np.mean(err**2))),
        "scale_predicted": float(np.mean(assumed / rc["c_true"][sel])),
    }


def write_run(result, out_dir: str | os.PathLike) -> dict:
    """Write ``heartbeats.jsonl``, ``truth.csv``, ``scenario.toml`` and ``summary.json``.

    Returns the summary (counts, range error, paths, bytes written).
    """
    from shoal.sim.scenario import scenario_to_toml

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"log": out / "heartbeats.jsonl", "truth": out / "truth.csv", "scenario": out / "scenario.toml"}
    nbytes = {}
    nbytes["log"] = write_log(paths["log"], result.heartbeats)
    nbytes["truth"] = write_truth(paths["truth"], result.truth())
    text = scenario_to_toml(result.scenario)
    paths["scenario"].write_text(text, encoding="utf-8")
    nbytes["scenario"] = len(text.encode())
    hbs = result.sent_heartbeats
    summary = {
        "seed": result.seed,
        "robots": int(len(result.ids)),
        "heartbeats": len(hbs),
        "own_navigation_records": len(result.heartbeats) - len(hbs),
        "ranges": int(sum(len(h.ranges) for h in hbs)),
        "cycles": result.stats["n_cycles"],
        "cycle_period_s": result.stats["cycle_period_s"],
        "duration_s": result.scenario.duration_s,
        "stats": result.stats,
        "range_error": range_error_summary(result),
        "bytes_per_heartbeat_json": nbytes["log"] / max(len(result.heartbeats), 1),
        "wire": result.wire_stats if result.scenario.schedule.wire_codec else None,
        "files": {k: str(v) for k, v in paths.items()},
        "bytes": nbytes,
    }
    spath = out / "summary.json"
    stext = json.dumps(summary, indent=2, default=float)
    spath.write_text(stext, encoding="utf-8")
    summary["files"]["summary"] = str(spath)
    summary["bytes"]["summary"] = len(stext.encode())
    return summary
