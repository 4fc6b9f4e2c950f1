"""Unicycle model of a differential-drive robot, eq. (37), and its flat inputs, eq. (40d,e).

The flat output is ``y = [ū1, z]`` with ``ū1 = u1 / (1 + z²)`` and ``z = tan(x3 / 2)``
(eqs. (38)-(39)). Because z blows up at ``x3 = ±π``, a plan is made in a frame rotated
by the heading θ0 at the plan's start: there ``z = tan((x3 - θ0) / 2)`` and the plan's
positions are rotated back by θ0. The rotation is the caller's; the inputs (40d,e) do
not depend on it, since u1 and u2 are the same in every rotated frame.
"""

from __future__ import annotations

import numpy as np


def unicycle_rhs(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Time derivative of a fleet of unicycles, eq. (37).

    Args:
        x: (N, 3) states ``[x1, x2, x3]``: position (m) and heading (rad).
        u: (N, 2) inputs ``[u1, u2]``: tangential (m/s) and angular (rad/s) velocity.

    Returns:
        (N, 3) state derivatives.
    """
    x3 = x[:, 2]
    return np.stack([u[:, 0] * np.cos(x3), u[:, 0] * np.sin(x3), u[:, 1]], axis=-1)


def unicycle_inputs(y: np.ndarray, yd: np.ndarray) -> np.ndarray:
    """Inputs that realise a flat-output trajectory, eq. (40d,e).

    Args:
        y: (N, 2) flat outputs ``[ū1, z]`` (z in the plan's rotated frame).
        yd: (N, 2) their time derivatives.

    Returns:
        (N, 2) inputs ``[u1, u2] = [y1 (1 + y2²), 2 ẏ2 / (1 + y2²)]``.
    """
    w = 1.0 + y[:, 1] ** 2
    return np.stack([y[:, 0] * w, 2.0 * yd[:, 1] / w], axis=-1)
