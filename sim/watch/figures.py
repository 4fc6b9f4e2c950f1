"""Result figures in the style of the paper's Figs. 4 and 5.

`plot_plane` is the left panel: the path, each vehicle's trajectory and the formation
at a few instants; `plot_errors` is the right panel: the path-following errors
‖q̃_i‖ of eq. (13) over time. Figures are built on matplotlib's Figure class directly,
not through pyplot, so they render with Agg, need no display and leave no global
figure state behind.
"""

from __future__ import annotations

import itertools
import math
import pathlib

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from agents.paths import Path

DPI = 120
# Points of the path drawn when its s range has to be searched for.
_MAX_SEARCH_SAMPLES = 200_000


def _vehicle_colour(i: int) -> tuple[float, float, float, float]:
    """Colour of vehicle i, the same in both figures."""
    return colormaps["tab10"](i % 10)


def _save(fig: Figure, out: pathlib.Path) -> None:
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, format="png")


def _path_in_view(path: Path, q_d: np.ndarray) -> np.ndarray:
    """Points of the path near the desired positions; NaN outside, to break the line.

    Without the s values, the part of the path the fleet visited is found by
    sampling a generous s range and keeping what falls in the bounding box of q_d
    (plus a margin). The range is a few times the largest distance from p(0) to the
    box, which covers any path that does not wind much more than a sine or circle.
    """
    pts = q_d.reshape(-1, q_d.shape[-1])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    diag = max(float(np.linalg.norm(hi - lo)), 1.0)
    lo, hi = lo - 0.1 * diag, hi + 0.1 * diag
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
    reach = float(np.linalg.norm(corners - path.position(0.0), axis=1).max())
    end = path.length if math.isfinite(path.length) else 4.0 * reach
    s_lo, s_hi = -4.0 * reach, end + 4.0 * reach
    n = int(min(_MAX_SEARCH_SAMPLES, max(2_000, math.ceil((s_hi - s_lo) / (diag / 1_000)))))
    xy = path.position(np.linspace(s_lo, s_hi, n))
    outside = np.any((xy < lo) | (xy > hi), axis=1)
    xy[outside] = np.nan
    return xy


def _polygon(ax: Axes, pts: np.ndarray, **style: object) -> None:
    """The formation polygon: vehicles joined in index order, closed."""
    closed = np.vstack([pts, pts[:1]])
    ax.plot(*closed.T, **style)


def plot_plane(
    path: Path,
    q: np.ndarray,
    q_d: np.ndarray,
    out: pathlib.Path,
    *,
    title: str = "",
    snapshots: int = 5,
    s_range: tuple[float, float] | None = None,
) -> None:
    """Path, trajectories and formation snapshots in the plane, like Fig. 4 (left), or
    in space for a 3-D fleet.

    q, q_d: (K, N, n_q) actual and desired positions q_d,i = p(s) + R_p(s) Δp_i (9),
    n_q = 2 or 3. The path is drawn over `s_range` if given, else over the part near
    q_d. At `snapshots` evenly spaced samples the actual formation is drawn solid with
    markers, the desired one dashed.
    """
    q, q_d = np.asarray(q, dtype=float), np.asarray(q_d, dtype=float)
    if q.ndim != 3 or q.shape[2] not in (2, 3) or q_d.shape != q.shape:
        raise ValueError(
            f"q and q_d must both have shape (K, N, 2) or (K, N, 3), got {q.shape}, {q_d.shape}"
        )
    if snapshots < 0:
        raise ValueError(f"snapshots must be >= 0, got {snapshots}")
    K, N, n_q = q.shape

    fig = Figure(figsize=(8.0, 5.0), layout="constrained")
    ax = fig.add_subplot(projection="3d" if n_q == 3 else None)
    if s_range is None:
        xy = _path_in_view(path, q_d)
    else:
        xy = path.position(np.linspace(s_range[0], s_range[1], 2_000))
    ax.plot(*xy.T, color="0.55", lw=1.0, label="path")
    for i in range(N):
        ax.plot(*q[:, i].T, color=_vehicle_colour(i), lw=1.2, label=f"vehicle {i}")

    picks = np.unique(np.linspace(0, K - 1, snapshots).round().astype(int)) if snapshots else []
    for n_snap, k in enumerate(picks):
        first = n_snap == 0
        _polygon(ax, q_d[k], color="0.3", lw=0.8, ls="--", label="desired" if first else None)
        _polygon(ax, q[k], color="k", lw=0.9, label="formation" if first else None)
        ax.scatter(*q[k].T, c=[_vehicle_colour(i) for i in range(N)], s=18, zorder=3)

    if n_q == 2:
        ax.set_aspect("equal", adjustable="datalim")
    else:
        # The path's points outside the view are NaN (_path_in_view): a NaN aspect
        # would leave the axes empty.
        pts = np.concatenate([xy, q.reshape(-1, 3)])
        ax.set_box_aspect(np.nanmax(pts, axis=0) - np.nanmin(pts, axis=0) + 1e-9)
        ax.set_zlabel("z [m]")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    ax.legend(fontsize="small", loc="best")
    _save(fig, out)


def plot_errors(
    t: np.ndarray,
    err: np.ndarray,
    out: pathlib.Path,
    *,
    title: str = "",
    t_max: float | None = None,
    log: bool = False,
) -> None:
    """Path-following errors ‖q̃_i(t)‖ (13), one line per vehicle, like Fig. 4 (right).

    t: (K,), err: (K, N). `t_max` cuts the plot, as the paper shows only the first
    50 s; the y range then follows the visible part. `log` plots a log y-axis, where
    zero errors are left out.
    """
    t, err = np.asarray(t, dtype=float), np.asarray(err, dtype=float)
    if t.ndim != 1 or err.ndim != 2 or err.shape[0] != t.shape[0]:
        raise ValueError(f"t must be (K,) and err (K, N), got {t.shape}, {err.shape}")
    if t_max is not None:
        keep = t <= t_max
        t, err = t[keep], err[keep]

    fig = Figure(figsize=(6.0, 4.0), layout="constrained")
    ax = fig.add_subplot()
    for i in range(err.shape[1]):
        ax.plot(t, err[:, i], color=_vehicle_colour(i), lw=1.2, label=f"vehicle {i}")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|\tilde{q}_i\|$ [m]")
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small", loc="best")
    _save(fig, out)
