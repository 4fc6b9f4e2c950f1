"""What a run leaves behind: summary.json, timeseries.npz and the figures."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim.fleet.runner import Fleet, RunLog
from sim.scenario import Scenario
from sim.watch import strict_json
from sim.watch.figures import plot_errors, plot_plane
from sim.watch.summary import summarize, timeseries

if TYPE_CHECKING:  # the plant process writes its run through this module
    from sim.plant.process import PlantReport


def write_run(scn: Scenario, log: RunLog, out: Path | None, incomplete: str | None = None) -> dict:
    """Summarise a run and, with `out`, write its files there; returns the summary.
    `incomplete` says why the run ended before its planned duration."""
    return write_outputs(scn, log.arrays(), out, incomplete)


def write_outputs(
    scn: Scenario, arrays: dict[str, np.ndarray], out: Path | None, incomplete: str | None = None
) -> dict:
    """`write_run` from the arrays of `RunLog.arrays` (or of a run's record,
    sim.watch.stream)."""
    fleet = Fleet(scn)
    ts = timeseries(fleet, arrays)
    summary = summarize(scn, ts, arrays, incomplete)
    if out is None:
        return summary
    out.mkdir(parents=True, exist_ok=True)
    strict_json.write(out / "summary.json", summary)
    np.savez_compressed(out / "timeseries.npz", **ts)
    title = f"{scn.run.name}: {scn.vehicles} vehicles"
    plot_plane(fleet.path, ts["q"], ts["q_d"], out / "plane.png", title=title)
    plot_errors(ts["t"], ts["path_error"], out / "errors.png", title=title, log=True)
    return summary


def write_plant_report(path: Path, report: PlantReport, vehicles: int) -> None:
    """The plant's report.json: its step times and missed deadlines, and every agent's
    metrics per step (null where they never came)."""
    per_agent = {
        name: [
            [
                getattr(report.metrics[k, i], name) if (k, i) in report.metrics else None
                for i in range(vehicles)
            ]
            for k in range(len(report.missed))
        ]
        for name in ("solve_ms", "compute_ms", "local_cpu_ms", "barrier_ms", "bytes_sent", "cpu_ms")
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    strict_json.write(
        path,
        {
            "step_ms": report.step_ms,
            "wait_ms": report.wait_ms,
            "integrate_ms": report.integrate_ms,
            "plant_cpu_ms": report.cpu_ms,
            "missed": report.missed,
            "dropped": report.dropped,
            **per_agent,
        },
        indent=None,
    )
