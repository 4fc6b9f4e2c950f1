"""A simulated vehicle: the vehicle module's physics and autopilot (sim.vehicles), for
this vehicle only, advanced as the plant advances the fleet (sim.plant.core)."""

from __future__ import annotations

import numpy as np

from agents.core import Plan
from sim.onboard.vehicle import Flown, OnboardVehicle
from sim.plant.core import PlantCore
from sim.plant.hold import safe_plan
from sim.scenario import Scenario


class SimulatedVehicle(OnboardVehicle):
    """Vehicle `i` of the scenario, from its initial state."""

    def __init__(self, scn: Scenario, i: int) -> None:
        self.plant = PlantCore(scn, members=[i])
        self.X = self.plant.initial_states()  # (1, n_x), the truth
        self.n_x = self.X.shape[1]
        self._X_nav = self.X

    def read_state(self, k: int, t: float) -> np.ndarray:
        self._X_nav = self.plant.measure(self.X, t)
        return self._X_nav[0]

    def fly(self, plan: Plan, k: int, t: float) -> Flown:
        self.X, samples = self.plant.advance(self.X, t, [plan], self._X_nav)
        return Flown(samples, self.X[0].copy())

    def hold(self, x: np.ndarray, t: float, last: Plan) -> Plan:
        return safe_plan(self.plant, x[None], 0, t, last)

    def restore(self, x: np.ndarray) -> None:
        self.X = np.asarray(x, float).reshape(1, -1).copy()
        self._X_nav = self.X
