"""`flotilla chaos`: the seeded schedule, the recovery measure, and a short soak."""

from __future__ import annotations

import itertools
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sim.cli import main
from sim.fleet import chaos
from sim.preflight import StartupError
from sim.scenario import load
from tests.test_runtime import CLI, free_port_base


def test_the_schedule_comes_from_the_seed_and_goes_into_the_scenario() -> None:
    scn = load("marine")
    a, b = chaos.schedule(scn, 3600, 1, 20), chaos.schedule(scn, 3600, 1, 20)
    assert a == b and a != chaos.schedule(scn, 3600, 2, 20)
    kinds = [f.kind for f in a]
    assert kinds.count("plant") == 1 and kinds.count("value") == 1
    assert {"kill", "hang", "loss"} <= set(kinds)
    starts = [f.at for f in a]
    assert starts == sorted(starts) and starts[0] >= chaos.WARMUP_S
    # Each fault over well before the next begins.
    for f, nxt in itertools.pairwise(a):
        assert f.detail.get("until", f.at) + f.length_wall * 20 < nxt.at
    with_faults = load("marine", chaos.scenario_overrides(a))
    assert len(with_faults.links.overrides) == kinds.count("loss")
    (fault,) = with_faults.faults
    assert fault.after == next(f.at for f in a if f.kind == "value")
    with pytest.raises(StartupError, match="too short for two faults"):
        chaos.schedule(scn, 200, 1, 20)


def test_chaos_refuses_faults_of_the_scenarios_own(tmp_path: Path, capsys) -> None:
    args = ["chaos", "marine", "--duration", "600", "--out", str(tmp_path)]
    assert main([*args, "--set", "faults=[{agent=1, after=5.0, value=9.0}]"]) == 2
    assert "chaos draws both from --seed" in capsys.readouterr().err
    assert main([*args, "--speed", "0"]) == 2
    assert "not a positive factor" in capsys.readouterr().err
    assert not (tmp_path / "report.json").exists()


def test_recovery_is_the_first_time_from_which_the_formation_holds() -> None:
    t = np.arange(10.0)
    ok = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1, 1], bool)
    assert chaos.recovery(t, ok, 2.0, 10.0) == 6.0  # not 4: it broke again at 5
    assert chaos.recovery(t, ok, 6.0, 10.0) == 6.0
    assert chaos.recovery(t, ok, 2.0, 6.0) is None  # not back before the next fault
    assert chaos.recovery(t, ok, 0.0, 2.0) == 0.0


def test_a_fault_ends_when_the_vehicles_commands_come_again() -> None:
    t = np.arange(6.0)
    came = np.ones((6, 2), bool)
    came[1:4, 1] = False  # vehicle 1's agent killed at 1, restarted at 2, back at 4
    assert chaos.back_at(t, came, 1, 2.0) == 4.0
    assert chaos.back_at(t, came, 0, 2.0) == 2.0
    came[4:, 1] = False
    assert chaos.back_at(t, came, 1, 2.0) is None  # never back
    assert chaos.back_at(t, came, 1, None) is None  # never restarted


def test_memory_is_measured_from_a_settled_baseline_to_the_last_step() -> None:
    settle, warm = chaos.MEMORY_SETTLE_WALL_S, 60
    life = int(settle) + 40
    # (wall s, step, bytes): a step of 10 % half a minute in, flat after, then the outputs.
    rows = [(w, -1 if w < 2 else 20 * (w - 2), 100 if w < 30 else 110) for w in range(life)]
    rows += [(life + w, rows[-1][1], 300) for w in range(3)]  # its steps done
    g = chaos.growth(rows, 0.0, warm)
    assert g["rss_start_bytes"] == g["rss_end_bytes"] == 110 and g["growth_pct"] == 0
    assert g["baseline_wall_s"] >= settle
    # A leak shows: what grows after the baseline counts.
    leak = [(w, k, b + max(0, w - settle)) for w, k, b in rows[:life]] + rows[life:]
    assert chaos.growth(leak, 0.0, warm)["growth_pct"] > 30
    # A process killed before it settled has no figure, nor one that never stepped.
    assert chaos.growth(rows[: int(settle) - 1], 0.0, warm)["growth_pct"] is None
    assert chaos.growth([(w, -1, 100) for w in range(life)], 0.0, warm)["growth_pct"] is None


def test_a_short_chaos_run_recovers_from_every_fault(tmp_path: Path) -> None:
    # 380 simulated seconds at speed 10 (about 40 s of wall clock): seed 23 kills agent 3
    # and restarts it, kills and resumes the plant, and makes agent 1 lie.
    out = tmp_path / "chaos"
    port = free_port_base(8)
    args = ["chaos", "marine", "--duration", "380", "--seed", "23", "--speed", "10"]
    args += ["--out", str(out), "--set", f"network.port={port}"]
    res = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=180)
    log = (out / "chaos.log").read_text()
    assert res.returncode == 0, res.stdout + res.stderr + log[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert [(f["kind"], f["target"]) for f in report["faults"]] == [
        ("kill", "agent 3"),
        ("plant", "plant"),
        ("value", "agent 1"),
    ]
    for f in report["faults"]:
        assert f["sim_start"] <= f["sim_end"] <= f["recovered_at"], f
    # The killed agent came back from its standby, its restart measured to its commands.
    kill = report["faults"][0]
    assert kill["sim_start"] < kill["sim_restart"] <= kill["sim_end"]
    assert 0 <= kill["restart_wall_s"] < chaos.SLOT_WALL_S
    assert report["journal_steps"] == report["steps_run"] == 380
    memory = report["memory"]
    assert set(memory) == {"plant/0", *(f"agent/{i}" for i in range(6))}
    # Each start is a process of its own: agent 3 and the plant ran twice.
    assert len(memory["agent/3"]["processes"]) == len(memory["plant/0"]["processes"]) == 2
    for m in memory.values():
        assert m["rss_start_bytes"] > 0 and m["rss_end_bytes"] > 0
        assert abs(m["growth_pct"]) <= chaos.MAX_GROWTH_PCT
    assert all(report["criteria"].values())
    assert "PASS: every fault recovered" in res.stdout
    assert "isolates agent 1" in log and "plant: resuming at step" in log
