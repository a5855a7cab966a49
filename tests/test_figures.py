"""Figures of ``pbc-eval`` (pbc_eval.figures, pbc_eval.formation_figures): what a reader can read off them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from pbc_eval import figures  # noqa: E402
from pbc_eval.harness import Trajectory, evaluate, storage_rises  # noqa: E402

SECONDS, DT = 3.0, 0.05
TIMING = "3 s at dt = 0.05 s"


@pytest.fixture
def kept(monkeypatch):
    """The figures the plotting functions close after saving, kept open for inspection (closed at teardown)."""
    closed = []
    monkeypatch.setattr(plt, "close", lambda figure=None: closed.append(figure))
    yield closed
    monkeypatch.undo()
    for figure in closed:
        plt.close(figure)


# One xdist worker runs every test of this fixture (xdist_group): the trajectories are simulated once.
@pytest.fixture(scope="module")
def track():
    """Paper-scenario tracking trajectories of the PBC and Kanayama, 3 s at dt = 0.05 s."""
    kwargs = {"dt": DT, "episode_seconds": SECONDS}
    return [evaluate(policy, "track", episodes=1, env_kwargs=kwargs).trajectories[0] for policy in ("pbc", "kanayama")]


def _markers(ax):
    """(marker, x, y) of every single-point marker line of ``ax``."""
    return [(line.get_marker(), *line.get_xydata()[0]) for line in ax.lines if len(line.get_xdata()) == 1]


def _has_marker(ax, marker, xy):
    return any(m == marker and np.allclose((x, y), xy) for m, x, y in _markers(ax))


def test_timing_label():
    assert figures.timing(np.arange(1201) * 0.05) == "60 s at dt = 0.05 s"
    assert figures.timing(np.arange(30001) * 0.01) == "300 s at dt = 0.01 s"


@pytest.mark.xdist_group("figures_track")
def test_tracking_path_is_coloured_by_time_with_start_and_end_markers(track, kept, tmp_path):
    path = figures.plot_tracking_path(track, tmp_path / "fig6.png")
    assert path.stat().st_size > 10_000
    (figure,) = kept
    panels = [ax for ax in figure.axes if ax.get_visible() and ax.get_title() in ("pbc", "kanayama")]
    assert [ax.get_title() for ax in panels] == ["pbc", "kanayama"]
    colorbars = [ax for ax in figure.axes if ax.get_ylabel() == "t (s)"]
    assert len(colorbars) == 1
    for ax, trajectory in zip(panels, track, strict=True):
        (line,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        assert len(line.get_segments()) == len(trajectory.times) - 1
        np.testing.assert_allclose(line.get_array(), 0.5 * (trajectory.times[:-1] + trajectory.times[1:]))
        assert line.norm.vmin == 0.0 and line.norm.vmax == pytest.approx(SECONDS)
        # the robot's start (o) and end (s) and the reference's, the reference drawn faintly
        for xy, states in ((trajectory.states[:, :2], "robot"), (trajectory.targets[:, :2], "reference")):
            assert _has_marker(ax, "o", xy[0]), states
            assert _has_marker(ax, "s", xy[-1]), states
        (reference,) = [ln for ln in ax.lines if len(ln.get_xdata()) == len(trajectory.times)]
        assert reference.get_linestyle() == "--" and reference.get_alpha() < 1
    assert TIMING in figure.get_suptitle()
    labels = [t.get_text() for legend in figure.legends for t in legend.get_texts()]
    assert {"robot start", "robot end", "desired q_d", "q_d start", "q_d end"} <= set(labels)


@pytest.mark.xdist_group("figures_track")
def test_time_series_titles_give_duration_and_dt(track, kept, tmp_path):
    figures.plot_tracking_poses(track[0], tmp_path / "fig5.png")
    figures.plot_comparison(track, tmp_path / "compare.png")
    figures.plot_storage(track, tmp_path / "storage.png")
    stabilize = evaluate("pbc", "stabilize", episodes=1, env_kwargs={"dt": DT, "episode_seconds": SECONDS})
    figures.plot_stabilization_pose(stabilize.trajectories[0], tmp_path / "fig2.png")
    assert len(kept) == 4
    for figure in kept:
        assert TIMING in figure.axes[0].get_title()


def _synthetic(storage, policy="pbc", dt=0.05):
    k = len(storage)
    zeros = np.zeros(k)
    return Trajectory(
        "track", policy, "paper", np.arange(k) * dt, np.zeros((k, 5)), np.zeros((k, 3)), zeros, zeros,
        np.zeros((k - 1, 2)), np.zeros((k - 1, 2)), np.zeros(k - 1), np.asarray(storage, dtype=np.float64),
    )  # fmt: skip


def test_storage_figure_marks_and_explains_the_sampled_data_rises(kept, tmp_path):
    # Ĥ falls except over steps 2 -> 3 (+0.5) and 5 -> 6 (+0.25): two rises, the largest 0.5 J
    storage = [4.0, 3.0, 2.0, 2.5, 1.5, 1.0, 1.25, 0.5]
    one_rise = [3.0, 2.0, 2.1, 1.0]
    flat = [1.0, 1.0, 0.5, 0.25]
    trajectories = [_synthetic(storage), _synthetic(one_rise, "pbc-tuned"), _synthetic(flat, "other")]
    np.testing.assert_array_equal(figures.storage_rise_steps(storage), [3, 6])
    assert len(figures.storage_rise_steps(storage)) == storage_rises(storage)[1]
    figures.plot_storage(trajectories, tmp_path / "storage.png")
    (figure,) = kept
    (ax,) = figure.axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:3] == [
        "track — pbc: 2 rises, max +0.5 J",
        "track — pbc-tuned: 1 rise, max +0.1 J",
        "track — other: no rise",
    ]
    assert "Ĥ rose over a step" in labels
    markers = [ln for ln in ax.lines if ln.get_marker() == "^"]
    np.testing.assert_allclose(markers[0].get_xdata(), [0.15, 0.30])
    np.testing.assert_allclose(markers[0].get_ydata(), [2.5, 1.25])
    assert "0.35 s at dt = 0.05 s" in ax.get_title()
    note = " ".join(t.get_text() for t in ax.texts)
    assert "zero-order-hold" in note and "continuous time" in note and "dt = 0.05 s" in note


def test_formation_figures_name_robots_as_in_the_api(kept, tmp_path):
    from pbc_eval.formation import run_formation_scenario
    from pbc_eval.formation_figures import plot_formation

    result = run_formation_scenario("track", seconds=2.0, dt=0.05)
    assert result.robots == ["leader", "follower_0", "follower_1"]
    written = plot_formation(result, tmp_path)
    assert [p.name for p in written] == ["fig7_formation_track.png", "fig8_formation_paths.png"]
    poses, paths = kept
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in poses.axes if ax.get_legend()]
    assert legends == [["leader", "follower_0", "follower_1"], ["follower_0", "follower_1"]]
    assert "2 s at dt = 0.05 s" in poses.axes[0].get_title()
    axis = paths.axes[0]
    assert "2 s at dt = 0.05 s" in axis.get_title()
    assert [ax.get_ylabel() for ax in paths.axes[1:]] == ["t (s)"]
    assert [t.get_text() for t in axis.texts] == result.robots
    assert len([c for c in axis.collections if isinstance(c, LineCollection)]) == len(result.robots)
    for index in range(len(result.robots)):
        assert _has_marker(axis, "o", result.states[0, index, :2])
        assert _has_marker(axis, "s", result.states[-1, index, :2])
    assert _has_marker(axis, "o", result.reference[0, :2]) and _has_marker(axis, "s", result.reference[-1, :2])
    assert not any("q_" in label for legend in legends for label in legend)
