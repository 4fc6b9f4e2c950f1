"""What a vehicle does when its agent is gone and its last plan has run out.

The autopilot flies every command to the end of its horizon; after that there is no
plan to fly. A marine vehicle cannot hover (it steers only while it moves), so it keeps
its heading at a low surge speed, `plant.hold_speed`; a robot stops. Both are plans the
autopilot flies like any other, issued again from the current state whenever one runs
out, so the plant needs no mode of its own.
"""

from __future__ import annotations

import numpy as np

from agents.core import Plan
from agents.flat import Frame
from sim.plant import PlantCore


def exhausted(plan: Plan, t: float, dt: float, horizon: float) -> bool:
    """Whether `plan` has no full step left at time t."""
    return t + dt > plan.t0 + horizon + 1e-9


def safe_plan(plant: PlantCore, X: np.ndarray, i: int, t: float, last: Plan) -> Plan:
    """Vehicle i's safe manoeuvre from its state X[i] at t; s stays where `last` left it."""
    basis = plant.basis
    T = float(basis.knots[-1])
    s_end = float(basis.matrix(np.array([min(t - last.t0, T)]))[0] @ last.S)
    S = np.full(basis.n, s_end)
    if plant.marine:
        q = plant.controlled_point(X[i : i + 1])[0]
        # Against a current the hull crabs: a safe plan issued again keeps the line of
        # the one before, not the hull's heading, or the track would turn each time.
        along = last.Y[-1] - last.Y[0] if last.step < 0 else np.zeros(2)
        if np.linalg.norm(along) > 1e-9:
            heading = along / np.linalg.norm(along)
        else:
            heading = np.array([np.cos(X[i, 2]), np.sin(X[i, 2])])
        # A straight line at hold_speed: clamped splines reproduce it exactly with the
        # Greville abscissae as coefficients.
        Y = q + plant.scn.plant.hold_speed * basis.greville[:, None] * heading
        return Plan(-1, t, Y, S, Frame(np.zeros(2), 0.0), True)
    # Zero flat outputs are zero inputs: u1 = 0 and u2 = 0 (40d,e).
    return Plan(-1, t, np.zeros((basis.n, 2)), S, Frame(X[i, :2].copy(), float(X[i, 2])), True)
