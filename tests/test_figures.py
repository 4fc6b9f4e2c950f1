"""Figures like the paper's Figs. 4 and 5 render to non-blank PNG files."""

import pathlib

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.image import imread

from agents.paths import CirclePath, HelixPath, Path, SinePath
from sim.watch.figures import plot_errors, plot_plane

# Corners and edge midpoints of an equilateral triangle of side 20 m, about its centroid.
_ANGLES = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
_CORNERS = 20.0 / np.sqrt(3.0) * np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], axis=-1)
_MIDPOINTS = 0.5 * (_CORNERS + np.roll(_CORNERS, -1, axis=0))
# Round the perimeter, so that the index-order polygon is the triangle's outline.
OFFSETS = np.stack([_CORNERS, _MIDPOINTS], axis=1).reshape(-1, 2)


def formation_run(path: Path, K: int = 120) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired positions (9) along s = t, and vehicles that converge onto them."""
    t = np.linspace(0.0, 120.0, K)
    q_d = path.position(t)[:, None, :] + np.einsum("kab,nb->kna", path.rotation(t), OFFSETS)
    start_error = np.random.default_rng(0).normal(scale=8.0, size=(1, len(OFFSETS), 2))
    q = q_d + start_error * np.exp(-t / 20.0)[:, None, None]
    return t, q, q_d


def assert_image(out: pathlib.Path) -> None:
    assert out.is_file()
    assert out.stat().st_size > 0
    pixels = imread(out)
    assert pixels.ndim == 3
    assert float(np.std(pixels)) > 0.0


@pytest.mark.parametrize("path", [SinePath(), CirclePath(center=(0.0, 40.0), radius=40.0)])
def test_plot_plane_writes_a_picture(path: Path, tmp_path: pathlib.Path) -> None:
    _, q, q_d = formation_run(path)
    out = tmp_path / "plane.png"
    plot_plane(path, q, q_d, out, title="formation", snapshots=4)
    assert_image(out)


def test_plot_plane_with_explicit_s_range(tmp_path: pathlib.Path) -> None:
    path = SinePath()
    _, q, q_d = formation_run(path)
    out = tmp_path / "sub" / "plane.png"
    plot_plane(path, q, q_d, out, s_range=(-20.0, 140.0), snapshots=0)
    assert_image(out)


def test_plot_plane_rejects_mismatched_shapes(tmp_path: pathlib.Path) -> None:
    _, q, q_d = formation_run(SinePath())
    with pytest.raises(ValueError, match="shape"):
        plot_plane(SinePath(), q, q_d[:, :3], tmp_path / "bad.png")


@pytest.mark.parametrize("log", [False, True])
def test_plot_errors_writes_a_picture(log: bool, tmp_path: pathlib.Path) -> None:
    t, q, q_d = formation_run(SinePath())
    err = np.linalg.norm(q - q_d, axis=-1)
    out = tmp_path / "errors.png"
    plot_errors(t, err, out, title="path errors", t_max=50.0, log=log)
    assert_image(out)


@pytest.fixture()
def drawn(monkeypatch) -> list:
    """The figures as they are saved, to look at what they show, not only at pixels."""
    from sim.watch import figures

    saved: list = []
    real = figures._save

    def keep(fig, out) -> None:
        saved.append(fig)
        real(fig, out)

    monkeypatch.setattr(figures, "_save", keep)
    return saved


def test_the_plane_shows_every_trajectory_and_the_formations(drawn, tmp_path) -> None:
    path = SinePath()
    _, q, q_d = formation_run(path)
    plot_plane(path, q, q_d, tmp_path / "plane.png", snapshots=3)
    lines = drawn[0].axes[0].get_lines()
    vehicles = [ln for ln in lines if ln.get_label().startswith("vehicle")]
    # Numbered from 0, as the agents, the logger and the summary number them.
    assert [ln.get_label() for ln in vehicles] == [f"vehicle {i}" for i in range(6)]
    for i, ln in enumerate(vehicles):
        assert np.array_equal(np.column_stack(ln.get_data()), q[:, i])
    # Three snapshots (first, middle, last sample), each the actual formation and the
    # desired one, closed polygons through the vehicles in order.
    polygons = [np.column_stack(ln.get_data()) for ln in lines[7:]]
    assert len(polygons) == 6
    for n, k in enumerate([0, 60, 119]):
        desired, actual = polygons[2 * n], polygons[2 * n + 1]
        assert np.allclose(desired, np.vstack([q_d[k], q_d[k, :1]]))
        assert np.allclose(actual, np.vstack([q[k], q[k, :1]]))


@pytest.mark.parametrize("log", [False, True])
def test_the_errors_are_the_given_ones_up_to_t_max(drawn, log: bool, tmp_path) -> None:
    t, q, q_d = formation_run(SinePath())
    err = np.linalg.norm(q - q_d, axis=-1)
    plot_errors(t, err, tmp_path / "errors.png", t_max=50.0, log=log)
    ax = drawn[0].axes[0]
    lines = ax.get_lines()
    keep = t <= 50.0
    assert [ln.get_label() for ln in lines] == [f"vehicle {i}" for i in range(6)]
    for i, ln in enumerate(lines):
        x, y = ln.get_data()
        assert np.array_equal(x, t[keep]) and np.array_equal(y, err[keep, i])
    assert ax.get_yscale() == ("log" if log else "linear")


def test_plot_plane_draws_a_fleet_in_space(tmp_path: pathlib.Path) -> None:
    # The path's points out of view are NaN; they once made the 3-D box's aspect NaN,
    # and the figure held its legend alone.
    path = HelixPath(center=(0.0, 4.0, 1.0), radius=4.0, pitch=2.0)
    t = np.linspace(0.0, 50.0, 200)
    slots = np.array([[0.5, 0.0, 0.0], [-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0]])
    q_d = path.position(t)[:, None, :] + np.einsum("kab,nb->kna", path.rotation(t), slots)
    out = tmp_path / "space.png"
    plot_plane(path, q_d, q_d, out)
    pixels = imread(out)[..., :3]
    first = np.array(colormaps["tab10"](0)[:3])
    drawn = np.all(np.abs(pixels - first) < 0.05, axis=-1).sum()
    assert drawn > 1000, drawn  # vehicle 0's track, not its legend entry alone
