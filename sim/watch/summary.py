"""Figures of merit of a run, computed from what the plant executed."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sim.fleet.runner import Fleet
from sim.scenario import Scenario
from sim.vehicles import plant_vehicle
from sim.watch.obstacles import obstacle_figures
from sim.watch.separation import min_separation
from sim.watch.verdict import describe, judge_run


def desired(fleet: Fleet, s: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """q_d,i(s_i) = p(s_i) + R_p(s_i) Δp_i (9), on the exact path: (K, N, n_q); with a
    `[[mission]]`, the path and Δp_i of the formation flown at each time t (agents.mission)."""
    if fleet.schedule is not None and t is not None:
        return fleet.schedule.desired(s, t)
    R = fleet.path.rotation(s)
    return fleet.path.position(s) + np.einsum("kiab,ib->kia", R, fleet.offsets)


def timeseries(fleet: Fleet, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays of timeseries.npz."""
    q_d = desired(fleet, arrays["s"], arrays["t"])
    return {
        "t": arrays["t"],
        "q": arrays["q"],
        "q_d": q_d,
        "s": arrays["s"],
        "u": arrays["u"],
        "s_dot": arrays["s_dot"],
        "path_error": np.linalg.norm(arrays["q"] - q_d, axis=-1),
    }


def after(name: str, settle: float) -> str:
    """The summary key of a figure counted from t >= settle (`verdict.settle`), which
    says its settle time: `max_path_error_after_60s`."""
    return f"{name}_after_{settle:g}s"


def _stat(values: np.ndarray, fn: Callable[[np.ndarray], float]) -> float | None:
    """`fn` of the finite values; None when there are none (steps whose metrics never
    came, in real time)."""
    v = values[np.isfinite(values)]
    return float(fn(v)) if v.size else None


def summarize(
    scn: Scenario,
    ts: dict[str, np.ndarray],
    arrays: dict[str, np.ndarray],
    incomplete: str | None = None,
) -> dict:
    """summary.json: per agent and for the fleet, errors counted from `verdict.settle`;
    `incomplete` says why the run ended before its planned duration."""
    settle = scn.verdict.settle
    t, err = ts["t"], ts["path_error"]
    late = t >= settle
    vehicle = plant_vehicle(scn)
    viol = vehicle.input_violation(ts["u"])
    saturated, attempts = vehicle.saturated(ts["u"]), vehicle.limit_attempts(ts["u"])
    solve = arrays["solve_ms"]
    # Solves that hit max_iter or ran out of line search (agents.sqp.truncated); a
    # centralised run or an old log has none recorded.
    truncated = arrays.get("truncated", np.zeros(solve.shape, dtype=int))
    dt_s = np.diff(t, append=t[-1] + (t[1] - t[0]))
    e = ts["q"] - ts["q_d"]
    Q = np.asarray(scn.cost.Q_p, float)
    # U_d at each sample: a mission may change it (agents.mission).
    plan = Fleet(scn).schedule
    U_d = plan.speeds_along(t) if plan else np.full(len(t), scn.cost.U_d)
    stage = np.einsum("kia,ab,kib->k", e, Q, e) + scn.cost.Q_s * (
        (ts["s_dot"] - U_d[:, None]) ** 2
    ).sum(1)
    bary = ts["q"].mean(axis=1)
    speed = np.linalg.norm(np.gradient(bary, t, axis=0), axis=1)
    closest, closest_to = min_separation(ts["q"], t)
    agents = []
    for i in range(scn.vehicles):
        agents.append(
            {
                "agent": i,
                after("max_path_error", settle): float(err[late, i].max()) if late.any() else None,
                "max_input_violation": float(viol[:, i].max()),
                # Samples with an actuator at a limit, and those where more was asked.
                "saturated_fraction": float(saturated[:, i].mean()),
                after("saturated_fraction", settle): float(saturated[late, i].mean())
                if late.any()
                else None,
                "limit_attempts": int(attempts[:, i].sum()),
                "fallbacks": int(arrays["fallback"][:, i].sum()),
                "truncated_solves": int(truncated[:, i].sum()),
                "solve_ms_median": _stat(solve[:, i], np.median),
                "solve_ms_p90": _stat(solve[:, i], lambda v: np.percentile(v, 90)),
                "min_separation": closest_to[i],
            }
        )
    spread = ts["s"].max(axis=1) - ts["s"].min(axis=1)
    verdict = step_verdict(scn, ts, arrays)
    fleet = {
        after("max_consensus_spread", settle): float(spread[late].max()) if late.any() else None,
        "closed_loop_cost": float((stage * dt_s).sum()),
        after("max_barycenter_speed_error", settle): float(
            (np.abs(speed[late] - U_d[late]) / U_d[late]).max()
        )
        if late.any()
        else None,
        after("max_path_error", settle): float(err[late].max()) if late.any() else None,
        "fallbacks": int(arrays["fallback"].sum()),
        "truncated_solves": int(truncated.sum()),
        "steps": int(solve.shape[0]),
        # The closest two controlled points came, with `separation` the distance asked
        # for (0: none asked).
        "min_separation": closest,
        "separation": scn.safety.separation,
    }
    if scn.obstacles:
        fleet["obstacles"] = obstacle_figures(scn, ts, settle)
    missions = {}
    if scn.mission:
        # Scheduled and live (`flotilla mission`) alike: the changes flown, and their step.
        missions["missions"] = [
            {
                "at": m.at,
                "step": round(m.at / scn.horizon.dt),
                "formation": m.formation,
                "speed": m.speed,
                "path": m.path,
            }
            for m in scn.mission
        ]
    return {
        "status": verdict["status"],
        "verdict": verdict,
        "scenario": scn.run.name,
        "vehicle": scn.run.vehicle,
        "duration": float(t[-1] - t[0] + dt_s[-1]),
        "settle_time": settle,
        "complete": incomplete is None,
        "incomplete_reason": incomplete,
        "agents": agents,
        "fleet": fleet,
        **missions,
    }


def step_verdict(scn: Scenario, ts: dict[str, np.ndarray], arrays: dict[str, np.ndarray]) -> dict:
    """sim.watch.verdict's judgement, one row a step: the largest path error within the step,
    s at its start, and whether the agent's solver failed (a command that came late is
    the network's or the agent's delay, not a failed solve)."""
    K, N = arrays["fallback"].shape
    sub = len(ts["t"]) // K
    err = ts["path_error"][: K * sub].reshape(K, sub, N).max(axis=1)
    failed = arrays["fallback"] & ~arrays["late"]
    s = ts["s"][::sub][:K]
    t = ts["t"][::sub][:K]
    # A scheduled formation change (agents.mission) moves every slot at once: the fleet
    # has `settle` seconds to regroup before its path error and s-spread count again.
    for m in scn.mission:
        regroup = ((t >= m.at - 1e-9) & (t < m.at + scn.verdict.settle))[:, None]
        err = np.where(regroup, 0.0, err)
        s = np.where(regroup, s.mean(axis=1, keepdims=True), s)
    return judge_run(scn.verdict, t, err, s, failed, arrays["holding"])


def table(summary: dict) -> str:
    """The summary as a plain-text table for stdout."""
    settle = summary["settle_time"]

    def ms(v: float | None) -> str:
        return "—" if v is None else f"{v:.3f}"

    def num(v: float | None, spec: str = ".3e") -> str:
        return "—" if v is None else format(v, spec)

    head = f"max|q~|@>={settle:g}s (m)"
    rows = [f"agent  {head:>17}  max input viol.  fallbacks  truncated  solve ms (median / p90)"]
    for a in summary["agents"]:
        rows.append(
            f"{a['agent']:>5}  {num(a[after('max_path_error', settle)]):>17}  "
            f"{num(a['max_input_violation'], '.2e'):>15}  {a['fallbacks']:9d}  "
            f"{a.get('truncated_solves', 0):9d}  "
            f"{ms(a['solve_ms_median']):>8} / {ms(a['solve_ms_p90'])}"
        )
    f = summary["fleet"]
    rows.append(
        f"fleet: max s-spread after {settle:g} s = "
        f"{num(f[after('max_consensus_spread', settle)])}, "
        f"closed-loop cost = {num(f['closed_loop_cost'], '.4f')}, "
        f"barycenter speed error = {num(f[after('max_barycenter_speed_error', settle)])}"
    )
    if c := f.get("min_separation"):
        asked = f" (separation {f['separation']:g} m)" if f.get("separation") else ""
        i, j = c["pair"]
        rows.append(
            f"closest: {c['distance']:.3f} m, vehicles {i} and {j} at t = {c['t']:g} s{asked}"
        )
    if o := f.get("obstacles"):
        c = o["min_clearance"]
        rows.append(
            f"obstacles: closest {c['distance']:.3f} m (clearance {o['clearance']:g} m), "
            f"vehicle {c['vehicle']} at t = {c['t']:g} s; path error in the detour "
            f"{num(o['max_path_error_in_detour'])}, "
            f"outside {num(o['max_path_error_outside_detour'])}, "
            f"formed {num(o['formed_after_detour_s'], 'g')} s after it"
        )
    if not summary["complete"]:
        rows.append(f"incomplete: {summary['incomplete_reason']}")
    rows.append(describe(summary["verdict"]))
    return "\n".join(rows)
