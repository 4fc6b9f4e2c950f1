"""The plant: every vehicle's physics with its onboard autopilot in the loop, advanced
one MPC step at a time by a fixed-step RK4 (§1 step 4).

The autopilot flies the commanded output spline (agents.core.Plan) at its own rate:
the marine vehicle through the feedback linearisation (34)-(35) so that ÿ = u (36),
the unicycle through the flat inputs (40d,e). A plan is evaluated at τ = t − t0, so a
plan re-issued by a fallback, or kept because no new command came, is flown on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.core import Plan
from agents.hand import hand_state
from agents.splines import Basis
from sim.integrator import rk4_step
from sim.marine import MarineParams, marine_autopilot, marine_rhs
from sim.scenario import Scenario
from sim.unicycle import unicycle_inputs, unicycle_rhs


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
        self.basis = Basis.clamped_uniform(h.T, h.breakpoints - 1, h.degree)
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
        B = np.empty((3, 2 * self.n_sub + 1, N, self.basis.n))
        for i, pl in enumerate(plans):
            B[:, :, i] = self._maps(round((t - pl.t0) / self.dt))
        Y = np.stack([pl.Y for pl in plans])  # (N, n, 2)
        S = np.stack([pl.S for pl in plans])  # (N, n)
        ref = np.einsum("dkin,inc->dkic", B, Y)  # (3, stages, N, 2)
        s_ref = np.einsum("dkin,in->dki", B[:2], S)
        if self.marine:
            p, kp, kd = self.params, self.scn.plant.kp, self.scn.plant.kd

            def f(x: np.ndarray, tau: float) -> np.ndarray:
                j = round((tau - t) / (self.h / 2))  # RK4 stage times are multiples of h/2
                tau_cmd = marine_autopilot(x, ref[0, j], ref[1, j], ref[2, j], p, kp, kd)
                return marine_rhs(x, tau_cmd, p)
        else:
            u_ref = unicycle_inputs(ref[0].reshape(-1, 2), ref[1].reshape(-1, 2)).reshape(
                ref[0].shape
            )

            def f(x: np.ndarray, tau: float) -> np.ndarray:
                return unicycle_rhs(x, u_ref[round((tau - t) / (self.h / 2))])

        n = self.n_sub
        q = np.empty((n, N, 2))
        u = np.empty((n, N, 2))
        for j in range(n):
            tj = t + j * self.h
            q[j] = self.controlled_point(X)
            if self.marine:
                y, yd = hand_state(X, p.L, np.asarray(p.current))
                k = 2 * j
                u[j] = ref[2, k] + kd * (ref[1, k] - yd) + kp * (ref[0, k] - y)
            else:
                u[j] = u_ref[2 * j]
            X = rk4_step(f, X, tj, self.h)
        samples = Samples(
            t=t + np.arange(n) * self.h, q=q, u=u, s=s_ref[0, ::2][:n], s_dot=s_ref[1, ::2][:n]
        )
        return X, samples
