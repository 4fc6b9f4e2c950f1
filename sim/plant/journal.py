"""The plant's journal: every step it executed, appended as it goes, so that a plant
that died can be restarted where it stopped (`flotilla plant --resume`).

One msgpack record per step: the step, the states after it, the plans flown and what
was executed (the samples and the per-vehicle records of the run's output). Records are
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
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import msgpack
import numpy as np

from agents.core import Plan
from agents.flat import Frame
from sim.fleet.runner import RunLog, StepRecord
from sim.plant.core import Samples
from sim.scenario import Scenario, as_data

log = logging.getLogger("flotilla.plant")

NAME = "journal.msgpack"
_ND = "__nd__"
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


def _default(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj, dtype="<f8")
        return {_ND: list(a.shape), "b": a.tobytes()}
    if isinstance(obj, np.floating | np.integer | np.bool_):
        return obj.item()
    raise TypeError(f"cannot journal {type(obj).__name__}")


def _hook(obj: dict) -> object:
    if _ND in obj:
        return np.frombuffer(obj["b"], dtype="<f8").reshape(obj[_ND]).copy()
    return obj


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
    """Where a journal left off: the next step to execute and the run so far."""

    step: int
    X: np.ndarray
    plans: list[Plan]
    runlog: RunLog


class Journal:
    """Appends one record per step to `out/journal.msgpack`."""

    def __init__(self, path: Path, header: dict, resume_at: int | None = None) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        if resume_at is None:
            self._f: BinaryIO = path.open("wb")
            self._write({"run": header})
        else:
            # Cut off a torn record, then go on after the last whole one.
            self._f = path.open("r+b")
            self._f.truncate(resume_at)
            self._f.seek(resume_at)

    def _write(self, record: dict) -> None:
        self._f.write(msgpack.packb(record, default=_default, use_bin_type=True))
        self._f.flush()

    def step(
        self, k: int, X: np.ndarray, plans: list[Plan], samples: Samples, recs: list[StepRecord]
    ) -> None:
        self._write(
            {
                "k": k,
                "X": X,
                "plans": [_plan(p) for p in plans],
                "samples": {a: getattr(samples, a) for a in ("t", "q", "u", "s", "s_dot")},
                "recs": [[r.solve_ms, r.fallback, r.iterations, r.holding, r.late] for r in recs],
            }
        )

    def close(self) -> None:
        self._f.close()


def read(path: Path, header: dict) -> tuple[Resumed | None, int]:
    """The run a journal holds and the byte length of its whole records; None if there
    is no usable journal (missing, of another run, or empty)."""
    runlog, last, end = RunLog(), None, 0
    try:
        f = path.open("rb")
    except OSError as e:
        log.warning("plant: no journal to resume from (%s)", e)
        return None, 0
    with f:
        unpacker = msgpack.Unpacker(
            f, object_hook=_hook, raw=False, strict_map_key=True, max_buffer_size=64 << 20
        )
        try:
            first = next(unpacker)
            if not isinstance(first, dict) or not _same_run(first.get("run") or {}, header):
                log.warning("plant: %s is the journal of another run; not resuming", path)
                return None, 0
            end = unpacker.tell()
            for rec in unpacker:
                plans = [_unplan(p) for p in rec["plans"]]
                samples = Samples(**rec["samples"])
                recs = [
                    StepRecord(float(a), bool(b), int(c), bool(d), bool(e))
                    for a, b, c, d, e in rec["recs"]
                ]
                runlog.add(samples, recs, plans)
                last = (rec["k"], rec["X"], plans)
                end = unpacker.tell()
        except StopIteration:
            pass
        except (ValueError, KeyError, TypeError) as e:  # a damaged record ends the replay
            log.warning("plant: the journal is damaged after %d bytes (%s)", end, e)
    if last is None:
        return None, end
    k, X, plans = last
    return Resumed(k + 1, X, plans, runlog), end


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
        unpacker = msgpack.Unpacker(
            f, object_hook=_hook, raw=False, strict_map_key=True, max_buffer_size=64 << 20
        )
        try:
            next(unpacker)  # the header
            for rec in unpacker:
                yield rec["k"], rec["X"], Samples(**rec["samples"])
        except StopIteration:
            return
        except (ValueError, KeyError, TypeError) as e:
            log.warning("%s is damaged after step %s (%s)", path, rec.get("k", "?"), e)
