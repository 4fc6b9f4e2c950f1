"""`flotilla report DIR`: a run's outputs rebuilt from the plant's journal in DIR.

A real-time plant with `--out` journals every step it executes (sim.plant.journal), so a run
that was stopped (Ctrl-C, a killed plant, a machine that went down) still has
everything the outputs are made of: what the vehicles did, step by step, and the
scenario as it was loaded. The summary is marked incomplete, with the reason, when the
journal ends before the planned duration. The agents' solve times travel in their
metrics, which the journal holds too (sim.watch.stream) but are left out here: they are
null.
"""

from __future__ import annotations

import math
from pathlib import Path

from sim.plant import journal
from sim.scenario import ScenarioError, from_data
from sim.watch.output import write_run


def rebuild(folder: Path) -> dict:
    """Write summary.json, timeseries.npz and the figures into `folder` from its
    journal; returns the summary. A folder without a usable journal is a ScenarioError
    that says so."""
    path = folder / journal.NAME
    if not path.is_file():
        raise ScenarioError(
            f"{path}: no journal (a plant keeps one in real time with --out): "
            "nothing to rebuild the run from"
        )
    head = journal.header_of(path)
    if head is None or "settings" not in head or "steps" not in head:
        raise ScenarioError(f"{path}: not a journal that holds its scenario")
    scn = from_data(head["settings"], f"{path}: its scenario")
    resumed, _ = journal.read(path, head)
    if resumed is None:
        raise ScenarioError(f"{path}: the journal holds no whole step")
    runlog = resumed.runlog
    for recs in runlog.steps:
        for r in recs:
            r.solve_ms = math.nan
    done, planned, dt = resumed.step, int(head["steps"]), scn.horizon.dt
    incomplete = None
    if done < planned:
        incomplete = (
            f"the journal holds {done} of the {planned} planned steps "
            f"({done * dt:g} s of {planned * dt:g} s)"
        )
    return write_run(scn, runlog, folder, incomplete)
