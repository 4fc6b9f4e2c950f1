"""sim.watch.stream: a run's steps streamed to disk as they come give the outputs of the
same run kept in memory, survive a SIGKILL of the process writing them, and cost the
writer no memory per step."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from net.messages import MetricsMsg
from sim.fleet.runner import RunLog, StepRecord, simulate
from sim.scenario import load
from sim.watch import stream
from sim.watch.output import write_run
from sim.watch.stream import Recorder


@pytest.fixture(scope="module")
def short_run():
    scn = load("unicycle", ["formation.vehicles=3", "admm.K_init=2", "verdict.settle=2.0"])
    return scn, simulate(scn, 4.0)


def _metrics(k: int, i: int, r: StepRecord) -> MetricsMsg:
    return MetricsMsg(k, i, r.solve_ms, 2.0, 0.5, 100, 0, 0, 3.0, 1.5, r.truncated)


def _record(log: RunLog, rec: Recorder) -> list[MetricsMsg]:
    """As the plant records: step k's record carries the metrics heard during it, which
    are those of step k - 1 (they ride on the next command); the last come after, and
    are returned."""
    late: list[MetricsMsg] = []
    for k, (samples, recs) in enumerate(zip(log.samples, log.steps, strict=True)):
        placeholders = [StepRecord(0.0, r.fallback, r.iterations, r.holding, r.late) for r in recs]
        rec.append(k, samples, placeholders, late)
        late = [_metrics(k, i, r) for i, r in enumerate(recs)]
    return late


def test_a_recorded_run_gives_the_outputs_of_the_run_kept_in_memory(
    short_run, tmp_path: Path
) -> None:
    scn, log = short_run
    rec = Recorder(tmp_path / "run.msgpack")
    summary = rec.finish(scn, tmp_path / "streamed", heard=_record(log, rec))
    rec.close()
    assert summary == write_run(scn, log, tmp_path / "kept")
    for name in ("summary.json", "timeseries.npz"):
        assert (tmp_path / "streamed" / name).is_file()
    a, b = (np.load(tmp_path / d / "timeseries.npz") for d in ("streamed", "kept"))
    assert sorted(a.files) == sorted(b.files)
    for name in a.files:
        assert np.array_equal(a[name], b[name]), name
    streamed, kept = (
        json.loads((tmp_path / d / "summary.json").read_text()) for d in ("streamed", "kept")
    )
    # The truncated solves travel in the metrics, as the solve times do.
    truncated = sum(r.truncated for recs in log.steps for r in recs)
    assert streamed == kept and streamed["fleet"]["truncated_solves"] == truncated > 0
    # Without a path the stream is a temporary file: the same summary, no file left.
    unnamed = Recorder()
    assert unnamed.finish(scn, None, heard=_record(log, unnamed)) == summary
    unnamed.close()


def test_a_step_without_metrics_has_no_solve_time(short_run) -> None:
    _, log = short_run
    rec = Recorder()
    for k, (samples, recs) in enumerate(zip(log.samples, log.steps, strict=True)):
        rec.append(k, samples, recs)
    recorded = rec.read()
    assert recorded is not None and recorded.steps == list(range(len(log.steps)))
    assert np.isnan(recorded.arrays["solve_ms"]).all()
    assert not recorded.arrays["truncated"].any()
    rec.close()


WRITER = """
import sys
from pathlib import Path
from sim.fleet.runner import simulate
from sim.scenario import load
from sim.watch.stream import Recorder
scn = load("unicycle", ["formation.vehicles=3", "admm.K_init=2"])
log = simulate(scn, 2.0)
rec = Recorder(Path(sys.argv[1]))
k = 0
while True:  # the same steps again and again, until killed
    rec.append(k, log.samples[k % len(log.samples)], log.steps[k % len(log.steps)])
    print(k, flush=True)
    k += 1
"""


def test_a_killed_writer_loses_no_step_it_had_recorded(tmp_path: Path) -> None:
    path = tmp_path / "run.msgpack"
    writer = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(WRITER), str(path)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        for line in writer.stdout:  # type: ignore[union-attr]
            if int(line) >= 200:
                break
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait(30)
    with path.open("rb") as f:
        recorded = stream.read(f)
    # Every step it said it had recorded, and perhaps a few more; a torn last one is cut.
    assert recorded is not None and len(recorded.steps) >= 201
    assert recorded.steps == list(range(len(recorded.steps)))
    with path.open("ab") as f:
        f.write(b"\x83\xa1k\xcd")  # a torn record, as a kill mid-write leaves it
    with path.open("rb") as f:
        assert stream.read(f).steps == recorded.steps  # type: ignore[union-attr]


def test_the_recorder_keeps_no_step_in_memory(short_run) -> None:
    _, log = short_run
    rec = Recorder()
    samples, recs = log.samples[0], log.steps[0]
    metrics = [_metrics(0, i, r) for i, r in enumerate(recs)]

    def steps(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            rec.append(k, samples, recs, metrics)

    steps(0, 50)  # whatever is allocated once
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        steps(50, 1000)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    rec.close()
    # A RunLog holds every step's samples: kilobytes a step, even for three unicycles.
    kept = RunLog()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(1000):
            copy = {a: getattr(samples, a).copy() for a in stream.SAMPLES}
            kept.add(type(samples)(**copy), [replace(r) for r in recs], [])
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 10_000 < 1_000_000 < held, (grown, held)
