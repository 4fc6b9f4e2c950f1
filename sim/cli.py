"""`flotilla`: one command line, one subcommand per process or job."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from net.hello import HandshakeError
from sim.preflight import StartupError
from sim.scenario import ScenarioError, load
from sim.watch import strict_json


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a shipped scenario (marine, unicycle, ...) or a TOML file")
    _overrides_arg(
        p, "override one scenario value, dotted key in TOML syntax (e.g. horizon.dt=0.5)"
    )


def _overrides_arg(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"{what}; repeatable",
    )


def _mode_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--lockstep",
        action="store_true",
        help="synchronous rounds, as fast as the machines allow (the default)",
    )
    g.add_argument(
        "--realtime",
        action="store_true",
        help="steps on the wall clock, scaled by --speed; late packets are lost",
    )
    p.add_argument(
        "--speed",
        type=float,
        help="with --realtime: simulated seconds per wall-clock second (default 1)",
    )
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")


def _clock_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--clock-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="with network.timing = 'clock': run this process's clock S seconds ahead "
        "(negative: behind), to see what offsets between clocks do (default 0)",
    )


def _net_args(p: argparse.ArgumentParser) -> None:
    """--mode, --connect and --listen, the same for every process."""
    p.add_argument(
        "--mode",
        choices=("peer", "client"),
        help="Zenoh mode (default: the scenario's network.mode)",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.2:7447 (default: every "
        "process of the fleet); repeatable",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7448 (default: the "
        "process's own, from the scenario); repeatable",
    )


def _bind_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--bind",
        metavar="ADDRESS",
        help="where the web viewer's data stream listens (default 127.0.0.1; 0.0.0.0 for "
        "every interface, refused in secure mode: the stream has no authentication)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flotilla",
        description="Distributed spline-based MPC for formation path-following.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "simulate",
        help="run all agents and the plant in one process (the reference run)",
        description="Run every agent's controller and the plant in one process, in lockstep; "
        "print a summary table and write summary.json, timeseries.npz and figures.",
    )
    _scenario_args(p)
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--out", type=Path, help="folder for summary.json, timeseries.npz, PNGs")
    p.add_argument(
        "--centralized",
        action="store_true",
        help="solve the centralised problem (15) instead of distributed ADMM",
    )
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="also write a Rerun recording")

    p = sub.add_parser(
        "compare",
        help="run the distributed MPC and the baselines on one scenario; one report",
        description="Run the distributed spline MPC and, with --with, the centralised MPC, "
        "the collocation baseline and the NSB/LOS controller on the same scenario, seed and "
        "plant (in process), and write report.md, report.html (figures inline), "
        "results.csv and the figures to --out.",
    )
    _scenario_args(p)
    p.add_argument(
        "--with",
        dest="with_",
        default="nsb,central,collocation",
        help="comma-separated baselines besides the distributed MPC "
        "(nsb, central, collocation; default: all)",
    )
    p.add_argument("--out", type=Path, required=True, help="folder for the report")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument(
        "--form-threshold",
        type=float,
        default=1.0,
        help="m: formed once the largest path error stays below this (default 1)",
    )

    p = sub.add_parser(
        "agent",
        help="one agent's controller as its own process, over Zenoh",
        description="Run agent I: subscribe to its state and its neighbours' packets, solve "
        "its local problem every step, publish its command and ADMM packets. With "
        "controller.kind = nsb and controller.estimate = neighbours it runs vehicle I's "
        "NSB/LOS law instead, from its neighbours' points and path parameters.",
    )
    _scenario_args(p)
    p.add_argument("--id", type=int, required=True, help="the agent's index, 0 .. N-1")
    _mode_args(p)
    _clock_args(p)
    _net_args(p)

    p = sub.add_parser(
        "vehicle",
        help="one vehicle as its own process, on its own clock (network.timing = 'clock')",
        description="Run vehicle I with no plant: from the epoch agreed with the fleet, "
        "publish its state at the start of every step, fly agent I's command (or its last "
        "plan when the command is late), publish what it executed for `flotilla record`. "
        "The scenario's vehicle module simulates it, or --replay plays a recorded run.",
    )
    _scenario_args(p)
    p.add_argument("--id", type=int, required=True, help="the vehicle's index, 0 .. N-1")
    _mode_args(p)
    _clock_args(p)
    _net_args(p)
    p.add_argument("--out", type=Path, help="folder for its journal (vehicle-I/journal.msgpack)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="go on from the journal this vehicle's process left in --out",
    )
    p.add_argument(
        "--replay",
        type=Path,
        metavar="JOURNAL",
        help="play vehicle I of a recorded run (a journal.msgpack) instead of simulating it",
    )

    p = sub.add_parser(
        "nsb",
        help="the central NSB/LOS controller as its own process, over Zenoh",
        description="Run the NSB controller with LOS guidance (controller.kind = 'nsb'): "
        "gather every vehicle's state from the plant, publish every vehicle's command.",
    )
    _scenario_args(p)
    _mode_args(p)
    _net_args(p)

    p = sub.add_parser(
        "plant",
        help="the plant simulator process: physics and autopilots of every vehicle",
        description="Publish every vehicle's state, collect the agents' commands, integrate "
        "the physics; with --out write summary.json, timeseries.npz and figures at the end.",
    )
    _scenario_args(p)
    _mode_args(p)
    _net_args(p)
    p.add_argument("--out", type=Path, help="folder for the run's files")
    p.add_argument("--report", type=Path, help="write the plant's timing report (JSON) here")
    p.add_argument(
        "--resume",
        action="store_true",
        help="real time: go on from the journal a plant that died left in --out",
    )

    p = sub.add_parser(
        "record",
        help="the observer of a fleet without a plant: its run's files from the traces",
        description="Gather every vehicle's trace (what it executed, step by step, from "
        "`flotilla vehicle`) and the agents' metrics into the files the plant writes: "
        "summary.json, timeseries.npz and figures in --out, the plant's report with "
        "--report. It ends when every vehicle traced the last step of --duration; on "
        "Ctrl-C, SIGTERM or when no trace came for network.startup_timeout seconds it "
        "writes the steps traced, marked incomplete. It takes the fleet's scenario and "
        "mode arguments, as the logger does.",
    )
    _scenario_args(p)
    _mode_args(p)
    p.add_argument("--out", type=Path, required=True, help="folder for the run's files")
    p.add_argument("--report", type=Path, help="write the plant's report (JSON) here")
    _net_args(p)

    p = sub.add_parser(
        "report",
        help="rebuild a run's outputs from the journal in its folder",
        description="Rebuild summary.json, timeseries.npz and the figures of a run from the "
        "journal its plant kept in DIR (real time with --out): for a run that was stopped, "
        "the steps it did, its summary marked incomplete with the reason.",
    )
    p.add_argument("dir", type=Path, help="the run's folder, the plant's --out")

    p = sub.add_parser(
        "router",
        help="a Zenoh router, for fleets spread over machines",
        description="Run a Zenoh router until interrupted; agents and plant connect to it "
        "as clients (--mode client --connect tcp/HOST:PORT).",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on (default tcp/0.0.0.0:7447); repeatable",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="another site's router to link to, e.g. tcp/10.1.0.1:7447; repeatable",
    )
    p.add_argument(
        "--scenario",
        help="a fleet's scenario: in secure mode the router enforces its credentials and "
        "access control",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one value of --scenario; repeatable",
    )

    p = sub.add_parser(
        "credentials",
        help="write a credentials file for a fleet's secure mode",
        description="Write user:password lines with fresh random passwords for the plant, "
        "every agent, every vehicle process, the NSB process, the observer role (logger, "
        "launcher, record) and the operator; with --tls, also the "
        "fleet's certificate authority and the router's certificate.",
    )
    _scenario_args(p)
    p.add_argument("--out", type=Path, help="the credentials file to write (mode 0600)")
    p.add_argument(
        "--tls",
        type=Path,
        metavar="DIR",
        help="also make a CA and the router's TLS certificate in DIR (needs openssl)",
    )
    p.add_argument(
        "--host",
        action="append",
        metavar="NAME",
        help="a name or address clients use to reach the router, for its certificate "
        "(default localhost and 127.0.0.1); repeatable",
    )
    p.add_argument(
        "--force", action="store_true", help="replace files that exist (default: refuse)"
    )

    p = sub.add_parser(
        "launch",
        help="the plant and every agent as separate OS processes",
        description="Spawn the plant and every agent as separate processes that meet over "
        "Zenoh; stream their logs, stop them all at the end, on Ctrl-C or when one dies.",
    )
    _scenario_args(p)
    _mode_args(p)
    p.add_argument("--out", type=Path, help="folder for the run's files (default runs/NAME)")
    p.add_argument("--report", type=Path, help="write the plant's timing report (JSON) here")
    p.add_argument(
        "--web",
        action="store_true",
        help="also start a logger that serves the Rerun web viewer; it prints the URL",
    )
    _bind_arg(p)
    p.add_argument(
        "--save", type=Path, metavar="FILE.rrd", help="also start a logger that writes a recording"
    )
    p.add_argument(
        "--vehicles",
        action="store_true",
        help="no plant: one `flotilla vehicle` process per vehicle, rounds on clocks "
        "(network.timing = 'clock', real time), and `flotilla record` writing the run's files",
    )
    p.add_argument(
        "--clock-spread",
        type=float,
        default=0.0,
        metavar="S",
        help="with --vehicles: offset the processes' clocks evenly over [-S, S] seconds",
    )

    p = sub.add_parser(
        "chaos",
        help="a long real-time fleet run with seeded faults, and whether it recovered",
        description="Start the plant and every agent as processes, inject agent kills and "
        "restarts, SIGSTOP hangs, lossy link spells, a plant restart and a value fault at "
        "times drawn from --seed, and write DIR/report.json: every fault and when the "
        "fleet was back in formation, each process's resident memory, the journal's steps. "
        "Exits non-zero if any criterion fails.",
    )
    _scenario_args(p)
    p.add_argument("--duration", type=float, required=True, help="simulated seconds")
    p.add_argument("--seed", type=int, default=0, help="the faults' schedule (default 0)")
    p.add_argument("--out", type=Path, required=True, help="folder for the run and report")
    p.add_argument("--speed", type=float, default=20.0, help="real-time speed factor (default 20)")

    p = sub.add_parser(
        "logger",
        help="watch a fleet over Zenoh and log its run to Rerun",
        description="Subscribe to a fleet's states, plans and metrics and log every step to "
        "Rerun: live in a web or native viewer, to a viewer already running, or to a file. "
        "The fleet does not wait for it. It ends when the plant has gone, or on Ctrl-C. "
        "It takes the other processes' scenario and mode arguments; --duration sets the "
        "stretch of path drawn.",
    )
    _scenario_args(p)
    _mode_args(p)
    p.add_argument("--web", action="store_true", help="serve the web viewer and print its URL")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (default 9090)")
    p.add_argument(
        "--grpc-port", type=int, default=9877, help="the web viewer's data port (default 9877)"
    )
    _bind_arg(p)
    p.add_argument("--spawn", action="store_true", help="spawn the native viewer (port 9876)")
    p.add_argument(
        "--viewer",
        metavar="URL",
        help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="write a recording")
    _net_args(p)
    # The logger's spelling before --connect meant the Zenoh endpoint here as everywhere.
    for old in ("connect", "listen"):
        p.add_argument(f"--zenoh-{old}", dest=old, action="append", help=argparse.SUPPRESS)

    from sim.watch import top

    top.add_parser(sub, _scenario_args, _net_args)
    from sim.fleet import mission

    mission.add_parser(sub, _scenario_args, _net_args)

    p = sub.add_parser(
        "compose",
        help="write the docker compose file of a fleet",
        description="Write the docker compose file of a scenario's fleet: a Zenoh router, "
        "the plant, every agent and the logger, each a service of the project's image.",
    )
    p.add_argument("scenario", help="a shipped scenario or a TOML file (mounted into the services)")
    _overrides_arg(p, "override one scenario value in every service")
    p.add_argument("--agents", type=int, help="number of agent services (default: the scenario's)")
    p.add_argument("--speed", type=float, default=10.0, help="real-time speed factor (default 10)")
    p.add_argument(
        "--vehicles",
        action="store_true",
        help="no plant: one vehicle service per vehicle on synchronised clocks "
        "(network.timing = clock) and `flotilla record` for the run's files, as "
        "docker-compose.vehicles.yml",
    )
    p.add_argument("--out", type=Path, help="write here instead of to stdout")

    p = sub.add_parser(
        "experiment",
        help="a sweep over scenario values, every run a multi-process fleet",
        description="Run a sweep file (sim/sweeps/*.toml): a base scenario and a grid or list "
        "of --set overrides, every run through `flotilla launch` with its own ports and fleet "
        "prefix. Write results.csv (bytes per packet and per second per link, round latency, "
        "solve time, path-error RMS, consensus spread, missed deadlines, packets lost), PNG "
        "plots and report.md.",
    )
    p.add_argument("sweep", help="a shipped sweep (loss, delay, rate, scale, ...) or a TOML file")
    p.add_argument("--out", type=Path, help="folder for the runs and results (default runs/NAME)")
    p.add_argument("--jobs", type=int, default=1, help="runs at a time (default 1)")
    p.add_argument(
        "--remeasure",
        action="store_true",
        help="run nothing: measure the runs already in --out again and rewrite the results",
    )

    p = sub.add_parser(
        "netns",
        help="a lockstep run with every process in its own network namespace (root)",
        description="Put a Zenoh router, the plant and every agent each in its own Linux "
        "network namespace, joined by veth pairs to a bridge in the router's, with a tbf rate "
        "limit on every agent's link; run the scenario across them in lockstep, in client mode "
        "through the router; delete the namespaces at the end. Needs root and iproute2.",
    )
    _scenario_args(p)
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--out", type=Path, help="folder for the run's files (default runs/NAME-netns)")
    p.add_argument("--rate", default="1mbit", help="tbf rate of each agent's link (default 1mbit)")
    p.add_argument("--tag", help="namespaces are named fl-TAG-HOST (default: the process id)")

    p = sub.add_parser(
        "bench", help="benchmarks that print figures", description="Benchmarks that print figures."
    )
    bsub = p.add_subparsers(dest="bench", required=True, metavar="BENCH")

    def bench(name: str, help: str, description: str) -> argparse.ArgumentParser:
        b = bsub.add_parser(name, help=help, description=description)
        _scenario_args(b)
        b.add_argument("--steps", type=int, default=200, help="steps (default 200)")
        b.add_argument("--json", action="store_true", help="print one JSON object")
        return b

    bench(
        "solve",
        "per-agent local-solve time over warm-started closed-loop steps",
        "Time every agent's local solve (25) over N warm-started closed-loop steps of the "
        "in-process run (the initialisation rounds at t = 0 excluded).",
    )
    bench(
        "rounds",
        "per-step wall time of a lockstep run over Zenoh",
        "Launch a lockstep run over Zenoh and split its per-step wall time into the solves "
        "and everything else (messages, barrier, plant); add up every process's CPU time "
        "in a step, and the least step time the cores allow.",
    )
    b = bench(
        "logger",
        "run time of a lockstep launch with and without a logger",
        "Launch the same lockstep run over Zenoh without and with a logger writing a "
        "recording, alternately, and compare the plants' run times.",
    )
    b.add_argument("--repeat", type=int, default=3, help="runs of each kind (default 3)")
    b = bsub.add_parser(
        "wire",
        help="CPU time and latency of a bare message over the fleet's Zenoh bus",
        description="Ping-pong a packet of an ADMM packet's size between two processes over "
        "the fleet's Zenoh bus, each handing every delivery to its main thread as the "
        "shells do, and print the CPU time per message (both ends, every thread) and the "
        "one-way latency: the least that `bench rounds` can measure per message here.",
    )
    b.add_argument("--rounds", type=int, default=2000, help="round trips (default 2000)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def _steps(scn, duration: float | None) -> int:
    """The steps of --duration (default: run.duration, which the loader checked)."""
    dt = scn.horizon.dt
    if duration is None:
        return round(scn.run.duration / dt)
    if not (math.isfinite(duration) and duration > 0):
        raise StartupError(
            f"--duration {duration:g}: not a positive number of seconds",
            f"give --duration {dt:g} or more",
        )
    steps = round(duration / dt)
    if steps < 1:
        raise StartupError(
            f"--duration {duration:g} s is shorter than one step of {dt:g} s (horizon.dt)",
            f"give --duration {dt:g} or more",
        )
    return steps


def _speed(args: argparse.Namespace) -> float:
    """--speed, which only real time has: lockstep goes as fast as the machines allow."""
    if args.speed is None:
        return 1.0
    if not args.realtime:
        raise StartupError(
            f"--speed {args.speed:g} without --realtime: a lockstep run goes as fast as "
            "the machines allow",
            "add --realtime, or drop --speed",
        )
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise StartupError(f"--speed {args.speed:g}: not a positive factor", "give e.g. --speed 10")
    return args.speed


def _stream_bind(scn, bind: str | None) -> str:
    """Where the logger's data stream listens: loopback unless asked, and only there in
    secure mode, where nothing else of the fleet is open to a process without a
    password."""
    from sim.watch.logger import loopback

    if bind is None:
        return "127.0.0.1"
    if scn.security.enabled and not loopback(bind):
        raise StartupError(
            f"--bind {bind}: the Rerun data stream has no authentication, so in secure mode "
            "it serves this machine only",
            "drop --bind, and watch from elsewhere through an SSH tunnel "
            "(ssh -L 9090:127.0.0.1:9090 -L 9877:127.0.0.1:9877 HOST)",
        )
    return bind


def _verdict_status(summary: dict | None) -> int:
    """The exit status of a finished run: non-zero when its verdict is `diverged`."""
    from sim.watch.verdict import DIVERGED

    if summary and summary["status"] == "diverged":
        print("flotilla: the run diverged (summary.json names the rule)", file=sys.stderr)
        return DIVERGED
    return 0


def _logging() -> None:
    import logging

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stdout)


def _bus(scn, own: int | None, args: argparse.Namespace):
    from sim import preflight
    from sim.fleet.netcfg import zenoh_config

    try:
        cfg = zenoh_config(scn, own, args.mode, args.listen, args.connect)
    except ValueError as e:
        raise ScenarioError(f"network: {e}") from None
    settings = preflight.Settings.of(scn, args.listen, args.connect)
    clocked = scn.vehicles if scn.network.timing == "clock" else 0
    who = preflight.owner(own, scn.control.nsb_process, clocked)
    return preflight.open_bus(cfg, settings, who)


def cmd_agent(args: argparse.Namespace) -> int:
    from agents.process import make_core
    from sim.fleet.handshake import hello
    from sim.fleet.netcfg import agent_timing, node_options, run_scenario_agent

    scn = load(args.scenario, args.overrides)
    if scn.control.nsb_process:
        raise ScenarioError(
            "controller.kind = 'nsb' with controller.estimate = 'central': no agents run; "
            "the NSB process (`flotilla nsb`) commands every vehicle"
        )
    if scn.control.kind == "nsb" and scn.network.timing == "clock":
        raise ScenarioError(
            "controller.kind = 'nsb': its agents take their states from the plant; "
            "give network.timing = 'plant'"
        )
    if not 0 <= args.id < scn.vehicles:
        raise ScenarioError(f"--id: must lie in 0 .. {scn.vehicles - 1}, got {args.id}")
    steps = _steps(scn, args.duration)
    if scn.network.timing == "clock" and not args.realtime:
        raise StartupError(
            "network.timing = 'clock': every process runs on its clock, so the agent too",
            "add --realtime (and the fleet's --speed)",
        )
    realtime = bool(args.realtime)
    speed = _speed(args)
    timing = agent_timing(scn, realtime, speed, args.clock_offset)
    me = hello(scn, "agent", args.id, realtime, speed, steps * scn.horizon.dt)
    _logging()
    bus = _bus(scn, 1 + args.id, args)
    try:
        if scn.control.kind == "nsb":  # the distributed variant: vehicle i's NSB law
            from agents.nsb_process import run_nsb_agent
            from sim.fleet.nsb import make_nsb

            options = node_options(scn, bus, steps, timing, hello=me)
            return run_nsb_agent(make_nsb(scn), args.id, options)
        core = make_core(scn.controller, args.id)
        return run_scenario_agent(scn, core, bus, steps, timing, hello=me)
    finally:
        bus.close()


def cmd_vehicle(args: argparse.Namespace) -> int:
    import signal

    from sim.fleet.handshake import hello
    from sim.fleet.netcfg import clock_rounds, vehicle_endpoint
    from sim.onboard.process import run_vehicle
    from sim.plant.process import STOPPED, StoppedError

    scn = load(args.scenario, args.overrides)
    if scn.network.timing != "clock":
        raise ScenarioError(
            f"network.timing = {scn.network.timing!r}: the plant simulates every vehicle; "
            "a vehicle process needs --set network.timing=clock"
        )
    if scn.control.kind == "nsb":
        raise ScenarioError("controller.kind = 'nsb': the NSB process needs the plant")
    if not 0 <= args.id < scn.vehicles:
        raise ScenarioError(f"--id: must lie in 0 .. {scn.vehicles - 1}, got {args.id}")
    if args.lockstep:
        raise StartupError("a vehicle process runs on its clock", "drop --lockstep")
    args.realtime = True
    speed = _speed(args)
    steps = _steps(scn, args.duration)
    rounds = clock_rounds(scn, speed, args.clock_offset)
    vehicle = _onboard(scn, args.id, args.replay)
    me = hello(scn, "vehicle", args.id, True, speed, steps * scn.horizon.dt)
    _logging()
    bus = _bus(scn, vehicle_endpoint(scn, args.id), args)

    def stop(signum: int, frame) -> None:
        signal.signal(signum, signal.SIG_IGN)
        raise StoppedError(f"stopped by {signal.Signals(signum).name}")

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    try:
        return run_vehicle(scn, vehicle, args.id, bus, steps, rounds, args.out, args.resume, me)
    except StoppedError as e:  # every step done is in the journal already
        print(f"flotilla vehicle {args.id}: {e}")
        return STOPPED
    finally:
        bus.close()


def _onboard(scn, i: int, replay: Path | None):
    """The vehicle the process stands for: simulated, or a recorded run played back."""
    from sim.onboard.simulated import SimulatedVehicle

    simulated = SimulatedVehicle(scn, i)
    if replay is None:
        return simulated
    from sim.onboard.replay import ReplayedVehicle

    try:
        return ReplayedVehicle(replay, i, simulated.X[0])
    except (OSError, ValueError) as e:
        raise StartupError(
            f"--replay {replay}: {e}", "give a journal.msgpack of this scenario"
        ) from None


def cmd_nsb(args: argparse.Namespace) -> int:
    from agents.nsb_process import ROLE, run_nsb
    from sim.fleet.handshake import hello
    from sim.fleet.netcfg import agent_timing, node_options
    from sim.fleet.nsb import make_nsb

    scn = load(args.scenario, args.overrides)
    if scn.control.kind != "nsb":
        raise ScenarioError(
            f"controller.kind = {scn.control.kind!r}: the agents command the vehicles; "
            "give --set controller.kind=nsb"
        )
    if scn.control.estimate != "central":
        raise ScenarioError(
            f"controller.estimate = {scn.control.estimate!r}: the NSB process gathers every "
            "position (central); with the estimate from neighbours each vehicle's agent "
            "runs the law (`flotilla agent --id I`, or `flotilla launch`)"
        )
    steps = _steps(scn, args.duration)
    realtime = bool(args.realtime)
    speed = _speed(args)
    me = hello(scn, ROLE, 0, realtime, speed, steps * scn.horizon.dt)
    _logging()
    bus = _bus(scn, 1, args)
    try:
        options = node_options(scn, bus, steps, agent_timing(scn, realtime, speed), hello=me)
        return run_nsb(make_nsb(scn), options)
    finally:
        bus.close()


def cmd_plant(args: argparse.Namespace) -> int:
    import signal

    from sim.fleet.handshake import hello
    from sim.plant.process import STOPPED, StoppedError, plant_timing, run_plant
    from sim.watch.summary import table

    scn = load(args.scenario, args.overrides)
    steps = _steps(scn, args.duration)
    speed = _speed(args)
    timing = plant_timing(scn, bool(args.realtime), speed, args.resume)
    me = hello(scn, "plant", 0, bool(args.realtime), speed, steps * scn.horizon.dt)
    _logging()
    bus = _bus(scn, 0, args)

    def stop(signum: int, frame) -> None:
        # Once: the outputs of the steps done are being written when a second one comes.
        signal.signal(signum, signal.SIG_IGN)
        raise StoppedError(f"stopped by {signal.Signals(signum).name}")

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    try:
        status, report = run_plant(scn, bus, steps, timing, args.out, hello=me)
    except StoppedError as e:  # before the first step or after the last: nothing to write
        print(f"flotilla plant: {e}")
        return STOPPED
    finally:
        bus.close()
    if report.summary:
        print(table(report.summary))
        missed = sum(len(m) for m in report.missed)
        steps_ms = np.asarray(report.step_ms)
        if len(steps_ms):
            print(
                f"plant: period median {np.median(steps_ms):.3f} ms, wall "
                f"{steps_ms.sum() / 1e3:.3f} s for {len(report.missed)} steps, missed command "
                f"deadlines {missed}, dropped packets {sum(report.dropped.values())}"
            )
    if args.report:
        from sim.watch.output import write_plant_report

        write_plant_report(args.report, report, scn.vehicles)
    return status or _verdict_status(report.summary)


def cmd_record(args: argparse.Namespace) -> int:
    import signal
    import threading

    from sim import preflight
    from sim.fleet.netcfg import zenoh_config
    from sim.watch.record import observe
    from sim.watch.summary import table

    scn = load(args.scenario, args.overrides)
    steps = _steps(scn, args.duration)
    try:
        cfg = zenoh_config(scn, None, args.mode, args.listen, args.connect)
    except ValueError as e:
        raise ScenarioError(f"network: {e}") from None
    _logging()
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    settings = preflight.Settings.of(scn, args.listen, args.connect)
    bus = preflight.open_bus(cfg, settings, "the observer")
    try:
        status, summary = observe(scn, bus, steps, args.out, stop, args.report)
    finally:
        bus.close()
    if summary:
        print(table(summary))
    return status or _verdict_status(summary)


def cmd_router(args: argparse.Namespace) -> int:
    import signal
    import threading

    import zenoh

    from net.session import open_session
    from sim.fleet.netcfg import router_config
    from sim.preflight import Settings, check_listen

    scn = load(args.scenario, args.overrides) if args.scenario else None
    tls = scn is not None and scn.security.tls
    listen = args.listen or [f"{'tls' if tls else 'tcp'}/0.0.0.0:7447"]
    try:
        cfg = router_config(scn, listen, args.connect or [])
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    check_listen(cfg, Settings(listen="--listen"), "the router")
    try:
        session = open_session(cfg)
    except zenoh.ZError as e:
        raise StartupError(
            f"the router cannot open on {', '.join(listen)}: {str(e).splitlines()[0]}",
            "check --listen and --connect",
        ) from None
    links = f", linked to {', '.join(args.connect)}" if args.connect else ""
    secure = f", secure mode for fleet {scn.run.fleet!r}" if scn and scn.security.enabled else ""
    secure += ", TLS" if tls else ""
    print(f"flotilla router: listening on {', '.join(listen)}{links}{secure}", flush=True)
    done = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: done.set())
    done.wait()
    session.close()
    return 0


def _cli_args(args: argparse.Namespace, steps_duration: float) -> list[str]:
    out = [args.scenario]
    for o in args.overrides:
        out += ["--set", o]
    out += ["--realtime", "--speed", str(args.speed)] if args.realtime else ["--lockstep"]
    out += ["--duration", repr(steps_duration)]
    return out


def cmd_credentials(args: argparse.Namespace) -> int:
    import os

    from net.security import new_credentials
    from net.tls import new_tls, tls_files

    # The files need not exist yet: the scenario is read for its fleet size only.
    scn = load(args.scenario, [*args.overrides, "security.enabled=false", "security.tls_ca="])
    if not args.out and not args.tls:
        print("flotilla: error: nothing to write: give --out, --tls or both", file=sys.stderr)
        return 2
    # Replacing a fleet's passwords or keys locks out every machine that has the old
    # ones: only when asked, and before anything is written.
    existing = [
        p for p in [args.out, *(tls_files(args.tls) if args.tls else [])] if p and p.exists()
    ]
    if existing and not args.force:
        raise StartupError(
            f"{existing[0]} exists; writing would replace the fleet's secrets",
            "give another --out or --tls, or --force to replace them",
        )
    if args.out:
        args.out.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        args.out.unlink(missing_ok=True)  # so that the new file is created with its mode
        fd = os.open(args.out, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(new_credentials(scn.vehicles))
        print(f"wrote {args.out}: plant, agent-0 .. agent-{scn.vehicles - 1}, nsb, observer")
    if args.tls:
        try:
            files = new_tls(args.tls, args.host or ["localhost", "127.0.0.1"])
        except (RuntimeError, ValueError) as e:
            print(f"flotilla: error: --tls: {e}", file=sys.stderr)
            return 2
        print(
            f"wrote {args.tls}: CA {files.ca.name} (for every process), router certificate "
            f"{files.certificate.name} and key {files.private_key.name}, CA key ca.key "
            "(keep it offline)"
        )
    return 0


def cmd_launch(args: argparse.Namespace) -> int:
    from sim.fleet.launch import default_out, launch
    from sim.preflight import check_fleet
    from sim.watch.logger import Sinks, check_ports

    if args.vehicles:
        if args.lockstep:
            raise StartupError("--vehicles runs every process on its clock", "drop --lockstep")
        args.realtime = True
        args.overrides = [*args.overrides, "network.timing=clock"]
    elif args.clock_spread:
        raise StartupError("--clock-spread offsets the clocks of --vehicles", "add --vehicles")
    scn = load(args.scenario, args.overrides)
    steps = _steps(scn, args.duration)
    args.speed = _speed(args)
    stream = _stream_bind(scn, args.bind)
    # Before any process starts: the logger's ports, then every process's session.
    check_ports(Sinks(web=args.web, bind=stream), launched=True)
    check_fleet(scn)
    out = args.out or default_out(scn)
    logger = [
        *(["--web", "--bind", stream] if args.web else []),
        *(["--save", str(args.save)] if args.save else []),
    ]
    extra = {
        "plant": ["--out", str(out), *(["--report", str(args.report)] if args.report else [])],
        "vehicle": ["--out", str(out)],
        "record": ["--out", str(out)],
    }
    return launch(
        scn,
        _cli_args(args, steps * scn.horizon.dt),
        extra,
        logger=logger or None,
        clock_spread=args.clock_spread if args.vehicles else None,
    )


def cmd_chaos(args: argparse.Namespace) -> int:
    from sim.fleet import chaos
    from sim.preflight import check_fleet

    scn = load(args.scenario, args.overrides)
    if scn.links.overrides or scn.faults:
        raise StartupError(
            "the scenario has links.overrides or faults of its own",
            "chaos draws both from --seed: drop them",
        )
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise StartupError(f"--speed {args.speed:g}: not a positive factor", "give e.g. --speed 20")
    steps = _steps(scn, args.duration)
    faults = chaos.schedule(scn, steps * scn.horizon.dt, args.seed, args.speed)
    overrides = [*args.overrides, *chaos.scenario_overrides(faults)]
    scn = load(args.scenario, overrides)
    check_fleet(scn)
    cli_args = [args.scenario, *(a for o in overrides for a in ("--set", o))]
    cli_args += [
        "--realtime",
        "--speed",
        str(args.speed),
        "--duration",
        repr(steps * scn.horizon.dt),
    ]
    report = chaos.run(scn, cli_args, faults, args.out, args.speed, steps)
    for f in report["faults"]:
        back, restart = f["recovered_at"], f["restart_wall_s"]
        if f["sim_start"] is None:  # the plant was done before its time came
            print(f"{f['kind']:5} {f['target']:10} at {f['at']:7.1f} s: not injected")
            continue
        print(
            f"{f['kind']:5} {f['target']:10} at {f['sim_start']:7.1f} s: "
            + (f"back in formation at {back:.1f} s" if back is not None else "never recovered")
            + (f" (restarted in {restart:.2f} wall s)" if restart is not None else "")
        )
    for name, m in report["memory"].items():
        g = m["growth_pct"]
        print(f"memory {name}: " + (f"{g:+.1f} %" if g is not None else "no figure"))
    print(f"journal: {report['journal_steps']} of {report['steps_run']} steps")
    for what, ok in report["criteria"].items():
        print(f"{'PASS' if ok else 'FAIL'}: {what}")
    print(f"wrote {args.out / 'report.json'}")
    return 0 if all(report["criteria"].values()) else 1


def cmd_logger(args: argparse.Namespace) -> int:
    import os
    import signal
    import threading

    # Last in line for the CPU, from the start: on a machine it shares with the fleet,
    # the logger gets only what the fleet leaves idle, so it may fall behind, never the
    # fleet (`bench logger` on two cores: lockstep runs 15-35 % longer without this,
    # 2-12 % with it, most of which a subscriber doing nothing costs too). `flotilla launch`
    # starts the fleet once the logger listens, so it still sees step 0. Before rerun
    # and zenoh start their threads, which inherit it (niceness is per thread on Linux).
    os.nice(19)
    from sim import preflight
    from sim.fleet.netcfg import zenoh_config
    from sim.watch.logger import FleetLogger, Sinks, open_bus, open_recording, run_logger

    scn = load(args.scenario, args.overrides)
    duration = _steps(scn, args.duration) * scn.horizon.dt
    _speed(args)
    sinks = Sinks(
        args.web,
        args.spawn,
        args.viewer,
        args.save,
        args.web_port,
        args.grpc_port,
        _stream_bind(scn, args.bind),
    )
    if not sinks.any():
        print(
            "flotilla: error: logger: say where to log: --web, --spawn, --viewer URL "
            "or --save FILE.rrd",
            file=sys.stderr,
        )
        return 2
    viewers = [e for e in args.connect or [] if e.startswith("rerun")]
    if viewers:
        raise StartupError(
            f"--connect {viewers[0]}: --connect is the Zenoh endpoint, here as for every command",
            f"stream to a running viewer with --viewer {viewers[0]}",
        )
    try:
        cfg = zenoh_config(scn, None, args.mode, args.listen, args.connect)
    except ValueError as e:
        raise ScenarioError(f"network: {e}") from None
    _logging()
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    try:
        rec, url = open_recording(scn, sinks)
    except ValueError as e:
        print(f"flotilla: error: logger: {e}", file=sys.stderr)
        return 2
    if url:
        print(f"flotilla logger: web viewer at {url}", flush=True)
    logger = FleetLogger(scn, rec, duration)
    settings = preflight.Settings.of(scn, args.listen, args.connect)
    bus = preflight.open_bus(cfg, settings, "the logger", opener=open_bus)
    try:
        return run_logger(logger, bus, stop)
    finally:
        # Done, on its own or asked: a stop that comes while the process tears down (the
        # interpreter gives signals back to their default action there) has nothing left
        # to stop, and must not turn a finished logger's exit into a kill.
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)
        bus.close()


def cmd_top(args: argparse.Namespace) -> int:
    from sim.watch.top import main as run_top

    return run_top(args)


def cmd_mission(args: argparse.Namespace) -> int:
    from sim.fleet.mission import main as run_mission

    return run_mission(args)


def cmd_bench_logger(args: argparse.Namespace) -> int:
    import io
    import tempfile

    from sim.fleet.launch import launch

    scn = load(args.scenario, args.overrides)
    if args.steps < 2 or args.repeat < 1:
        raise ScenarioError("--steps: at least 2, --repeat: at least 1")
    args.realtime, args.speed = False, 1.0
    run_s: dict[str, list[float]] = {"without": [], "with": []}
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        for _ in range(args.repeat):
            # Alternately, so that a drift of the machine's load hits both alike.
            for kind, logger in (("without", None), ("with", ["--save", f"{tmp}/run.rrd"])):
                out = io.StringIO()
                status = launch(
                    scn,
                    _cli_args(args, args.steps * scn.horizon.dt),
                    {"plant": ["--report", str(report)]},
                    out=out,
                    logger=logger,
                )
                # A logger that fell by the wayside would make the ratio look good.
                if logger and f"logger: {args.steps} steps logged" not in out.getvalue():
                    status = status or 1
                if status:
                    print(
                        f"flotilla: error: a benchmark run {kind} logger failed ({status}):\n"
                        + out.getvalue()[-2000:],
                        file=sys.stderr,
                    )
                    return status
                run_s[kind].append(float(np.sum(json.loads(report.read_text())["step_ms"])) / 1e3)
    without, with_ = float(np.median(run_s["without"])), float(np.median(run_s["with"]))
    # Each pair ran back to back: their ratio is blind to a slow drift of the machine's
    # speed, which on a shared machine moves single runs by more than a logger does.
    pairs = np.array(run_s["with"]) / np.array(run_s["without"])
    result = {
        "scenario": scn.run.name,
        "steps": args.steps,
        "repeat": args.repeat,
        "run_s_without_logger": run_s["without"],
        "run_s_with_logger": run_s["with"],
        "median_s_without_logger": without,
        "median_s_with_logger": with_,
        "ratio": with_ / without,
        "pair_ratios": pairs.tolist(),
        "pair_ratio_median": float(np.median(pairs)),
    }
    if args.json:
        print(strict_json.dumps(result))
    else:
        print(
            f"{result['scenario']}: lockstep over Zenoh, {args.steps} steps, "
            f"{args.repeat} runs each"
        )
        print(
            f"  run time without logger {without:.3f} s, with logger (--save) {with_:.3f} s, "
            f"ratio {result['ratio']:.3f}; median ratio of back-to-back pairs "
            f"{result['pair_ratio_median']:.3f}"
        )
    return 0


def cmd_bench_rounds(args: argparse.Namespace) -> int:
    import os
    import tempfile

    from sim.fleet.inprocess import run_shells
    from sim.fleet.launch import launch

    scn = load(args.scenario, args.overrides)
    if args.steps < 2:
        raise ScenarioError(f"--steps: must be at least 2, got {args.steps}")
    args.realtime, args.speed = False, 1.0
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        with open(os.devnull, "w") as quiet:
            status = launch(
                scn,
                _cli_args(args, args.steps * scn.horizon.dt),
                {"plant": ["--report", str(report)]},
                out=quiet,
            )
        if status:
            print(f"flotilla: error: the benchmark run failed ({status})", file=sys.stderr)
            return status
        rep = json.loads(report.read_text())
    cores = min(scn.vehicles, os.cpu_count() or 1)
    # Step k's period runs from state k to state k+1; step 0 holds the K_init rounds.
    step = np.asarray(rep["step_ms"][1:])
    # The agents' whole local step (warm start, path fit, solve, relaxation) is the
    # solve part; six agents share the cores, so their work is spread over them.
    solve = np.array([sum(s) / cores for s in rep["compute_ms"][1:-1]])
    overhead = step - solve
    # Where the time goes when the processes outnumber the cores: every process's CPU
    # time, messaging and zenoh's own threads included, over the same steps.
    agent_cpu = np.array(rep["cpu_ms"][1:-1], float)
    cpu = np.asarray(rep["plant_cpu_ms"][1:], float) + agent_cpu.sum(axis=1)
    # A state and a command (its metrics riding on it) per vehicle, and an ADMM packet
    # per directed link.
    messages = 2 * scn.vehicles + 2 * len(scn.edges)
    # The local steps' CPU time, not their wall time: on a loaded machine the wall time
    # also counts what other processes ran, and would hide messaging cost.
    local = np.array(rep["local_cpu_ms"][1:-1], float)
    # What moving a message costs, both ends and zenoh's threads included: the CPU of a
    # step outside the agents' local steps, per message of the step.
    per_message_us = (cpu - local.sum(axis=1)) / messages * 1e3
    # An agent process's CPU a step beyond its local step: its share of the messages.
    agent_overhead = agent_cpu - local
    # The same run in one process over the in-memory bus, start-up excluded alike.
    inproc_s = float(np.sum(run_shells(scn, args.steps).step_ms)) / 1e3
    # What a bare message costs on this machine and binding (sim.experiments.wire): the
    # least the CPU per message above could be.
    from sim.experiments.wire import measure

    wire_us = measure().cpu_per_message_us
    zenoh_s = float(np.sum(rep["step_ms"])) / 1e3
    result = {
        "scenario": scn.run.name,
        "agents": scn.vehicles,
        "steps": len(step),
        "cores": cores,
        "step_ms_median": float(np.median(step)),
        "solve_ms_median": float(np.median(solve)),
        "overhead_ms_median": float(np.median(overhead)),
        "overhead_ms_p99": float(np.percentile(overhead, 99)),
        "plant_ms_median": float(np.median(rep["integrate_ms"][1:])),
        "cpu_ms_median": float(np.median(cpu)),
        # The plant and the agents are one process each.
        "cpu_bound_ms_median": float(np.median(cpu)) / min(scn.vehicles + 1, os.cpu_count() or 1),
        "plant_cpu_ms_median": float(np.median(rep["plant_cpu_ms"][1:])),
        "agent_cpu_ms_median": float(np.median(agent_cpu)),
        "local_step_ms_median": float(np.median(local)),
        "messages_per_step": messages,
        "cpu_per_message_us_median": float(np.median(per_message_us)),
        "wire_cpu_per_message_us": wire_us,
        "agent_overhead_ms_median": float(np.median(agent_overhead)),
        "run_s": zenoh_s,
        "inprocess_run_s": inproc_s,
        "run_ratio": zenoh_s / inproc_s,
    }
    if args.json:
        print(strict_json.dumps(result))
    else:
        print(
            f"{result['scenario']}: {result['agents']} agents over Zenoh, lockstep, "
            f"{result['steps']} steps on {cores} cores"
        )
        print(
            f"  step {result['step_ms_median']:.3f} ms = solves {result['solve_ms_median']:.3f}"
            f" ms + overhead {result['overhead_ms_median']:.3f} ms (p99 "
            f"{result['overhead_ms_p99']:.3f}); plant integration "
            f"{result['plant_ms_median']:.3f} ms"
        )
        print(
            f"  CPU a step: {result['cpu_ms_median']:.2f} ms in all (plant "
            f"{result['plant_cpu_ms_median']:.2f}, each agent {result['agent_cpu_ms_median']:.2f}"
            f" of which its local step {result['local_step_ms_median']:.2f}), "
            f"{messages} messages; on {os.cpu_count()} cores at least "
            f"{result['cpu_bound_ms_median']:.2f} ms a step"
        )
        print(
            f"  CPU per message {result['cpu_per_message_us_median']:.0f} us (both ends, "
            f"zenoh's threads included; a bare message over the bus {wire_us:.0f} us); each "
            "agent's CPU beyond its local step "
            f"{result['agent_overhead_ms_median']:.3f} ms"
        )
        print(
            f"  whole run {zenoh_s:.2f} s over Zenoh, {inproc_s:.2f} s in one process "
            f"(ratio {result['run_ratio']:.2f})"
        )
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from sim.watch.summary import table

    scn = load(args.scenario, args.overrides)
    steps = _steps(scn, args.duration)
    if args.centralized and args.save:
        raise ScenarioError("--save: records the distributed run's messages, not --centralized")
    if args.centralized and scn.control.kind == "nsb":
        raise ScenarioError("--centralized: solves the MPC, but controller.kind = 'nsb'")
    if scn.control.kind == "nsb":
        from sim.fleet.nsb import simulate_nsb
        from sim.watch.output import write_run

        summary = write_run(scn, simulate_nsb(scn, steps * scn.horizon.dt), args.out)
    elif args.centralized:
        from sim.fleet.runner import simulate
        from sim.watch.output import write_run

        log = simulate(scn, steps * scn.horizon.dt, centralized=True)
        summary = write_run(scn, log, args.out)
    else:
        from sim.fleet.inprocess import run_shells

        observers = []
        if args.save:
            from sim.watch.logger import FleetLogger, Sinks, open_recording

            rec, _ = open_recording(scn, Sinks(save=args.save))
            observers.append(FleetLogger(scn, rec, steps * scn.horizon.dt).attach)
        summary = run_shells(scn, steps, args.out, observers).summary
    print(table(summary))
    if args.out:
        print(f"wrote {args.out}/summary.json, timeseries.npz, plane.png, errors.png")
    if args.save:
        print(f"wrote {args.save}")
    return _verdict_status(summary)


def cmd_compare(args: argparse.Namespace) -> int:
    from sim.experiments.compare import CONTROLLERS, compare

    with_ = [w.strip() for w in args.with_.split(",") if w.strip()]
    unknown = [w for w in with_ if w not in CONTROLLERS]
    if unknown:
        raise ScenarioError(
            f"--with: unknown controller {', '.join(unknown)} ({', '.join(CONTROLLERS[1:])})"
        )
    load(args.scenario, args.overrides)  # a scenario that cannot load fails before any run
    command = " ".join(["flotilla", *sys.argv[1:]]) if sys.argv[1:2] == ["compare"] else ""
    compare(
        args.scenario,
        args.out,
        with_,
        args.overrides,
        args.duration,
        args.form_threshold,
        command,
        log=lambda m: print(m, file=sys.stderr),
    )
    print((args.out / "report.md").read_text().split("\n\n### ")[0])
    print(f"wrote {args.out}/report.md, report.html, results.csv and the figures")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from sim.watch.report import rebuild
    from sim.watch.summary import table

    summary = rebuild(args.dir)
    print(table(summary))
    print(f"wrote {args.dir}/summary.json, timeseries.npz, plane.png, errors.png")
    return _verdict_status(summary)


def _agents_only(scn, command: str) -> None:
    """`compose` and `netns` lay out a plant and agents (which run the distributed NSB
    variant too); the central NSB process has no place there yet."""
    if scn.control.nsb_process:
        raise ScenarioError(
            f"controller.kind = 'nsb': `flotilla {command}` starts the plant and agents "
            "only; run the NSB process with `flotilla launch`, or give "
            "controller.estimate = 'neighbours'"
        )


def cmd_compose(args: argparse.Namespace) -> int:
    from sim.fleet.compose import render

    base = load(args.scenario, args.overrides)
    _agents_only(base, "compose")
    agents = base.vehicles if args.agents is None else args.agents
    # The services must be able to run it.
    load(args.scenario, [*args.overrides, f"formation.vehicles={agents}"])
    if base.security.enabled:
        raise StartupError(
            "secure mode: the compose file does not carry credentials or certificates "
            "into the containers",
            "drop security.enabled, or start a secure fleet's processes by hand",
        )
    if args.speed <= 0:
        raise ScenarioError(f"--speed: must be positive, got {args.speed}")
    where = args.out.parent if args.out else Path.cwd()
    text = render(
        base, args.scenario, agents, where, args.overrides, speed=args.speed, vehicles=args.vehicles
    )
    if args.out:
        args.out.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def cmd_netns(args: argparse.Namespace) -> int:
    import os

    from sim.fleet import netns

    scn = load(args.scenario, args.overrides)
    _agents_only(scn, "netns")
    steps = _steps(scn, args.duration)
    out = args.out or Path("runs") / f"{scn.run.name}-netns"
    try:
        return netns.run(
            args.scenario,
            args.overrides,
            scn.vehicles,
            steps * scn.horizon.dt,
            out,
            args.tag or str(os.getpid()),
            args.rate,
        )
    except netns.NetnsError as e:
        print(f"flotilla: error: {e}", file=sys.stderr)
        return 2


def cmd_experiment(args: argparse.Namespace) -> int:
    from sim.experiments.experiment import main as run_experiment

    return run_experiment(args.sweep, args.out, args.jobs, args.remeasure)


def cmd_bench_wire(args: argparse.Namespace) -> int:
    from sim.experiments import wire

    try:
        cost = wire.measure(args.rounds)
    except ValueError as e:
        raise StartupError(f"--{e}", "give --rounds 10 or more") from None
    except RuntimeError as e:
        print(f"flotilla: error: bench wire: {e}", file=sys.stderr)
        return 1
    print(strict_json.dumps(wire.as_json(cost)) if args.json else wire.describe(cost))
    return 0


def cmd_bench_solve(args: argparse.Namespace) -> int:
    from sim.fleet.runner import simulate

    scn = load(args.scenario, args.overrides)
    if args.steps < 1:
        raise ScenarioError(f"--steps: must be positive, got {args.steps}")
    log = simulate(scn, (args.steps + 1) * scn.horizon.dt)
    ms = log.arrays()["solve_ms"][1:].ravel()  # step 0 holds the cold-start rounds
    from agents.core import make_problem

    lp = make_problem(scn.controller)
    out = {
        "scenario": scn.run.name,
        "solver": lp.solver.plugin,  # collocation: always IPOPT (agents.collocation)
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "max_ms": float(ms.max()),
        "n": int(ms.size),
        "agents": scn.vehicles,
        "steps": args.steps,
        "variables": lp.layout.n_x,
        "constraints": lp.n_g,
        "fallbacks": int(log.arrays()["fallback"].sum()),
    }
    if args.json:
        print(strict_json.dumps(out))
    else:
        print(
            f"{out['scenario']}: {out['n']} local solves ({out['agents']} agents x "
            f"{out['steps']} steps), {out['variables']} variables, {out['constraints']} "
            f"constraints, solver {out['solver']}"
        )
        print(
            f"  median {out['median_ms']:.3f} ms   p90 {out['p90_ms']:.3f} ms   "
            f"max {out['max_ms']:.3f} ms   fallbacks {out['fallbacks']}"
        )
    return 0


def _compile_messages() -> None:
    """Compiling the solver's functions, once per machine, takes seconds: every command
    says so on stderr, whether or not it logs anything else."""
    import logging

    log = logging.getLogger("flotilla.compiled")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _compile_messages()
    handlers = {
        "simulate": cmd_simulate,
        "compare": cmd_compare,
        "agent": cmd_agent,
        "vehicle": cmd_vehicle,
        "plant": cmd_plant,
        "record": cmd_record,
        "nsb": cmd_nsb,
        "report": cmd_report,
        "router": cmd_router,
        "launch": cmd_launch,
        "chaos": cmd_chaos,
        "compose": cmd_compose,
        "credentials": cmd_credentials,
        "logger": cmd_logger,
        "top": cmd_top,
        "mission": cmd_mission,
        "experiment": cmd_experiment,
        "netns": cmd_netns,
        "bench": {
            "solve": cmd_bench_solve,
            "rounds": cmd_bench_rounds,
            "logger": cmd_bench_logger,
            "wire": cmd_bench_wire,
        },
    }
    handler = handlers[args.command]
    if isinstance(handler, dict):
        handler = handler[args.bench]
    try:
        return handler(args)
    except ScenarioError as e:
        print(f"flotilla: error: {e}", file=sys.stderr)
        return 2
    except (StartupError, HandshakeError) as e:
        print(f"flotilla: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
