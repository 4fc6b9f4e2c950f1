"""What a run leaves behind: summary.json, timeseries.npz and the figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sim.figures import plot_errors, plot_plane
from sim.runner import Fleet, RunLog
from sim.scenario import Scenario
from sim.summary import summarize, timeseries


def write_run(scn: Scenario, log: RunLog, out: Path | None) -> dict:
    """Summarise a run and, with `out`, write its files there; returns the summary."""
    fleet = Fleet(scn)
    arrays = log.arrays()
    ts = timeseries(fleet, arrays)
    summary = summarize(scn, ts, arrays)
    if out is None:
        return summary
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    np.savez_compressed(out / "timeseries.npz", **ts)
    title = f"{scn.run.name}: {scn.vehicles} vehicles"
    plot_plane(fleet.path, ts["q"], ts["q_d"], out / "plane.png", title=title)
    plot_errors(ts["t"], ts["path_error"], out / "errors.png", title=title, log=True)
    return summary
