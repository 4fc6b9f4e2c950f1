"""Scheduled changes (`[[mission]]`) and live ones (`flotilla mission`, net.mission): which
formation, speed and path each agent flies from which step on. Every agent derives the
schedule from the scenario and switches at the first step whose start time reaches `at`,
so the fleet never flies two formations or two paths at once; the separation
(agents.separation) keeps the vehicles apart while they regroup.

A formation change is the scenario's formation with the entry's values changed; a speed
or a path, once changed, stays until an entry changes it again. A new path is flown from
its start: at the step of the change every agent restarts s at 0 on it (agents.core).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from agents.config import ControllerConfig, FormationConfig, MissionConfig, PathConfig
from agents.formation import offsets
from agents.paths import Path, make_path
from net.mission import MissionMsg

# Step start times within this of `at` count as reaching it (round-off of k·ΔT).
_TIE = 1e-9


@dataclass(frozen=True)
class Schedule:
    """Offsets Δp_i^p (9) of every vehicle, U_d and the path from each time on; the
    first entry from t = 0."""

    times: tuple[float, ...]
    offsets: tuple[np.ndarray, ...]  # (N, n_q) each
    speeds: tuple[float, ...]  # U_d
    dt: float
    paths: tuple[Path, ...] = ()  # the same object for as long as it is unchanged
    legs: tuple[int, ...] = ()  # each entry's path: the entry that set it

    def entry(self, t: float) -> int:
        """The entry of the step that starts at t (or holds t)."""
        start = np.floor(t / self.dt + _TIE) * self.dt
        return max(int(np.searchsorted(self.times, start + _TIE, side="right")) - 1, 0)

    def at(self, t: float) -> np.ndarray:
        """The offsets of the step that starts at t (or holds t)."""
        return self.offsets[self.entry(t)]

    def speed(self, t: float) -> float:
        """U_d of the step that starts at t (or holds t)."""
        return self.speeds[self.entry(t)]

    def path(self, t: float) -> Path:
        """The path of the step that starts at t (or holds t)."""
        return self.paths[self.entry(t)]

    def new_path(self, before: int, now: int) -> bool:
        """Whether entry `now` flies another path than entry `before`: s restarts."""
        return self.legs[before] != self.legs[now]

    def along(self, t: np.ndarray) -> np.ndarray:
        """The offsets at every sample time, (K, N, n_q)."""
        return np.stack([self.at(float(x)) for x in t])

    def speeds_along(self, t: np.ndarray) -> np.ndarray:
        """U_d at every sample time, (K,)."""
        return np.array([self.speed(float(x)) for x in t])

    def desired(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """q_d,i(s_i) = p(s_i) + R_p(s_i) Δp_i (9) at every sample, (K, N, n_q): the path
        and the formation flown at each time t (K,), for the path parameters s (K, N)."""
        entries = np.array([self.entry(float(x)) for x in t], int)
        legs = np.asarray(self.legs)[entries]
        out = np.empty((*s.shape, self.offsets[0].shape[-1]))
        for leg in np.unique(legs):
            k = legs == leg
            p = self.paths[leg]
            offs = np.stack([self.offsets[e] for e in entries[k]])
            out[k] = p.position(s[k]) + np.einsum("kiab,kib->kia", p.rotation(s[k]), offs)
        return out


def formation_at(base: FormationConfig, change: dict[str, object]) -> FormationConfig:
    """The base formation with a mission's changes; a key it does not have is named."""
    names = {f.name for f in dataclasses.fields(FormationConfig)} - {"vehicles"}
    unknown = sorted(set(change) - names)
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r} (known: {', '.join(sorted(names))})")
    return dataclasses.replace(base, **change)  # type: ignore[arg-type]


def path_at(before: PathConfig, change: dict[str, object]) -> PathConfig:
    """The path a mission's `path` gives: {kind, params}, the kind of `before` where it
    names none; raises ValueError naming another key."""
    unknown = sorted(set(change) - {"kind", "params"})
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r} (known: kind, params)")
    kind, params = change.get("kind", before.kind), change.get("params", {})
    if not isinstance(kind, str) or not isinstance(params, dict):
        raise ValueError("kind must be a string and params a table")
    return PathConfig(kind, dict(params))


def build_path(cfg: PathConfig, n_q: int) -> Path:
    """make_path for a fleet in n_q dimensions; ValueError names what is wrong."""
    path = make_path(cfg.kind, **cfg.params)
    dim = getattr(path, "dim", 2)
    if dim != n_q:
        raise ValueError(f"a {dim}-D path, but the fleet flies in {n_q}-D")
    return path


def paths(cfg: ControllerConfig) -> list[PathConfig]:
    """The [path] table of every entry of the schedule, the scenario's first."""
    out = [cfg.path]
    for m in cfg.mission:
        out.append(path_at(out[-1], m.path) if m.path else out[-1])
    return out


def schedule(cfg: ControllerConfig, base: Path | None = None) -> Schedule:
    """The schedule of cfg's missions; `base`: the scenario's path, where it is built
    already."""
    times, offs, speeds = [0.0], [offsets(cfg.formation, cfg.n_q)], [cfg.cost.U_d]
    built = [base or build_path(cfg.path, cfg.n_q)]
    legs = [0]
    for k, (m, table) in enumerate(zip(cfg.mission, paths(cfg)[1:], strict=True), 1):
        times.append(m.at)
        offs.append(offsets(formation_at(cfg.formation, m.formation), cfg.n_q))
        speeds.append(m.speed or speeds[-1])
        new = bool(m.path)
        built.append(build_path(table, cfg.n_q) if new else built[-1])
        legs.append(k if new else legs[-1])
    return Schedule(
        tuple(times), tuple(offs), tuple(speeds), cfg.horizon.dt, tuple(built), tuple(legs)
    )


def with_change(
    cfg: ControllerConfig,
    at: float,
    formation: dict[str, object],
    speed: float,
    speed_is_parameter: bool,
    path: dict[str, object] | None = None,
) -> list[MissionConfig]:
    """cfg's missions with a live change (`flotilla mission`) from time `at` on, which
    supersedes the later ones; a formation or path the loader would refuse, or a speed
    the local problem cannot take (`speed_is_parameter`: as the scenario started, see
    changes_speed), raises ValueError with the reason. The agents and the plant apply
    the same list."""
    if speed and not speed_is_parameter:
        raise ValueError(
            "a live speed change needs U_d as a parameter of the local problem: start "
            "the scenario with a [[mission]] that sets speed"
        )
    h = cfg.horizon
    if speed > h.s_T / h.T:
        raise ValueError(f"speed {speed:g} exceeds horizon.s_T / horizon.T = {h.s_T / h.T:g}")
    base = formation_at(cfg.formation, formation)
    offsets(base, cfg.n_q)  # raises ValueError on a shape it does not know
    if not base.side > 0:
        raise ValueError(f"formation side {base.side} must be positive")
    earlier = [m for m in cfg.mission if m.at < at - _TIE]
    if path:
        before = paths(dataclasses.replace(cfg, mission=earlier))[-1]
        try:
            build_path(path_at(before, path), cfg.n_q)
        except (TypeError, ValueError) as e:
            raise ValueError(f"path: {e}") from None
    return [*earlier, MissionConfig(at, dict(formation), speed, dict(path or {}))]


def live(
    cfg: ControllerConfig, change: MissionMsg, done: int, speed_is_parameter: bool
) -> list[MissionConfig]:
    """cfg's missions with the live `change` (net.mission) from its step on, for a
    process whose step `done` is the last one it can no longer change (ValueError for a
    change at or before it, and as with_change)."""
    if change.step <= done:
        raise ValueError(f"step {change.step} is past: step {done} is done")
    at = change.step * cfg.horizon.dt
    return with_change(cfg, at, change.formation, change.speed, speed_is_parameter, change.path)


def changes_speed(cfg: ControllerConfig) -> bool:
    """Whether a mission changes U_d: then it is a parameter of the local problem."""
    return any(m.speed for m in cfg.mission)
