"""`flotilla compare`: the distributed spline MPC and its baselines on the same scenario,
seed and plant, in one report (docs/design.md, "Comparing controllers").

Every controller runs in process through the same pure cores as its networked run, with
the same plant: `mpc` (the distributed spline MPC, sim.fleet.runner.simulate), `central` (the
centralised MPC, simulate with `centralized`), `collocation` (the distributed MPC with
`horizon.parametrisation = "collocation"`) and `nsb` (agents.nsb, sim.fleet.nsb). The bytes
are the codec's encoded sizes (net.codec) of the packets each run would put on the
wire between vehicles.
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from net.codec import WIRE_DTYPES, encode
from net.messages import AdmmMsg, CmdMsg, StateMsg
from sim.experiments.barycenter import BarycenterTrack, barycenter_track
from sim.fleet.runner import Fleet, RunLog, init_rounds, simulate
from sim.scenario import Scenario, ScenarioError, load
from sim.vehicles import plant_vehicle
from sim.watch.figures import plot_plane
from sim.watch.summary import summarize, timeseries

CONTROLLERS = ("mpc", "central", "collocation", "nsb")
LABELS = {
    "mpc": "distributed spline MPC",
    "central": "centralised MPC",
    "collocation": "distributed collocation MPC",
    "nsb": "NSB / LOS (central)",
}
# The scenario values each controller runs with, on top of the user's.
OVERRIDES = {
    "mpc": ["controller.kind=mpc"],
    "central": ["controller.kind=mpc"],
    "collocation": ["controller.kind=mpc", "horizon.parametrisation=collocation"],
    "nsb": ["controller.kind=nsb"],
}
DPI = 110
# How the report names a baseline it left out (compare_index copies these).
NOT_RUN = "Not run:"


def _colour(name: str):
    """One colour per controller in every report, whichever ran."""
    return colormaps["tab10"](CONTROLLERS.index(name))


@dataclass
class Result:
    """One controller's run and its figures of merit."""

    name: str
    scn: Scenario
    t: np.ndarray  # (K,) sample times
    q: np.ndarray
    q_d: np.ndarray
    u: np.ndarray  # (K, N, n_u)
    path_error: np.ndarray  # (K,) the largest ‖q_i − q_d,i‖ over the fleet
    formation_error: np.ndarray  # (K,) the largest ‖(q_i − q̄) − (q_d,i − q̄_d)‖
    compute_ms: np.ndarray  # (steps,) per step: an agent's local step, or the central one's
    bytes_per_vehicle_s: float
    bary: BarycenterTrack
    wall_s: float
    summary: dict
    row: dict


def _bytes_per_step(name: str, scn: Scenario, fleet: Fleet, log: RunLog) -> np.ndarray:
    """Bytes on the inter-vehicle wire per vehicle, each step: the ADMM packets a
    vehicle sends for the distributed MPCs; for a central controller, each vehicle's
    state up and its command down (the plant is on board, so state and command of a
    distributed agent never leave its vehicle)."""
    wire = WIRE_DTYPES[scn.network.encoding]
    N, dt = scn.vehicles, scn.horizon.dt
    out = np.zeros(len(log.plans))
    x0 = np.zeros(scn.state_size)
    for k, plans in enumerate(log.plans):
        if name in ("mpc", "collocation"):
            rounds = init_rounds(scn) if k == 0 else 1
            n = len(plans[0].S)
            total = sum(
                len(encode(AdmmMsg(k, 0, i, j, np.zeros(n)), wire))
                for i in range(N)
                for j in fleet.neighbours[i]
            )
            out[k] = rounds * total / N
        else:
            total = 0
            for i, pl in enumerate(plans):
                total += len(encode(StateMsg(k, k * dt, i, x0)))
                total += len(
                    encode(
                        CmdMsg(
                            k,
                            pl.t0,
                            i,
                            scn.horizon.degree,
                            scn.horizon.T,
                            pl.Y.T,
                            pl.S,
                            pl.frame.wire,
                            False,
                        )
                    )
                )
            out[k] = total / N
    return out


def _formation_error(q: np.ndarray, q_d: np.ndarray) -> np.ndarray:
    rel = (q - q.mean(axis=1, keepdims=True)) - (q_d - q_d.mean(axis=1, keepdims=True))
    return np.linalg.norm(rel, axis=-1).max(axis=1)


def _time_to_form(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """The first time after which the error stays below `threshold`."""
    above = np.flatnonzero(err >= threshold)
    if not above.size:
        return float(t[0])
    if above[-1] + 1 >= len(t):
        return None
    return float(t[above[-1] + 1])


def run_one(name: str, scenario: str, overrides: list[str], duration: float | None) -> Result:
    scn = load(scenario, [*overrides, *OVERRIDES[name]])
    fleet = Fleet(scn)
    runners: dict[str, Callable[[Scenario, float | None], RunLog]] = {
        "mpc": simulate,
        "central": lambda scn, duration: simulate(scn, duration, centralized=True),
        "collocation": simulate,
    }
    if name == "nsb":
        from sim.fleet.nsb import simulate_nsb

        runners["nsb"] = simulate_nsb
    t0 = time.perf_counter()
    log = runners[name](scn, duration)
    wall = time.perf_counter() - t0
    arrays = log.arrays()
    ts = timeseries(fleet, arrays)
    summary = summarize(scn, ts, arrays)
    per_step = _bytes_per_step(name, scn, fleet, log)
    solve = arrays["solve_ms"]
    # Distributed: each agent's local step, on its own vehicle (the slowest of the
    # fleet bounds the step); central: the one solver's step for the whole fleet.
    compute = solve.max(axis=1)
    s_end = scn.run.s_init + scn.cost.U_d * ts["t"][-1] + scn.horizon.s_T
    return Result(
        name,
        scn,
        ts["t"],
        ts["q"],
        ts["q_d"],
        ts["u"],
        ts["path_error"].max(axis=1),
        _formation_error(ts["q"], ts["q_d"]),
        compute,
        float(per_step.mean() / scn.horizon.dt),
        barycenter_track(fleet.path, ts["t"], ts["q"], s_end),
        wall,
        summary,
        {},
    )


def figures_of_merit(r: Result, threshold: float) -> dict:
    """The table's row."""
    formed = _time_to_form(r.t, r.path_error, threshold)
    late = r.t >= formed if formed is not None else np.zeros(len(r.t), bool)
    dt_s = np.diff(r.t, append=r.t[-1] + (r.t[1] - r.t[0]))
    effort = float((np.einsum("kiu,kiu->k", r.u, r.u) * dt_s).sum() / r.u.shape[1])

    def stat(x: np.ndarray, fn) -> float | None:
        return float(fn(x[late])) if late.any() else None

    return {
        "controller": r.name,
        "time_to_form_s": formed,
        "rms_path_error_after_m": stat(r.path_error, lambda v: np.sqrt(np.mean(v**2))),
        "max_path_error_after_m": stat(r.path_error, np.max),
        "rms_formation_error_after_m": stat(r.formation_error, lambda v: np.sqrt(np.mean(v**2))),
        "max_formation_error_after_m": stat(r.formation_error, np.max),
        "max_path_error_last_quarter_m": float(r.path_error[r.t >= 0.75 * r.t[-1]].max()),
        "max_barycenter_cross_track_after_m": stat(r.bary.cross_track, np.max),
        "max_barycenter_speed_error_after_m_s": stat(np.abs(r.bary.speed - r.scn.cost.U_d), np.max),
        "closed_loop_cost": r.summary["fleet"]["closed_loop_cost"],
        "input_effort": effort,
        "bytes_per_vehicle_s": r.bytes_per_vehicle_s,
        "compute_ms_median": float(np.median(r.compute_ms)),
        "compute_ms_p90": float(np.percentile(r.compute_ms, 90)),
        "verdict": r.summary["status"],
        "verdict_rule": _why(r.summary["verdict"]),
        "wall_s": r.wall_s,
    }


def _input_bounds(scn: Scenario, n_u: int) -> list[tuple[str, float | None, float | None]]:
    """Each input's name and bounds: the plant's where it names them (`input_bounds`),
    else u<k> with the controller's model table's fields u<k>_min, u<k>_max (none where
    the model has no such fields, as the marine vehicle's)."""
    plant = plant_vehicle(scn)
    if hasattr(plant, "input_bounds"):
        return plant.input_bounds()
    model = scn.controller.tables[next(iter(scn.controller.tables))]
    return [
        (f"u{k + 1}", getattr(model, f"u{k + 1}_min", None), getattr(model, f"u{k + 1}_max", None))
        for k in range(n_u)
    ]


def _legend(fig: Figure, ax, title: str) -> None:
    """The title over the first axes, and the controllers' legend under the last, out of
    the way: inside the axes, it hid the data of whichever controller ran in its corner."""
    ax.set_title(title)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), frameon=False)


def _errors_figure(results: list[Result], out: Path) -> None:
    fig = Figure(figsize=(10, 6.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for r in results:
        for ax, y in zip(axes, (r.path_error, r.formation_error), strict=True):
            ax.semilogy(
                r.t, np.maximum(y, 1e-9), color=_colour(r.name), lw=1.6, label=LABELS[r.name]
            )
    axes[0].set_ylabel("path error max$_i$ ‖q$_i$ − q$_{d,i}$‖ (m)")
    axes[1].set_ylabel("formation error (m)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    _legend(fig, axes[0], "Errors over time (largest over the fleet)")
    fig.savefig(out, dpi=DPI)


def _barycenter_figure(results: list[Result], out: Path) -> None:
    """What the NSB field tests report: the barycenter on the path, at U_d."""
    fig = Figure(figsize=(10, 6.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    U_d = results[0].scn.cost.U_d
    for r in results:
        c, label = _colour(r.name), LABELS[r.name]
        axes[0].semilogy(r.t, np.maximum(r.bary.cross_track, 1e-9), color=c, lw=1.6, label=label)
        axes[1].plot(r.t, r.bary.speed, color=c, lw=1.6, label=label)
    axes[1].axhline(U_d, color="k", ls="--", lw=1.2, label=f"U_d = {U_d:g} m/s")
    # The start's transient would squash the steady speeds into a line.
    axes[1].set_ylim(0.0, 2.0 * U_d)
    axes[0].set_ylabel("barycenter to the path (m)")
    axes[1].set_ylabel("barycenter speed (m/s)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(handles=axes[1].get_lines()[-1:], loc="lower right")
    _legend(fig, axes[0], "The barycenter: distance to the nearest point of the path; speed")
    fig.savefig(out, dpi=DPI)


def _inputs_figure(results: list[Result], out: Path) -> None:
    n_u = results[0].u.shape[2]
    bounds = _input_bounds(results[0].scn, n_u)
    fig = Figure(figsize=(10, 3.2 * n_u), layout="constrained")
    axes = np.atleast_1d(fig.subplots(n_u, 1, sharex=True))
    for r in results:
        for k, ax in enumerate(axes):
            lo, hi = r.u[:, :, k].min(axis=1), r.u[:, :, k].max(axis=1)
            ax.fill_between(r.t, lo, hi, color=_colour(r.name), alpha=0.25, lw=0)
            ax.plot(r.t, hi, color=_colour(r.name), lw=1.0, label=LABELS[r.name])
            ax.plot(r.t, lo, color=_colour(r.name), lw=1.0)
    for k, ax in enumerate(axes):
        # A transient of one controller may be a hundred times the others' inputs:
        # then linear near zero, logarithmic beyond, so that both stay readable.
        scale = max(float(np.percentile(np.abs(r.u[:, :, k]), 50)) for r in results)
        peak = max(float(np.abs(r.u[:, :, k]).max()) for r in results)
        name, *limits = bounds[k]
        if peak > 20 * scale:
            ax.set_yscale("symlog", linthresh=max(scale, 1e-3))
            name += ", symlog"
        for b in limits:
            if b is not None:
                ax.axhline(b, color="k", ls="--", lw=1.2)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    note = "" if any(b is not None for _, *bk in bounds for b in bk) else " (none for this vehicle)"
    _legend(fig, axes[0], f"Inputs, range over the fleet; dashed: bounds{note}")
    axes[-1].set_xlabel("t (s)")
    fig.savefig(out, dpi=DPI)


def _bars_figure(results: list[Result], out: Path) -> None:
    fig = Figure(figsize=(10, 3.8), layout="constrained")
    a, b = fig.subplots(1, 2)
    names = [LABELS[r.name].replace(" (", "\n(").replace(" MPC", "\nMPC") for r in results]
    colours = [_colour(r.name) for r in results]
    a.bar(names, [r.bytes_per_vehicle_s for r in results], color=colours)
    a.set_ylabel("bytes / (vehicle · s)")
    a.set_title("Inter-vehicle traffic")
    for i, r in enumerate(results):
        med = np.median(r.compute_ms)
        b.bar(names[i], med, color=colours[i])
        b.errorbar(names[i], med, yerr=[[0], [np.percentile(r.compute_ms, 90) - med]], color="k")
    b.set_yscale("log")
    b.set_ylabel("ms per step (median, bar to p90)")
    b.set_title("Compute per step")
    for ax in (a, b):
        ax.tick_params(axis="x", labelsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    fig.savefig(out, dpi=DPI)


def _compute_figure(results: list[Result], out: Path) -> None:
    fig = Figure(figsize=(10, 3.8), layout="constrained")
    ax = fig.add_subplot()
    for r in results:
        k = np.arange(len(r.compute_ms)) * r.scn.horizon.dt
        ax.semilogy(
            k, np.maximum(r.compute_ms, 1e-4), color=_colour(r.name), lw=1.0, label=LABELS[r.name]
        )
    ax.set_xlabel("t (s)")
    ax.set_ylabel("compute per step (ms)")
    ax.grid(True, which="both", alpha=0.3)
    _legend(
        fig,
        ax,
        "Compute per step (distributed: the slowest agent's local step; central: the whole step)",
    )
    fig.savefig(out, dpi=DPI)


def _fmt(v, spec: str = ".3g") -> str:
    return "—" if v is None else (v if isinstance(v, str) else format(v, spec))


COLUMNS = [
    ("controller", "controller", "s"),
    ("time_to_form_s", "time to form (s)", ".1f"),
    ("rms_path_error_after_m", "RMS path error after (m)", ".3g"),
    ("max_path_error_after_m", "max path error after (m)", ".3g"),
    ("rms_formation_error_after_m", "RMS formation error after (m)", ".3g"),
    ("max_formation_error_after_m", "max formation error after (m)", ".3g"),
    ("max_path_error_last_quarter_m", "max path error, last quarter (m)", ".3g"),
    ("max_barycenter_cross_track_after_m", "barycenter off the path, max after (m)", ".3g"),
    ("max_barycenter_speed_error_after_m_s", "barycenter speed − U_d, max after (m/s)", ".3g"),
    ("closed_loop_cost", "closed-loop cost (16a)", ".1f"),
    ("input_effort", "input effort ∫‖u‖² dt / N", ".3g"),
    ("bytes_per_vehicle_s", "bytes/(vehicle·s)", ".0f"),
    ("compute_ms_median", "compute/step median (ms)", ".3g"),
    ("compute_ms_p90", "compute/step p90 (ms)", ".3g"),
    ("verdict", "verdict", "s"),
]


def _table_md(rows: list[dict]) -> str:
    head = "| " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|" + "---|" * len(COLUMNS)
    body = [
        "| "
        + " | ".join(
            LABELS[r[k]] if k == "controller" else _fmt(r[k], spec) for k, _, spec in COLUMNS
        )
        + " |"
        for r in rows
    ]
    return "\n".join([head, sep, *body])


def compare(
    scenario: str,
    out: Path,
    with_: list[str],
    overrides: list[str] | None = None,
    duration: float | None = None,
    threshold: float = 1.0,
    command: str = "",
    log: Callable[[str], None] = print,
) -> list[dict]:
    """Run the distributed MPC and every controller in `with_`, write the report. A
    baseline that the scenario's loader refuses (a vehicle without a collocation model
    or without `follow`) is left out, and the report says why."""
    overrides = list(overrides or [])
    names = ["mpc", *[n for n in CONTROLLERS if n in with_ and n != "mpc"]]
    out.mkdir(parents=True, exist_ok=True)
    results = []
    skipped: list[str] = []
    for name in names:
        log(f"compare: {name} ({LABELS[name]}) ...")
        try:
            r = run_one(name, scenario, overrides, duration)
        except ScenarioError as e:
            if name == "mpc":
                raise
            why = re.sub(r"^scenario [^:]*: ", "", str(e))  # not the file's path, here
            skipped.append(f"{LABELS[name]}: the scenario refuses it ({why}).")
            log(f"compare: {name}: not run: {why}")
            continue
        r.row = figures_of_merit(r, threshold)
        results.append(r)
        log(
            f"compare: {name}: formed at {_fmt(r.row['time_to_form_s'], '.1f')} s, "
            f"max path error after {_fmt(r.row['max_path_error_after_m'])} m, "
            f"{r.wall_s:.1f} s"
        )
    rows = [r.row for r in results]
    figs = []
    for r in results:
        f = out / f"paths_{r.name}.png"
        plot_plane(Fleet(r.scn).path, r.q, r.q_d, f, title=f"{r.scn.run.name}: {LABELS[r.name]}")
        figs.append((f"Paths flown: {LABELS[r.name]}", f))
    for title, fn, file in (
        ("Path and formation errors", _errors_figure, "errors.png"),
        ("Barycenter: off the path, and its speed", _barycenter_figure, "barycenter.png"),
        ("Inputs against their bounds", _inputs_figure, "inputs.png"),
        ("Bytes on the wire and compute per step", _bars_figure, "traffic_compute.png"),
        ("Compute per step over time", _compute_figure, "compute.png"),
    ):
        fn(results, out / file)
        figs.append((title, out / file))
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    scn = results[0].scn
    intro = _intro(scn, results, threshold, command)
    # Why each verdict is what it is, and what was left out: a paragraph each.
    notes = [n for n in (_verdicts(rows), *(f"{NOT_RUN} {n}" for n in skipped)) if n]
    md = [intro, "", _table_md(rows), ""]
    for n in notes:
        md += [n, ""]
    for title, f in figs:
        md += [f"### {title}", "", f"![{title}]({f.name})", ""]
    (out / "report.md").write_text("\n".join(md))
    (out / "report.html").write_text(_html(intro, rows, figs, notes))
    return rows


def _intro(scn: Scenario, results: list[Result], threshold: float, command: str) -> str:
    dur = results[0].t[-1] - results[0].t[0] + (results[0].t[1] - results[0].t[0])
    ctl = dataclasses.asdict(results[-1].scn.control) if results[-1].name == "nsb" else None
    lines = [
        f"# Controllers compared: {scn.run.name}",
        "",
        f"{scn.vehicles} {scn.run.vehicle} vehicles, path `{scn.path.kind}`, "
        f"U_d = {scn.cost.U_d:g} m/s, ΔT = {scn.horizon.dt:g} s, {dur:g} s simulated, the "
        "same plant and initial poses for every controller (in process, through the same "
        "cores as the networked runs).",
        "",
        f"*Formed*: from the first time after which the largest path error stays below "
        f"{threshold:g} m; the errors after forming are counted from then. Path error: "
        "‖q_i − q_d,i(s_i)‖ (9) against the controller's own s; formation error: the "
        "same less the fleet's mean, the shape alone. Bytes: the encoded packets "
        "(net.codec) that cross between vehicles (ADMM for the distributed MPCs; state up "
        "and command down for a central controller). Compute: distributed, the slowest "
        "agent's local step (each runs on its own vehicle); central, the whole step.",
    ]
    if ctl:
        lines += [
            "",
            f"NSB gains: lookahead Δ = {ctl['lookahead']:g} m, k_s = {ctl['k_along']:g} 1/s, "
            f"k_f = {ctl['k_formation']:g} 1/s (source: {ctl['source']})",
        ]
    if command:
        lines += ["", f"Made with `{command}`."]
    return "\n".join(lines)


def _why(verdict: dict) -> str:
    """The finding that set a verdict that is not ok (sim.watch.verdict), in one line."""
    if verdict["status"] == "ok":
        return ""
    agents = ", ".join(str(a) for a in verdict.get("agents") or [])
    return f"{verdict['rule']} at t = {verdict['time']:g} s" + (
        f" (agents {agents})" if agents else ""
    )


def _verdicts(rows: list[dict]) -> str:
    """Why each verdict that is not ok is what it is."""
    return " ".join(
        f"{LABELS[r['controller']]}: {r['verdict']}, {r['verdict_rule']}."
        for r in rows
        if r["verdict_rule"]
    )


def _html(intro: str, rows: list[dict], figs: list[tuple[str, Path]], notes: list[str]) -> str:
    import html

    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>compare</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #999;"
        "padding:3px 6px}img{max-width:100%}</style></head><body>",
    ]
    for para in intro.split("\n\n"):
        if para.startswith("# "):
            parts.append(f"<h1>{html.escape(para[2:])}</h1>")
        else:
            parts.append(f"<p>{html.escape(para)}</p>")
    parts.append("<table><tr>" + "".join(f"<th>{html.escape(c[1])}</th>" for c in COLUMNS))
    for r in rows:
        cells = [LABELS[r[k]] if k == "controller" else _fmt(r[k], spec) for k, _, spec in COLUMNS]
        parts.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    parts.append("</table>")
    parts += [f"<p>{html.escape(n)}</p>" for n in notes]
    for title, f in figs:
        data = base64.b64encode(f.read_bytes()).decode()
        parts.append(
            f"<h3>{html.escape(title)}</h3><img alt='{html.escape(title)}' "
            f"src='data:image/png;base64,{data}'>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)
