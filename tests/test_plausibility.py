"""Packets that lie (agents.plausibility) and the faults that send them (agents.faults):
rejected, counted, and their sender isolated, while honest packets always pass."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from agents.faults import Liar, ValueFault
from agents.plausibility import JUMP, ROUGH, WINDOW, Trust, judge
from sim.fleet.inprocess import run_shells
from sim.fleet.runner import Fleet
from sim.scenario import ScenarioError, load

RHO, S_T = 10.0, 75.0
S = 30.0 + np.linspace(0.0, 20.0, 12)  # an s spline over the horizon


def honest(k: int) -> np.ndarray:
    """What a neighbour at consensus sends at step k: ρ s, s moving at 1 m a step."""
    return RHO * (S + k)


def test_a_consistent_neighbour_always_passes() -> None:
    trust = Trust()
    for k in range(50):
        reason, trust = judge(honest(k) + RHO * 0.3 * np.sin(k), S + k, trust, k, RHO, S_T)
        assert reason is None, k


def test_each_rule_names_what_is_wrong() -> None:
    _, trust = judge(honest(0), S, Trust(), 0, RHO, S_T)
    assert judge(honest(0), S + 1, trust, 1, RHO, S_T)[0] == "frozen"
    assert judge(honest(1) + RHO * 1.1 * WINDOW * S_T, S + 1, trust, 1, RHO, S_T)[0] == "window"
    assert judge(honest(1) + RHO * 1.5 * JUMP * S_T, S + 1, trust, 1, RHO, S_T)[0] == "jump"
    # A zigzag within the jump allowance: its second differences are 2 ROUGH s_T.
    zigzag = RHO * 0.5 * ROUGH * S_T * np.resize([1.0, -1.0], S.shape)
    assert judge(honest(1) + zigzag, S + 1, trust, 1, RHO, S_T)[0] == "rough"
    # A smooth change as large passes: what a fleet does in a round.
    ramp = RHO * 0.8 * JUMP * S_T * np.linspace(0.0, 1.0, S.size)
    assert judge(honest(1) + ramp, S + 1, trust, 1, RHO, S_T)[0] is None


def test_the_jump_allowance_grows_with_the_rounds_since_the_last_accepted_packet() -> None:
    _, trust = judge(honest(0), S, Trust(), 0, RHO, S_T)
    moved = honest(1) + RHO * 1.5 * JUMP * S_T
    reason, later = judge(moved, S + 1, trust, 1, RHO, S_T)
    assert reason == "jump" and later.rejected == 1
    # Three rounds on, a neighbour that moved as far is believed again.
    reason, again = judge(moved + RHO, S + 1, later, 4, RHO, S_T)
    assert reason is None and again.rejected == 0


def test_noise_is_rejected_from_the_last_packet_received_too() -> None:
    # Noise of σ on every coefficient: measured from the last accepted packet alone, the
    # allowance grows with every rejection until it lets a noisy packet in, and the count
    # starts again; consecutive noisy packets differ by √2 σ, an honest one's do not, and
    # their change is rough along the horizon (√6 σ second differences from an honest
    # packet, √12 σ from a noisy one), an honest one's smooth. 2 m is within the jump
    # allowance (7.5 m here) in most coefficients.
    for sigma in (5.0, 2.0):
        for seed in range(20):
            rng = np.random.default_rng(seed)
            _, trust = judge(honest(0), S, Trust(), 0, RHO, S_T)
            rejected = []
            for k in range(1, 9):
                noisy = honest(k) + RHO * rng.normal(0.0, sigma, S.shape)
                reason, trust = judge(noisy, S + k, trust, k, RHO, S_T)
                rejected.append(reason is not None)
            # Three in a row (network.suspect_rounds) within the first eight rounds.
            assert any(all(rejected[k : k + 3]) for k in range(6)), (sigma, seed, rejected)
    # A neighbour that sent one packet beyond a round's jump is believed again two rounds
    # on: the round after, its packet is as far from the one before; not isolated.
    _, trust = judge(honest(0), S, Trust(), 0, RHO, S_T)
    reasons = []
    for k in range(1, 5):
        glitch = RHO * 1.5 * JUMP * S_T if k == 1 else 0.0
        reason, trust = judge(honest(k) + glitch, S + k, trust, k, RHO, S_T)
        reasons.append(reason)
    assert reasons == ["jump", "jump", None, None]


@pytest.mark.parametrize("kind, value", [("offset", 50.0), ("scaled", 1.5), ("noise", 5.0)])
def test_a_liar_changes_only_what_it_sends_and_only_after_its_time(kind: str, value: float) -> None:
    liar = Liar(ValueFault(agent=3, kind=kind, after=60.0, value=value, seed=1), RHO)
    w = honest(0)
    assert np.array_equal(liar.packet(2, w, 59.0), w)
    assert not np.allclose(liar.packet(2, w, 60.0), w)


def test_a_frozen_liar_repeats_its_first_packet_and_a_wrong_id_names_another() -> None:
    frozen = Liar(ValueFault(agent=3, kind="frozen", after=1.0), RHO)
    first = frozen.packet(2, honest(1), 1.0)
    assert np.array_equal(frozen.packet(2, honest(2), 2.0), first)
    wrong = Liar(ValueFault(agent=3, kind="wrong_id", after=1.0), RHO)
    assert wrong.sender(3, 6, 0.5) == 3 and wrong.sender(3, 6, 1.0) == 4
    assert wrong.outbox({2: honest(1)}, 1.0) == {}


def test_a_broken_fault_entry_is_named() -> None:
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.kind"):
        load("marine", ['faults=[{agent=3, kind="lies"}]'])
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.agent"):
        load("marine", ['faults=[{agent=9, kind="offset", value=1.0}]'])
    with pytest.raises(ScenarioError, match="one fault per agent"):
        load("marine", ['faults=[{agent=1, kind="offset"}, {agent=1, kind="frozen"}]'])


def _spread(arrays: dict[str, np.ndarray], agents: list[int], after: float) -> float:
    s = arrays["s"][arrays["t"] >= after][:, agents]
    return float((s.max(axis=1) - s.min(axis=1)).max())


def _isolations(scenario_sets: list[str], steps: int, caplog, tmp_path) -> dict[str, int]:
    """The step at which each agent isolated agent 3, in an in-process run."""
    scn = load("marine", scenario_sets)
    with caplog.at_level(logging.WARNING):
        run_shells(scn, steps, tmp_path)
    lines = [r.getMessage() for r in caplog.records if "isolates agent 3" in r.getMessage()]
    return {line.split(":")[0]: int(line.split("at step ")[1].split(":")[0]) for line in lines}


@pytest.mark.parametrize(
    "kind, value",
    [
        ("offset", 50.0),
        ("frozen", 0.0),
        ("scaled", 1.5),
        ("noise", 5.0),
        ("wrong_id", 0.0),
    ],
)
def test_a_lying_agent_is_isolated_and_the_others_stay_together(
    kind: str, value: float, caplog: pytest.LogCaptureFixture, tmp_path
) -> None:
    fault = f'faults=[{{agent=3, kind="{kind}", after=60.0, value={value}}}]'
    isolated = _isolations(["run.duration=90.0", fault], 90, caplog, tmp_path)
    # Both of its neighbours, within network.suspect_rounds rounds of the first lie.
    assert sorted(isolated) == ["agent 2", "agent 4"], isolated
    suspect = load("marine").network.suspect_rounds
    assert all(60 <= step <= 60 + suspect for step in isolated.values()), isolated
    arrays = dict(np.load(tmp_path / "timeseries.npz"))
    # The other five stay together, and on their slots.
    assert _spread(arrays, [0, 1, 2, 4, 5], 60.0) <= 1e-2
    late = arrays["t"] >= 60.0
    assert arrays["path_error"][late][:, [0, 1, 2, 4, 5]].max() <= 0.05


def test_without_the_checks_the_same_liar_drags_the_fleet(tmp_path) -> None:
    fault = 'faults=[{agent=3, kind="offset", after=60.0, value=50.0}]'
    scn = load("marine", ["run.duration=90.0", fault, "admm.check_packets=false"])
    run_shells(scn, 90, tmp_path)
    arrays = dict(np.load(tmp_path / "timeseries.npz"))
    assert _spread(arrays, [0, 1, 2, 4, 5], 60.0) > 1.0


def test_a_fleet_started_far_apart_rejects_no_packet_while_it_agrees(
    caplog: pytest.LogCaptureFixture, tmp_path
) -> None:
    # Unicycles 20 to 38 m behind their slots, headings up to ±1.2 rad: their first
    # packets jump by more than a round allows while step 0's rounds agree from each
    # agent's own guess (one jump and eight rough rejections in rounds 2 to 6 when the
    # rules judged those rounds too).
    plain = load("unicycle", ["initial.positions=[]", "initial.headings=[]"])
    fleet = Fleet(plain)
    slots = (
        fleet.path.position(np.array(0.0)) + fleet.offsets @ fleet.path.rotation(np.array(0.0)).T
    )
    rng = np.random.default_rng(7)
    pos = slots - np.array([1.0, 0.0]) * rng.uniform(20.0, 38.0, (len(slots), 1))
    pos += rng.uniform(-3.0, 3.0, slots.shape)
    heading = rng.uniform(-1.2, 1.2, len(slots))
    scn = load(
        "unicycle",
        [
            f"initial.positions={pos.tolist()}",
            f"initial.headings={heading.tolist()}",
            "initial.speeds=[]",
            "run.duration=4.0",
        ],
    )
    with caplog.at_level(logging.WARNING):
        run_shells(scn, round(4.0 / scn.horizon.dt), tmp_path)
    assert not [r for r in caplog.records if "implausible" in r.getMessage()]
