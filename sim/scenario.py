"""The scenario: one TOML file that every process reads, its schema defined once.

The tables map onto dataclasses (the controller's in agents.config, the world's
here). The loader rejects unknown keys, wrong types and impossible values with a
message that names the field, and applies `--set table.key=value` overrides first.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path as FilePath

import numpy as np

from agents.config import (
    AdmmConfig,
    ControllerConfig,
    CostConfig,
    FormationConfig,
    GraphConfig,
    HorizonConfig,
    MissionConfig,
    ObstacleConfig,
    PathConfig,
    SafetyConfig,
    SolverConfig,
)
from agents.faults import KINDS as FAULT_KINDS
from agents.faults import ValueFault
from agents.formation import edges, offsets
from agents.mission import build_path, formation_at, path_at
from agents.nsb import NsbConfig
from agents.nsb import check as check_control
from agents.path_checks import inward, max_curvature, peak, place
from agents.pathmodel import PATH_MODELS
from agents.paths import make_path
from agents.plausibility import PacketChecks
from agents.vehicles import VEHICLES, controller_vehicle
from agents.warmstart import checked
from net import keys
from net.codec import WIRE_DTYPES
from net.link import LinkConfig
from net.security import read_credentials, users
from sim.vehicles import PLANTS, plant_tables, plant_vehicle
from sim.watch.verdict import VerdictConfig

SCENARIO_DIR = FilePath(__file__).parent / "scenarios"
# An address or a host name, as the peer-mode endpoints `tcp/<host>:<port>` need it.
_HOST = re.compile(r"[A-Za-z0-9][A-Za-z0-9.\-]*|\[?[0-9A-Fa-f:.]+\]?")


class ScenarioError(ValueError):
    """A scenario file or override that cannot be run; the message names the field."""


@dataclass(frozen=True)
class RunConfig:
    name: str = "scenario"
    vehicle: str = "marine"  # a kind registered in agents.vehicles and sim.vehicles
    fleet: str = "default"  # the fleet's key prefix on the wire
    duration: float = 200.0  # simulated seconds
    s_init: float = 0.0  # s(0)


@dataclass(frozen=True)
class PlantConfig:
    """Integration of the plant: RK4 with at least `min_substeps` per MPC step and
    substeps no longer than `max_substep` seconds; autopilot feedback gains."""

    min_substeps: int = 20
    max_substep: float = 0.05
    kp: float = 0.0
    kd: float = 0.0
    # A marine vehicle whose agent is gone, once its last plan has run out, keeps its
    # heading at this surge speed (m/s); a robot stops.
    hold_speed: float = 0.2


@dataclass(frozen=True)
class InitialConfig:
    """Initial poses: positions (N × 2, of the body origin), headings (rad), surge speeds.

    When `positions` does not hold one pair per vehicle (a fleet resized with
    `--set formation.vehicles=N`), all three are generated instead: each vehicle on its
    formation slot at s(0), `behind` metres back along the path (sim.fleet.initial)."""

    positions: list[list[float]] = field(default_factory=list)
    headings: list[float] = field(default_factory=list)
    speeds: list[float] = field(default_factory=list)
    behind: float = 15.0  # m, for generated poses only


@dataclass(frozen=True)
class NetworkConfig:
    """How the processes meet over Zenoh, and how long they wait for each other.

    Peer mode (the default, no router): the plant listens on `host:port`, agent i on
    `host:port + 1 + i`, and every process connects to all of them, so a fleet started
    by hand in any order finds itself. Client mode: every process connects to the
    routers in `connect` and listens nowhere."""

    mode: str = "peer"  # peer | client
    host: str = "127.0.0.1"
    port: int = 7447
    connect: list[str] = field(default_factory=list)
    lockstep_timeout: float = 30.0  # s per barrier wait in lockstep (a dead peer, not a slow one)
    realtime_fraction: float = 0.5  # of a scaled step: how long the barrier and the plant wait
    startup_timeout: float = 120.0  # s to wait for the other processes to come up
    # Faults (docs/design.md, "Faults"): a peer silent for this many rounds in a row is
    # treated as dead until it is heard again; agents in real time wait this long (s of
    # wall clock) for a plant that has gone to come back.
    silent_rounds: int = 20
    plant_timeout: float = 120.0
    # A neighbour whose packets were implausible this many rounds in a row is isolated
    # (agents.plausibility).
    suspect_rounds: int = 3
    # The ADMM packets' coefficients on the wire: f64, or f32 for slow links (an acoustic
    # modem): 85 bytes a packet instead of 137, and s agrees to float32's 1e-7 relative.
    encoding: str = "f64"
    # Who starts the steps: "plant" (the plant process, in lockstep or on its clock) or
    # "clock" (every process on its own clock from an epoch agreed over Zenoh, one
    # process per vehicle: `flotilla vehicle`, `flotilla launch --vehicles`).
    timing: str = "plant"
    clock_lead: float = 1.0  # wall s from the fleet's first proposed epoch to its step 0


@dataclass(frozen=True)
class LinkOverride:
    """One directed ADMM link sender → receiver with its own emulated conditions."""

    sender: int = 0
    receiver: int = 0
    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    rate: float = 0.0
    queue: int = 64
    after: float = 0.0  # simulated s from which the override holds
    until: float = 0.0  # simulated s at which it ends; 0: never


@dataclass(frozen=True)
class LinksConfig:
    """Emulated conditions of the ADMM links (net.link), applied where packets arrive:
    loss probability, delay and jitter in simulated seconds, a rate limit in bytes per
    simulated second (0: none) with a queue. Seeded: a run is reproducible."""

    seed: int = 0
    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    rate: float = 0.0
    queue: int = 64
    overrides: list[LinkOverride] = field(default_factory=list)

    def link(self, sender: int, receiver: int) -> LinkConfig:
        spec: LinksConfig | LinkOverride = self
        for o in self.overrides:
            if (o.sender, o.receiver) == (sender, receiver):
                spec = o
        window = (0.0, math.inf)
        if isinstance(spec, LinkOverride):
            window = (spec.after, spec.until or math.inf)
        return LinkConfig(
            spec.loss, spec.delay, spec.jitter, spec.rate or math.inf, spec.queue, False, *window
        )

    @property
    def active(self) -> bool:
        """Whether any link differs from a perfect one."""
        pairs = [(-1, -1), *((o.sender, o.receiver) for o in self.overrides)]
        return any(self.link(a, b) != LinkConfig() for a, b in pairs)


@dataclass(frozen=True)
class SecurityConfig:
    """Secure mode (net.security): user/password authentication at the router and access
    control per role. Needs client mode: the router is where the rules are enforced."""

    enabled: bool = False
    credentials: str = ""  # file of `user:password` lines (`flotilla credentials` writes one)
    # TLS on the links to the router (net.tls; `flotilla credentials --tls` writes these):
    # every process needs the CA's certificate, the router also its own certificate and key.
    tls_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""

    @property
    def tls(self) -> bool:
        return bool(self.tls_ca)


@dataclass(frozen=True)
class Scenario:
    run: RunConfig = field(default_factory=RunConfig)
    horizon: HorizonConfig = field(default_factory=HorizonConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    admm: AdmmConfig = field(default_factory=AdmmConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    path: PathConfig = field(default_factory=PathConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    obstacles: list[ObstacleConfig] = field(default_factory=list)
    mission: list[MissionConfig] = field(default_factory=list)
    plant: PlantConfig = field(default_factory=PlantConfig)
    initial: InitialConfig = field(default_factory=InitialConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)
    links: LinksConfig = field(default_factory=LinksConfig)
    verdict: VerdictConfig = field(default_factory=VerdictConfig)
    # The `[controller]` table: which controller runs (agents.nsb). Named `control` here
    # because `controller` is the MPC's configuration below.
    control: NsbConfig = field(default_factory=NsbConfig)
    # The vehicle's own tables, by name (agents.vehicles and sim.vehicles declare them).
    tables: dict[str, object] = field(default_factory=dict)
    # `[[faults]]`: agents that send wrong values (agents.faults).
    faults: list[ValueFault] = field(default_factory=list)

    @property
    def controller(self) -> ControllerConfig:
        return ControllerConfig(
            vehicle=self.run.vehicle,
            horizon=self.horizon,
            cost=self.cost,
            admm=self.admm,
            solver=self.solver,
            path=self.path,
            formation=self.formation,
            graph=self.graph,
            safety=self.safety,
            obstacles=self.obstacles,
            mission=self.mission,
            tables={
                name: self.tables[name] for name in controller_vehicle(self.run.vehicle).tables
            },
            checks=PacketChecks(self.admm.check_packets, self.network.suspect_rounds),
        )

    @property
    def vehicles(self) -> int:
        return self.formation.vehicles

    @property
    def edges(self) -> list[tuple[int, int]]:
        """The communication graph's undirected edges."""
        return edges(self.graph, offsets(self.formation, self.n_q))

    @property
    def state_size(self) -> int:
        """Entries of one vehicle's state (sim.vehicles)."""
        return plant_vehicle(self).n_x  # may depend on the vehicle's options

    @property
    def n_q(self) -> int:
        """Outputs per vehicle: the dimension of positions, paths and offsets."""
        return controller_vehicle(self.run.vehicle).n_q

    @property
    def substeps(self) -> int:
        h = self.horizon.dt
        return max(self.plant.min_substeps, int(np.ceil(h / self.plant.max_substep - 1e-9)))


def resolve(name_or_path: str) -> FilePath:
    """A shipped scenario by name (`marine`, `unicycle`, ...) or a path to a TOML file."""
    p = FilePath(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    names = ", ".join(sorted(f.stem for f in SCENARIO_DIR.glob("*.toml")))
    raise ScenarioError(f"scenario {name_or_path!r}: no such file or shipped scenario ({names})")


def load(name_or_path: str, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, override, type-check and validate a scenario."""
    path = resolve(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise ScenarioError(f"scenario {path}: cannot read: {e}") from e
    except UnicodeDecodeError as e:
        raise ScenarioError(f"scenario {path}: not UTF-8 text: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario {path}: not valid TOML: {e}") from e
    for item in overrides:
        apply_override(data, item)
    try:
        if "control" in data:
            raise ScenarioError("control: unknown table (the controller's is [controller])")
        if "controller" in data:
            data["control"] = data.pop("controller")
        tables = _vehicle_tables(data)
        scn = dataclasses.replace(build(Scenario, data, ""), tables=tables)
        scn = _path_file_beside(scn, path.parent)
        scn = _initial_by_rule(scn)
        check(scn)
    except ScenarioError as e:
        raise ScenarioError(f"scenario {path}: {e}") from None
    return scn


def _vehicle_tables(data: dict) -> dict[str, object]:
    """Take the chosen vehicle's tables out of `data` and build them; a table that belongs
    to another vehicle kind is named as such."""
    run = data.get("run", {})
    name = run.get("vehicle", RunConfig.vehicle) if isinstance(run, dict) else RunConfig.vehicle
    if not isinstance(name, str):
        raise ScenarioError(f"run.vehicle: expected a string, got {name!r}")
    if name not in VEHICLES or name not in PLANTS:
        known = ", ".join(sorted(VEHICLES))
        raise ScenarioError(f"run.vehicle: unknown vehicle {name!r} ({known})")
    if "tables" in data:
        raise ScenarioError("tables: unknown table (each vehicle's tables go under their names)")
    own = {**controller_vehicle(name).tables, **plant_tables(name)}
    for other in VEHICLES:
        for table in {**VEHICLES[other].tables, **plant_tables(other)}:
            if table in data and table not in own:
                raise ScenarioError(
                    f"{table}: a table of the {other} vehicle, but run.vehicle = {name!r}"
                )
    return {table: build(cls, data.pop(table, {}), table) for table, cls in own.items()}


def _path_file_beside(scn: Scenario, folder: FilePath) -> Scenario:
    """A `file` path's CSV is named relative to the scenario's folder: every later
    make_path (checks, initial poses, each agent's process) gets it made absolute."""

    def beside(params: dict) -> dict:
        name = params.get("file")
        if not isinstance(name, str):
            return params
        return {**params, "file": str((folder / name).absolute())}

    if scn.path.kind == "file":
        scn = dataclasses.replace(
            scn, path=dataclasses.replace(scn.path, params=beside(scn.path.params))
        )
    # A [[mission]] path's too (agents.mission).
    missions = [
        dataclasses.replace(m, path={**m.path, "params": beside(m.path["params"])})
        if isinstance(m.path.get("params"), dict)
        else m
        for m in scn.mission
    ]
    return dataclasses.replace(scn, mission=missions)


def as_data(scn: Scenario) -> dict:
    """The scenario as loaded (overrides applied), as plain data: what a journal keeps,
    so that its run can be rebuilt where the file and the overrides are not at hand."""
    return dataclasses.asdict(scn)


def from_data(data: dict, where: str) -> Scenario:
    """A scenario from `as_data`, checked as `load` checks one. Its secure mode is left
    out: the files it names need not exist where a run is rebuilt, and nothing that
    rebuilds a run connects anywhere."""
    try:
        plain = {k: v for k, v in data.items() if k not in ("security", "tables")}
        plain.update(data.get("tables", {}))
        tables = _vehicle_tables(plain)
        scn = dataclasses.replace(build(Scenario, plain, ""), tables=tables)
        check(scn)
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None
    return scn


def _initial_by_rule(scn: Scenario) -> Scenario:
    """Poses by rule (sim.fleet.initial) when the lists do not match the fleet's size; a
    formation or path that cannot be built is left to `check` to name."""
    from sim.fleet.initial import behind_slots

    ini = scn.initial
    if len(ini.positions) == scn.vehicles:
        return scn
    try:
        p = behind_slots(scn.formation, scn.path, scn.run.s_init, ini.behind)
    except (TypeError, ValueError):
        return scn
    poses = dataclasses.replace(ini, positions=p.positions, headings=p.headings, speeds=p.speeds)
    return dataclasses.replace(scn, initial=poses)


def apply_override(data: dict, item: str) -> None:
    """`table.key=value`, value in TOML syntax (bare words are taken as strings)."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ScenarioError(f"--set {item!r}: expected key=value, e.g. horizon.dt=0.5")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    *tables, last = key.strip().split(".")
    node = data
    for t in tables:
        node = node.setdefault(t, {})
        if not isinstance(node, dict):
            raise ScenarioError(f"--set {item!r}: {t!r} is not a table")
    node[last] = value


def build(cls: type, data: object, where: str):
    """Instantiate dataclass `cls` from a TOML table, checking keys and types."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where or 'scenario'}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ScenarioError(
                f"{_join(where, key)}: unknown key (known: {', '.join(sorted(names))})"
            )
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _typed(hints[f.name], data[f.name], _join(where, f.name))
    return cls(**kwargs)


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _typed(tp, value, where: str):
    if dataclasses.is_dataclass(tp):
        return build(tp, value, where)
    origin = typing.get_origin(tp)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{where}: expected a number, got {value!r}")
        if not np.isfinite(value):  # TOML has nan and inf; no field means them
            raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true or false, got {value!r}")
        return value
    if origin is list:
        if not isinstance(value, list):
            raise ScenarioError(f"{where}: expected a list, got {value!r}")
        (item,) = typing.get_args(tp)
        return [_typed(item, v, f"{where}[{k}]") for k, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"{where}: union types are not part of the schema")
    raise TypeError(f"{where}: unsupported schema type {tp}")


def _check_flyable(
    s: Scenario, path, offs: np.ndarray, span: tuple[float, float, float] | None = None
) -> None:
    """The fleet against the path over the stretch the run covers, s_init to s_init +
    U_d·duration + s_T (`span`: s0, U_d and the seconds flown, for a mission's path): no
    slot beyond the turning radius on its side; the vehicle's own limits
    (ControllerVehicle.feasible); a warning for a C¹ path with vehicles off its centre
    line."""
    s0, U_d, duration = span or (s.run.s_init, s.cost.U_d, s.run.duration)
    s1 = s0 + U_d * duration + s.horizon.s_T
    explicit = s.formation.shape == "explicit"
    for i, o in enumerate(offs):
        g, at = peak(lambda x, o=o: inward(path, x) @ o, path, s0, s1)
        if g >= 1.0:
            w = inward(path, np.array([at]))[0]
            radius = 1.0 / float(np.linalg.norm(w))
            where = f"formation.offsets[{i}]" if explicit else "formation.side"
            raise ScenarioError(
                f"{where}: vehicle {i}, {g * radius:.3g} m off the path toward the inside "
                f"of the turn at {place(path, at)}, reaches its turning radius "
                f"{radius:.3g} m: it would have to stop or go backwards there "
                "(narrow the formation or widen the path's turns)"
            )
    kind = controller_vehicle(s.run.vehicle)
    if kind.feasible is not None:
        model = s.tables[kind.table]
        for where, msg in kind.feasible(path, offs, U_d, model, s0, s1):
            raise ScenarioError(f"{where}: {msg}")
    lateral = np.linalg.norm(offs[:, 1:], axis=1)
    if getattr(path, "smooth", 2) < 2 and lateral.max() > 0:
        kappa = max_curvature(path, s0, s1)
        i = int(np.argmax(lateral))
        jump = U_d * kappa * lateral[i]
        if jump > 0:
            logging.getLogger("flotilla.scenario").warning(
                "path.kind: a %s path is only C¹: its curvature jumps by up to %.3g 1/m at "
                "the ends of its turns, so the slot of vehicle %d, %.3g m off the centre "
                "line, jumps in velocity by U_d·κ·|offset| = %.3g m/s there, which no "
                "spline output can follow: expect errors of that order times the time to "
                'recover, decimetres, on every vehicle off the line (kind = "route" is C²)',
                s.path.kind,
                kappa,
                i,
                lateral[i],
                jump,
            )


def _check_obstacles(s: Scenario, need) -> None:
    n_q = controller_vehicle(s.run.vehicle).n_q
    need(s.safety.clearance >= 0, "safety.clearance", "must not be negative")
    for k, o in enumerate(s.obstacles):
        where = f"obstacles[{k}]"
        if o.points:
            need(n_q == 2, f"{where}.points", "polygons are 2-D: give a sphere {center, radius}")
            need(not o.center and o.radius == 0, where, "either {center, radius} or {points}")
            v = np.asarray(o.points, float)
            need(
                v.ndim == 2 and v.shape[1] == 2 and len(v) >= 3,
                f"{where}.points",
                "needs 3 or more [x, y]",
            )
            e = np.roll(v, -1, axis=0) - v
            turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
            need(
                bool(np.all(turn > 0) or np.all(turn < 0)),
                f"{where}.points",
                "must be the vertices of a convex polygon, in order",
            )
        else:
            need(len(o.center) == n_q, f"{where}.center", f"needs {n_q} coordinates")
            need(o.radius > 0, f"{where}.radius", "must be positive")


def _check_mission(s: Scenario, need) -> None:
    last = 0.0
    table, speed = s.path, s.cost.U_d
    for k, m in enumerate(s.mission):
        where = f"mission[{k}]"
        need(m.at > last, f"{where}.at", f"must come after {last:g} s, the change before")
        last = m.at
        speed = m.speed or speed
        try:
            offs = offsets(formation_at(s.formation, m.formation), s.n_q)
        except (TypeError, ValueError) as e:
            raise ScenarioError(f"{where}.formation: {e}") from None
        if m.path:
            try:
                table = path_at(table, m.path)
                path = build_path(table, s.n_q)
            except (TypeError, ValueError) as e:
                raise ScenarioError(f"{where}.path: {e}") from None
            # Flown from its start for the rest of the run (agents.mission).
            try:
                _check_flyable(s, path, offs, (0.0, speed, max(s.run.duration - m.at, 0.0)))
            except ScenarioError as e:
                raise ScenarioError(f"{where}.path: {e}") from None
        need(m.speed >= 0, f"{where}.speed", "must not be negative (0: unchanged)")
        need(
            s.horizon.s_T >= m.speed * s.horizon.T,
            f"{where}.speed",
            f"must be at most horizon.s_T / horizon.T = {s.horizon.s_T / s.horizon.T:g} "
            "(the window of (23))",
        )
        need(
            not m.speed or s.horizon.parametrisation == "spline",
            f"{where}.speed",
            "needs horizon.parametrisation = spline",
        )
    if s.mission:
        need(s.control.kind == "mpc", "mission", "needs controller.kind = mpc")


def _check_safety(s: Scenario, need) -> None:
    sf = s.safety
    need(sf.separation >= 0, "safety.separation", "must not be negative (0: no separation)")
    _check_obstacles(s, need)
    if sf.separation == 0 and not s.obstacles:
        return
    need(
        sf.radius > sf.separation,
        "safety.radius",
        f"must exceed safety.separation = {sf.separation:g} m",
    )
    need(sf.penalty > 0, "safety.penalty", "must be positive")
    need(sf.reach_speed >= 0, "safety.reach_speed", "must not be negative")
    need(sf.subdivisions >= 1, "safety.subdivisions", "must be at least 1")
    need(
        s.horizon.dt <= sf.lookahead <= s.horizon.T,
        "safety.lookahead",
        f"must lie in [horizon.dt, horizon.T] = [{s.horizon.dt:g}, {s.horizon.T:g}] s",
    )
    asked = "safety.separation" if sf.separation else "obstacles"
    need(
        s.horizon.parametrisation == "spline",
        asked,
        "acts on spline coefficients: needs horizon.parametrisation = spline",
    )
    need(s.control.kind == "mpc", asked, "needs controller.kind = mpc")


def check(s: Scenario) -> None:
    """Values that cannot be run, each named by its field."""
    h, c, a = s.horizon, s.cost, s.admm

    def need(ok: bool, where: str, msg: str) -> None:
        if not ok:
            raise ScenarioError(f"{where}: {msg}")

    kind = controller_vehicle(s.run.vehicle)
    n_q = kind.n_q
    need(
        keys.valid_fleet(s.run.fleet),
        "run.fleet",
        f"{s.run.fleet!r} cannot be part of the fleet's key expressions: letters, digits "
        "and _ . - only (no /, *, $ or spaces)",
    )
    need(s.run.duration > 0, "run.duration", "must be positive")
    need(h.T > 0, "horizon.T", "must be positive")
    need(0 < h.dt < h.T, "horizon.dt", f"must lie in (0, horizon.T = {h.T})")
    need(
        round(s.run.duration / h.dt) >= 1,
        "run.duration",
        f"must be at least one step, horizon.dt = {h.dt:g} s",
    )
    need(1 <= h.degree <= 5, "horizon.degree", "must lie in [1, 5]")
    need(h.breakpoints >= 2, "horizon.breakpoints", "must be at least 2")
    need(h.m >= 1, "horizon.m", "must be at least 1")
    need(h.quadrature_nodes >= 1, "horizon.quadrature_nodes", "must be at least 1")
    need(h.fit_nodes >= h.m + 1, "horizon.fit_nodes", f"must be at least horizon.m + 1 = {h.m + 1}")
    need(h.fit_weight_length > 0, "horizon.fit_weight_length", "must be positive")
    need(
        h.path_model in PATH_MODELS,
        "horizon.path_model",
        f"must be {' or '.join(PATH_MODELS)}, got {h.path_model!r}",
    )
    need(
        h.parametrisation in ("spline", "collocation"),
        "horizon.parametrisation",
        f"must be spline or collocation, got {h.parametrisation!r}",
    )
    try:
        checked(h)
    except ValueError as e:
        raise ScenarioError(f"horizon.{getattr(e, 'field', 'warm_start')}: {e}") from None
    if h.parametrisation == "collocation":
        need(
            abs(h.T / h.dt - round(h.T / h.dt)) < 1e-9,
            "horizon.dt",
            f"must divide horizon.T = {h.T} for collocation (samples every dt)",
        )
    need(c.U_d > 0, "cost.U_d", "must be positive")
    need(
        h.s_T >= c.U_d * h.T,
        "horizon.s_T",
        f"must be at least cost.U_d * horizon.T = {c.U_d * h.T:g} (the window of (23))",
    )
    Q = np.asarray(c.Q_p, float)
    need(Q.shape == (n_q, n_q), "cost.Q_p", f"must be {n_q} x {n_q}, got shape {Q.shape}")
    need(
        np.allclose(Q, Q.T) and np.linalg.eigvalsh(Q).min() >= 0,
        "cost.Q_p",
        "must be symmetric positive semidefinite",
    )
    need(c.Q_s >= 0, "cost.Q_s", "must not be negative")
    need(a.rho > 0, "admm.rho", "must be positive")
    need(0 < a.alpha < 1, "admm.alpha", "must lie in (0, 1)")
    need(a.K_init >= 0, "admm.K_init", "must not be negative")
    need(
        s.solver.plugin in ("gauss-newton", "ipopt"),
        "solver.plugin",
        "must be gauss-newton or ipopt",
    )
    _check_safety(s, need)
    _check_mission(s, need)
    need(s.solver.max_iter >= 1, "solver.max_iter", "must be at least 1")
    need(s.solver.tol > 0, "solver.tol", "must be positive")
    try:
        path = make_path(s.path.kind, **s.path.params)
    except (TypeError, ValueError) as e:
        raise ScenarioError(f"path: {e}") from None
    dim = getattr(path, "dim", 2)
    need(dim == n_q, "path.kind", f"a {dim}-D path, but the {kind.name} flies in {n_q}-D")
    try:
        offs = offsets(s.formation, n_q)
        edges(s.graph, offs)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    need(
        h.parametrisation != "collocation" or kind.sampled is not None,
        "horizon.parametrisation",
        f"the {kind.name} has no collocation model (use spline)",
    )
    for where, msg in (*kind.check(s.tables), *PLANTS[s.run.vehicle][0].check(s.tables)):
        need(False, where, msg)
    for where, msg in check_control(s.control):
        need(False, where, msg)
    need(
        s.control.kind != "nsb" or kind.follow is not None,
        "controller.kind",
        f"the {kind.name} cannot fly a velocity reference (no `follow` in its module)",
    )
    _check_flyable(s, path, offs)
    need(s.plant.min_substeps >= 1, "plant.min_substeps", "must be at least 1")
    need(s.plant.max_substep > 0, "plant.max_substep", "must be positive")
    net = s.network
    need(net.mode in ("peer", "client"), "network.mode", "must be peer or client")
    need(0 < net.port < 65536 - s.vehicles - 2, "network.port", "must be a free TCP port base")
    need(
        net.mode == "peer" or bool(net.connect),
        "network.connect",
        "client mode needs at least one router endpoint",
    )
    for e in net.connect:
        protocol, sep, address = e.partition("/")
        need(
            bool(protocol and sep and address),
            "network.connect",
            f"{e!r} is not an endpoint such as tcp/10.0.0.2:7447",
        )
    need(_HOST.fullmatch(net.host) is not None, "network.host", f"{net.host!r} is not a host")
    need(net.lockstep_timeout > 0, "network.lockstep_timeout", "must be positive")
    need(0 < net.realtime_fraction < 1, "network.realtime_fraction", "must lie in (0, 1)")
    need(net.encoding in WIRE_DTYPES, "network.encoding", f"must be one of {sorted(WIRE_DTYPES)}")
    need(net.timing in ("plant", "clock"), "network.timing", "must be 'plant' or 'clock'")
    need(net.clock_lead > 0, "network.clock_lead", "must be positive")
    need(net.startup_timeout > 0, "network.startup_timeout", "must be positive")
    need(net.silent_rounds >= 1, "network.silent_rounds", "must be at least 1")
    need(net.suspect_rounds >= 1, "network.suspect_rounds", "must be at least 1")
    for k, f in enumerate(s.faults):
        where = f"faults[{k}]"
        need(
            0 <= f.agent < s.vehicles,
            f"{where}.agent",
            f"no agent {f.agent} in a fleet of {s.vehicles}",
        )
        need(
            f.kind in FAULT_KINDS,
            f"{where}.kind",
            f"{f.kind!r} is not one of {', '.join(FAULT_KINDS)}",
        )
        need(f.after >= 0, f"{where}.after", "must not be negative")
        need(
            f.kind != "noise" or f.value > 0,
            f"{where}.value",
            "the noise's standard deviation must be positive",
        )
    agents = [f.agent for f in s.faults]
    need(len(set(agents)) == len(agents), "faults", f"one fault per agent, got agents {agents}")
    need(net.plant_timeout > 0, "network.plant_timeout", "must be positive")
    need(s.plant.hold_speed >= 0, "plant.hold_speed", "must not be negative")
    try:
        s.links.link(-1, -1)
        for o in s.links.overrides:
            s.links.link(o.sender, o.receiver)
            need(
                0 <= o.sender < s.vehicles and 0 <= o.receiver < s.vehicles,
                "links.overrides",
                f"link {o.sender} -> {o.receiver} names a vehicle that does not exist",
            )
    except ValueError as e:
        raise ScenarioError(f"links: {e}") from None
    if s.security.enabled:
        need(
            net.mode == "client",
            "security.enabled",
            "secure mode needs network.mode = client (the router enforces it)",
        )
        try:
            creds = read_credentials(s.security.credentials)
        except (OSError, ValueError) as e:
            raise ScenarioError(f"security.credentials: {e}") from None
        clocked = net.timing == "clock"  # vehicle processes of their own, with users
        missing = [u for u in users(s.vehicles, vehicles=clocked) if u not in creds]
        need(not missing, "security.credentials", f"no password for {', '.join(missing)}")
    if s.security.tls:
        need(net.mode == "client", "security.tls_ca", "TLS needs network.mode = client")
        plain = [e for e in net.connect if not e.startswith("tls/")]
        need(not plain, "network.connect", f"with TLS every endpoint is tls/..., not {plain}")
        need(
            FilePath(s.security.tls_ca).is_file(),
            "security.tls_ca",
            f"no such file {s.security.tls_ca!r}",
        )
    v = s.verdict
    need(v.settle >= 0, "verdict.settle", "must not be negative")
    for name in ("path_error", "spread", "fallbacks"):
        lo, hi = getattr(v, f"degraded_{name}"), getattr(v, f"diverged_{name}")
        need(0 < lo <= hi, f"verdict.degraded_{name}", f"must lie in (0, verdict.diverged_{name}]")
    n = s.vehicles
    ini = s.initial
    need(
        len(ini.positions) == n and all(len(p) == n_q for p in ini.positions),
        "initial.positions",
        f"need {n} positions of {n_q} coordinates, one per vehicle",
    )
    need(len(ini.headings) == n, "initial.headings", f"need {n} headings")
    need(len(ini.speeds) in (0, n), "initial.speeds", f"need {n} speeds or none")
    need(
        all(np.isfinite(v) for p in ini.positions for v in p) and all(np.isfinite(ini.headings)),
        "initial",
        "values must be finite",
    )
