"""A run gathered from what the vehicles say they executed (net.messages.TraceMsg) and
what the agents say they cost (MetricsMsg): the RunLog the plant builds, without a plant.

Traces come in any order, and late: a vehicle process that was down publishes the steps
it missed when it comes back, so a gap is kept open, not filled, while the run goes on.
Steps are assembled in order as soon as every vehicle has traced them (`complete`). Only
when the run is written does a gap that is still open get filled, with what is known of
it: the vehicle stays where it was last seen (its last sample repeated, or where it
stood at the start if no trace came before the gap), the step marked holding, late and
fallback for that vehicle, as the plant marks a vehicle that flew without its agent.
NaN would be more candid, but every figure of merit (a maximum) and every plot would be
lost to it; the marks say which samples were not flown as recorded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from net.messages import MetricsMsg, TraceMsg
from sim.fleet.runner import RunLog, StepRecord
from sim.plant.core import Samples
from sim.scenario import Scenario
from sim.vehicles.base import PlantVehicle

# A trace's times must be the step's substep times, as the plant's: tolerance for the
# float arithmetic of another process (or machine) that computed them.
_T_TOLERANCE = 1e-9


def standing(vehicle: PlantVehicle) -> Samples:
    """Every vehicle still at its start, one sample: where a vehicle that never traced
    stands (no input, no plan: s = 0, as the plant's hold plan), and the inputs per
    vehicle (n_u) a trace carries, which depend on a vehicle kind's configuration (e.g.
    its actuators): the autopilot's account of the start, with nothing integrated."""
    X = vehicle.initial_states()
    N = len(X)
    ref = vehicle.reference(np.zeros((vehicle.derivatives, 3, N, vehicle.n_q)))
    held = (vehicle.offset(X, vehicle.measure(X, 0.0)),) if vehicle.navigated else ()
    q, u = vehicle.executed(X[None], ref, *held)
    zero = np.zeros((1, N))
    return Samples(t=np.zeros(1), q=q, u=np.zeros_like(u), s=zero, s_dot=zero)


@dataclass(frozen=True)
class _Sample:
    """One vehicle's sample (q (n_q,), u (n_u,), s, ṡ), or a step of them held."""

    q: np.ndarray
    u: np.ndarray
    s: float | np.ndarray
    s_dot: float | np.ndarray


class Traces:
    """Every vehicle's trace of every step of a run of `steps` steps, and the agents'
    metrics, as they come (not thread-safe: the caller holds a lock)."""

    def __init__(self, scn: Scenario, steps: int, start: Samples) -> None:
        """`start`: `standing` of the scenario's vehicles."""
        self.N, self.steps, self.n_sub = scn.vehicles, steps, scn.substeps
        self._start = [
            _Sample(start.q[0, i], start.u[0, i], start.s[0, i], start.s_dot[0, i])
            for i in range(self.N)
        ]
        dt = scn.horizon.dt
        # The plant's substep times (sim.plant.core.PlantCore.advance), built alike.
        self._t = [k * dt + np.arange(self.n_sub) * (dt / self.n_sub) for k in range(steps)]
        self._traces: dict[tuple[int, int], TraceMsg] = {}
        self.metrics: dict[tuple[int, int], MetricsMsg] = {}
        self.complete = 0  # steps 0 .. complete − 1 are traced by every vehicle
        self.last = 0  # steps up to the last one any vehicle traced: what the run covers

    def add(self, msg: TraceMsg) -> str | None:
        """Keep a trace; or why not, as a drop reason and its detail."""
        k, i = msg.step, msg.vehicle
        if k >= self.steps or i >= self.N:
            return f"value: vehicle {i} step {k}, beyond {self.N} vehicles or {self.steps} steps"
        if (k, i) in self._traces:
            return f"duplicate: vehicle {i} traced step {k} again"
        if np.abs(msg.t - self._t[k]).max() > _T_TOLERANCE:
            return f"value: vehicle {i}'s step {k} is at t = {msg.t[0]:g}, not {self._t[k][0]:g}"
        self._traces[k, i] = msg
        self.last = max(self.last, k + 1)
        while self.complete < self.steps and all(
            (self.complete, j) in self._traces for j in range(self.N)
        ):
            self.complete += 1
        return None

    def keep(self, msg: MetricsMsg) -> str | None:
        """Keep an agent's metrics of a step; or why not, as `add`."""
        if msg.step >= self.steps or msg.sender >= self.N:
            return f"value: metrics of agent {msg.sender} step {msg.step}, beyond the run"
        self.metrics[msg.step, msg.sender] = msg
        return None

    @property
    def settled(self) -> bool:
        """Every vehicle traced every step and every agent's metrics of every step are in:
        nothing more is to come."""
        return self.complete == self.steps and len(self.metrics) == self.steps * self.N

    @property
    def done(self) -> bool:
        """A vehicle traced the last step: on synchronised clocks the others are there
        too, or about to be, or gone."""
        return self.last == self.steps

    def cut(self, in_flight: bool) -> int:
        """The steps a run written now covers: up to the last any vehicle traced; with
        `in_flight`, for a run cut short, less that step if not every vehicle traced it
        yet: the others are a clock offset (under a step) behind, not gone."""
        return self.last - 1 if in_flight and self.complete < self.last else self.last

    def gaps(self, steps: int) -> list[tuple[int, int]]:
        """(step, vehicle) of the first `steps` steps that no trace came for."""
        return [(k, i) for k in range(steps) for i in range(self.N) if (k, i) not in self._traces]

    def runlog(self, steps: int) -> RunLog:
        """The first `steps` steps as the plant logs them, gaps filled (module docstring)."""
        log = RunLog()
        seen = list(self._start)
        for k in range(steps):
            flown, records = [], []
            for i in range(self.N):
                m = self._traces.get((k, i))
                if m is not None:
                    seen[i] = _Sample(m.q[-1], m.u[-1], m.s[-1], m.s_dot[-1])
                flown.append(self._held(seen[i]) if m is None else m)
                cost = self.metrics.get((k, i))
                records.append(
                    StepRecord(
                        solve_ms=cost.solve_ms if cost else float("nan"),
                        fallback=True if m is None else m.fallback,
                        iterations=0,  # as the plant's log: no agent reports them
                        holding=True if m is None else m.holding,
                        late=True if m is None else m.late,
                        truncated=cost.truncated if cost else 0,
                    )
                )
            columns = {
                name: np.stack([getattr(f, name) for f in flown], axis=1)
                for name in ("q", "u", "s", "s_dot")
            }
            log.add(Samples(t=self._t[k], **columns), records, [])  # the vehicles hold the plans
        return log

    def _held(self, last: _Sample) -> _Sample:
        """A step of a vehicle that stays where it was last seen."""
        n = self.n_sub
        return _Sample(
            np.tile(last.q, (n, 1)),
            np.tile(last.u, (n, 1)),
            np.full(n, last.s),
            np.full(n, last.s_dot),
        )
