"""A run's record, on disk as it is made: one msgpack record a step, appended, flushed,
and the run's outputs (summary.json, timeseries.npz, the figures) made from it at the end.

Whoever executes or watches a run (the plant process; later, an observer that writes the
same outputs from what it hears) appends each step (`Recorder.append`: what was executed
in it and the agents' metrics heard since the last step) and calls `finish` once: its
memory stays the same however long the run, where a list of every step's samples grows
with it (the plant's grew 44 % in an hour, docs/design.md, "Chaos").

Each record is one `write`, flushed, so a killed process loses at most the record being
written; a torn last record is cut off when the record is read back. The stream is the
plant's journal (sim.plant.journal) when it keeps one: its step records hold what this
module reads, and more. Without a path it is an unnamed temporary file, gone with the
process.
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import msgpack
import numpy as np

from net.messages import MetricsMsg
from sim.fleet.runner import StepRecord
from sim.plant.core import Samples
from sim.scenario import Scenario
from sim.watch.output import write_outputs

log = logging.getLogger("flotilla.record")

_ND = "__nd__"
SAMPLES = ("t", "q", "u", "s", "s_dot")
_METRICS = tuple(f.name for f in dataclasses.fields(MetricsMsg))
MAX_RECORD = 64 << 20  # bytes: far beyond any step's record; a longer one is damage


def _default(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj, dtype="<f8")
        return {_ND: list(a.shape), "b": a.tobytes()}
    if isinstance(obj, np.floating | np.integer | np.bool_):
        return obj.item()
    raise TypeError(f"cannot record {type(obj).__name__}")


def _hook(obj: dict) -> object:
    if _ND in obj:
        return np.frombuffer(obj["b"], dtype="<f8").reshape(obj[_ND]).copy()
    return obj


def pack(record: dict) -> bytes:
    """One record as it goes into the stream (numpy arrays as little-endian float64)."""
    return msgpack.packb(record, default=_default, use_bin_type=True)


def unpack(f: BinaryIO) -> Iterator[tuple[dict, int]]:
    """Every whole record of a stream and the byte offset at which it ends. A torn last
    record ends the stream; so does damage (logged), without an exception."""
    unpacker = msgpack.Unpacker(
        f, object_hook=_hook, raw=False, strict_map_key=True, max_buffer_size=MAX_RECORD
    )
    end = 0
    try:
        for rec in unpacker:
            if not isinstance(rec, dict):
                raise ValueError(f"a record is a {type(rec).__name__}, not a map")
            end = unpacker.tell()
            yield rec, end
    except (ValueError, msgpack.UnpackException) as e:
        log.warning("%s: damaged after %d bytes (%s)", getattr(f, "name", "a record"), end, e)


def step_record(k: int, samples: Samples, records: list[StepRecord]) -> dict:
    """What a step's record holds for the outputs."""
    return {
        "k": k,
        "samples": {a: getattr(samples, a) for a in SAMPLES},
        "recs": [[r.solve_ms, r.fallback, r.iterations, r.holding, r.late] for r in records],
    }


def samples_of(rec: dict) -> Samples:
    return Samples(**{a: rec["samples"][a] for a in SAMPLES})


def records_of(rec: dict) -> list[StepRecord]:
    return [
        StepRecord(float(a), bool(b), int(c), bool(d), bool(e)) for a, b, c, d, e in rec["recs"]
    ]


def _metrics_of(rows: Iterable[dict]) -> Iterator[MetricsMsg]:
    for row in rows:
        try:
            yield MetricsMsg(**{name: row[name] for name in _METRICS})
        except (KeyError, TypeError):
            continue  # a row of another schema: its step's solve time stays unknown


@dataclass
class Recorded:
    """A run as its record holds it: the arrays of `RunLog.arrays` (solve times and
    truncated solves from the agents' metrics: NaN and 0 where none came), the steps,
    every step record (for what a writer kept beside the samples) and the metrics."""

    arrays: dict[str, np.ndarray]
    steps: list[int]
    extra: list[dict] = field(default_factory=list)  # of each step, the fields asked for
    metrics: dict[tuple[int, int], MetricsMsg] = field(default_factory=dict)


def read(
    f: BinaryIO, keep: tuple[str, ...] = (), heard: Iterable[MetricsMsg] = ()
) -> Recorded | None:
    """The steps of a stream, with the fields `keep` of each step record; None if it
    holds no step. `heard`: metrics that came after the last step record, which count
    as if a record held them."""
    columns: dict[str, list[np.ndarray]] = {a: [] for a in SAMPLES}
    recs: list[list[StepRecord]] = []
    steps: list[int] = []
    extra: list[dict] = []
    metrics: dict[tuple[int, int], MetricsMsg] = {}
    for rec, _ in unpack(f):
        for m in _metrics_of(rec.get("metrics") or ()):
            metrics[m.step, m.sender] = m
        if "k" not in rec or "samples" not in rec:
            continue  # the journal's header, or metrics heard after the last step
        try:
            samples, records = samples_of(rec), records_of(rec)
        except (KeyError, TypeError, ValueError) as e:
            log.warning("a damaged step record ends the record (%s)", e)
            break
        for a in SAMPLES:
            columns[a].append(getattr(samples, a))
        recs.append(records)
        steps.append(int(rec["k"]))
        extra.append({key: rec.get(key) for key in keep})
    if not steps:
        return None
    for m in heard:
        metrics[m.step, m.sender] = m
    arrays = {a: np.concatenate(columns[a]) for a in SAMPLES}
    N = len(recs[0])
    solve = np.full((len(steps), N), np.nan)
    truncated = np.zeros((len(steps), N), dtype=int)
    for j, k in enumerate(steps):
        for i in range(N):
            if m := metrics.get((k, i)):
                solve[j, i], truncated[j, i] = m.solve_ms, m.truncated
    arrays["solve_ms"] = solve
    for name in ("fallback", "iterations", "holding", "late"):
        arrays[name] = np.array([[getattr(r, name) for r in rs] for rs in recs])
    arrays["truncated"] = truncated
    return Recorded(arrays, steps, extra, metrics)


def metric_rows(metrics: Iterable[MetricsMsg]) -> list[dict]:
    return [{name: getattr(m, name) for name in _METRICS} for m in metrics]


class Recorder:
    """Appends a run's steps to `path` (or to an unnamed temporary file) and writes the
    run's outputs from them at the end.

    `first`: a record to open a new stream with (the journal's header). `resume_at`: go
    on in an existing stream after its first `resume_at` bytes (its whole records), as
    a plant that resumes does."""

    def __init__(
        self, path: Path | None = None, first: dict | None = None, resume_at: int | None = None
    ) -> None:
        self.path = path
        if path is None:
            # Closed by `close`, as the paths below are.
            self._f: BinaryIO = tempfile.TemporaryFile(prefix="flotilla-record-")  # noqa: SIM115
        elif resume_at is None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._f = path.open("w+b")
        else:
            # Cut off a torn record, then go on after the last whole one.
            self._f = path.open("r+b")
            self._f.truncate(resume_at)
            self._f.seek(resume_at)
        if first is not None and resume_at is None:
            self._write(first)

    def _write(self, record: dict) -> None:
        self._f.write(pack(record))
        self._f.flush()

    def append(
        self,
        k: int,
        samples: Samples,
        records: list[StepRecord],
        metrics: Iterable[MetricsMsg] = (),
        **extra: object,
    ) -> None:
        """Step k: what was executed, the metrics heard since the last step (of any
        step), and whatever else the writer keeps a step (`Recorded.extra`)."""
        rec = step_record(k, samples, records)
        if rows := metric_rows(metrics):
            rec["metrics"] = rows
        self._write({**rec, **extra})

    def read(self, keep: tuple[str, ...] = (), heard: Iterable[MetricsMsg] = ()) -> Recorded | None:
        """Everything recorded so far (`read`), and the metrics `heard` since."""
        self._f.flush()
        self._f.seek(0)
        try:
            return read(self._f, keep, heard)
        finally:
            self._f.seek(0, 2)

    def finish(
        self,
        scn: Scenario,
        out: Path | None,
        incomplete: str | None = None,
        heard: Iterable[MetricsMsg] = (),
    ) -> dict:
        """The run's summary from what was recorded (and the metrics `heard` after the
        last step), and with `out` its files there (sim.watch.output.write_outputs).
        `incomplete` says why the run ended early."""
        recorded = self.read(heard=heard)
        if recorded is None:
            raise ValueError("nothing recorded: a run's outputs need one step at least")
        return write_outputs(scn, recorded.arrays, out, incomplete)

    def close(self) -> None:
        self._f.close()
