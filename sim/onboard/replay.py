"""A recorded run played back as one vehicle: its states and what it executed, step by
step, from a journal (a real-time plant's `journal.msgpack`, or a vehicle process's).

The agent plans from the recorded states as it would from the vehicle's; its commands
are heard and ignored, since the recording already says what the vehicle did. That is
how a controller is tried against what a fleet really flew (hardware-in-the-loop setups
replay logs the same way), and how this interface is shown to be more than a simulator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.core import Plan
from sim.onboard.vehicle import Flown, OnboardVehicle, VehicleEndedError
from sim.plant import journal
from sim.plant.core import Samples


class ReplayedVehicle(OnboardVehicle):
    """Vehicle `column` of the journal at `path`, from `x0` (its initial state)."""

    def __init__(self, path: Path, column: int, x0: np.ndarray) -> None:
        self.path = path
        self._after: list[np.ndarray] = []
        self._samples: list[Samples] = []
        for k, X, s in journal.executed(path):
            if k != len(self._after) or column >= len(X):
                raise ValueError(f"{path}: step {k} is not the next step of vehicle {column}")
            self._after.append(X[column].copy())
            self._samples.append(_column(s, column))
        if not self._after:
            raise ValueError(f"{path}: no step recorded")
        self._x0 = np.asarray(x0, float)
        self.n_x = len(self._x0)
        if self._after[0].shape != self._x0.shape:
            raise ValueError(f"{path}: states of {self._after[0].shape}, not {self._x0.shape}")

    @property
    def steps(self) -> int:
        return len(self._after)

    def read_state(self, k: int, t: float) -> np.ndarray:
        if k > self.steps:
            raise VehicleEndedError(f"{self.path} ends after step {self.steps - 1}")
        return self._x0 if k == 0 else self._after[k - 1]

    def fly(self, plan: Plan, k: int, t: float) -> Flown:
        if k >= self.steps:
            raise VehicleEndedError(f"{self.path} ends after step {self.steps - 1}")
        return Flown(self._samples[k], self._after[k])

    def hold(self, x: np.ndarray, t: float, last: Plan) -> Plan:
        return last  # flown as recorded, whatever it is told


def _column(s: Samples, i: int) -> Samples:
    return Samples(
        s.t, s.q[:, i : i + 1], s.u[:, i : i + 1], s.s[:, i : i + 1], s.s_dot[:, i : i + 1]
    )
