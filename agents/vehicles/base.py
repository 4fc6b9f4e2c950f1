"""What a vehicle kind gives the controller: one `ControllerVehicle` per module of
agents.vehicles, registered by the name that `run.vehicle` gives."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.flat import FlatModel, Frame
from agents.sampled import Grid, SampledModel
from agents.splines import Basis

Problems = Iterator[tuple[str, str]]
"""(field, message) pairs: what a scenario table gets wrong."""

Follow = Callable[[Basis, Any, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, Frame]]
"""(basis, model, x, q, v) → a command's coefficients and frame (ControllerVehicle.follow)."""


def ramp(basis: Basis) -> np.ndarray:
    """Coefficients of g(τ) = 1 − B_0(τ)/B_0(0) scaled so that g(0) = 0 and ġ(0) = 1: it
    settles at its last value after the first knot interval, with ġ falling to 0."""
    _, D = basis.derivative_map
    g = np.full(basis.n, 1.0 / D[0, 1])
    g[0] = 0.0
    return g


def velocity_line(basis: Basis, q: np.ndarray, vel: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The coefficients of a `follow` for a vehicle whose flat output is its position:
    the point on the straight line q + v τ, C2-consistent with the point q moving at
    vel (y(0) = q, ẏ(0) = vel), the gap vel − v taken out over the first knot interval
    (`ramp`). The autopilot's feed-forward ÿ then accelerates the point toward v with
    the time constant of that interval."""
    return q + basis.greville[:, None] * v[None, :] + ramp(basis)[:, None] * (vel - v)[None, :]


@dataclass(frozen=True)
class ControllerVehicle:
    """A vehicle kind as the agent sees it.

    `tables` are the scenario tables this side reads (name → dataclass); the first is
    the model handed to `flat` and `sampled`. `still` is the plan that holds the
    controlled point where it is, before any command; `safe` the manoeuvre once an
    agent is gone and its last plan has run out (sim.plant.hold). Both return the plan's
    coefficients and frame on the command basis. `feasible` checks a scenario's fleet
    and path against the vehicle's limits when it loads (sim.scenario)."""

    name: str
    n_q: int
    tables: dict[str, type]
    flat: Callable[[Basis, Any], FlatModel]
    # The sampled model of the collocation baseline (agents.sampled), and the degree of
    # the command spline it defines; None where the vehicle has no collocation form.
    sampled: Callable[[Grid, Any], SampledModel] | None
    sampled_command_degree: int
    still: Callable[[Basis, np.ndarray, np.ndarray], tuple[np.ndarray, Frame]]
    safe: Callable[[Basis, np.ndarray, np.ndarray, np.ndarray, float], tuple[np.ndarray, Frame]]
    check: Callable[[dict[str, Any]], Problems]
    # Whether the fleet can fly the path at all, from the vehicle's own limits:
    # (path, offsets (N, n_q), U_d, model, s0, s1) → problems over the stretch [s0, s1]
    # of the path that the run covers. None: nothing beyond the geometric checks.
    feasible: Callable[[Any, np.ndarray, float, Any, float, float], Problems] | None = None
    # A velocity reference as a command: (basis, model, x, q, v) → the plan's coefficients
    # and frame on the command basis, C2-consistent with the state x, whose autopilot
    # then moves the controlled point q at the world velocity v (n_q,). The controllers
    # that output velocities (agents.nsb) fly the plant's autopilot through it. None:
    # the vehicle cannot be driven by a velocity reference.
    follow: (
        Callable[[Basis, Any, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, Frame]] | None
    ) = None
    # (model, X (N, n_x)) → q (N, n_q): the controlled points of measured states, for a
    # controller that reads positions off the states (agents.nsb); with `follow`.
    position: Callable[[Any, np.ndarray], np.ndarray] | None = None

    @property
    def table(self) -> str:
        """The scenario table of the controller's model."""
        return next(iter(self.tables))
