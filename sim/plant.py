"""The plant: every vehicle's physics with its onboard autopilot in the loop, advanced
one MPC step at a time by a fixed-step RK4 (§1 step 4).

The autopilot flies the commanded output spline (agents.core.Plan) at its own rate:
the marine vehicle through the feedback linearisation (34)-(35) so that ÿ = u (36),
the unicycle through the flat inputs (40d,e). A plan is evaluated at τ = t − t0, so a
plan re-issued by a fallback, or kept because no new command came, is flown on. The
RK4 substeps of a step run as one compiled function (sim.stepper).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.command import command_basis
from agents.core import Plan
from agents.hand import hand_state
from sim.marine import MarineParams
from sim.scenario import Scenario
from sim.stepper import FleetStepper
from sim.unicycle import unicycle_inputs


@dataclass(frozen=True)
class Samples:
    """What the plant executed during one step, at the start of every substep."""

    t: np.ndarray  # (n_sub,)
    q: np.ndarray  # (n_sub, N, 2) controlled point: hand position or robot position
    u: np.ndarray  # (n_sub, N, 2) executed inputs: ÿ for marine, [u1, u2] for robots
    s: np.ndarray  # (n_sub, N) s_i(t) of the plan being flown
    s_dot: np.ndarray  # (n_sub, N)


class PlantCore:
    """Pure plant dynamics: (states, t, plans) -> (states after ΔT, samples)."""

    def __init__(self, scn: Scenario) -> None:
        self.scn = scn
        h = scn.horizon
        self.basis = command_basis(h, scn.run.vehicle)  # the spline every command carries
        self.dt, self.n_sub = h.dt, scn.substeps
        self.h = self.dt / self.n_sub
        self.marine = scn.run.vehicle == "marine"
        if self.marine:
            lv = scn.lauv
            self.params = MarineParams(
                lv.m11,
                lv.m22,
                lv.m33,
                lv.d11,
                lv.d22,
                lv.d33,
                scn.marine.L,
                tuple(scn.marine.current),
            )
        self._stage_maps: dict[int, np.ndarray] = {}
        self.stepper = FleetStepper(
            scn.vehicles,
            self.n_sub,
            self.h,
            self.params if self.marine else None,
            scn.plant.kp,
            scn.plant.kd,
        )

    def initial_states(self) -> np.ndarray:
        ini = self.scn.initial
        pos = np.asarray(ini.positions, float)
        psi = np.asarray(ini.headings, float)
        if not self.marine:
            return np.column_stack([pos, psi])
        speed = np.asarray(ini.speeds, float) if ini.speeds else np.zeros(len(pos))
        zeros = np.zeros(len(pos))
        return np.column_stack([pos, psi, speed, zeros, zeros])

    def controlled_point(self, X: np.ndarray) -> np.ndarray:
        if self.marine:
            return hand_state(X, self.params.L, np.asarray(self.params.current))[0]
        return X[:, :2].copy()

    def _maps(self, offset_steps: int) -> np.ndarray:
        """Basis values and two derivatives at the RK4 stage times of a step that
        starts offset_steps·ΔT after the plan's t0: shape (3, 2 n_sub + 1, n)."""
        if offset_steps not in self._stage_maps:
            tau = offset_steps * self.dt + np.arange(2 * self.n_sub + 1) * self.h / 2
            self._stage_maps[offset_steps] = np.stack([self.basis.matrix(tau, r) for r in range(3)])
        return self._stage_maps[offset_steps]

    def advance(self, X: np.ndarray, t: float, plans: list[Plan]) -> tuple[np.ndarray, Samples]:
        N = len(plans)
        # Per vehicle, not as one einsum over the fleet: batched matmuls are ten times
        # faster here, and this is the serial part of every lockstep step.
        B = np.stack([self._maps(round((t - pl.t0) / self.dt)) for pl in plans])
        Y = np.stack([pl.Y for pl in plans])  # (N, n, 2)
        S = np.stack([pl.S for pl in plans])  # (N, n)
        ref = np.matmul(B, Y[:, None]).transpose(1, 2, 0, 3)  # (3, stages, N, 2)
        s_ref = np.matmul(B[:, :2], S[:, None, :, None])[..., 0].transpose(1, 2, 0)
        n = self.n_sub
        if self.marine:
            X_next, X_sub = self.stepper(X, ref)
            flat = X_sub.reshape(n * N, -1)
            y, yd = hand_state(flat, self.params.L, np.asarray(self.params.current))
            y, yd = y.reshape(n, N, 2), yd.reshape(n, N, 2)
            kp, kd = self.scn.plant.kp, self.scn.plant.kd
            r = ref[:, ::2][:, :n]
            u = r[2] + kd * (r[1] - yd) + kp * (r[0] - y)
            q = y
        else:
            u_ref = unicycle_inputs(ref[0].reshape(-1, 2), ref[1].reshape(-1, 2)).reshape(
                ref[0].shape
            )
            X_next, X_sub = self.stepper(X, u_ref)
            q, u = X_sub[:, :, :2].copy(), u_ref[::2][:n]
        samples = Samples(
            t=t + np.arange(n) * self.h, q=q, u=u, s=s_ref[0, ::2][:n], s_dot=s_ref[1, ::2][:n]
        )
        return X_next, samples
