import json

import numpy as np

from sim.cli import main


def test_simulate_writes_the_run(tmp_path, capsys) -> None:
    assert main(["simulate", "marine", "--duration", "20", "--out", str(tmp_path)]) == 0
    assert "fleet:" in capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    keys = {
        "max_path_error_after_60s",
        "max_input_violation",
        "fallbacks",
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


def test_bench_solve_prints_json(capsys) -> None:
    assert main(["bench", "solve", "marine", "--steps", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n"] == 30 and out["variables"] == 39
    assert 0 < out["median_ms"] <= out["p90_ms"] <= out["max_ms"]


def test_bad_scenario_exits_2_with_the_field(capsys) -> None:
    assert main(["simulate", "marine", "--set", "horizon.dt=99"]) == 2
    assert "horizon.dt" in capsys.readouterr().err
