"""What the NSB field tests report of a formation: its barycenter's distance to the path
and its speed along it, for any controller's run (sim.experiments.compare)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from agents.paths import Path

# Path samples this far apart find the nearest point to within a sample either side; a
# golden-section search between those two refines it to a fraction of a nanometre of s
# (_REFINE steps of 0.618 from 2 _DS), where the chords to the samples were off the
# path by up to _DS² κ / 8 (12 µm on the quadrotor's helix, κ = 0.25 1/m).
_DS = 0.02
_REFINE = 40
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class BarycenterTrack:
    cross_track: np.ndarray  # (K,) distance of the fleet's barycenter to the path (m)
    speed: np.ndarray  # (K,) the barycenter's speed (m/s)


def barycenter_track(path: Path, t: np.ndarray, q: np.ndarray, s_end: float) -> BarycenterTrack:
    """The barycenter of q (K, N, n_q) against the path over s in [0, s_end] (and a
    little before, for a fleet that starts behind s = 0; a path goes on past its end,
    agents.paths): its distance to the nearest point of the path, and its speed from
    the samples."""
    b = q.mean(axis=1)
    grid = np.arange(-50.0, s_end + _DS, _DS)
    _, j = cKDTree(path.position(grid)).query(b)
    lo, hi = grid[np.maximum(j - 1, 0)], grid[np.minimum(j + 1, len(grid) - 1)]

    def gap(s: np.ndarray) -> np.ndarray:
        return np.linalg.norm(path.position(s) - b, axis=1)

    for _ in range(_REFINE):
        step = _GOLDEN * (hi - lo)
        left, right = hi - step, lo + step
        nearer = gap(left) < gap(right)
        lo, hi = np.where(nearer, lo, left), np.where(nearer, right, hi)
    cross = gap((lo + hi) / 2)
    speed = np.linalg.norm(np.gradient(b, t, axis=0), axis=1)
    return BarycenterTrack(cross, speed)
