"""Secure mode: only the fleet's processes connect, each publishes only its own keys."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from net.security import fleet_acl, new_credentials, read_credentials, users
from net.session import ZenohConfig, open_session
from sim.fleet.inprocess import run_shells
from sim.fleet.netcfg import router_config
from sim.scenario import load
from tests.test_nsb_process import launch_nsb
from tests.test_runtime import free_port_base, until
from tests.test_top import run_top

CLI = [sys.executable, "-m", "sim.cli"]


@pytest.fixture()
def secure(tmp_path: Path):
    creds = tmp_path / "users.txt"
    creds.write_text(new_credentials(6))
    port = free_port_base(1)
    overrides = [
        "security.enabled=true",
        f"security.credentials={creds}",
        "network.mode=client",
        f'network.connect=["tcp/127.0.0.1:{port}"]',
    ]
    scn = load("marine", overrides)
    router = open_session(router_config(scn, [f"tcp/127.0.0.1:{port}"], []))
    yield scn, overrides, port, read_credentials(creds)
    router.close()


def _client(port: int, user: str | None = None, password: str | None = None) -> zenoh.Session:
    cfg = ZenohConfig(
        "client", listen=[], connect=[f"tcp/127.0.0.1:{port}"], user=user, password=password
    )
    return open_session(cfg)


def test_a_session_without_credentials_cannot_connect(secure) -> None:
    _, _, port, creds = secure
    with pytest.raises(zenoh.ZError):
        _client(port)
    with pytest.raises(zenoh.ZError):
        _client(port, "agent-0", creds["agent-0"] + "x")
    _client(port, "agent-0", creds["agent-0"]).close()


def test_the_router_drops_what_a_process_may_not_publish(secure) -> None:
    _, _, port, creds = secure
    plant = _client(port, "plant", creds["plant"])
    agent1 = _client(port, "agent-1", creds["agent-1"])
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def came(payload: bytes) -> bool:
        with lock:
            return any(p == payload for _, p in got)

    def probe(session: zenoh.Session, key: str) -> bool:
        session.put(key, b"probe")
        return came(b"probe")

    sub = plant.declare_subscriber("flotilla/marine/cmd/*", on)
    spy = agent1.declare_subscriber("flotilla/marine/state/0", on)  # agent 0's state
    mine = agent1.declare_subscriber("flotilla/marine/state/1", on)  # its own state
    # Both routes are up once a permitted probe has come through each, instead of a
    # fixed sleep: agent 1's own command to the plant, then the plant's state for agent 1.
    assert until(lambda: probe(agent1, "flotilla/marine/cmd/1"), 10)
    with lock:
        got.clear()
    assert until(lambda: probe(plant, "flotilla/marine/state/1"), 10)
    agent1.put("flotilla/marine/cmd/0", b"spoofed")  # another agent's key
    agent1.put("flotilla/marine/state/1", b"spoofed")  # the plant's key
    agent1.put("flotilla/marine/cmd/1", b"own")
    plant.put("flotilla/marine/state/0", b"for agent 0 only")
    plant.put("flotilla/marine/state/1", b"last")
    # Each sender's samples arrive in order: once "own" and "last" are in, whatever each
    # put before them and is not in was dropped.
    assert until(lambda: came(b"own") and came(b"last"), 10)
    with lock:
        passed = [(k, p) for k, p in got if p != b"probe"]
    # Agent 1's own subscriber on state/1 hears its spoofed put inside its own session,
    # without the router; nobody else got it, and nothing else came through.
    assert sorted(passed) == [
        ("flotilla/marine/cmd/1", b"own"),
        ("flotilla/marine/state/1", b"last"),
        ("flotilla/marine/state/1", b"spoofed"),
    ]
    # Health reports: each process may publish only its own; the observer reads them.
    observer = _client(port, "observer", creds["observer"])
    sub_health = observer.declare_subscriber("flotilla/marine/health/**", on)
    health = "flotilla/marine/health/agent/1"
    # A probe of its own payload: the earlier probes are in `got` already.
    assert until(lambda: agent1.put(health, b"report probe") or came(b"report probe"), 10)
    agent1.put("flotilla/marine/health/agent/0", b"spoofed report")  # another agent's
    agent1.put(health, b"own report")
    assert until(lambda: came(b"own report"), 10)
    with lock:
        reports = [(k, p) for k, p in got if "/health/" in k and p != b"report probe"]
    assert reports == [(health, b"own report")]
    sub_health.undeclare()
    observer.close()
    sub.undeclare()
    spy.undeclare()
    mine.undeclare()
    plant.close()
    agent1.close()


def launch_matches_the_normal_run(
    overrides: list[str], steps: int, out: Path, both: tuple[str, ...] = ()
) -> dict:
    """Launch `steps` steps of marine (dt = 1 s) in lockstep with `overrides` and `both`;
    its q must equal the in-process run's with `both` only. Returns the launched run's
    summary."""
    args = ["marine", "--duration", str(steps), "--lockstep", "--out", str(out / "run")]
    for o in [*overrides, *both]:
        args += ["--set", o]
    res = subprocess.run([*CLI, "launch", *args], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:]
    run_shells(load("marine", list(both)), steps, out / "ref")
    q = np.load(out / "run" / "timeseries.npz")["q"]
    q_ref = np.load(out / "ref" / "timeseries.npz")["q"]
    assert np.abs(q - q_ref).max() <= 1e-9
    return json.loads((out / "run" / "summary.json").read_text())


def test_a_secure_run_is_the_normal_run(secure, tmp_path: Path) -> None:
    summary = launch_matches_the_normal_run(secure[1], 30, tmp_path)
    assert summary["fleet"]["fallbacks"] == 0


def test_agents_may_read_every_command_for_the_separation(secure, tmp_path: Path) -> None:
    # Agents 1 and 5 start on each other's side: the separation is active, and a denied
    # read of cmd/* would leave each agent waiting for the others' plans, or planning
    # against other plans than the reference run does.
    crossing = (
        "safety.separation=2.0",
        "initial.positions=[[-5.0,0.0],[-10.0,-4.0],[-15.0,14.0],[-20.0,0.0],"
        "[-15.0,-14.0],[-10.0,4.0]]",
        "initial.headings=[0.0,1.5707963,0.0,0.0,0.0,-1.5707963]",
        "network.lockstep_timeout=5.0",
    )
    summary = launch_matches_the_normal_run(secure[1], 12, tmp_path, crossing)
    assert summary["fleet"]["fallbacks"] == 0


def test_a_secure_nsb_run_is_the_in_process_one(secure, tmp_path: Path) -> None:
    # The NSB process as the `nsb` user: it reads every state, commands every vehicle.
    _, summary = launch_nsb(secure[1], 30, tmp_path)
    assert summary["fleet"]["fallbacks"] == 0


def test_a_secure_distributed_nsb_run_is_the_in_process_one(secure, tmp_path: Path) -> None:
    # Each agent as its own user tells its neighbours its point and s and hears theirs.
    _, summary = launch_nsb([*secure[1], "controller.estimate=neighbours"], 30, tmp_path)
    assert summary["fleet"]["fallbacks"] == 0


def test_an_agent_tells_and_hears_only_its_own_estimates(secure) -> None:
    _, _, port, creds = secure
    agent0, agent1, agent2 = (_client(port, f"agent-{i}", creds[f"agent-{i}"]) for i in range(3))
    got: list[tuple[str, str, bytes]] = []
    lock = threading.Lock()

    def on(who: str):
        def record(sample: zenoh.Sample) -> None:
            with lock:
                got.append((who, str(sample.key_expr), sample.payload.to_bytes()))

        return record

    subs = [
        agent0.declare_subscriber("flotilla/marine/estimate/*/0", on("agent-0")),
        # Agent 2 asks for what is addressed to agent 0: the router denies the read.
        agent2.declare_subscriber("flotilla/marine/estimate/*/0", on("agent-2")),
        # ... and for its own, declared after it: once this one hears, both were seen.
        agent2.declare_subscriber("flotilla/marine/estimate/*/2", on("agent-2")),
    ]

    def came(payload: bytes) -> bool:
        with lock:
            return any(p == payload for _, _, p in got)

    for key, probe in (("1/0", b"probe 0"), ("1/2", b"probe 2")):
        key = f"flotilla/marine/estimate/{key}"
        assert until(lambda key=key, probe=probe: agent1.put(key, probe) or came(probe), 10)
    agent1.put("flotilla/marine/estimate/2/0", b"spoofed")  # in agent 2's name
    agent1.put("flotilla/marine/estimate/1/0", b"own")
    assert until(lambda: came(b"own"), 10)
    with lock:
        passed = sorted((w, k, p) for w, k, p in got if not p.startswith(b"probe"))
    assert passed == [("agent-0", "flotilla/marine/estimate/1/0", b"own")]
    for sub in subs:
        sub.undeclare()
    for session in (agent0, agent1, agent2):
        session.close()


def test_top_watches_a_secure_fleet_as_the_observer(secure, tmp_path: Path) -> None:
    _, overrides, _, _ = secure
    sets = [x for o in overrides for x in ("--set", o)]
    args = ["marine", *sets, "--realtime", "--speed", "10", "--duration", "600"]
    log = tmp_path / "launch.log"
    launch = subprocess.Popen(
        [*CLI, "launch", *args, "--out", str(tmp_path / "run")],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )
    try:
        ready = until(
            lambda: "processes ready" in log.read_text() or launch.poll() is not None, 120, 0.2
        )
        assert ready and launch.poll() is None, log.read_text()
        top = run_top(*sets, "marine", seconds=3)
    finally:
        launch.terminate()
        launch.wait(30)
    assert top.returncode == 0, top.stderr
    last = json.loads(top.stdout.splitlines()[-1])
    rows = {r["name"]: r for r in last["processes"]}
    # Every report passed the router's rules, and the observer may read them all.
    for name in ["plant/0", *(f"agent/{i}" for i in range(6))]:
        assert rows[name]["up"] and rows[name]["report_age_s"] is not None, rows[name]
    assert rows["agent/0"]["rates"]["cmd"]["keys"] == 1


def test_secure_mode_needs_a_router_and_every_password(tmp_path: Path) -> None:
    creds = tmp_path / "users.txt"
    creds.write_text("plant:x\nagent-0:y\n")
    from sim.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"network\.mode = client"):
        load("marine", ["security.enabled=true", f"security.credentials={creds}"])
    with pytest.raises(ScenarioError, match="no password for agent-1"):
        load(
            "marine",
            [
                "security.enabled=true",
                f"security.credentials={creds}",
                "network.mode=client",
                'network.connect=["tcp/127.0.0.1:7447"]',
            ],
        )


@pytest.fixture()
def secure_tls(tmp_path: Path):
    creds, tls = tmp_path / "users.txt", tmp_path / "tls"
    res = subprocess.run(
        [*CLI, "credentials", "marine", "--out", str(creds), "--tls", str(tls)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    port = free_port_base(1)
    overrides = [
        "security.enabled=true",
        f"security.credentials={creds}",
        f"security.tls_ca={tls / 'ca.pem'}",
        f"security.tls_certificate={tls / 'router.pem'}",
        f"security.tls_private_key={tls / 'router.key'}",
        "network.mode=client",
        f'network.connect=["tls/127.0.0.1:{port}"]',
    ]
    scn = load("marine", overrides)
    router = open_session(router_config(scn, [f"tls/127.0.0.1:{port}"], []))
    yield overrides, port, read_credentials(creds), tls
    router.close()


def test_tls_admits_only_clients_that_trust_the_fleet_ca(secure_tls, tmp_path: Path) -> None:
    _, port, creds, tls = secure_tls

    def client(endpoint: str, ca: Path | None) -> zenoh.Session:
        cfg = ZenohConfig(
            "client", listen=[], connect=[endpoint], user="plant", password=creds["plant"]
        )
        cfg.tls_ca = str(ca) if ca else None
        return open_session(cfg)

    with pytest.raises(zenoh.ZError):
        client(f"tcp/127.0.0.1:{port}", None)  # plain TCP to the TLS port
    other = tmp_path / "other"
    from net.tls import new_tls

    new_tls(other, ["127.0.0.1"])
    with pytest.raises(zenoh.ZError):
        client(f"tls/127.0.0.1:{port}", other / "ca.pem")  # a stranger's CA
    client(f"tls/127.0.0.1:{port}", tls / "ca.pem").close()


def test_a_secure_run_over_tls_is_the_normal_run(secure_tls, tmp_path: Path) -> None:
    launch_matches_the_normal_run(secure_tls[0], 20, tmp_path)


def test_tls_needs_tls_endpoints_and_the_ca_file(tmp_path: Path) -> None:
    from sim.scenario import ScenarioError

    client = ["network.mode=client", 'network.connect=["tcp/127.0.0.1:7447"]']
    with pytest.raises(ScenarioError, match=r"network\.connect: with TLS every endpoint"):
        load("marine", [*client, f"security.tls_ca={tmp_path / 'ca.pem'}"])
    tls_client = ["network.mode=client", 'network.connect=["tls/127.0.0.1:7447"]']
    with pytest.raises(ScenarioError, match=r"security\.tls_ca: no such file"):
        load("marine", [*tls_client, f"security.tls_ca={tmp_path / 'ca.pem'}"])


def test_a_rejoining_agent_may_ask_for_a_plan_and_answer_only_for_its_own(secure) -> None:
    from net import keys
    from net.bus import ZenohBus

    _, _, port, creds = secure
    agent0 = ZenohBus(_client(port, "agent-0", creds["agent-0"]))
    agent1 = ZenohBus(_client(port, "agent-1", creds["agent-1"]))
    agent1.declare_queryable(keys.spline("marine", 1), lambda key: b"agent 1's plan")
    agent1.declare_queryable(keys.spline("marine", 2), lambda key: b"forged")  # not its own
    # The queryable is reachable once a get finds it: wait for that, not a fixed time.
    assert until(lambda: bool(agent0.get(keys.spline("marine", 1), timeout=0.5)), 10)
    assert agent0.get(keys.spline("marine", 1), timeout=2.0) == [
        (keys.spline("marine", 1), b"agent 1's plan")
    ]
    assert agent0.get(keys.spline("marine", 2), timeout=1.0) == []
    plant = ZenohBus(_client(port, "plant", creds["plant"]))  # resumed, asking for commands
    assert [p for _, p in plant.get(keys.spline("marine", 1), timeout=2.0)] == [b"agent 1's plan"]
    plant.close()
    agent0.close()
    agent1.close()


def test_only_the_operator_may_publish_a_mission_and_agents_read_it(secure) -> None:
    _, _, port, creds = secure
    agent0 = _client(port, "agent-0", creds["agent-0"])
    agent1 = _client(port, "agent-1", creds["agent-1"])
    operator = _client(port, "operator", creds["operator"])
    got: list[bytes] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.append(sample.payload.to_bytes())

    def came(payload: bytes) -> bool:
        with lock:
            return payload in got

    key = "flotilla/marine/mission"
    sub = agent1.declare_subscriber(key, on)
    # The route is up once the operator's first put has come through.
    assert until(lambda: operator.put(key, b"probe") or came(b"probe"), 10)
    agent0.put(key, b"from an agent")
    operator.put(key, b"last")
    assert until(lambda: came(b"last"), 10)
    with lock:
        assert b"from an agent" not in got, got
    sub.undeclare()
    for s in (agent0, agent1, operator):
        s.close()


def test_flotilla_mission_changes_a_secure_fleet_as_the_operator(secure, tmp_path: Path) -> None:
    _, overrides, _, _ = secure
    sets = [a for o in overrides for a in ("--set", o)]
    args = ["marine", *sets, "--realtime", "--speed", "10", "--duration", "40"]
    log = tmp_path / "launch.log"
    launch = subprocess.Popen(
        [*CLI, "launch", *args, "--out", str(tmp_path / "run")],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )
    try:
        cmd = [*CLI, "mission", "marine", *sets, "--formation", "line", "--lead", "15"]
        done = subprocess.run([*cmd, "--timeout", "60"], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        step = int(done.stdout.split("from step ")[1].split()[0])
        assert launch.wait(120) == 0, log.read_text()[-3000:]
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    text = log.read_text()
    for who in ("plant", *(f"agent {i}" for i in range(6))):
        assert f"{who}: mission applied from step {step}" in text, (who, text[-3000:])


def _allowed(acl: dict, user: str, message: str) -> list[zenoh.KeyExpr]:
    """The key expressions the router lets `user` send `message` on (ingress)."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"] for s in acl["subjects"] if user in s["usernames"]}
    return [
        zenoh.KeyExpr(k)
        for policy in acl["policies"]
        if subjects & set(policy["subjects"])
        for rid in policy["rules"]
        if message in rules[rid]["messages"] and "ingress" in rules[rid]["flows"]
        for k in rules[rid]["key_exprs"]
    ]


def _may(acl: dict, user: str, message: str, key: str) -> bool:
    return any(e.includes(zenoh.KeyExpr(key)) for e in _allowed(acl, user, message))


def test_a_vehicle_may_say_only_what_its_own_vehicle_is_and_did() -> None:
    acl = fleet_acl("m", 3)
    p = "flotilla/m"
    for kind in ("state/1", "trace/1", "status/1", "health/vehicle/1", "alive/vehicle/1"):
        assert _may(acl, "vehicle-1", "put", f"{p}/{kind}"), kind
    assert _may(acl, "vehicle-1", "liveliness_token", f"{p}/alive/vehicle/1")
    for kind in ("state/0", "trace/2", "cmd/1", "metrics/1", "admm/1/0", "mission"):
        assert not _may(acl, "vehicle-1", "put", f"{p}/{kind}"), kind
    # It flies agent 1's commands only, and hears the mission, the epoch and who is up.
    for key in ("cmd/1", "mission", "epoch/agent/0", "alive/agent/1"):
        assert _may(acl, "vehicle-1", "declare_subscriber", f"{p}/{key}"), key
    for key in ("cmd/0", "state/0", "trace/0", "admm/0/1"):
        assert not _may(acl, "vehicle-1", "declare_subscriber", f"{p}/{key}"), key
    # The epoch and the handshake: it answers for itself, asks everyone.
    assert _may(acl, "vehicle-1", "declare_queryable", f"{p}/epoch/vehicle/1")
    assert _may(acl, "vehicle-1", "declare_queryable", f"{p}/hello/vehicle/1")
    assert not _may(acl, "vehicle-1", "declare_queryable", f"{p}/epoch/vehicle/0")
    assert _may(acl, "vehicle-1", "query", f"{p}/epoch/agent/2")


def test_agents_take_part_in_the_epoch_and_the_observer_reports_itself() -> None:
    acl = fleet_acl("m", 3)
    p = "flotilla/m"
    assert _may(acl, "agent-2", "put", f"{p}/epoch/agent/2")
    assert not _may(acl, "agent-2", "put", f"{p}/epoch/agent/1")
    assert _may(acl, "agent-2", "declare_queryable", f"{p}/epoch/agent/2")
    assert _may(acl, "agent-2", "declare_subscriber", f"{p}/epoch/vehicle/2")
    assert _may(acl, "agent-2", "query", f"{p}/epoch/vehicle/0")
    # `flotilla record`: it reads every trace and may only say that it is there.
    assert _may(acl, "observer", "declare_subscriber", f"{p}/trace/2")
    assert _may(acl, "observer", "liveliness_token", f"{p}/alive/observer/0")
    assert _may(acl, "observer", "put", f"{p}/health/observer/0")
    for key in ("trace/0", "state/0", "cmd/0", "epoch/vehicle/0"):
        assert not _may(acl, "observer", "put", f"{p}/{key}"), key


def test_every_vehicle_has_a_password_but_only_a_vehicle_fleet_needs_it() -> None:
    creds = new_credentials(2).splitlines()
    assert {line.partition(":")[0] for line in creds} >= {"vehicle-0", "vehicle-1"}
    assert "vehicle-0" not in users(2) and "vehicle-1" in users(2, vehicles=True)


def test_the_router_lets_a_vehicle_trace_only_its_own_vehicle(secure) -> None:
    _, _, port, creds = secure
    vehicle1 = _client(port, "vehicle-1", creds["vehicle-1"])
    observer = _client(port, "observer", creds["observer"])
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def came(payload: bytes) -> bool:
        with lock:
            return any(p == payload for _, p in got)

    sub = observer.declare_subscriber("flotilla/marine/trace/*", on)
    own = "flotilla/marine/trace/1"
    assert until(lambda: vehicle1.put(own, b"probe") or came(b"probe"), 10)
    vehicle1.put("flotilla/marine/trace/0", b"spoofed")  # another vehicle's trace
    vehicle1.put(own, b"last")
    # One sender's samples arrive in order: once "last" is in, "spoofed" was dropped.
    assert until(lambda: came(b"last"), 10)
    with lock:
        assert [(k, p) for k, p in got if p != b"probe"] == [(own, b"last")]
    sub.undeclare()
    observer.close()
    vehicle1.close()
