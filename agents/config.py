"""The controller's part of the scenario schema: one dataclass per TOML table.

The scenario loader (sim.scenario) reads these tables by field name and type; the
checks of values that only make sense together live in `check`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.plausibility import PacketChecks
from agents.vehicles import controller_vehicle
from agents.vehicles.base import ControllerVehicle


@dataclass(frozen=True)
class HorizonConfig:
    """Prediction horizon and spline parametrisation (§3.1, §4)."""

    T: float = 50.0  # prediction horizon (s)
    dt: float = 1.0  # MPC step ΔT (s)
    degree: int = 3  # spline degree of y_i and s_i
    breakpoints: int = 11  # breakpoints on [0, T], ends included
    # The local model of q_d,i (agents.pathmodel): "nodes", the path at the quadrature
    # nodes with a second-order expansion about the warm start's σ there, or
    # "polynomial", the paper's degree-m fit (21)-(22) over [s_i(t), s_i(t) + s_T].
    path_model: str = "nodes"
    m: int = 5  # degree of the local path polynomials (21)-(22), with path_model = "polynomial"
    s_T: float = 75.0  # length of the path window of (21)-(23)
    quadrature_nodes: int = 8  # Gauss–Legendre nodes per knot interval for (16a)
    fit_nodes: int = 24  # Chebyshev nodes of the local path fit (path_model = "polynomial")
    fit_weight_length: float = 5.0  # ℓ of the fit's weights 1/(1 + σ/ℓ)² (agents.paths)
    # "spline": y_i, s_i as B-splines (§3.1); "collocation": sampled at every ΔT over
    # [0, T], the baseline of agents.collocation
    parametrisation: str = "spline"
    # The warm start's shift map (agents.warmstart): "projected", stable at every ΔT, or
    # "extrapolated", the first one, unstable below ΔT ≈ 0.9, kept for comparison runs,
    # which also need check_warm_start = false.
    warm_start: str = "projected"
    check_warm_start: bool = True
    # What the warm start does with z − ρ s, the price of consensus over the horizon
    # (agents.warmstart): "held" (the same function of horizon time next step, right in
    # steady motion, for ΔT up to a quarter of the knot spacing) or "shifted" (moved
    # with the horizon, exact on constants, for longer steps).
    consensus_memory: str = "held"


@dataclass(frozen=True)
class CostConfig:
    """Weights of (16a)."""

    Q_p: list[list[float]] = field(default_factory=lambda: [[1.0, 0.0], [0.0, 1.0]])
    Q_s: float = 10.0
    U_d: float = 1.0  # desired barycenter speed (12)


@dataclass(frozen=True)
class AdmmConfig:
    """Relaxed ADMM (25)-(29) and Algorithm 1."""

    rho: float = 10.0
    alpha: float = 0.6
    K_init: int = 20
    # Judge every neighbour's packet before relaxing toward it (agents.plausibility);
    # false only to compare with a fleet that trusts every packet.
    check_packets: bool = True


@dataclass(frozen=True)
class SolverConfig:
    """The CasADi NLP solver of the local problem (25)."""

    plugin: str = "gauss-newton"  # or "ipopt", the reference
    max_iter: int = 30
    tol: float = 1e-8
    # Compile the SQP's functions to machine code (agents.compiled): solves 3 to 4 times
    # faster, that stay as fast with many agents per core. With a C compiler only, once
    # per machine and problem; without one they stay on the virtual machine, with a
    # warning (false: without the warning).
    compile: bool = True


@dataclass(frozen=True)
class PathConfig:
    """The path p(s); `params` go to agents.paths.make_path."""

    kind: str = "sine"
    params: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class FormationConfig:
    """Desired offsets Δp_i^p in the path frame (9): a named shape or explicit offsets."""

    shape: str = "triangle"  # triangle | line | explicit
    side: float = 20.0
    vehicles: int = 6
    offsets: list[list[float]] = field(default_factory=list)  # with shape = "explicit"
    plane: str = "horizontal"  # of a named shape in 3-D: horizontal | vertical


@dataclass(frozen=True)
class GraphConfig:
    """The undirected communication graph G = (V, E) of §3.2."""

    kind: str = "ring"  # ring | complete | knn | explicit
    k: int = 2  # neighbours per vehicle for "knn"
    edges: list[list[int]] = field(default_factory=list)  # with kind = "explicit"


@dataclass(frozen=True)
class ObstacleConfig:
    """A static convex obstacle (`[[obstacles]]`): a circle, or a sphere in 3-D,
    {center, radius}, or a convex polygon {points} in 2-D."""

    center: list[float] = field(default_factory=list)
    radius: float = 0.0
    points: list[list[float]] = field(default_factory=list)


@dataclass(frozen=True)
class MissionConfig:
    """A scheduled change (`[[mission]]`): from `at` (s) on, the formation with the
    values of `formation` changed, the desired speed U_d `speed` (0: unchanged), and the
    path `path`, a [path] table {kind, params} flown from its start ({}: unchanged)
    (agents.mission)."""

    at: float = 0.0
    formation: dict[str, object] = field(default_factory=dict)
    speed: float = 0.0
    path: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class SafetyConfig:
    """Separation between vehicles (agents.separation): with `separation` > 0 each agent
    keeps its controlled point that far from every other vehicle's whose last plan comes
    within `radius` of its own over the horizon. 0: no constraint (the paper's method)."""

    separation: float = 0.0  # m, between controlled points
    radius: float = 60.0  # m: farther plans than this are not constrained against
    # Weight of the slack that lets a plan cross a half-plane when no plan keeps them all
    # (per metre and per square metre): large against the path cost, so that the slack
    # is zero whenever it can be.
    penalty: float = 1000.0
    # Pieces each knot interval is cut into for the hull (agents.separation): more
    # hug the motion closer, at the cost of more rows in the QP.
    subdivisions: int = 2
    # s of the horizon constrained, from its start: at least one step, so that whatever
    # is flown before the next plan keeps the separation.
    lookahead: float = 10.0
    # m the controlled points keep outside every obstacle (agents.obstacles)
    clearance: float = 0.0
    # m/s a vehicle whose last plan has run out may move at: the reachable disc kept
    # clear of it (agents.separation)
    reach_speed: float = 1.0


@dataclass(frozen=True)
class ControllerConfig:
    """Everything an agent needs to build and run its local problem."""

    vehicle: str  # a kind registered in agents.vehicles
    horizon: HorizonConfig
    cost: CostConfig
    admm: AdmmConfig
    solver: SolverConfig
    path: PathConfig
    formation: FormationConfig
    graph: GraphConfig
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    obstacles: list[ObstacleConfig] = field(default_factory=list)
    mission: list[MissionConfig] = field(default_factory=list)
    # The vehicle's own scenario tables (agents.vehicles.base.ControllerVehicle.tables).
    tables: dict[str, object] = field(default_factory=dict)
    checks: PacketChecks = field(default_factory=PacketChecks)

    @property
    def kind(self) -> ControllerVehicle:
        return controller_vehicle(self.vehicle)

    @property
    def model(self) -> object:
        """The vehicle's model table, handed to its flat and sampled models."""
        return self.tables[self.kind.table]

    @property
    def n_q(self) -> int:
        """Outputs per vehicle: the dimension of positions, paths and offsets."""
        return self.kind.n_q
