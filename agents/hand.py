"""Hand position of a marine vehicle and its velocity, eqs. (32)-(33).

The hand position is the point at distance L ahead of the body origin on the
vehicle's x-axis. It is the output the MPC plans for a marine vehicle
(``q = y``), and the point whose acceleration the onboard autopilot controls.
"""

from __future__ import annotations

import numpy as np


def hand_state(x: np.ndarray, L: float, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hand position and hand velocity of a fleet, eqs. (32)-(33).

    Args:
        x: (N, 6) marine states ``[x, y, psi, u_r, v_r, r]``: position and heading in
            the inertial (NED) frame, relative surge/sway velocity and yaw rate in the
            body frame (eq. (31)).
        L: hand length (m).
        current: (2,) constant current ``V = [V_x, V_y]`` in the inertial frame (m/s).

    Returns:
        ``(xi_12, xi_34)``: the (N, 2) hand position ``y = [x + L cos psi, y + L sin psi]``
        (eqs. (32), (33a,b)) and the (N, 2) hand velocity in the inertial frame,
        ``ẏ = R(psi) [u_r, v_r + L r]ᵀ + V``.

    The paper's (33c,d) read ``- L r cos psi`` and ``+ L r sin psi``; differentiating (32)
    along (31a-c) gives ``L r [-sin psi, cos psi]``, so the trigonometric functions in the
    L r terms are swapped there. The expression here is the derivative of (32).
    """
    c = np.cos(x[:, 2])
    s = np.sin(x[:, 2])
    u_r = x[:, 3]
    # The hand moves sideways with the yaw rate: its body-frame sway is v_r + L r.
    v_hand = x[:, 4] + L * x[:, 5]
    V = np.asarray(current)
    position = np.stack([x[:, 0] + L * c, x[:, 1] + L * s], axis=-1)
    velocity = np.stack([c * u_r - s * v_hand + V[0], s * u_r + c * v_hand + V[1]], axis=-1)
    return position, velocity
