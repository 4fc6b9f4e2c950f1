"""The null-space-based behavioural (NSB) controller with line-of-sight (LOS) guidance: the
baseline the distributed MPC is compared with (docs/design.md, "The NSB baseline").

Two tasks, in priority order (Antonelli, Arrichiello, Chiaverini 2006, 2008):

1. *Barycenter*: σ_b = b = (1/N) Σ q_i, J_b = (1/N) [I … I]. Its desired velocity is
   the LOS guidance law of Breivik and Fossen on the path, at a path parameter s that
   the controller integrates itself (a virtual target):
   e = R_p(s)ᵀ (b − p(s)) = [e_x, e_⊥], v_b = U_d R_p(s) [Δ, −e_⊥] / ‖[Δ, −e_⊥]‖,
   ṡ = U_d Δ / ‖[Δ, −e_⊥]‖ + k_s e_x.
2. *Formation*: σ_f,i = q_i − b, desired R_p(s) Δp_i (the slots (9) about the
   barycenter; the offsets' own barycenter is the origin, agents.formation), and
   v_f,i = σ̇_d,i + k_f (σ_d,i − σ_f,i).

v_i = J_b^† v_b + (I − J_b^† J_b) v_f: the formation velocities less their mean, so the
formation never moves the barycenter. Each vehicle's autopilot flies v_i through its
vehicle module's `follow` (agents.vehicles).

`NsbCore.step` is a pure function of (memory, states, t, k) → (memory', plans), called
by the in-process runner and by the central NSB process over the bus alike. In the
distributed variant (`estimate = "neighbours"`) vehicle i replaces b by its own estimate
from its neighbours, b̂_i = mean over j ∈ {i} ∪ N_i of (q_j − R_p(s_i) Δp_j), the
formation term by the relative errors to its neighbours, and integrates its own s_i with
a consensus step toward its neighbourhood's average (`consensus_step`), stable at any
ΔT. Its vehicle step, `NsbCore.local_step`, is the same pure function for one vehicle
and what its neighbours told it (`NsbPeer`): `step` runs it for every vehicle, and each
vehicle's own process runs it over the bus (agents.nsb_process.NsbAgentNode).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from agents.core import Plan
from agents.splines import Basis
from agents.vehicles import controller_vehicle

KINDS = ("mpc", "nsb")
ESTIMATES = ("central", "neighbours")


@dataclass(frozen=True)
class NsbConfig:
    """The scenario's `[controller]` table: which controller runs, and the NSB gains.

    The defaults are those of the field tests of NSB with LOS guidance on LAUVs by
    Matouš et al. (their public pynsb code: lookahead 15 m, along-track gain 0.2,
    speed 1 m/s); the formation gain is ours (its time constant 5 s is slower than the
    autopilots' and faster than the path's turns). `speed_max` caps each vehicle's
    velocity reference (0: no cap)."""

    kind: str = "mpc"  # mpc: the distributed spline MPC; nsb: this controller
    lookahead: float = 15.0  # LOS Δ (m)
    k_along: float = 0.2  # k_s: along-track gain of the virtual target (1/s)
    k_formation: float = 0.2  # k_f: formation-keeping task gain (1/s)
    # k_c: rate of the s consensus, distributed variant only (1/s); a step moves
    # min(1, k_c ΔT) of the way to the neighbourhood's average (consensus_step)
    k_consensus: float = 0.5
    speed_max: float = 0.0  # m/s, 0: none
    # central: one process sees every position (`flotilla nsb`); neighbours: each
    # vehicle's agent (`flotilla agent`) estimates the barycenter from its neighbours'
    estimate: str = "central"
    source: str = (
        "Matouš et al., field tests of NSB with LOS guidance on LAUVs (pynsb defaults: "
        "lookahead 15 m, along-track gain 0.2, 1 m/s); Antonelli, Arrichiello, Chiaverini "
        "(2006, 2008) for the NSB composition; Breivik, Fossen (2004) for the LOS law."
    )

    @property
    def nsb_process(self) -> bool:
        """Whether the one NSB process commands every vehicle; else each vehicle's
        agent commands its own, with the MPC or with the distributed variant of this law."""
        return self.kind == "nsb" and self.estimate == "central"


def check(cfg: NsbConfig) -> list[tuple[str, str]]:
    out = []
    if cfg.kind not in KINDS:
        out.append(("controller.kind", f"must be one of {', '.join(KINDS)}"))
    if cfg.estimate not in ESTIMATES:
        out.append(("controller.estimate", f"must be one of {', '.join(ESTIMATES)}"))
    if not cfg.lookahead > 0:
        out.append(("controller.lookahead", "must be positive"))
    for name in ("k_along", "k_formation", "k_consensus", "speed_max"):
        if not getattr(cfg, name) >= 0:
            out.append((f"controller.{name}", "must not be negative"))
    return out


@dataclass(frozen=True)
class NsbMemory:
    s: np.ndarray  # (N,) each vehicle's path parameter (all equal in the central variant)


@dataclass(frozen=True)
class NsbStep:
    memory: NsbMemory
    plans: list[Plan]
    velocities: np.ndarray  # (N, n_q) the references
    compute_ms: float  # CPU time of the whole step (all vehicles)
    # (N,) each vehicle's share: the whole step's for every vehicle where one law
    # computes them all (central), each vehicle's own local step where each has its own
    vehicle_ms: np.ndarray


@dataclass(frozen=True)
class NsbPeer:
    """What vehicle j tells each neighbour at the start of a step, in the distributed
    variant (net.messages.EstimateMsg): its controlled point, measured, and its own path
    parameter s_j, its estimate of the fleet's."""

    q: np.ndarray  # (n_q,)
    s: float


@dataclass(frozen=True)
class NsbLocalStep:
    """One vehicle's step of the distributed variant."""

    plan: Plan
    s: float  # s_i at the next step
    velocity: np.ndarray  # (n_q,) the reference
    compute_ms: float  # CPU time of this vehicle's step


def consensus_step(neighbours: Sequence[Sequence[int]], fraction: float) -> np.ndarray:
    """The step s ← M s of the s consensus in the distributed variant: a `fraction` of
    the way to the Metropolis-weighted average of each vehicle's neighbourhood,
    M = I + fraction (W − I), w_ij = 1 / (1 + max(d_i, d_j)).

    W is symmetric and doubly stochastic with its eigenvalues in (−1, 1] on any
    connected graph, so M keeps the fleet's mean s and shrinks every disagreement for
    any fraction in (0, 1]. The Euler step s_i += ΔT k_c Σ_j (s_j − s_i) it replaces
    does not: on the ring of six its alternating mode has the factor 1 − 4 k_c ΔT,
    −1 at marine's ΔT = 1 s and k_c = 0.5 1/s, and with the along-track term −1.2: the
    s_i grew apart, every other vehicle ahead, until the clamp ṡ ≥ 0 held them at
    ±0.5 m, flipping sign every step (docs/design.md, "The NSB baseline")."""
    n = len(neighbours)
    W = np.zeros((n, n))
    for i, nb in enumerate(neighbours):
        for j in nb:
            W[i, j] = 1.0 / (1 + max(len(nb), len(neighbours[j])))
        W[i, i] = 1.0 - W[i].sum()
    return np.eye(n) + fraction * (W - np.eye(n))


class NsbCore:
    """The NSB/LOS law for a fleet, built once: path, offsets, graph, command basis."""

    def __init__(
        self,
        cfg: NsbConfig,
        vehicle: str,
        model: object,
        basis: Basis,
        path,
        offsets: np.ndarray,
        neighbours: Sequence[Sequence[int]],
        U_d: float,
        dt: float,
    ) -> None:
        kind = controller_vehicle(vehicle)
        if kind.follow is None or kind.position is None:
            raise ValueError(f"controller.kind = 'nsb': the {vehicle} vehicle has no `follow`")
        self.cfg, self.follow, self.model, self.basis = cfg, kind.follow, model, basis
        self.position = kind.position
        self.path, self.offsets = path, np.asarray(offsets, float)
        self.neighbours = [list(n) for n in neighbours]
        self.U_d, self.dt = U_d, dt
        self.mixing = consensus_step(self.neighbours, min(1.0, cfg.k_consensus * dt))

    def start(self, s_init: float) -> NsbMemory:
        return NsbMemory(np.full(len(self.offsets), float(s_init)))

    def _los(self, b: np.ndarray, s: float) -> tuple[np.ndarray, float, np.ndarray]:
        """LOS velocity of the barycenter at b, ṡ, and R_p(s)."""
        R = self.path.rotation(np.array([s]))[0]
        e = R.T @ (b - self.path.position(np.array([s]))[0])
        d = np.concatenate([[self.cfg.lookahead], -e[1:]])
        norm = float(np.linalg.norm(d))
        v_b = self.U_d * (R @ d) / norm
        s_dot = max(self.U_d * self.cfg.lookahead / norm + self.cfg.k_along * e[0], 0.0)
        return v_b, s_dot, R

    def _slot_rate(self, s: float, s_dot: float, offsets: np.ndarray) -> np.ndarray:
        """d/dt R_p(s) Δp at ṡ for the slots `offsets` (M, n_q): (M, n_q)."""
        h = 1e-3
        R = self.path.rotation(np.array([s - h, s + h]))
        return ((R[1] - R[0]) @ offsets.T / (2 * h) * s_dot).T

    def _cap(self, v: np.ndarray) -> np.ndarray:
        """Each velocity (..., n_q) no faster than `speed_max`, where that is set."""
        if self.cfg.speed_max <= 0:
            return v
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        return v * np.minimum(1.0, self.cfg.speed_max / np.maximum(speed, 1e-12))

    def velocities(self, memory: NsbMemory, q: np.ndarray) -> tuple[np.ndarray, float]:
        """The central law: the velocity references (N, n_q) and the one ṡ."""
        s = float(memory.s[0])
        b = q.mean(axis=0)
        v_b, s_dot, R = self._los(b, s)
        sigma_d = self.offsets @ R.T
        v_f = self._slot_rate(s, s_dot, self.offsets) + self.cfg.k_formation * (sigma_d - (q - b))
        return self._cap(v_b[None, :] + v_f - v_f.mean(axis=0)), s_dot

    def point(self, x: np.ndarray) -> np.ndarray:
        """One vehicle's controlled point (n_q,) from its measured state, as its own
        process reads it in the distributed variant."""
        return self.position(self.model, x[None, :])[0]

    def local_step(
        self, i: int, own: NsbPeer, x: np.ndarray, heard: Mapping[int, NsbPeer], t: float, k: int
    ) -> NsbLocalStep:
        """Vehicle i's step of the distributed variant from its own state x, its point
        and s (`own`) and what the neighbours in `heard` told it of the same step: the
        barycenter estimated over {i} ∪ heard, b̂_i = mean of (q_j − R_p(s_i) Δp_j),
        the formation relative to each neighbour heard, and s_i moved by the LOS ṡ_i and
        its row of the consensus step (`consensus_step`) over the neighbours heard (one
        not heard keeps its weight on s_i). The in-process run and the vehicle's process
        over the bus both call this, with the same values, in the graph's order."""
        c0 = time.thread_time()
        nb = [j for j in self.neighbours[i] if j in heard]
        q = {i: own.q, **{j: heard[j].q for j in nb}}
        s = own.s
        R = self.path.rotation(np.array([s]))[0]
        b = np.mean([q[j] - R @ self.offsets[j] for j in [i, *nb]], axis=0)
        v_b, s_dot, R = self._los(b, s)
        v_f = self._slot_rate(s, s_dot, self.offsets[i : i + 1])[0]
        if nb:
            # Toward the slot relative to each neighbour, q_j + R_p (Δp_i − Δp_j).
            v_f = v_f + self.cfg.k_formation * np.mean(
                [(q[j] - own.q) - R @ (self.offsets[j] - self.offsets[i]) for j in nb], axis=0
            )
        v = self._cap(v_b + v_f)
        Y, frame = self.follow(self.basis, self.model, x, own.q, v)
        plan = Plan(k, t, Y, s + s_dot * self.basis.greville, frame)
        mixed = s + sum(self.mixing[i, j] * (heard[j].s - s) for j in nb)
        ms = (time.thread_time() - c0) * 1e3
        return NsbLocalStep(plan, float(mixed + s_dot * self.dt), v, ms)

    def step(self, memory: NsbMemory, X: np.ndarray, t: float, k: int) -> NsbStep:
        """One control step from the measured states X (N, n_x), as the vehicles report
        them: the central law, or every vehicle's `local_step` with all its neighbours."""
        if self.cfg.estimate != "central":
            peers = [NsbPeer(self.point(x), float(s)) for x, s in zip(X, memory.s, strict=True)]
            local = [
                self.local_step(i, peers[i], X[i], {j: peers[j] for j in nb}, t, k)
                for i, nb in enumerate(self.neighbours)
            ]
            ms = np.array([o.compute_ms for o in local])
            return NsbStep(
                NsbMemory(np.array([o.s for o in local])),
                [o.plan for o in local],
                np.stack([o.velocity for o in local]),
                float(ms.sum()),
                ms,
            )
        c0 = time.thread_time()
        q = self.position(self.model, X)
        v, s_dot = self.velocities(memory, q)
        g = self.basis.greville
        plans = []
        for i in range(len(q)):
            Y, frame = self.follow(self.basis, self.model, X[i], q[i], v[i])
            plans.append(Plan(k, t, Y, memory.s[i] + s_dot * g, frame))
        ms = (time.thread_time() - c0) * 1e3
        return NsbStep(NsbMemory(memory.s + s_dot * self.dt), plans, v, ms, np.full(len(q), ms))
