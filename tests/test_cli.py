import argparse
import json

import numpy as np
import pytest

from sim.cli import main


def test_simulate_writes_the_run(tmp_path, capsys) -> None:
    assert main(["simulate", "marine", "--duration", "20", "--out", str(tmp_path)]) == 0
    assert "fleet:" in capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    keys = {
        "max_path_error_after_60s",
        "max_input_violation",
        "fallbacks",
        "truncated_solves",
        "solve_ms_median",
        "solve_ms_p90",
    }
    assert all(keys <= set(a) for a in summary["agents"]) and len(summary["agents"]) == 6
    assert {"max_consensus_spread_after_60s", "closed_loop_cost"} <= set(summary["fleet"])
    ts = np.load(tmp_path / "timeseries.npz")
    K = len(ts["t"])
    assert ts["q"].shape == (K, 6, 2) and ts["q_d"].shape == (K, 6, 2)
    assert ts["s"].shape == (K, 6) and ts["u"].shape == (K, 6, 2)
    for png in ("plane.png", "errors.png"):
        assert (tmp_path / png).stat().st_size > 10_000


def test_solves_cut_short_are_counted_per_agent(tmp_path, capsys) -> None:
    args = ["simulate", "marine", "--duration", "5", "--set", "solver.max_iter=1"]
    main([*args, "--out", str(tmp_path)])
    assert "truncated" in capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    # One SQP iteration never converges: every solve of every step, the K_init rounds of
    # step 0 included, stops at max_iter.
    counts = [a["truncated_solves"] for a in summary["agents"]]
    assert counts == [4 + 20] * 6 and summary["fleet"]["truncated_solves"] == 6 * 24


def test_bench_solve_prints_json(capsys) -> None:
    assert main(["bench", "solve", "marine", "--steps", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n"] == 30 and out["variables"] == 39
    assert 0 < out["median_ms"] <= out["p90_ms"] <= out["max_ms"]


def test_bench_rounds_splits_the_step_and_accounts_for_every_process_cpu(capsys) -> None:
    assert main(["bench", "rounds", "marine", "--steps", "30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["agents"] == 6 and out["steps"] == 28  # step 0 (K_init rounds) left out
    # A state, a command and metrics per vehicle, and a packet each way on the 6 edges.
    assert out["messages_per_step"] == 2 * 6 + 2 * 6
    assert out["step_ms_median"] == pytest.approx(
        out["solve_ms_median"] + out["overhead_ms_median"], rel=0.5
    )
    assert out["plant_cpu_ms_median"] > 0 and out["agent_cpu_ms_median"] > 0
    assert out["cpu_ms_median"] >= out["plant_cpu_ms_median"] + 6 * 0.5 * out["agent_cpu_ms_median"]
    # The processes cannot have used more CPU than the cores had in the same wall time.
    assert out["cpu_bound_ms_median"] <= 1.2 * out["step_ms_median"]
    # A fleet's message costs more than a bare one, which decodes and checks nothing.
    assert 0 < out["wire_cpu_per_message_us"] < out["cpu_per_message_us_median"]


def test_bench_wire_measures_both_ends_of_a_bare_message(capsys) -> None:
    assert main(["bench", "wire", "--rounds", "200", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rounds"] == 200 and out["size"] == 140
    # Both processes' CPU, counted per message: the mean of the two per-round figures.
    ends = (out["ping_cpu_per_round_us"] + out["pong_cpu_per_round_us"]) / 2
    assert out["cpu_per_message_us"] == pytest.approx(ends)
    # Each end puts, is delivered to and wakes its main thread once a round.
    assert out["ping_cpu_per_round_us"] > 5 and out["pong_cpu_per_round_us"] > 5
    assert 0 < out["one_way_us_median"] <= out["one_way_us_p99"]


def test_bench_wire_says_when_the_other_end_never_answers(monkeypatch, capsys) -> None:
    import subprocess

    import sim.experiments.wire as wire

    # The other end exits at once instead of answering.
    popen = subprocess.Popen
    monkeypatch.setattr(wire.subprocess, "Popen", lambda args, **kw: popen(["true"], **kw))
    assert main(["bench", "wire", "--rounds", "20"]) == 1
    assert "never answered" in capsys.readouterr().err


def test_bad_scenario_exits_2_with_the_field(capsys) -> None:
    assert main(["simulate", "marine", "--set", "horizon.dt=99"]) == 2
    assert "horizon.dt" in capsys.readouterr().err


def test_every_process_spells_the_zenoh_endpoint_connect() -> None:
    from sim.cli import build_parser

    parser = build_parser()
    for cmd in (
        ["agent", "marine", "--id", "0"],
        ["plant", "marine"],
        ["logger", "marine"],
        ["record", "marine", "--out", "runs/x"],
    ):
        args = parser.parse_args([*cmd, "--connect", "tcp/10.0.0.2:7447"])
        assert args.connect == ["tcp/10.0.0.2:7447"], cmd
    assert parser.parse_args(["top", "marine", "--connect", "tcp/h:1"]).connect == ["tcp/h:1"]
    # The logger's old spelling still works, unadvertised; a viewer is --viewer.
    old = parser.parse_args(["logger", "marine", "--zenoh-connect", "tcp/h:1", "--viewer", "u"])
    assert old.connect == ["tcp/h:1"] and old.viewer == "u"
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert "zenoh-" not in sub.choices["logger"].format_help()


def test_a_viewer_url_given_as_connect_says_viewer(tmp_path) -> None:
    from tests.test_startup_errors import refused, run

    url = "rerun+http://127.0.0.1:9876/proxy"  # a logger niced in-process would nice pytest
    res = run("logger", "marine", "--connect", url, "--save", str(tmp_path / "x.rrd"))
    refused(res, "--connect is the Zenoh endpoint", f"--viewer {url}")
