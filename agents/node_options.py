"""What every controller node on the bus is run with, whatever it computes: the agent
(agents.process) and the NSB nodes (agents.nsb_process) take one `NodeOptions`, and
`ControllerNode` keeps its values where their shells read them."""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field

from net.bus import Bus
from net.clock import Clock, ClockRounds
from net.hello import Hello
from net.node import Node


@dataclass(frozen=True)
class AgentTiming:
    """How long the shell waits, by mode: lockstep waits (long) for every packet;
    real time waits a fraction of the (scaled) step and acts on the newest state."""

    realtime: bool
    barrier_timeout: float  # s of wall clock per ADMM round
    startup_timeout: float  # s to wait for the plant and the neighbours
    time_scale: float = 1.0  # wall seconds per simulated second (real time)
    plant_timeout: float = 0.0  # s to wait for a plant that went away (real time; 0: none)
    silent_rounds: int = 20  # missed rounds in a row after which a neighbour is dead
    # Rounds on clocks (network.timing = "clock"): the state comes from vehicle i's own
    # process, the epoch is agreed with the fleet, and every round's deadline is on the
    # clock; None: the plant starts the steps.
    rounds: ClockRounds | None = None
    clock: Clock = field(default_factory=Clock)  # what stamps the packets


@dataclass(frozen=True)
class NodeOptions:
    """The run a controller node takes part in (sim.fleet.netcfg.node_options fills it
    from the scenario).

    `gate` is held while the core computes: nodes sharing one process (and one
    interpreter lock) take turns, so each one's compute time is its own. With `hello`
    the node announces itself and checks the fleet before its rounds (net.hello):
    before it declares anything else, and again once its peers are up."""

    bus: Bus
    fleet: str
    steps: int  # the plant's steps: the node leaves after the last
    s_init: float  # the path parameter at step 0
    n_x: int  # entries of a vehicle's state, as the plant sends it
    timing: AgentTiming
    gate: AbstractContextManager | None = None
    hello: Hello | None = None


class ControllerNode(Node):
    """A node that commands vehicles: the options as the attributes its shell reads."""

    def __init__(self, options: NodeOptions) -> None:
        self.bus, self.fleet, self.steps = options.bus, options.fleet, options.steps
        self.s_init, self.timing, self.hello = options.s_init, options.timing, options.hello
        self.gate = options.gate or nullcontext()
