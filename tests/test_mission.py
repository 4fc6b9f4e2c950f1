"""Scheduled formation changes (`[[mission]]`, agents.mission): every agent switches at
the same step, and the fleet regroups without breaking the separation."""

from __future__ import annotations

import numpy as np
import pytest

from agents.formation import line_offsets, triangle_offsets
from agents.mission import schedule
from sim.fleet.runner import simulate
from sim.scenario import ScenarioError, load
from sim.watch.output import write_run

# A line at half speed, then the triangle at full speed again.
LINE_TRIANGLE = (
    'mission=[{at=60.0, formation={shape="line", side=8.0}, speed=0.5}, '
    '{at=130.0, formation={shape="triangle"}, speed=1.0}]'
)


def test_the_formation_changes_at_the_first_step_that_reaches_it() -> None:
    scn = load("unicycle", ['mission=[{at=0.25, formation={shape="line", side=4.0}}]'])
    plan = schedule(scn.controller)  # ΔT = 0.1 s
    assert np.array_equal(plan.at(0.2), triangle_offsets(20.0, 6))
    # The step from 0.3 s holds the line: a sample inside the step before does not.
    assert np.array_equal(plan.at(0.29), triangle_offsets(20.0, 6))
    assert np.array_equal(plan.at(0.3), line_offsets(4.0, 6))
    assert np.array_equal(plan.at(50.0), line_offsets(4.0, 6))


def test_bad_missions_are_named() -> None:
    for bad, field in [
        ('mission=[{at=10.0, formation={shape="line"}}, {at=5.0}]', r"mission\[1\]\.at"),
        ("mission=[{at=10.0, formation={colour=1}}]", r"mission\[0\]\.formation.*colour"),
        ('mission=[{at=10.0, formation={shape="star"}}]', r"mission\[0\]\.formation"),
        ("mission=[{at=10.0, formation={vehicles=3}}]", r"mission\[0\]\.formation.*vehicles"),
        ("mission=[{at=10.0, speed=2.0}]", r"mission\[0\]\.speed"),  # s_T / T = 1.5
    ]:
        with pytest.raises(ScenarioError, match=field):
            load("marine", [bad])


def test_triangle_line_triangle_keeps_the_separation_and_forms_each(tmp_path) -> None:
    scn = load("marine", ["safety.separation=2.2", LINE_TRIANGLE])
    summary = write_run(scn, simulate(scn), tmp_path)
    ts = np.load(tmp_path / "timeseries.npz")
    t, err = ts["t"], ts["path_error"].max(axis=1)
    assert summary["fleet"]["min_separation"]["distance"] >= 2.2 - 0.01
    for at, until, speed in ((60.0, 130.0, 0.5), (130.0, 200.0, 1.0)):
        assert err[(t >= at) & (t < at + 1.0)].max() > 1.0  # every slot moved at once
        assert err[(t >= at + 60.0) & (t < until)].max() <= 0.01
        settled = (t >= at + 40.0) & (t < until)
        assert np.abs(ts["s_dot"][settled] - speed).max() <= 0.02 * speed
    assert summary["status"] == "ok"  # regrouping is no divergence


def test_a_live_change_is_decoded_whole_or_refused_with_its_reason() -> None:
    from net.mission import MissionMsg, decode, encode
    from net.rejected import Rejected

    got = decode(encode(MissionMsg(40, {"shape": "line", "side": 8}, 0.0)))
    assert (got.step, got.formation, got.speed) == (40, {"shape": "line", "side": 8.0}, 0.0)
    bad = {
        b"\xc1 not msgpack": "malformed",
        encode(MissionMsg(-1, {"shape": "line"}, 0.0)): "value",
        encode(MissionMsg(3, {"plane": "vertical"}, 0.0)): "field",
        encode(MissionMsg(3, {"side": float("nan")}, 0.0)): "type",
        encode(MissionMsg(3, {}, 0.0)): "value",
    }
    for payload, reason in bad.items():
        with pytest.raises(Rejected) as e:
            decode(payload)
        assert e.value.reason == reason, (payload, e.value)


def test_a_live_change_is_added_to_the_schedule_or_refused() -> None:
    from agents.process import make_core
    from net.mission import MissionMsg

    core = make_core(load("marine").controller, 0)
    core.with_mission(MissionMsg(40, {"shape": "line", "side": 8.0}, 0.0), now=10)
    core.with_mission(MissionMsg(100, {"shape": "triangle"}, 0.0), now=50)
    assert core.schedule.times == (0.0, 40.0, 100.0)
    assert np.array_equal(core.schedule.at(39.0), triangle_offsets(20.0, 6))
    assert np.array_equal(core.schedule.at(40.0), line_offsets(8.0, 6))
    assert np.array_equal(core.schedule.at(100.0), triangle_offsets(20.0, 6))
    for step, formation, speed, path, why in (
        (50, {"shape": "line"}, 0.0, {}, "past"),
        (60, {"shape": "circle"}, 0.0, {}, "unknown shape"),
        (60, {"side": -1.0}, 0.0, {}, "positive"),
        # marine has no [[mission]] speed: U_d is no parameter of its problem.
        (60, {}, 0.5, {}, "parameter"),
        (60, {}, 0.0, {"kind": "spiral"}, "unknown path kind"),
        (60, {}, 0.0, {"kind": "line", "params": {"radius": 3.0}}, "unknown parameter"),
        (
            60,
            {},
            0.0,
            {"kind": "helix", "params": {"center": [0, 0, 1], "radius": 3, "pitch": 2}},
            "3-D path",
        ),
    ):
        with pytest.raises(ValueError, match=why):
            core.with_mission(MissionMsg(step, formation, speed, path), now=50)
    assert core.schedule.times == (0.0, 40.0, 100.0)


def test_a_live_speed_change_is_taken_where_u_d_is_a_parameter() -> None:
    from agents.process import make_core
    from net.mission import MissionMsg

    core = make_core(load("marine", [LINE_TRIANGLE]).controller, 0)
    # Live from step 100: the scheduled triangle of 130 s is superseded.
    core.with_mission(MissionMsg(100, {"shape": "triangle"}, 0.7), now=50)
    assert core.schedule.times == (0.0, 60.0, 100.0)
    assert core.schedule.speed(99.0) == 0.5 and core.schedule.speed(100.0) == 0.7
    assert core.schedule.speed(200.0) == 0.7


def test_a_path_change_restarts_s_on_the_new_path_and_the_fleet_forms_on_it(tmp_path) -> None:
    """[[mission]] path: from 60 s every agent flies the line from its start (s = 0 on it),
    the plant measures against it, and the fleet forms there with the separation kept."""
    line = {"start": [57.0, 14.0], "heading": -0.3}
    change = 'mission=[{at=60.0, path={kind="line", params={start=[57.0, 14.0], heading=-0.3}}}]'
    scn = load("marine", ["safety.separation=2.2", change, "run.duration=140"])
    summary = write_run(scn, simulate(scn), tmp_path)
    ts = np.load(tmp_path / "timeseries.npz")
    t, s, q_d = ts["t"], ts["s"], ts["q_d"]
    assert s[t < 60.0].max() > 55.0 and np.abs(s[(t >= 60.0) & (t < 60.05)]).max() < 0.1
    heading = np.array([np.cos(-0.3), np.sin(-0.3)])
    normal = np.array([-heading[1], heading[0]])
    bary = q_d[t >= 60.0].mean(axis=1) - np.asarray(line["start"])
    assert np.abs(bary @ normal).max() < 1e-9  # the slots' barycentre is on the line
    err = ts["path_error"].max(axis=1)
    assert err[(t >= 120.0)].max() <= 0.01
    assert summary["fleet"]["min_separation"]["distance"] >= 2.2 - 0.01
    assert summary["missions"][0]["path"] == {"kind": "line", "params": line}
    assert summary["fleet"]["fallbacks"] == 0
