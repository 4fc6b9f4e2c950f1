"""`flotilla`: one command line, one subcommand per process or job."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sim.scenario import ScenarioError, load


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a shipped scenario (marine, unicycle, ...) or a TOML file")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one scenario value, dotted key in TOML syntax (e.g. horizon.dt=0.5); "
        "repeatable",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flotilla",
        description="Distributed spline-based MPC for formation path-following.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "simulate",
        help="run all agents and the plant in one process (the reference run)",
        description="Run every agent's controller and the plant in one process, in lockstep; "
        "print a summary table and write summary.json, timeseries.npz and figures.",
    )
    _scenario_args(p)
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--out", type=Path, help="folder for summary.json, timeseries.npz, PNGs")
    p.add_argument(
        "--centralized",
        action="store_true",
        help="solve the centralised problem (15) instead of distributed ADMM",
    )

    p = sub.add_parser(
        "bench", help="benchmarks that print figures", description="Benchmarks that print figures."
    )
    bsub = p.add_subparsers(dest="bench", required=True, metavar="BENCH")
    b = bsub.add_parser(
        "solve",
        help="per-agent local-solve time over warm-started closed-loop steps",
        description="Time every agent's local solve (25) over N warm-started closed-loop "
        "steps of the in-process run (the initialisation rounds at t = 0 excluded).",
    )
    _scenario_args(b)
    b.add_argument("--steps", type=int, default=200, help="closed-loop steps (default 200)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def cmd_simulate(args: argparse.Namespace) -> int:
    from sim.output import write_run
    from sim.runner import simulate, simulate_centralized

    scn = load(args.scenario, args.overrides)
    duration = args.duration or scn.run.duration
    if duration <= 0:
        raise ScenarioError(f"--duration: must be positive, got {duration}")
    log = simulate_centralized(scn, duration) if args.centralized else simulate(scn, duration)
    summary = write_run(scn, log, args.out)
    from sim.summary import table

    print(table(summary))
    if args.out:
        print(f"wrote {args.out}/summary.json, timeseries.npz, plane.png, errors.png")
    return 0


def cmd_bench_solve(args: argparse.Namespace) -> int:
    from sim.runner import simulate

    scn = load(args.scenario, args.overrides)
    if args.steps < 1:
        raise ScenarioError(f"--steps: must be positive, got {args.steps}")
    log = simulate(scn, (args.steps + 1) * scn.horizon.dt)
    ms = log.arrays()["solve_ms"][1:].ravel()  # step 0 holds the cold-start rounds
    from agents.problem import LocalProblem

    lp = LocalProblem(scn.controller)
    out = {
        "scenario": scn.run.name,
        "solver": scn.solver.plugin,
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "max_ms": float(ms.max()),
        "n": int(ms.size),
        "agents": scn.vehicles,
        "steps": args.steps,
        "variables": lp.layout.n_x,
        "constraints": lp.n_g,
        "fallbacks": int(log.arrays()["fallback"].sum()),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{out['scenario']}: {out['n']} local solves ({out['agents']} agents x "
            f"{out['steps']} steps), {out['variables']} variables, {out['constraints']} "
            f"constraints, solver {out['solver']}"
        )
        print(
            f"  median {out['median_ms']:.3f} ms   p90 {out['p90_ms']:.3f} ms   "
            f"max {out['max_ms']:.3f} ms   fallbacks {out['fallbacks']}"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"simulate": cmd_simulate, "bench": {"solve": cmd_bench_solve}}
    handler = handlers[args.command]
    if isinstance(handler, dict):
        handler = handler[args.bench]
    try:
        return handler(args)
    except ScenarioError as e:
        print(f"flotilla: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
