"""One agent's controller as a pure function of its memory and inbox (Algorithm 1).

    plan(memory, x_i(t_k), t_k, k)  ->  memory', cmd_i(k), {j: w_i→j}
    absorb(memory, {j: w_j→i})      ->  memory'

No clocks decide anything, no I/O and no global state: the in-process runner and the
networked agent process call exactly these two functions, which is why a lockstep run
over Zenoh reproduces the in-process run number for number.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from agents.admm import packet, relax
from agents.collocation import CollocationProblem
from agents.config import ControllerConfig
from agents.flat import Frame, rotation
from agents.mission import live, schedule
from agents.paths import Path
from agents.plausibility import Trust, judge
from agents.problem import LocalProblem, packed, sqrt_psd
from agents.sqp import truncated
from net.mission import MissionMsg

# Rounds after a new path (agents.mission) in which the packet checks' jump rule rests.
REGROUP_ROUNDS = 5


@dataclass(frozen=True)
class Plan:
    """cmd_i(k): the output spline the vehicle's autopilot executes from time t0 on.

    The spline lives in `frame` (see agents.flat); `step` is the MPC step that issued
    it, which differs from the step of t0 when a fallback re-issues an older plan."""

    step: int
    t0: float
    Y: np.ndarray  # (n, n_q) output coefficients of the command spline (agents.command)
    S: np.ndarray  # (n,) its coefficients of s_i
    frame: Frame
    fallback: bool = False


@dataclass(frozen=True)
class Memory:
    """What agent i carries from one round to the next."""

    Y: np.ndarray
    S: np.ndarray
    z: dict[int, np.ndarray]
    lam_g: np.ndarray
    frame: Frame
    plan: Plan | None = None
    fallbacks: int = 0
    # Packet checks (agents.plausibility): what is known of each neighbour's packets, the
    # neighbours isolated for lying, this round's rejections by sender, and the rounds so far.
    trust: dict[int, Trust] = field(default_factory=dict)
    isolated: frozenset[int] = frozenset()
    rejected: dict[int, str] = field(default_factory=dict)
    rounds: int = 0
    # The schedule's entry (agents.mission) this memory was planned in: a step in a later
    # one restarts what the change moves (a new speed's s and z, a new path's s at 0).
    entry: int = 0
    # Until this round the packet checks' jump and rough rules rest (agents.plausibility):
    # the first rounds and the regroup after a new path move the fleet's s apart by more
    # than a round allows.
    regroup_until: int = 0


@dataclass(frozen=True)
class StepOut:
    memory: Memory
    plan: Plan
    outbox: dict[int, np.ndarray]
    solve_ms: float  # CPU time of the solve, in the solving thread
    fallback: bool
    iterations: int
    status: str

    @property
    def truncated(self) -> bool:
        """The solve hit max_iter or ran out of line search (agents.sqp.truncated)."""
        return truncated(self.status)


def make_problem(cfg: ControllerConfig) -> LocalProblem | CollocationProblem:
    """The local problem of the scenario's `horizon.parametrisation`."""
    if cfg.horizon.parametrisation == "collocation":
        return CollocationProblem(cfg)
    return LocalProblem(cfg)


class AgentCore:
    """Agent i's local problem, built once, and its relaxed-ADMM bookkeeping."""

    def __init__(
        self,
        cfg: ControllerConfig,
        agent: int,
        neighbours: list[int],
        offset: np.ndarray,
        path: Path,
        problem: LocalProblem | CollocationProblem | None = None,
    ) -> None:
        self.cfg, self.agent, self.neighbours = cfg, agent, list(neighbours)
        self.offset = np.asarray(offset, float)
        # Scheduled formations (agents.mission): the offset of each step's start time.
        self.path = path
        self.schedule = schedule(cfg, path) if cfg.mission else None
        self.problem = problem or make_problem(cfg)
        self.flat = self.problem.flat
        self.path_model = self.problem.path_model
        self.shift, self.shift_y = self.problem.shift, self.problem.shift_y
        self.shift_fit, self.shift_e = self.problem.shift_fit, self.problem.shift_e
        self.s_at_dt = self.problem.s_at_dt
        self.Q_half = sqrt_psd(np.asarray(cfg.cost.Q_p, float))
        L = self.problem.layout
        self._lbx = np.full(L.n_x, -np.inf)
        self._ubx = np.full(L.n_x, np.inf)

    def start(self, x0: np.ndarray, s_init: float = 0.0, S: np.ndarray | None = None) -> Memory:
        """Initial guess before the K_init rounds: the vehicle's own motion, s moving at
        U_d, and z at the consensus value ρ s (so the first rounds are not pulled to 0).
        An agent that rejoins a running fleet starts from a neighbour's s spline `S`
        instead (see `catch_up`)."""
        if S is None:
            S = s_init + self.cfg.cost.U_d * self.problem.s_nodes
        rho = self.cfg.admm.rho
        return Memory(
            Y=self.flat.initial_guess(x0),
            S=S,
            z={j: rho * S for j in self.neighbours},
            lam_g=np.zeros(self.problem.n_g),
            frame=self.flat.frame(x0),
            # The first rounds agree from every agent's own guess, as after a new path:
            # a fleet started scattered moves its s by more than a round allows then.
            regroup_until=self.cfg.admm.K_init,
        )

    def catch_up(self, S: np.ndarray, steps: int) -> np.ndarray:
        """A neighbour's s spline of `steps` steps ago, moved onto the current horizon
        with the warm start's shift map."""
        for _ in range(max(0, steps)):
            S = self.shift @ S
        return S

    def skip(self, mem: Memory, steps: int) -> Memory:
        """Move the memory on by `steps` steps that were never planned (real time acts on
        the newest state, so a late agent skips some), so that the next advance lands on
        the current horizon instead of lagging behind it."""
        Y, S, z = mem.Y, mem.S, mem.z
        for _ in range(steps):
            Y, z, S = self.shift_y @ Y, self.moved_z(z, S), self.shift @ S
        return replace(mem, Y=Y, S=S, z=z)

    def moved_z(self, z: dict[int, np.ndarray], S: np.ndarray) -> dict[int, np.ndarray]:
        """Every z_i[j] onto the next horizon, as ρ s_i and the rest e_i[j] = z_i[j] − ρ s_i:
        ρ s_i by the one-step fit of s, e by a map that keeps only constants, so that a
        disagreement circulating along a cycle of the graph cannot grow (agents.warmstart)."""
        rho = self.cfg.admm.rho
        rho_s = rho * (self.shift_fit @ S)
        return {j: rho_s + self.shift_e @ (v - rho * S) for j, v in z.items()}

    def with_neighbours(self, mem: Memory, active: set[int]) -> Memory:
        """The memory for the graph minus the neighbours not in `active` (declared dead):
        their z is forgotten; one that is back starts again at the consensus value ρ s."""
        rho = self.cfg.admm.rho
        live = [j for j in self.neighbours if j in active and j not in mem.isolated]
        z = {j: mem.z[j] if j in mem.z else rho * mem.S for j in live}
        # One that is back is judged afresh: it starts from a neighbour's plan.
        trust = {j: v for j, v in mem.trust.items() if j in mem.z and j in z}
        return replace(mem, z=z, trust=trust)

    def plan(
        self,
        mem: Memory,
        x: np.ndarray,
        t: float,
        step: int,
        advance: bool,
        published: dict[int, Plan] | None = None,
    ) -> StepOut:
        """One local step (25). With `advance` the horizon has moved by ΔT since the
        last round: extrapolate y, s and every z onto it first (Algorithm 1) and fix
        s_i(t) to the previous plan's value at ΔT (C3). With `[safety]`, `published`
        holds the last plan every vehicle published, this one's included, which the
        separation's half-planes are drawn between (agents.separation)."""
        if advance:
            s0 = float(self.s_at_dt @ mem.S)
            Y, S = self.shift_y @ mem.Y, self.shift @ mem.S
            z = self.moved_z(mem.z, mem.S)
        else:
            s0, Y, S, z = float(mem.S[0]), mem.Y, mem.S, mem.z
        sched = self.schedule
        entry = sched.entry(t) if sched else 0
        trust, regroup_until = mem.trust, mem.regroup_until
        if advance and sched and entry != mem.entry:
            new_path = sched.new_path(mem.entry, entry)
            if new_path:
                # A new path is flown from its start: s restarts at 0 on it. The
                # neighbours' packets are judged afresh (the checks compare each with
                # the last accepted one's disagreement on s, which was the old path's),
                # and for REGROUP_ROUNDS without the jump rule: measured, the honest
                # packets of a fleet 70 m from the new path's start jump by 0.18 s_T
                # in the round after the change, 0.11 s_T in the next, then less than
                # 0.07 s_T (docs/design.md, "Scheduled formation changes").
                s0, trust = 0.0, {}
                regroup_until = mem.rounds + REGROUP_ROUNDS
            if new_path or (
                self.problem.layout.speed and sched.speeds[entry] != sched.speeds[mem.entry]
            ):
                # A new U_d or path (agents.mission): z holds the price of the old
                # consensus on s, which one relaxation a step would take minutes to
                # forget; every agent restarts it at the same step, at the consensus
                # value ρ s of the new speed, from the new s(t).
                S = s0 + sched.speed(t) * self.problem.s_nodes
                z = {j: self.cfg.admm.rho * S for j in z}
        frame = self.flat.frame(x)
        Y = self.flat.reframe(Y, mem.frame, frame)

        h, L = self.cfg.horizon, self.problem.layout
        Rf = rotation(frame.theta, L.n_q)
        # q_d,i about the warm start S (agents.pathmodel)
        model = self.path_model
        offset = sched.at(t)[self.agent] if sched else self.offset
        path = sched.path(t) if sched else self.path
        qd = model.values(model.sample(path, s0, S), offset, frame.origin, Rf)
        d = len(z)  # the live neighbours (see with_neighbours)
        # −zᵀs + (ρ/2) d ‖s‖² with s = σ + s0: the linear term in σ is −(z − ρ d s0)ᵀσ.
        zsum = sum(z.values(), np.zeros(L.n)) - self.cfg.admm.rho * d * s0
        # √(Rᵀ Q R) = Rᵀ √Q R: the square root is taken once, at start-up.
        sep = self.problem.separation
        extra = {"sep": sep.parameters(self.agent, published or {}, frame, t)} if sep else {}
        if L.speed:
            extra["U_d"] = sched.speed(t)
        p = L.p.pack(**qd, Qh=packed(Rf.T @ self.Q_half @ Rf), zsum=zsum, d=float(d), **extra)

        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        idx, vals = self.flat.fixed(x)
        lbx[idx] = ubx[idx] = vals
        sigma = L.x["S"]
        lbx[sigma], ubx[sigma] = 0.0, h.s_T  # (23), and C3 on the first coefficient
        ubx[sigma.start] = 0.0
        slack = np.zeros(L.slacks)
        lbx[L.n_x - L.slacks :] = 0.0  # the separation's slacks (agents.problem)
        x0 = np.clip(np.concatenate([Y.ravel(order="F"), S - s0, slack]), lbx, ubx)

        # The solving thread's CPU time: on a machine that many agents share, the wall
        # clock would also count the time other processes had the core. The shells time
        # the whole local step on the wall clock (compute_ms) for the deadlines.
        t_start = time.thread_time()
        res = self.problem.solver.solve(x0, p, lbx, ubx, mem.lam_g)
        solve_ms = (time.thread_time() - t_start) * 1e3
        ok = res.success and bool(np.all(np.isfinite(res.x)))

        if ok:
            Y, S = L.x.values(res.x, "Y"), L.x.values(res.x, "S") + s0
            lam_g = res.lam_g
            plan = Plan(step, t, *self.problem.command(Y, S), frame)
            fallbacks = mem.fallbacks
        else:
            # Keep flying the last plan that worked; stale multipliers would make the
            # next solve fail as well, so start them from zero. The last finite iterate
            # is still the best guess for the next round, unless the QP could not even
            # start from it: then y restarts from the vehicle's own motion (a unicycle's
            # plan that turns it round has z = tan(θ/2) of thousands, and every later
            # solve from it fails as well).
            xw = res.x if np.all(np.isfinite(res.x)) else x0
            Y, S = L.x.values(xw, "Y"), L.x.values(xw, "S") + s0
            if res.status.startswith("qp failed") and res.iterations <= 1:
                Y = self.flat.initial_guess(x)
            lam_g = np.zeros_like(mem.lam_g)
            previous = mem.plan or Plan(step, t, *self.problem.command(Y, S), frame)
            plan = replace(previous, step=step, fallback=True)
            fallbacks = mem.fallbacks + 1

        rho = self.cfg.admm.rho
        outbox = {j: packet(S, z[j], rho) for j in z}
        memory = replace(
            mem,
            Y=Y,
            S=S,
            z=z,
            lam_g=lam_g,
            frame=frame,
            plan=plan,
            fallbacks=fallbacks,
            entry=entry,
            trust=trust,
            regroup_until=regroup_until,
        )
        return StepOut(memory, plan, outbox, solve_ms, not ok, res.iterations, res.status)

    def with_mission(self, change: MissionMsg, now: int) -> None:
        """Fly a live change (net.mission) from its step on (agents.mission): the
        missions and the schedule change, the problem does not. `now`: the last step
        done, which a change may no longer move: one for it or an earlier one raises
        ValueError, as does a formation, speed or path the fleet cannot take."""
        missions = live(self.cfg, change, now, self.problem.layout.speed)
        self.cfg = replace(self.cfg, mission=missions)
        self.schedule = schedule(self.cfg, self.path)

    def absorb(
        self,
        mem: Memory,
        inbox: dict[int, np.ndarray],
        forged: set[int] | frozenset[int] = frozenset(),
    ) -> Memory:
        """z_i[j] ← (1 − α) z_i[j] + α w_j→i for every packet that arrived (29) and is
        plausible (agents.plausibility); a neighbour that lied `suspect_rounds` rounds in
        a row is isolated: its z is forgotten, as for a dead one. `forged`: neighbours
        whose packet this round named another sender (the decoder dropped it)."""
        alpha = self.cfg.admm.alpha
        r, checks = mem.rounds + 1, self.cfg.checks
        trust, rejected = mem.trust, {}
        if checks.enabled:
            trust = dict(trust)
            rho, s_T = self.cfg.admm.rho, self.cfg.horizon.s_T
            for j in sorted(inbox.keys() & mem.z.keys()):
                known = trust.get(j, Trust())
                if r <= mem.regroup_until:  # the window and frozen rules only
                    known = replace(known, ref_e=None)
                reason, trust[j] = judge(inbox[j], mem.S, known, r, rho, s_T)
                if reason is not None:
                    rejected[j] = reason
            for j in sorted(forged & mem.z.keys()):
                t = trust.get(j, Trust())
                trust[j] = replace(t, rejected=t.rejected + 1)
                rejected[j] = "wrong_id"
        liars = {j for j in rejected if trust[j].rejected >= checks.suspect_rounds}
        isolated = mem.isolated | liars
        z = {
            j: relax(v, inbox[j], alpha) if j in inbox and j not in rejected else v
            for j, v in mem.z.items()
            if j not in isolated
        }
        return replace(mem, z=z, trust=trust, isolated=isolated, rejected=rejected, rounds=r)
