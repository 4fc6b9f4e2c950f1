"""The plant's journal: every step it executed, appended as it goes, so that a plant
that died can be restarted where it stopped (`flotilla plant --resume`).

One msgpack record per step: the step, the states after it, the plans flown and what
was executed (the samples and the per-vehicle records of the run's output, as
sim.watch.stream writes them, with the agents' metrics heard and the plant's own times
of the step). It is the plant's record: its outputs are made from it at the end. Records are
written with one `write` each and flushed, so a killed plant (SIGKILL included) loses
at most the step it was writing; a torn last record is cut off when the journal is read
back. The first record names the run, so a journal of another scenario is refused; it
also holds the scenario as loaded and the steps planned, from which `flotilla report`
rebuilds the run's outputs.
Only the plant reads what it wrote itself, and it reads it through msgpack with bounds:
a damaged file ends the replay where the damage starts, it does not crash the plant.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import msgpack
import numpy as np

from agents.core import Plan
from agents.flat import Frame
from net.messages import MetricsMsg
from sim.fleet.runner import RunLog, StepRecord
from sim.plant.core import Samples
from sim.scenario import Scenario, as_data
from sim.watch import stream

log = logging.getLogger("flotilla.plant")

NAME = "journal.msgpack"
# What makes a journal this run's, for a plant that resumes: the same scenario, fleet,
# size and step; a resumed plant may run to another --duration.
_IDENTITY = ("scenario", "fleet", "vehicles", "dt")


def header(scn: Scenario, steps: int) -> dict:
    """The journal's first record: which run it is, the scenario as loaded and the
    steps planned (`flotilla report` tells a run that stopped early by them)."""
    return {
        "scenario": scn.run.name,
        "fleet": scn.run.fleet,
        "vehicles": scn.vehicles,
        "dt": scn.horizon.dt,
        "steps": steps,
        "settings": as_data(scn),
    }


def _same_run(a: dict, b: dict) -> bool:
    return all(a.get(k) == b.get(k) for k in _IDENTITY)


def _plan(p: Plan) -> dict:
    return {
        "k": p.step,
        "t0": p.t0,
        "Y": p.Y,
        "S": p.S,
        "o": p.frame.origin,
        "th": p.frame.theta,
        "f": p.fallback,
    }


def _unplan(d: dict) -> Plan:
    return Plan(d["k"], d["t0"], d["Y"], d["S"], Frame(d["o"], d["th"]), d["f"])


@dataclass
class Resumed:
    """Where a journal left off: the next step to execute, the states and plans then."""

    step: int
    X: np.ndarray
    plans: list[Plan]
    path: Path

    @cached_property
    def runlog(self) -> RunLog:
        """The run so far, read again from the journal (`flotilla report`); a resumed
        plant does not keep it (sim.watch.stream)."""
        runlog = RunLog()
        with self.path.open("rb") as f:
            for rec, _ in stream.unpack(f):
                if "k" in rec and rec["k"] < self.step:
                    plans = [_unplan(p) for p in rec["plans"]]
                    runlog.add(stream.samples_of(rec), stream.records_of(rec), plans)
        return runlog


class Journal(stream.Recorder):
    """Appends one record per step to `out/journal.msgpack`: the step record of
    sim.watch.stream, and the states after the step and the plans flown in it. Without
    a path, to an unnamed temporary file: the record of a plant that keeps no journal
    (lockstep), from which it writes its outputs all the same."""

    def __init__(self, path: Path | None, header: dict, resume_at: int | None = None) -> None:
        super().__init__(path, {"run": header}, resume_at)

    def step(
        self,
        k: int,
        X: np.ndarray,
        plans: list[Plan],
        samples: Samples,
        recs: list[StepRecord],
        metrics: Iterable[MetricsMsg] = (),
        **extra: object,
    ) -> None:
        self.append(k, samples, recs, metrics, X=X, plans=[_plan(p) for p in plans], **extra)


def read(path: Path, header: dict) -> tuple[Resumed | None, int]:
    """Where the journal of this run left off and the byte length of its whole records;
    None if there is no usable journal (missing, of another run, or empty)."""
    last, end = None, 0
    try:
        f = path.open("rb")
    except OSError as e:
        log.warning("plant: no journal to resume from (%s)", e)
        return None, 0
    with f:
        records = stream.unpack(f)
        first = next(records, None)
        if first is None or not _same_run(first[0].get("run") or {}, header):
            log.warning("plant: %s is the journal of another run; not resuming", path)
            return None, 0
        end = first[1]
        for rec, at in records:
            if "k" in rec:
                try:
                    last = (int(rec["k"]), rec["X"], [_unplan(p) for p in rec["plans"]])
                except (KeyError, TypeError, ValueError) as e:  # damage ends the replay
                    log.warning("plant: the journal is damaged after %d bytes (%s)", end, e)
                    break
            end = at
    if last is None:
        return None, end
    k, X, plans = last
    return Resumed(k + 1, X, plans, path), end


def header_of(path: Path) -> dict | None:
    """The first record of a journal: its run's header, or None if it has none."""
    try:
        with path.open("rb") as f:
            first = next(msgpack.Unpacker(f, raw=False, max_buffer_size=64 << 20), None)
    except (OSError, ValueError, msgpack.UnpackException) as e:
        log.warning("cannot read %s (%s)", path, e)
        return None
    run = first.get("run") if isinstance(first, dict) else None
    return run if isinstance(run, dict) else None


def executed(path: Path) -> Iterator[tuple[int, np.ndarray, Samples]]:
    """Every whole step of a journal in order: (k, the states after it, its samples), for
    a replay (sim.onboard.replay); it stops where the file is torn or damaged."""
    with path.open("rb") as f:
        for rec, _ in stream.unpack(f):
            if "k" not in rec:
                continue  # the header, or the metrics heard after the last step
            try:
                step = rec["k"], rec["X"], stream.samples_of(rec)
            except (KeyError, TypeError) as e:
                log.warning("%s is damaged after step %s (%s)", path, rec.get("k", "?"), e)
                return
            yield step
