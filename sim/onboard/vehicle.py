"""What `flotilla vehicle` needs of the vehicle it stands for.

Implement `OnboardVehicle` to connect a real vehicle or another simulator: read its
state at the start of a step, hand it the step's command and say what it executed, and
what it flies once a command has run out. The process (sim.onboard.process) does the
rest: the clock, the bus, the deadlines, the journal and the traces for the observer.
Two implementations ship: `sim.onboard.simulated` (the vehicle module's physics and
autopilot, for one vehicle) and `sim.onboard.replay` (a recorded run played back).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from agents.core import Plan
from sim.plant.core import Samples


class VehicleEndedError(Exception):
    """The vehicle can fly no further step (a recording that ends); the message says why."""


@dataclass(frozen=True)
class Flown:
    """What the vehicle executed during one step."""

    samples: Samples  # at the start of every substep, one vehicle's column: (n_sub, 1, ·)
    x: np.ndarray  # (n_x,) its state at the step's end, the truth as far as it knows


class OnboardVehicle(ABC):
    """One vehicle, as its process drives it once a step."""

    n_x: int  # entries of the state its agent plans from

    @abstractmethod
    def read_state(self, k: int, t: float) -> np.ndarray:
        """x_i(t_k): what the vehicle reports at the start of step k (its navigation),
        (n_x,); called once a step, in order."""

    @abstractmethod
    def fly(self, plan: Plan, k: int, t: float) -> Flown:
        """Fly `plan` (agents.core.Plan: an output spline from plan.t0 on) over step k,
        [t, t + ΔT], and say what was executed."""

    @abstractmethod
    def hold(self, x: np.ndarray, t: float, last: Plan) -> Plan:
        """What to fly from t once `last` has run out (its agent is gone): the vehicle's
        safe manoeuvre from the state x it reported."""

    def restore(self, x: np.ndarray) -> None:  # noqa: B027 - a real vehicle is where it is
        """Go on from the state x its journal left (a simulator); a real vehicle ignores it."""
