"""`flotilla compare` on a short run, and the NSB/LOS baseline's behaviour (agents.nsb)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from agents.nsb import NsbMemory, NsbPeer, consensus_step
from agents.paths import make_path
from agents.vehicles.quadrotor import acceleration_cap
from sim.cli import main
from sim.experiments.barycenter import barycenter_track
from sim.experiments.compare import run_one
from sim.experiments.compare_index import index
from sim.fleet.nsb import make_nsb
from sim.fleet.runner import Fleet
from sim.plant.core import PlantCore
from sim.scenario import ScenarioError, load


def test_compare_writes_the_report_for_every_controller(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "marine", "--duration", "40", "--out", str(out)]) == 0
    for name in (
        "report.md",
        "report.html",
        "results.csv",
        "errors.png",
        "barycenter.png",
        "inputs.png",
        "traffic_compute.png",
        "compute.png",
    ):
        assert (out / name).stat().st_size > 0, name
    for c in ("mpc", "central", "collocation", "nsb"):
        assert (out / f"paths_{c}.png").stat().st_size > 0
    with (out / "results.csv").open() as fh:
        rows = {r["controller"]: r for r in csv.DictReader(fh)}
    assert list(rows) == ["mpc", "central", "collocation", "nsb"]
    for c, r in rows.items():
        # Every controller forms within the 40 s (the largest path error stays below 1 m).
        assert r["time_to_form_s"] not in ("", "None"), c
        assert float(r["bytes_per_vehicle_s"]) > 0, c
        assert float(r["compute_ms_median"]) > 0, c
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 9
    md = (out / "report.md").read_text()
    assert "NSB / LOS" in md and "closed-loop cost" in md
    assert "time to form" in capsys.readouterr().out


def test_compare_leaves_out_a_baseline_the_scenario_refuses_and_says_why(tmp_path):
    # An obstacle far off the path: the MPC keeps off it; NSB and collocation cannot.
    far = "obstacles=[{center=[500.0, 500.0], radius=1.0}]"
    out = tmp_path / "cmp"
    args = ["compare", "marine", "--with", "nsb,collocation", "--set", far]
    assert main([*args, "--duration", "10", "--out", str(out)]) == 0
    with (out / "results.csv").open() as fh:
        assert [r["controller"] for r in csv.DictReader(fh)] == ["mpc"]
    md = (out / "report.md").read_text()
    for line in (
        "Not run: distributed collocation MPC: the scenario refuses it (obstacles: acts on",
        "Not run: NSB / LOS (central): the scenario refuses it (obstacles: needs",
    ):
        assert line in md, md
    assert "scenario /" not in md  # the reason, not the scenario file's path
    (tmp_path / "index").mkdir()
    (out).rename(tmp_path / "index" / "marine")
    text = index(tmp_path / "index")
    assert "Not run: NSB / LOS (central): the scenario refuses it" in text


def test_compare_refuses_an_unknown_controller(tmp_path, capsys):
    assert main(["compare", "marine", "--with", "pid", "--out", str(tmp_path)]) == 2
    assert "--with: unknown controller pid" in capsys.readouterr().err


@pytest.mark.parametrize("vehicle", ["marine", "unicycle"])
def test_nsb_brings_the_barycenter_onto_the_path_at_the_desired_speed(vehicle):
    """What the field tests report for NSB with LOS guidance: the formation is reached and
    its barycenter follows the path at U_d. On the sine path (30) the LOS law leaves a
    small cross-track lag in the turns; here it is measured against the path's nearest
    point, over the last 30 s of 120."""
    r = run_one("nsb", vehicle, [], 120.0)
    fleet = Fleet(r.scn)
    late = r.t >= r.t[-1] - 30
    b = r.q.mean(axis=1)[late]
    # Nearest point of the path to each barycenter, by a dense search near s.
    s = np.linspace(0, 200, 40001)
    p = fleet.path.position(s)
    cross = np.array([np.min(np.linalg.norm(p - bk, axis=1)) for bk in b[::10]])
    # Measured: 0.51 m (marine) at the turn's apex, the LOS lag of a 15 m lookahead.
    assert cross.max() < 0.6
    speed = np.linalg.norm(np.gradient(b, r.t[late], axis=0), axis=1)
    assert np.abs(speed - r.scn.cost.U_d).max() < 0.05 * r.scn.cost.U_d
    assert r.formation_error[late].max() < 0.2
    assert r.row == {} and r.summary["status"] in ("ok", "degraded")


def test_nsb_flies_the_quadrotors_up_the_helix():
    """3-D LOS: the barycenter onto the helix, the triangle in its null space, velocity
    references that the quadrotors' geometric controller flies (their `follow`)."""
    r = run_one("nsb", "quadrotor", [], 60.0)
    late = r.t >= 30.0
    # Measured: 0.073 m, 0.055 m, 0.011 m and 2e-4 m/s after 30 s.
    assert r.path_error[late].max() < 0.1
    assert r.bary.cross_track[late].max() < 0.08
    assert r.formation_error[late].max() < 0.02
    assert np.abs(r.bary.speed[late] - r.scn.cost.U_d).max() < 0.01
    assert r.summary["status"] == "ok"
    assert max(a["max_input_violation"] for a in r.summary["agents"]) == 0.0


def test_the_quadrotor_follows_a_velocity_within_its_limits():
    scn = load("quadrotor", ["controller.kind=nsb"])
    core = make_nsb(scn)
    model = core.model
    x = np.zeros(18)
    x[3:6] = [0.2, 0.0, 0.0]
    q = np.array([1.0, 2.0, 3.0])
    g = core.basis
    for v, settles in (([0.3, 0.1, 0.0], True), ([2.0, 0.0, 0.5], False)):
        Y, _ = core.follow(g, model, x, q, np.array(v))
        # C2 with the state: its position and velocity.
        assert np.allclose(g.matrix(np.array([0.0]), 0) @ Y, q)
        assert np.allclose(g.matrix(np.array([0.0]), 1) @ Y, x[3:6])
        tau = np.linspace(0.0, g.knots[-1], 401)
        speed = np.linalg.norm(g.matrix(tau, 1) @ Y, axis=1)
        accel = np.linalg.norm(g.matrix(tau, 2) @ Y, axis=1)
        assert speed.max() <= (1 - model.margin) * model.v_max + 1e-12
        assert accel.max() <= acceleration_cap(model) + 1e-9
        if settles:  # after the first knot interval, at v
            assert np.allclose(g.matrix(np.array([1.0, 5.0]), 1) @ Y, v)


def test_the_controller_table_is_checked():
    with pytest.raises(ScenarioError, match=r"controller\.kind"):
        load("marine", ["controller.kind=pid"])
    with pytest.raises(ScenarioError, match=r"controller\.lookahead"):
        load("marine", ["controller.kind=nsb", "controller.lookahead=0"])
    assert load("unicycle", ["controller.kind=nsb"]).control.kind == "nsb"


@pytest.mark.parametrize("vehicle", ["marine", "unicycle"])
def test_distributed_nsb_estimates_the_barycenter_from_neighbours(vehicle):
    """The variant without a central process (in process only): each vehicle's
    barycenter from its ring neighbours and its own s, in consensus. On marine
    (ΔT = 1 s) the Euler step of the consensus it had before drove the s_i apart."""
    r = run_one("nsb", vehicle, ["controller.estimate=neighbours"], 120.0)
    late = r.t >= 70
    assert r.path_error[late].max() < 1.0
    # Measured: 0.057 m (marine), 0.032 m (unicycle) over the second half of the run.
    assert r.summary["fleet"]["max_consensus_spread_after_60s"] < 0.1


def test_a_vehicle_step_uses_the_neighbours_heard_in_the_graphs_order():
    """The distributed variant's vehicle step (NsbCore.local_step), which each agent runs
    over the bus: the fleet's step is it for every vehicle; the order its neighbours'
    packets came in changes no bit; one not heard weighs nothing, in the barycenter
    estimate, the formation term and the s consensus."""
    scn = load("marine", ["controller.kind=nsb", "controller.estimate=neighbours"])
    core = make_nsb(scn)
    X = PlantCore(scn).initial_states()
    mem = NsbMemory(np.arange(6.0))  # every vehicle's s its own
    fleet = core.step(mem, X, 0.0, 0)
    peers = [NsbPeer(core.point(x), float(s)) for x, s in zip(X, mem.s, strict=True)]
    heard = {4: peers[4], 2: peers[2]}  # 4's packet came first
    mine = core.local_step(3, peers[3], X[3], heard, 0.0, 0)
    assert mine.s == fleet.memory.s[3]
    assert np.array_equal(mine.plan.Y, fleet.plans[3].Y)
    g = core.basis.greville
    s_dot = (mine.plan.S[-1] - mine.plan.S[0]) / (g[-1] - g[0])
    pull = sum(core.mixing[3, j] * (peers[j].s - 3.0) for j in (2, 4))
    assert mine.s == pytest.approx(3.0 + pull + s_dot * scn.horizon.dt, abs=1e-12)
    alone = core.local_step(3, peers[3], X[3], {2: peers[2]}, 0.0, 0)
    s_dot = (alone.plan.S[-1] - alone.plan.S[0]) / (g[-1] - g[0])
    pull = core.mixing[3, 2] * (peers[2].s - 3.0)
    assert alone.s == pytest.approx(3.0 + pull + s_dot * scn.horizon.dt, abs=1e-12)
    assert not np.allclose(alone.velocity, mine.velocity)


@pytest.mark.parametrize("graph", ["ring", "star"])
def test_the_s_consensus_step_keeps_the_mean_and_shrinks_every_disagreement(graph):
    n = 6
    if graph == "ring":
        nbrs = [[(i - 1) % n, (i + 1) % n] for i in range(n)]
    else:
        nbrs = [list(range(1, n))] + [[0] for _ in range(1, n)]
    for fraction in (0.05, 0.5, 1.0):
        M = consensus_step(nbrs, fraction)
        assert np.allclose(M.sum(axis=0), 1) and np.allclose(M.sum(axis=1), 1)
        # On the disagreements (mean zero), every mode shrinks.
        P = np.eye(n) - np.full((n, n), 1 / n)
        assert np.abs(np.linalg.eigvals(P @ M @ P)).max() < 1


def test_the_barycenter_track_measures_distance_to_the_path_and_speed():
    # Three vehicles about a barycenter 2 m left of a line at 45°, moving along it at
    # 0.8 m/s: 2 m off, 0.8 m/s, whatever the slots.
    path = make_path("line", heading=np.pi / 4)
    t = np.linspace(0.0, 50.0, 501)
    along, left = np.array([1.0, 1.0]) / np.sqrt(2), np.array([-1.0, 1.0]) / np.sqrt(2)
    b = 0.8 * t[:, None] * along + 2.0 * left
    slots = np.array([[3.0, 0.0], [-1.5, 2.0], [-1.5, -2.0]])
    track = barycenter_track(path, t, b[:, None, :] + slots[None], 60.0)
    assert np.allclose(track.cross_track, 2.0, atol=1e-9)
    assert np.allclose(track.speed, 0.8)
    # On a curve, between the samples: a barycenter on the path is on it to a nanometre.
    sine = make_path("sine", amplitude=15.0, wavelength=200.0)
    on = sine.position(np.linspace(0.0, 40.0, 401) + 0.0123)
    track = barycenter_track(sine, t[: len(on)], on[:, None, :], 60.0)
    assert track.cross_track.max() < 1e-9
    # And on the quadrotor's helix (κ = 0.25 1/m), where the chords between the 2 cm
    # samples are 12 µm off the path: to a nanometre.
    helix = make_path("helix", center=[0.0, 4.0, 1.0], radius=4.0, pitch=2.0)
    on = helix.position(np.linspace(0.0, 40.0, 401) + 0.0123)
    track = barycenter_track(helix, t[: len(on)], on[:, None, :], 60.0)
    assert track.cross_track.max() < 1e-9
    # Nearest to the first sample (s = -50): its distance, not NaN.
    behind = sine.position(np.array([-60.0]))
    track = barycenter_track(sine, t[:2], np.repeat(behind, 2, axis=0)[:, None, :], 60.0)
    assert np.allclose(track.cross_track, np.linalg.norm(behind[0] - sine.position(-50.0)))


def test_the_s_consensus_gain_pulls_the_vehicles_together_at_any_size():
    # Marine, ΔT = 1 s: k_c = 5 1/s moves all the way to the average each step, where
    # the Euler step would have a factor of -19. Measured spreads after 60 s: 0.100 m
    # without consensus (the positions couple the s_i too), 0.064 and 0.050 m.
    spread = {}
    for k_c in (0.0, 0.5, 5.0):
        over = ["controller.estimate=neighbours", f"controller.k_consensus={k_c}"]
        r = run_one("nsb", "marine", over, 120.0)
        spread[k_c] = r.summary["fleet"]["max_consensus_spread_after_60s"]
        assert r.path_error[r.t >= 70].max() < 1.0
    assert spread[5.0] < spread[0.5] < 0.8 * spread[0.0]
