"""Mutation check: make small realistic bugs, one at a time, in a temporary copy of the
repository, and run the fast tests that should catch each one.

    python -m tests.mutations            # every mutation, a table of caught and survived
    python -m tests.mutations -k alpha   # those whose name contains "alpha"

A mutation is caught when one of its tests fails an assertion; a test that raises
something else instead counts as "crashed", not caught. The copy is made once,
from the files git tracks or would track, each mutation is undone before the next, and
the tests run with the copy first on the import path, so nothing leaks into the
working tree. Before any mutation the selected tests must pass on the unchanged copy.
The exit status is 0 only if every mutation was caught.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str
    old: str  # must occur exactly once in the file
    new: str
    tests: tuple[str, ...]  # pytest node ids or files, relative to the repository


MUTATIONS = [
    # The bugs of issue 20 that the suite let through or caught only far away.
    Mutation(
        "lies-believed",
        "agents/plausibility.py",
        "elif np.max(np.abs(e)) > WINDOW * s_T:",
        "elif False:",
        ("tests/test_plausibility.py",),
    ),
    Mutation(
        "rough-changes-believed",
        "agents/plausibility.py",
        'reason = "rough"',
        "return None, Trust(w, e, r, 0, e, r)",
        ("tests/test_plausibility.py::test_each_rule_names_what_is_wrong",),
    ),
    Mutation(
        "first-rounds-judged-by-every-rule",
        "agents/core.py",
        "regroup_until=self.cfg.admm.K_init,",
        "regroup_until=0,",
        (
            "tests/test_plausibility.py::"
            "test_a_fleet_started_far_apart_rejects_no_packet_while_it_agrees",
        ),
    ),
    Mutation(
        "liars-never-isolated",
        "agents/core.py",
        "isolated = mem.isolated | liars",
        "isolated = mem.isolated",
        ("tests/test_plausibility.py",),
    ),
    Mutation(
        "admm-alpha-fixed",
        "agents/core.py",
        "alpha = self.cfg.admm.alpha",
        "alpha = 0.5",
        ("tests/test_core.py",),
    ),
    Mutation(
        "triangle-rotated",
        "agents/formation.py",
        "    return offsets - offsets.mean(axis=0)",
        "    c, s = np.cos(0.1), np.sin(0.1)\n"
        "    return (offsets - offsets.mean(axis=0)) @ np.array([[c, s], [-s, c]])",
        ("tests/test_formation.py",),
    ),
    Mutation(
        "dead-neighbours-weighed",
        "agents/core.py",
        "d = len(z)  # the live neighbours",
        "d = len(self.neighbours)  # the live neighbours",
        ("tests/test_core.py",),
    ),
    Mutation(  # the same bug, seen by a fleet whose link is cut and healed
        "dead-neighbours-weighed-fleet",
        "agents/core.py",
        "d = len(z)  # the live neighbours",
        "d = len(self.neighbours)  # the live neighbours",
        ("tests/test_faults.py::test_two_neighbours_that_lost_each_other_meet_again",),
    ),
    Mutation(
        "sqp-no-line-search",
        "agents/sqp.py",
        "if change <= 1e-4 * t * slope:",
        "if True:",
        ("tests/test_solver.py::test_the_line_search_keeps_gauss_newton_from_overshooting",),
    ),
    Mutation(
        "forget-does-not-wake",
        "net/barrier.py",
        "self._expected = self._expected - {sender}\n            self._cond.notify_all()",
        "self._expected = self._expected - {sender}",
        ("tests/test_net_barrier.py::test_forget_releases_a_wait_in_progress",),
    ),
    Mutation(
        "codec-accepts-nan",
        "net/codec.py",
        "        if not np.isfinite(a).all():",
        "        if False:",
        ("tests/test_fuzz.py::test_one_bad_field_at_a_time_is_rejected_by_the_field_checks",),
    ),
    # More of the same kind: each a one-line slip that still runs.
    Mutation(
        "packet-one-rho",
        "agents/admm.py",
        "return 2.0 * rho * s - z_ij",
        "return rho * s - z_ij",
        ("tests/test_core.py::test_packets_are_two_rho_s_minus_z",),
    ),
    Mutation(
        "relaxation-swapped",
        "agents/admm.py",
        "return (1.0 - alpha) * z_ij + alpha * w_ji",
        "return alpha * z_ij + (1.0 - alpha) * w_ji",
        ("tests/test_core.py::test_absorb_relaxes_with_the_scenarios_alpha",),
    ),
    Mutation(
        "rejoined-neighbour-z-zero",
        "agents/core.py",
        "z = {j: mem.z[j] if j in mem.z else rho * mem.S",
        "z = {j: mem.z[j] if j in mem.z else 0.0 * mem.S",
        ("tests/test_core.py::test_a_neighbour_taken_back_starts_at_rho_s",),
    ),
    Mutation(
        "offset-rotated-backwards",
        "agents/pathmodel.py",
        "q = pos + rot @ offset  # (3, K, n_q)",
        "q = pos + np.swapaxes(rot, -1, -2) @ offset  # (3, K, n_q)",
        ("tests/test_closed_loop.py::test_marine_converges_to_the_formation",),
    ),
    Mutation(
        "sine-amplitude-shared",
        "agents/paths.py",
        "self.amplitude * np.sin(self._k * x)], axis=-1)",
        "0.9 * self.amplitude * np.sin(self._k * x)], axis=-1)",
        ("tests/test_closed_loop.py::test_marine_converges_to_the_formation",),
    ),
    Mutation(
        "desired-speed-ignored",
        "agents/problem.py",
        "speed = apply(Eds, S) - self.cfg.cost.U_d",
        "speed = apply(Eds, S) - 1.0",
        ("tests/test_plumbing.py::test_the_value_changes_the_run[cost.U_d]",),
    ),
    Mutation(
        "fit-weights-ignored",
        "agents/paths.py",
        "sw = (1.0 / (1.0 + self.nodes / weight_length))[:, None]",
        "sw = np.ones_like(self.nodes)[:, None]",
        ("tests/test_plumbing.py::test_the_value_changes_the_run[horizon.fit_weight_length]",),
    ),
    Mutation(
        "k-init-ignored",
        "sim/fleet/runner.py",
        "return max(1, scn.admm.K_init)",
        "return 20",
        ("tests/test_plumbing.py::test_the_value_changes_the_run[admm.K_init]",),
    ),
    Mutation(
        "ring-left-open",
        "agents/formation.py",
        "pairs = [(i, (i + 1) % n) for i in range(n)] if n > 2 else [(0, 1)]",
        "pairs = [(i, i + 1) for i in range(n - 1)]",
        ("tests/test_formation.py",),
    ),
    Mutation(
        "nsb-consensus-unweighted",
        "agents/nsb.py",
        "W[i, j] = 1.0 / (1 + max(len(nb), len(neighbours[j])))",
        "W[i, j] = 1.0",
        (
            "tests/test_compare.py::"
            "test_the_s_consensus_step_keeps_the_mean_and_shrinks_every_disagreement",
        ),
    ),
    Mutation(
        "nsb-neighbours-s-ignored",
        "agents/nsb.py",
        "mixed = s + sum(self.mixing[i, j] * (heard[j].s - s) for j in nb)",
        "mixed = s",
        (
            "tests/test_compare.py::"
            "test_a_vehicle_step_uses_the_neighbours_heard_in_the_graphs_order",
        ),
    ),
    Mutation(
        "agents-hear-every-estimate",
        "net/security.py",
        'f"{p}/estimate/*/{i}",',
        'f"{p}/estimate/**",',
        ("tests/test_security.py::test_an_agent_tells_and_hears_only_its_own_estimates",),
    ),
    Mutation(
        "plant-waits-for-agents-under-nsb",
        "sim/fleet/roles.py",
        'return dict.fromkeys(range(scn.vehicles), keys.member("nsb", 0))',
        'return dict.fromkeys(range(scn.vehicles), keys.member("agent", 0))',
        ("tests/test_nsb_process.py::test_every_vehicle_holds_when_the_nsb_process_is_gone",),
    ),
    Mutation(
        "silent-one-round-late",
        "agents/roster.py",
        "if self._misses[i] >= self.silent_rounds:",
        "if self._misses[i] > self.silent_rounds:",
        (
            "tests/test_faults.py::"
            "test_the_roster_drops_the_dead_and_the_silent_and_takes_them_back",
        ),
    ),
    Mutation(
        "barrier-takes-a-finished-tag",
        "net/barrier.py",
        "elif self._done is not None and tag <= self._done:",
        "elif self._done is not None and tag < self._done:",
        ("tests/test_net_barrier.py",),
    ),
    Mutation(
        "link-loss-inverted",
        "net/link.py",
        "lost = cfg.loss > 0 and rng.random() < cfg.loss",
        "lost = cfg.loss > 0 and rng.random() > cfg.loss",
        ("tests/test_net_link.py",),
    ),
    Mutation(
        "rk4-weights",
        "sim/plant/integrator.py",
        "k1 + 2.0 * k2 + 2.0 * k3 + k4",
        "k1 + 2.0 * k2 + k3 + 2.0 * k4",
        ("tests/test_integrator.py",),
    ),
    Mutation(
        "plane-draws-desired-tracks",
        "sim/watch/figures.py",
        "ax.plot(*q[:, i].T, color=_vehicle_colour(i)",
        "ax.plot(*q_d[:, i].T, color=_vehicle_colour(i)",
        ("tests/test_figures.py",),
    ),
    Mutation(
        "current-left-out-of-the-plant",
        "sim/vehicles/marine.py",
        "c * u_r - s * v_r + V[0],",
        "c * u_r - s * v_r,",
        ("tests/test_marine.py",),
    ),
    Mutation(
        "disagreement-moved-with-ramps",
        "agents/warmstart.py",
        "e = CarriedMap(*basis.shift_map(h.dt, 0)) if shifted else held(basis.n)",
        "e = CarriedMap(*basis.shift_map(h.dt, 0))",
        ("tests/test_warmstart.py",),
    ),
    Mutation(
        "screened-rows-tried-while-active",
        "agents/sqp.py",
        "step = None if lam_g[self.n_kept :].any() else self._reduced_step()",
        "step = self._reduced_step()",
        (
            "tests/test_solver.py::"
            "test_a_screened_row_is_left_out_while_slack_and_kept_while_its_multiplier_says_active",
        ),
    ),
    Mutation(
        "input-rows-kept",
        "agents/problem.py",
        "screened = trailing_inequalities(lbg, ubg)",
        "screened = 0",
        ("tests/test_solver.py::test_a_unicycle_qp_goes_without_its_input_rows",),
    ),
    Mutation(
        "fallback-streak-never-grows",
        "sim/watch/verdict.py",
        "self._streak + 1, 0)",
        "self._streak, 0)",
        ("tests/test_verdict.py::test_fallbacks_in_a_row_count_per_agent_and_reset",),
    ),
    Mutation(
        "holding-vehicles-judged",
        "sim/watch/verdict.py",
        "live = ~np.asarray(holding, bool)",
        "live = np.ones(len(error), bool)",
        (
            "tests/test_verdict.py::"
            "test_a_holding_vehicle_degrades_the_run_and_is_left_out_of_errors_and_spread",
        ),
    ),
    Mutation(
        "autopilot-flies-the-truth",
        "sim/vehicles/marine.py",
        "return marine_autopilot(seen, r0, r1, r2, p, kp, kd, field_current(fd, p, x)), seen",
        "return marine_autopilot(x, r0, r1, r2, p, kp, kd, field_current(fd, p, x)), seen",
        ("tests/test_field.py::test_autopilot_flies_on_the_navigation",),
    ),
    Mutation(
        "epoch-takes-the-later",
        "net/clock.py",
        "elif e < mine and self.clock.now() < mine:",
        "elif e > mine and self.clock.now() < mine:",
        ("tests/test_vehicles.py::test_crossing_proposals_settle_on_the_earlier",),
    ),
    Mutation(
        "vehicle-navigation-of-another-row",
        "sim/plant/core.py",
        "fleet[self.members] = X",
        "fleet[[0]] = X",
        (
            "tests/test_vehicles.py::test_a_simulated_vehicle_flies_as_its_column_of_the_fleets_plant",
        ),
    ),
    Mutation(
        "wheels-accelerate-at-once",
        "sim/vehicles/unicycle.py",
        "-w.alpha_max, w.alpha_max)",
        "-np.inf, np.inf)",
        ("tests/test_wheels.py::test_wheels_accelerate_at_their_limit",),
    ),
]


def copy_repository(dest: Path) -> None:
    """The files git tracks or would track (untracked, not ignored), as they are now."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for rel in filter(None, (p.decode() for p in listed)):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def run_tests(copy: Path, tests: tuple[str, ...], timeout: float) -> tuple[int, float, str]:
    """pytest's exit status on `tests` in the copy, the seconds it took, and its output."""
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests]
    start = time.monotonic()
    try:
        res = subprocess.run(
            cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout
        )
        rc, output = res.returncode, res.stdout + res.stderr
    except subprocess.TimeoutExpired:
        rc, output = -1, "timed out"
    return rc, time.monotonic() - start, output


def failed_an_assertion(output: str) -> bool:
    """Whether every failure pytest reports ends in an assertion: its traceback's last
    line, `path.py:LINE: AssertionError`, rather than an exception the mutation made
    some code raise."""
    ends = re.findall(r"^[\w/.\-]+\.py:\d+: (\w+)$", output, flags=re.MULTILINE)
    return bool(ends) and all(e == "AssertionError" for e in ends)


def imports_from(copy: Path) -> bool:
    """Whether a process started as the tests are imports the packages from the copy."""
    env = dict(os.environ, PYTHONPATH=str(copy))
    out = subprocess.run(
        [sys.executable, "-c", "import agents, net, sim; print(agents.__file__, sim.__file__)"],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
    ).stdout
    return all(Path(p).is_relative_to(copy) for p in out.split())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-k", default="", help="only mutations whose name contains this")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per test run")
    args = parser.parse_args(argv)
    chosen = [m for m in MUTATIONS if args.k in m.name]
    if not chosen:
        print(f"no mutation's name contains {args.k!r}")
        return 2
    with tempfile.TemporaryDirectory(prefix="flotilla-mutations-") as tmp:
        copy = Path(tmp)
        copy_repository(copy)
        if not imports_from(copy):
            print("the copy's packages are not the ones imported; refusing to run")
            return 2
        every = tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        rc, seconds, output = run_tests(copy, every, args.timeout * 2)
        print(f"unmutated: the {len(every)} selections pass: {rc == 0} ({seconds:.0f} s)")
        if rc != 0:
            print(output[-5000:])
            return 2
        rows = []
        for m in chosen:
            path = copy / m.file
            original = path.read_text()
            if original.count(m.old) != 1:
                rows.append((m, "not applied", 0.0))
                continue
            path.write_text(original.replace(m.old, m.new))
            try:
                rc, seconds, output = run_tests(copy, m.tests, args.timeout)
            finally:
                path.write_text(original)
            verdict = {1: "caught", 0: "SURVIVED", -1: "timeout"}.get(rc, f"error (rc {rc})")
            if rc == 1 and not failed_an_assertion(output):
                verdict = "crashed"  # a test raised something else: not caught by a check
            rows.append((m, verdict, seconds))
            print(f"  {m.name}: {verdict} ({seconds:.1f} s)", flush=True)
    print()
    print(f"{'mutation':<32} {'file':<20} {'result':<12} {'s':>6}  tests")
    for m, verdict, seconds in rows:
        tests = ", ".join(t.removeprefix("tests/") for t in m.tests)
        print(f"{m.name:<32} {m.file:<20} {verdict:<12} {seconds:6.1f}  {tests}")
    caught = sum(v == "caught" for _, v, _ in rows)
    print(f"\n{caught} of {len(rows)} caught")
    return 0 if caught == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
