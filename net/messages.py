"""The messages that cross the wire, as plain data.

Arrays make the generated `__eq__` meaningless (elementwise truth), so messages compare
by identity; compare their fields instead.
"""

from dataclasses import dataclass

import numpy as np

# Bump on any change of fields, their meaning or their encoding: receivers drop
# packets of any other version instead of misreading them.
SCHEMA_VERSION = 6


@dataclass(frozen=True, eq=False)
class StateMsg:
    """Measured state of one vehicle at t_k, plant → that vehicle's agent."""

    step: int
    t: float
    vehicle: int
    x: np.ndarray  # (n_x,)


@dataclass(frozen=True, eq=False)
class AdmmMsg:
    """w_{sender→receiver} = 2ρ s_sender − z_sender[receiver] for ADMM round `round` of `step`."""

    step: int
    round: int
    sender: int
    receiver: int
    w: np.ndarray  # (n,) spline coefficients
    # The sender's clock when it sent the packet, in µs modulo 2**32 (five bytes on the
    # wire; net.clock): the receiver's clock minus this is the link's delay plus the two
    # clocks' offset, what rounds on clocks must bound (network.timing = "clock").
    sent: int = 0


@dataclass(frozen=True, eq=False)
class EstimateMsg:
    """What agent `sender` tells neighbour `receiver` at the start of `step` in the
    distributed NSB variant (agents.nsb): its controlled point, measured, and its own
    path parameter, from which the receiver estimates the barycenter and moves its s."""

    step: int
    sender: int
    receiver: int
    q: np.ndarray  # (n_q,)
    s: float


@dataclass(frozen=True, eq=False)
class MetricsMsg:
    """One step's cost of being agent `sender`, for the plant and the logger. It rides on
    the agent's next command; the last step's goes out alone, on `metrics/<i>`."""

    step: int
    sender: int
    solve_ms: float  # the local solver (25)
    compute_ms: float  # the whole local step: warm start, path fit, solve, relaxation (29)
    barrier_ms: float
    bytes_sent: int
    fallbacks: int
    dropped: int
    cpu_ms: float  # the whole process's CPU time since its previous step, every thread's
    # The control thread's CPU time in the local step (compute_ms is its wall time):
    # what the local step costs, however many processes share the core.
    local_cpu_ms: float
    # Solves of this step (all its rounds) that hit max_iter or ran out of line search
    # (agents.sqp.truncated).
    truncated: int


@dataclass(frozen=True, eq=False)
class CmdMsg:
    """The planned output spline that the vehicle's autopilot executes from t0 on.

    Knots are clamped and uniform on [0, horizon] relative to t0, so degree, horizon and
    the coefficient count n define them. Also published as the agent's plan for the logger.
    """

    step: int
    t0: float
    sender: int
    degree: int
    horizon: float
    y: np.ndarray  # (n_q, n) output spline coefficients
    s: np.ndarray  # (n,) path-parameter spline coefficients
    # (n_q + 1,) [*origin, θ]: the spline's frame (origin, rotation about the vertical)
    frame: np.ndarray
    fallback: bool  # the solver failed and this is the previous plan, re-issued
    # The sender's metrics of its previous step, riding along instead of a put of their
    # own; None on an agent's first command.
    metrics: MetricsMsg | None = None


@dataclass(frozen=True, eq=False)
class StatusMsg:
    """Vehicle `vehicle` at step `step`: holding (its agent is gone, so its autopilot
    flies the last plan to its end and then a safe manoeuvre), or no longer."""

    step: int
    vehicle: int
    holding: bool


@dataclass(frozen=True, eq=False)
class TraceMsg:
    """What vehicle `vehicle` executed during step `step`, at the start of every substep
    (sim.plant.core.Samples, one vehicle's column), vehicle process → observer: with no
    plant, the run's figures of merit are gathered from these (flotilla record)."""

    step: int
    vehicle: int
    t: np.ndarray  # (n_sub,)
    q: np.ndarray  # (n_sub, n_q) controlled point
    u: np.ndarray  # (n_sub, n_u) the inputs the autopilot used
    s: np.ndarray  # (n_sub,) s_i(t) of the plan being flown
    s_dot: np.ndarray  # (n_sub,)
    x: np.ndarray  # (n_x,) the true state at the step's end, for the observer's poses
    fallback: bool  # the plan flown is a fallback or the command was late
    late: bool  # the step's command missed its deadline
    holding: bool  # the agent is gone: the vehicle flies its last plan, then holds


Message = StateMsg | AdmmMsg | EstimateMsg | CmdMsg | MetricsMsg | StatusMsg | TraceMsg
