"""The committed docker-compose.yml: generated, valid, and runnable as plain processes."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim.cli import build_parser, main
from sim.fleet.compose import CLOCK
from tests.test_runtime import free_port_base

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
VEHICLES = ROOT / "docker-compose.vehicles.yml"  # the variant without a plant


def services(text: str, field: str = "command") -> dict[str, list[str]]:
    """Service name → command (or another list field, such as volumes), read from the
    file itself (every such list is one line of JSON-quoted flow sequence, which is what
    the generator writes)."""
    out, name = {}, None
    for line in text.splitlines():
        if m := re.fullmatch(r"  ([\w-]+):", line):
            name = m.group(1)
        elif (m := re.fullmatch(rf"    {field}: (\[.*\])", line)) and name:
            out[name] = json.loads(m.group(1))
    return out


def test_committed_file_is_the_generated_one(capsys) -> None:
    assert main(["compose", "marine"]) == 0
    assert capsys.readouterr().out == COMPOSE.read_text()
    assert main(["compose", "marine", "--vehicles"]) == 0
    assert capsys.readouterr().out == VEHICLES.read_text()


@pytest.mark.parametrize("compose", [COMPOSE, VEHICLES], ids=lambda p: p.name)
def test_compose_file_matches_the_compose_specification(compose: Path) -> None:
    validator = Path(sys.executable).with_name("check-jsonschema")
    res = subprocess.run(
        [str(validator), "--builtin-schema", "vendor.compose-spec", str(compose)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr


def test_every_command_is_a_flotilla_command_line() -> None:
    cmds = services(COMPOSE.read_text())
    assert {"router", "plant", "logger", *(f"agent-{i}" for i in range(6))} <= cmds.keys()
    parser = build_parser()
    for name, cmd in cmds.items():
        args = parser.parse_args(cmd)
        assert args.command == name.split("-")[0], name


def test_the_variant_without_a_plant_has_a_vehicle_service_per_vehicle() -> None:
    cmds = services(VEHICLES.read_text())
    vehicles = [f"vehicle-{i}" for i in range(6)]
    agents = [f"agent-{i}" for i in range(6)]
    # No plant, and no logger: the observer alone hears every vehicle.
    assert sorted(cmds) == sorted(["router", *vehicles, *agents, "record"])
    connect = ["--mode", "client", "--connect", "tcp/router:7447"]
    parser = build_parser()
    for i, name in enumerate(vehicles):
        assert cmds[name] == [
            "vehicle", "marine", "--set", CLOCK, "--id", str(i), "--speed", "10", *connect,
            "--out", "/runs/marine",
        ]  # fmt: skip
        args = parser.parse_args(cmds[name])
        assert (args.command, args.id, args.speed) == ("vehicle", i, 10.0)
    for name in [*agents, "record"]:
        args = parser.parse_args(cmds[name])
        assert args.command == name.split("-")[0] and CLOCK in args.overrides, name
        assert (args.mode, args.connect) == ("client", ["tcp/router:7447"]), name
    record = parser.parse_args(cmds["record"])
    assert (str(record.out), str(record.report)) == ("/runs/marine", "/runs/marine/report.json")
    # The vehicles start once the observer has, and each keeps its journal apart.
    text = VEHICLES.read_text()
    assert text.count('record:\n        condition: "service_started"') == len(vehicles)
    assert 'name: "flotilla-marine-vehicles"' in text


def _wait_port(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"nothing listens on {port}")


def test_the_services_run_by_hand_complete_the_demo(tmp_path: Path) -> None:
    """The compose file's commands as processes on this machine, in its order, with the
    router's service name and the runs volume mapped onto this machine."""
    port, web, grpc = free_port_base(1), free_port_base(1), free_port_base(1)
    cmds = services(COMPOSE.read_text())

    def local(cmd: list[str]) -> list[str]:
        text = json.dumps(cmd)
        text = text.replace("tcp/router:7447", f"tcp/127.0.0.1:{port}")
        text = text.replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{port}")
        text = text.replace('"9090"', f'"{web}"').replace('"9877"', f'"{grpc}"')
        text = text.replace('"--bind", "0.0.0.0"', '"--bind", "127.0.0.1"')
        text = text.replace('"/runs/', f'"{tmp_path}/')
        return [sys.executable, "-m", "sim.cli", *json.loads(text)]

    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, cmd in cmds.items():
            log = (tmp_path / f"{name}.log").open("w")
            procs[name] = subprocess.Popen(local(cmd), stdout=log, stderr=subprocess.STDOUT)
            if name == "router":  # the health check the others depend on
                _wait_port(port, 30)
        plant = procs["plant"]
        assert plant.wait(timeout=240) == 0, (tmp_path / "plant.log").read_text()[-3000:]
        for name, p in procs.items():
            if name.startswith(("agent", "logger")):
                assert p.wait(timeout=60) == 0, (tmp_path / f"{name}.log").read_text()[-2000:]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
    summary = json.loads((tmp_path / "marine" / "summary.json").read_text())
    # 5.2 mm after 60 s in the lockstep marine run; in real time the missed deadlines
    # fall in the first steps (docs/design.md, "Experiments").
    assert summary["fleet"]["max_path_error_after_60s"] <= 0.016
    assert (tmp_path / "marine.rrd").stat().st_size > 10_000  # the logger's recording
    assert "?url=" in (tmp_path / "logger.log").read_text()  # it served the web viewer


def test_a_scenario_of_ones_own_is_mounted_and_overrides_reach_every_service(
    tmp_path: Path,
) -> None:
    own = tmp_path / "scenarios" / "mine.toml"
    own.parent.mkdir()
    own.write_text((ROOT / "sim" / "scenarios" / "marine.toml").read_text())
    out = tmp_path / "deploy" / "docker-compose.yml"
    out.parent.mkdir()
    sets = ["--set", "links.loss=0.1", "--set", "run.fleet=mine"]
    assert main(["compose", str(own), *sets, "--agents", "3", "--out", str(out)]) == 0
    text = out.read_text()
    cmds = services(text)
    assert {"router", "plant", "logger", "agent-0", "agent-1", "agent-2"} == cmds.keys()
    parser = build_parser()
    for name, cmd in cmds.items():
        if name == "router":
            continue
        assert cmd[1] == "/scenario/mine.toml", cmd
        args = parser.parse_args(cmd)
        assert args.overrides[:2] == ["links.loss=0.1", "run.fleet=mine"], name
        assert "formation.vehicles=3" in args.overrides
    # Every service that reads the scenario mounts it from the host, read-only, by a
    # path relative to the compose file (which compose resolves it from).
    mount = "./../scenarios/mine.toml:/scenario/mine.toml:ro"
    volumes = services(text, "volumes")
    assert all(mount in volumes[name] for name in cmds if name != "router"), volumes
    assert "router" not in volumes
    assert (out.parent / mount.split(":")[0]).resolve() == own.resolve()
    assert 'name: "flotilla-mine"' in text
    validator = Path(sys.executable).with_name("check-jsonschema")
    res = subprocess.run(
        [str(validator), "--builtin-schema", "vendor.compose-spec", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr
