"""`flotilla mission SCENARIO --formation SHAPE` (`--side`, `--speed`, `--path KIND
--path-params TABLE`): a live mission change for a running fleet.

It learns the fleet's step from the plant's health report (net.health), announces the
change for that step plus `--lead` on the mission key (net.mission) and exits. Every
agent and the plant apply it at that step's start (agents.mission), so the fleet never
flies two formations or two paths at once: the lead must cover the report's age (up to a period,
net.health.PERIOD_S) and the packet's way to the last process, in steps of the fleet's
rate.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import threading
import time
import tomllib
from collections.abc import Callable

from agents.config import MissionConfig
from agents.mission import changes_speed
from net import keys
from net.bus import Bus
from net.health import PERIOD_S, HealthMsg, decode
from net.membership import Membership
from net.mission import MissionMsg, encode
from net.rejected import Rejected
from net.security import OPERATOR_USER
from sim.fleet.roles import commanders
from sim.scenario import Scenario, ScenarioError, check

# Wall seconds of margin beyond the report's age: a real network's delivery and jitter.
_MARGIN_S = 2.0
# Never fewer steps ahead than this: a fleet that has just started reports a low rate.
_MIN_LEAD = 10


def add_parser(
    sub: argparse._SubParsersAction, scenario_args: Callable, net_args: Callable
) -> None:
    p = sub.add_parser(
        "mission",
        help="change a running fleet's formation, speed or path, at one step for all",
        description="Announce a formation, speed or path change to a running fleet: every "
        "agent and the plant apply it at the fleet's current step plus --lead, and it "
        "prints which. A new path is flown from its start (s = 0 on it). It exits with "
        "status 3 when no fleet answers within --timeout.",
    )
    scenario_args(p)
    net_args(p)
    p.add_argument("--formation", help="the new shape: triangle or line")
    p.add_argument("--side", type=float, help="the new side, m")
    p.add_argument(
        "--speed",
        type=float,
        default=0.0,
        help="the new U_d, m/s (needs a scenario started with a [[mission]] speed)",
    )
    p.add_argument(
        "--path",
        metavar="KIND",
        help="the new path's kind, as the scenario's [path] kind (line, circle, route, ...)",
    )
    p.add_argument(
        "--path-params",
        metavar="TABLE",
        help="the new path's parameters, as the scenario's [path] params, a TOML inline "
        "table: '{start = [60.0, 14.0], heading = -0.3}' (default {}: the kind's defaults)",
    )
    p.add_argument(
        "--lead",
        type=int,
        help="steps ahead of the fleet's (default: the steps of one report period and "
        f"{_MARGIN_S:g} s at the fleet's rate, at least {_MIN_LEAD})",
    )
    p.add_argument(
        "--timeout", type=float, default=10.0, help="seconds to wait for the fleet (default 10)"
    )


def lead_steps(step_hz: float) -> int:
    """Steps that pass while the report ages and the change travels."""
    return max(_MIN_LEAD, math.ceil((PERIOD_S + _MARGIN_S) * step_hz))


def path_change(kind: str | None, params: str | None) -> dict[str, object]:
    """--path and --path-params as a mission's `path` ({kind, params}; {} for neither); a
    `file` parameter is made absolute, as the loader makes the scenario's."""
    if kind is None and params is None:
        return {}
    out: dict[str, object] = {} if kind is None else {"kind": kind}
    if params is not None:
        try:
            table = tomllib.loads(f"v = {params}")["v"]
        except tomllib.TOMLDecodeError as e:
            raise ScenarioError(f"--path-params: not a TOML inline table: {e}") from None
        if not isinstance(table, dict):
            raise ScenarioError(f"--path-params: a TOML inline table {{...}}, got {params!r}")
        if isinstance(table.get("file"), str):
            table["file"] = os.path.abspath(table["file"])
        out["params"] = table
    return out


def change(
    scn: Scenario,
    step: int,
    formation: dict[str, object],
    speed: float,
    path: dict[str, object] | None = None,
) -> Scenario:
    """The scenario with the change from `step` on; ScenarioError names what the loader
    (and so every agent) would refuse."""
    if speed and not changes_speed(scn.controller):
        raise ScenarioError(
            "--speed: U_d is a parameter of the local problem only in a scenario with a "
            "[[mission]] that sets speed; start the fleet with one"
        )
    at = step * scn.horizon.dt
    earlier = [m for m in scn.mission if m.at < at]
    entry = MissionConfig(at, formation, speed, dict(path or {}))
    changed = dataclasses.replace(scn, mission=[*earlier, entry])
    check(changed)
    return changed


def plant_step(bus: Bus, fleet: str, timeout: float) -> HealthMsg | None:
    """The plant's next health report, or None after `timeout` seconds."""
    got: list[HealthMsg] = []
    heard = threading.Event()

    def on_report(key: str, payload: bytes) -> None:
        try:
            msg = decode(key, payload)
        except Rejected:
            return  # another version's fleet, or noise: not the fleet asked for
        if msg.step >= 0:
            got.append(msg)
            heard.set()

    sub = bus.subscribe(keys.health(fleet, "plant", 0), on_report)
    try:
        heard.wait(timeout)
    finally:
        sub.undeclare()
    return got[0] if got else None


def main(args: argparse.Namespace) -> int:
    from sim import preflight
    from sim.fleet.netcfg import zenoh_config
    from sim.scenario import load

    scn = load(args.scenario, args.overrides)
    formation: dict[str, object] = {}
    if args.formation is not None:
        formation["shape"] = args.formation
    if args.side is not None:
        formation["side"] = args.side
    path = path_change(args.path, args.path_params)
    if not formation and not args.speed and not path:
        raise ScenarioError("say what changes: --formation, --side, --speed or --path")
    if args.lead is not None and args.lead < 1:
        raise ScenarioError(f"--lead: at least 1 step, got {args.lead}")
    # What the step does not change is refused before the fleet is looked for: the
    # change as if from the first step after the start.
    change(scn, 1, formation, args.speed, path)
    try:
        cfg = zenoh_config(scn, None, args.mode, args.listen, args.connect, OPERATOR_USER)
    except KeyError:
        raise ScenarioError(
            "security.credentials: no password for operator (`flotilla credentials` makes one)"
        ) from None
    except ValueError as e:
        raise ScenarioError(f"network: {e}") from None
    settings = preflight.Settings.of(scn, args.listen, args.connect)
    bus = preflight.open_bus(cfg, settings, "flotilla mission")
    try:
        report = plant_step(bus, scn.run.fleet, args.timeout)
        if report is None:
            print(
                f"flotilla: no fleet {scn.run.fleet!r} answered within {args.timeout:g} s "
                "(is its plant running, and reachable over --connect?)",
                file=sys.stderr,
            )
            return 3
        # The plant's report came over its own link; a put goes only along links this
        # session has, so it waits until it sees every process of the fleet itself.
        members = Membership(bus, keys.prefix(scn.run.fleet))
        try:
            members.wait_for({keys.member("plant", 0), *commanders(scn).values()}, args.timeout)
        finally:
            members.close()
        lead = args.lead if args.lead is not None else lead_steps(report.step_hz)
        step = report.step + lead
        change(scn, step, formation, args.speed, path)  # refused before anything is sent
        msg = MissionMsg(step, formation, args.speed, path)
        bus.publish(keys.mission(scn.run.fleet), encode(msg))
        # Zenoh sends in the background: give the put its way out before the session ends.
        time.sleep(0.5)
    finally:
        bus.close()
    t = step * scn.horizon.dt
    now = report.step
    print(
        f"flotilla mission: {msg.describe()} from step {step} (t = {t:g} s), "
        f"the fleet at step {now}"
    )
    return 0
