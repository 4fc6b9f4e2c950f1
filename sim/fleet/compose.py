"""`flotilla compose`: the docker compose file of a fleet, generated from its scenario.

One service per process: a Zenoh router (`flotilla router`), the plant, every agent and
the logger serving the Rerun web viewer, all from the project's image and connected as
Zenoh clients to the router by its service name. The variant without a plant
(`--vehicles`, docker-compose.vehicles.yml) has one vehicle process per vehicle instead,
on synchronised clocks (`network.timing = "clock"`), and `flotilla record` writes the
run's files in the plant's place; it has no logger, which would subscribe to every
vehicle's state, what only the observer does there. Clients fail at once without a router,
so they start when the router's port answers (a health check, not a sleep); after that
the processes gate themselves on each other's liveliness, as they do anywhere else.

A scenario of the user's own is a file on the host: it is mounted, read-only, into
every service that reads it, and the services name it by its path in the container.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from sim.scenario import SCENARIO_DIR, Scenario, resolve

IMAGE = "flotilla:latest"
ROUTER_PORT = 7447
MOUNT = "/scenario"  # where a scenario file of the user's own is in the containers


@dataclass(frozen=True)
class ScenarioSource:
    """What the services pass as their scenario, and the volume that brings it in."""

    arg: str  # a shipped name, or the file's path in the container
    volumes: list[str]


def scenario_source(scenario_arg: str, compose_dir: Path) -> ScenarioSource:
    """A shipped scenario by its name; a file of the user's own mounted at MOUNT, from
    its path relative to the compose file's folder (which compose resolves it from)."""
    path = resolve(scenario_arg)
    if path.parent.resolve() == SCENARIO_DIR.resolve() and path.stem == scenario_arg:
        return ScenarioSource(scenario_arg, [])
    host = os.path.relpath(path.resolve(), compose_dir.resolve())
    inside = f"{MOUNT}/{path.name}"
    return ScenarioSource(inside, [f"./{host}:{inside}:ro"])


# What a fleet of vehicle processes needs of its scenario (docs/design.md).
CLOCK = "network.timing=clock"


def compose_services(
    scn: Scenario,
    source: ScenarioSource,
    agents: int,
    overrides: list[str] | None = None,
    speed: float = 10.0,
    web_port: int = 9090,
    grpc_port: int = 9877,
    vehicles: bool = False,
) -> dict:
    """The compose document as plain data. Every service builds the same image (compose
    builds it once and reuses the cache). The logger serves the Rerun web viewer on
    `web_port` and its data on `grpc_port`, both published: the page that the browser
    opens fetches the data from the host too. `overrides` go to every process that
    reads the scenario. With `vehicles`, the variant without a plant (module docstring)."""
    router = f"tcp/router:{ROUTER_PORT}"
    connect = ["--mode", "client", "--connect", router]
    scenario = [source.arg, *(x for o in overrides or [] for x in ("--set", o))]
    if agents != scn.vehicles:
        scenario += ["--set", f"formation.vehicles={agents}"]
    if vehicles and CLOCK not in (overrides or []):
        scenario += ["--set", CLOCK]
    mounts = {"volumes": source.volumes} if source.volumes else {}
    common = [*scenario, "--realtime", "--speed", f"{speed:g}"]
    after_router = {"router": {"condition": "service_healthy"}}
    image = {"image": IMAGE, "build": "."}
    services: dict[str, dict] = {
        "router": {
            **image,
            "command": ["router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"],
            "healthcheck": {
                "test": [
                    "CMD",
                    "python",
                    "-c",
                    f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}))",
                ],
                "interval": "2s",
                "timeout": "2s",
                "retries": 15,
            },
        },
    }
    runs = f"/runs/{scn.run.name}"
    with_runs = {"depends_on": after_router, "volumes": ["./runs:/runs", *source.volumes]}
    if not vehicles:
        services["plant"] = {
            **image,
            "command": ["plant", *common, *connect, "--out", runs],
            **with_runs,
        }
    for i in range(agents if vehicles else 0):
        # Each keeps its journal in a folder of its own (vehicle-<i>/ in the run's), from
        # which a restart resumes. It starts after the observer, which must hear its first
        # trace (the observer's token, `alive/observer/0`, says when it does).
        services[f"vehicle-{i}"] = {
            **image,
            "command": [
                "vehicle",
                *scenario,
                "--id",
                str(i),
                "--speed",
                f"{speed:g}",
                *connect,
                "--out",
                runs,
            ],
            **with_runs,
            "depends_on": {**after_router, "record": {"condition": "service_started"}},
        }
    for i in range(agents):
        services[f"agent-{i}"] = {
            **image,
            "command": ["agent", *common, "--id", str(i), *connect],
            "depends_on": after_router,
            **mounts,
        }
    if vehicles:
        services["record"] = {
            **image,
            "command": [
                "record",
                *scenario,
                *connect,
                "--out",
                runs,
                "--report",
                f"{runs}/report.json",
            ],
            **with_runs,
        }
        return {"name": f"flotilla-{scn.run.fleet}-vehicles", "services": services}
    services["logger"] = {
        **image,
        "command": [
            "logger",
            *scenario,
            "--web",
            "--web-port",
            str(web_port),
            "--grpc-port",
            str(grpc_port),
            # Published ports reach a container on its own interface, not its loopback.
            "--bind",
            "0.0.0.0",
            "--mode",
            "client",
            "--connect",
            router,
            "--save",
            f"/runs/{scn.run.name}.rrd",
        ],
        "depends_on": after_router,
        "ports": [f"{web_port}:{web_port}", f"{grpc_port}:{grpc_port}"],
        "volumes": ["./runs:/runs", *source.volumes],
    }
    return {"name": f"flotilla-{scn.run.fleet}", "services": services}


def to_yaml(obj: object, indent: int = 0) -> str:
    """YAML for nested dicts, lists and scalars; strings in JSON quotes, which YAML reads
    verbatim."""
    pad = "  " * indent
    lines: list[str] = []
    if isinstance(obj, dict):
        for key, value in obj.items():
            if isinstance(value, list) and not any(isinstance(v, dict | list) for v in value):
                lines.append(f"{pad}{key}: [" + ", ".join(_scalar(v) for v in value) + "]")
            elif isinstance(value, dict | list) and value:
                lines.append(f"{pad}{key}:")
                lines.append(to_yaml(value, indent + 1))
            else:
                lines.append(f"{pad}{key}: {_scalar(value)}")
    elif isinstance(obj, list):
        for value in obj:
            lines.append(f"{pad}- {to_yaml(value, indent + 1).lstrip()}")
    else:
        lines.append(pad + _scalar(obj))
    return "\n".join(lines)


def _scalar(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, dict | list):
        return "{}" if isinstance(value, dict) else "[]"
    return json.dumps(str(value))


def render(
    scn: Scenario,
    scenario_arg: str,
    agents: int,
    compose_dir: Path,
    overrides: list[str] | None = None,
    **kw: object,
) -> str:
    """The compose file, to be written into `compose_dir`."""
    sets = "".join(f" --set {o}" for o in overrides or [])
    flag = " --vehicles" if kw.get("vehicles") else ""
    header = (
        f"# Generated by `flotilla compose {scenario_arg}{sets}{flag}`: the fleet of scenario "
        f"{scn.run.name!r} as one service per process.\n"
    )
    source = scenario_source(scenario_arg, compose_dir)
    return header + to_yaml(compose_services(scn, source, agents, overrides, **kw)) + "\n"
