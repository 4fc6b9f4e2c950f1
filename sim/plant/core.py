"""The plant: every vehicle's physics with its onboard autopilot in the loop, advanced
one MPC step at a time by a fixed-step RK4 (§1 step 4).

The autopilot of each vehicle kind (sim.vehicles) flies the commanded output spline
(agents.core.Plan) at its own rate. A plan is evaluated at τ = t − t0, so a
plan re-issued by a fallback, or kept because no new command came, is flown on. The
RK4 substeps of a step run as one compiled function (sim.plant.stepper).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agents.command import command_basis
from agents.core import Plan
from sim.scenario import Scenario
from sim.vehicles import plant_vehicle


@dataclass(frozen=True)
class Samples:
    """What the plant executed during one step, at the start of every substep."""

    t: np.ndarray  # (n_sub,)
    q: np.ndarray  # (n_sub, N, n_q) controlled point
    u: np.ndarray  # (n_sub, N, n_u) the inputs the autopilot used (sim.vehicles)
    s: np.ndarray  # (n_sub, N) s_i(t) of the plan being flown
    s_dot: np.ndarray  # (n_sub, N)


class PlantCore:
    """Pure plant dynamics: (states, t, plans) -> (states after ΔT, samples).

    Of the whole fleet, or of `members` only (a vehicle process simulates its own): the
    rows of every array are then those vehicles', in that order."""

    def __init__(self, scn: Scenario, members: Sequence[int] | None = None) -> None:
        self.scn = scn
        h = scn.horizon
        self.basis = command_basis(h, scn.run.vehicle)  # the spline every command carries
        self.dt, self.n_sub = h.dt, scn.substeps
        self.h = self.dt / self.n_sub
        self.vehicle = plant_vehicle(scn)
        self.members = list(range(scn.vehicles)) if members is None else list(members)
        self._whole = len(self.members) == scn.vehicles
        self._fleet_X = self.vehicle.initial_states()
        self._stage_maps: dict[int, np.ndarray] = {}
        self.stepper = self.vehicle.stepper(len(self.members), self.n_sub, self.h)

    def initial_states(self) -> np.ndarray:
        return self._fleet_X[self.members].copy()

    def controlled_point(self, X: np.ndarray) -> np.ndarray:
        return self.vehicle.controlled_point(X)

    def measure(self, X: np.ndarray, t: float) -> np.ndarray:
        """The states the vehicles report at t, what their agents plan from: the truth,
        or a navigation solution (sim.vehicles); call once per step, in order."""
        if self._whole:
            return self.vehicle.measure(X, t)
        # The navigation draws its noise for the whole fleet, row by row: the members'
        # rows among the others' initial states give each member the noise it has in
        # the plant's run.
        fleet = self._fleet_X.copy()
        fleet[self.members] = X
        return self.vehicle.measure(fleet, t)[self.members]

    def _maps(self, offset_steps: int) -> np.ndarray:
        """Basis values and derivatives at the RK4 stage times of a step that starts
        offset_steps·ΔT after the plan's t0: shape (derivatives, 2 n_sub + 1, n)."""
        if offset_steps not in self._stage_maps:
            tau = offset_steps * self.dt + np.arange(2 * self.n_sub + 1) * self.h / 2
            r = max(self.vehicle.derivatives, 2)  # s and ṡ as well
            self._stage_maps[offset_steps] = np.stack([self.basis.matrix(tau, k) for k in range(r)])
        return self._stage_maps[offset_steps]

    def advance(
        self, X: np.ndarray, t: float, plans: list[Plan], X_hat: np.ndarray | None = None
    ) -> tuple[np.ndarray, Samples]:
        """One step from the true states X at t. X_hat: what `measure(X, t)` reported, which
        the autopilots of vehicles with a navigation fly on (the truth stays in X)."""
        # Per vehicle, not as one einsum over the fleet: batched matmuls are ten times
        # faster here, and this is the serial part of every lockstep step.
        B = np.stack([self._maps(round((t - pl.t0) / self.dt)) for pl in plans])
        Y = np.stack([pl.Y for pl in plans])  # (N, n, n_q)
        S = np.stack([pl.S for pl in plans])  # (N, n)
        ref = np.matmul(B, Y[:, None]).transpose(1, 2, 0, 3)  # (derivatives, stages, N, n_q)
        s_ref = np.matmul(B[:, :2], S[:, None, :, None])[..., 0].transpose(1, 2, 0)
        n = self.n_sub
        drive = self.vehicle.reference(ref[: self.vehicle.derivatives])
        if self.vehicle.navigated:
            if X_hat is None:
                raise ValueError("the autopilots fly on the navigation: pass measure(X, t)")
            held = self.vehicle.offset(X, X_hat)
            X_next, X_sub = self.stepper(X, drive, held)
            q, u = self.vehicle.executed(X_sub, drive, held)
        else:
            X_next, X_sub = self.stepper(X, drive)
            q, u = self.vehicle.executed(X_sub, drive)
        samples = Samples(
            t=t + np.arange(n) * self.h, q=q, u=u, s=s_ref[0, ::2][:n], s_dot=s_ref[1, ::2][:n]
        )
        return X_next, samples
