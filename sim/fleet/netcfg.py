"""What a fleet's processes take from the scenario: Zenoh endpoints from it and the
command line, and how an agent waits, emulates its links and is started."""

from __future__ import annotations

from contextlib import AbstractContextManager
from pathlib import Path

from agents.core import AgentCore
from agents.emulation import LinkEmulation
from agents.faults import liars
from agents.node_options import AgentTiming, NodeOptions
from agents.process import run_agent
from net.bus import Bus
from net.clock import Clock, ClockRounds
from net.hello import Hello
from net.security import NSB_USER, agent_user, fleet_acl, read_credentials, vehicle_user
from net.session import ZenohConfig
from sim.fleet.initial import starting_plans
from sim.scenario import Scenario


def endpoints(scn: Scenario) -> list[str]:
    """Peer mode's listening endpoints: the plant's first, then agent i's, or the one
    NSB process's (`controller.kind = "nsb"` with the central estimate); with rounds on
    clocks, vehicle i's after them (the plant's is then nobody's, and nobody connects to
    it)."""
    net = scn.network
    controllers = 1 if scn.control.nsb_process else scn.vehicles
    vehicles = scn.vehicles if net.timing == "clock" else 0
    return [f"tcp/{net.host}:{net.port + k}" for k in range(controllers + vehicles + 1)]


def vehicle_endpoint(scn: Scenario, i: int) -> int:
    """Vehicle i's index in `endpoints`, as `zenoh_config` takes it."""
    return 1 + scn.vehicles + i


def user(scn: Scenario, own: int | None) -> str:
    """The secure-mode user of the process `own` (as in `zenoh_config`)."""
    if own is None:
        return "observer"
    if own == 0:
        return "plant"
    if own > scn.vehicles:
        return vehicle_user(own - 1 - scn.vehicles)
    return NSB_USER if scn.control.nsb_process else agent_user(own - 1)


def zenoh_config(
    scn: Scenario,
    own: int | None,
    mode: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    as_user: str | None = None,
) -> ZenohConfig:
    """The session of one process: `own` is its index in `endpoints` (0 the plant,
    1 + i agent i, 1 the NSB process) or None for a process that only watches (logger,
    launcher, tests). `as_user`: the secure-mode user where it is not own's (the
    operator's)."""
    net = scn.network
    mode = mode or net.mode
    if mode == "client":
        cfg = ZenohConfig("client", listen=list(listen or []), connect=list(connect or net.connect))
        if scn.security.enabled:
            name = as_user or user(scn, own)
            cfg.user, cfg.password = name, read_credentials(scn.security.credentials)[name]
        if scn.security.tls:
            cfg.tls_ca = scn.security.tls_ca
        return cfg
    eps = endpoints(scn)
    mine = [eps[own]] if own is not None else [f"tcp/{net.host}:0"]
    listen = list(listen or mine)
    listened = eps[1:] if net.timing == "clock" else eps
    connect = list(connect or [e for e in listened if e not in listen] + net.connect)
    return ZenohConfig("peer", listen=listen, connect=connect)


def router_config(scn: Scenario | None, listen: list[str], connect: list[str]) -> ZenohConfig:
    """A router; for a scenario in secure mode, with its credentials and access control."""
    cfg = ZenohConfig("router", listen=listen, connect=connect)
    if scn is not None and scn.security.enabled:
        cfg.users_file = scn.security.credentials
        cfg.access_control = fleet_acl(scn.run.fleet, scn.vehicles)
    if scn is not None and scn.security.tls:
        sec = scn.security
        for name, value in (
            ("tls_certificate", sec.tls_certificate),
            ("tls_private_key", sec.tls_private_key),
        ):
            if not value or not Path(value).is_file():
                raise ValueError(f"security.{name}: the router needs its file, got {value!r}")
        cfg.tls_ca, cfg.tls_certificate, cfg.tls_private_key = (
            sec.tls_ca,
            sec.tls_certificate,
            sec.tls_private_key,
        )
    return cfg


def clock_rounds(scn: Scenario, speed: float, offset: float = 0.0) -> ClockRounds | None:
    """Rounds on clocks at `speed`, on this process's clock shifted by `offset` s; None
    where the plant starts the steps (network.timing)."""
    net = scn.network
    if net.timing != "clock":
        return None
    period = scn.horizon.dt / speed
    return ClockRounds(period, net.realtime_fraction, net.clock_lead, Clock(offset))


def agent_timing(
    scn: Scenario, realtime: bool, speed: float = 1.0, clock_offset: float = 0.0
) -> AgentTiming:
    """How an agent waits: a long lockstep timeout, or a fraction of the scaled step;
    with rounds on clocks, until each step's deadline on its clock."""
    net, dt = scn.network, scn.horizon.dt
    rounds = clock_rounds(scn, speed, clock_offset) if realtime else None
    return AgentTiming(
        realtime=realtime,
        barrier_timeout=net.realtime_fraction * dt / speed if realtime else net.lockstep_timeout,
        startup_timeout=net.startup_timeout,
        time_scale=1.0 / speed,
        plant_timeout=net.plant_timeout,
        silent_rounds=net.silent_rounds,
        rounds=rounds,
        clock=rounds.clock if rounds else Clock(),
    )


def link_emulation(scn: Scenario) -> LinkEmulation | None:
    """The scenario's emulated ADMM links, or None when every link is perfect."""
    if not scn.links.active:
        return None
    budget = scn.network.realtime_fraction * scn.horizon.dt
    return LinkEmulation(scn.links.link, scn.links.seed, budget, scn.horizon.dt)


def node_options(
    scn: Scenario,
    bus: Bus,
    steps: int,
    timing: AgentTiming,
    gate: AbstractContextManager | None = None,
    hello: Hello | None = None,
) -> NodeOptions:
    """What a controller node of the scenario runs with (agents.node_options): the one
    way the agents and the NSB nodes, as processes and in process, are given it."""
    return NodeOptions(
        bus, scn.run.fleet, steps, scn.run.s_init, scn.state_size, timing, gate, hello
    )


def run_scenario_agent(
    scn: Scenario,
    core: AgentCore,
    bus: Bus,
    steps: int,
    timing: AgentTiming,
    gate: AbstractContextManager | None = None,
    hello: Hello | None = None,
) -> int:
    """agents.process.run_agent for `core`, with the rest of its arguments from the
    scenario: the one way both the agent process and the in-process run start one
    (the process with its `hello`, net.hello)."""
    return run_agent(
        core,
        node_options(scn, bus, steps, timing, gate, hello),
        link_emulation(scn),
        encoding=scn.network.encoding,
        liar=liars(scn.faults, scn.admm.rho).get(core.agent),
        starting=starting_plans(scn),
    )
