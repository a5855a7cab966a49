"""Headless (matplotlib Agg) figures of evaluation trajectories: the paper's Figs. 2, 5, 6, Ĥ(t), comparisons.

Every function takes :class:`pbc_eval.harness.Trajectory` objects and writes one PNG; :func:`write_figures`
writes the whole set for the paper scenarios of an evaluation and returns the paths. Every time-series title states
the duration and the control period ("60 s at dt = 0.05 s"); paths in the plane are coloured by time (colour bar
"t (s)") with start (o) and end (□) markers, the reference drawn faintly with its own start and end; the Ĥ(t) figure
marks the steps where the sampled storage rose (the zero-order-hold effect) and gives their count and largest rise.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from pbc_envs.tasks import wrap_angle  # noqa: E402
from pbc_eval.harness import Trajectory, storage_rises  # noqa: E402

__all__ = [
    "plot_stabilization_pose",
    "plot_tracking_poses",
    "plot_tracking_path",
    "plot_storage",
    "plot_comparison",
    "write_figures",
    "timing",
    "time_coloured_path",
    "faint_reference",
    "path_legend_handles",
    "storage_rise_steps",
]

DPI = 80
POSE_LABELS = ("x (m)", "y (m)", "θ (rad)")
#: Colormap of the time-coloured paths (perceptually uniform, readable in grey scale).
TIME_CMAP = "viridis"
#: Markers of a path's start and end (robot: filled, reference: open).
START_MARKER, END_MARKER = "o", "s"


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def timing(times: np.ndarray) -> str:
    """``"60 s at dt = 0.05 s"``: duration and sampling period of a sampled time axis (for figure titles)."""
    times = np.asarray(times, dtype=np.float64)
    duration = float(times[-1] - times[0]) if times.size else 0.0
    dt = float(times[1] - times[0]) if times.size > 1 else float("nan")
    return f"{duration:.4g} s at dt = {dt:.4g} s"


def _timings(trajectories: Sequence[Trajectory]) -> str:
    return ", ".join(dict.fromkeys(timing(t.times) for t in trajectories))


def time_coloured_path(
    ax, xy: np.ndarray, times: np.ndarray, norm: Normalize, cmap: str = TIME_CMAP, **kwargs
) -> LineCollection:
    """Draw the path ``xy`` (K, 2) as segments coloured by ``times`` (K,), with start (o) and end (□) markers."""
    xy = np.asarray(xy, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    segments = np.stack([xy[:-1], xy[1:]], axis=1)
    line = LineCollection(segments, cmap=cmap, norm=norm, linewidths=kwargs.pop("lw", 1.3), **kwargs)
    line.set_array(0.5 * (times[:-1] + times[1:]))
    ax.add_collection(line)
    ax.autoscale_view()
    colormap = plt.get_cmap(cmap)
    for index, marker in ((0, START_MARKER), (-1, END_MARKER)):
        face = colormap(norm(times[index]))
        ax.plot(*xy[index], marker=marker, ms=7, mfc=face, mec="k", mew=1.0, ls="none", zorder=5)
    return line


def faint_reference(ax, xy: np.ndarray, label: str | None = None) -> None:
    """The reference path ``xy`` (K, 2), faint grey dashed, with open start (o) and end (□) markers."""
    xy = np.asarray(xy, dtype=np.float64)
    ax.plot(xy[:, 0], xy[:, 1], color="0.55", ls="--", lw=1.0, alpha=0.7, label=label, zorder=2)
    for index, marker in ((0, START_MARKER), (-1, END_MARKER)):
        ax.plot(*xy[index], marker=marker, ms=8, mfc="none", mec="0.45", mew=1.2, ls="none", zorder=4)


def path_legend_handles(reference: bool = True) -> list[Line2D]:
    """Proxy legend entries for the start / end markers of :func:`time_coloured_path` and :func:`faint_reference`."""
    handles = [
        Line2D([], [], marker=START_MARKER, ls="none", mfc="0.8", mec="k", label="robot start"),
        Line2D([], [], marker=END_MARKER, ls="none", mfc="0.8", mec="k", label="robot end"),
    ]
    if reference:
        handles += [
            Line2D([], [], color="0.55", ls="--", label="desired q_d"),
            Line2D([], [], marker=START_MARKER, ls="none", mfc="none", mec="0.45", label="q_d start"),
            Line2D([], [], marker=END_MARKER, ls="none", mfc="none", mec="0.45", label="q_d end"),
        ]
    return handles


def storage_rise_steps(values: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
    """Indices k + 1 of the samples where Ĥ rose over step k (the steps :func:`~pbc_eval.harness.storage_rises`
    counts: Ĥ_{k+1} − Ĥ_k > tolerance·(1 + |Ĥ_k|))."""
    values = np.asarray(values, dtype=np.float64)
    if values.size < 2:
        return np.zeros(0, dtype=np.int64)
    rises = np.diff(values)
    return np.flatnonzero(rises > tolerance * (1.0 + np.abs(values[:-1]))) + 1


def _heading_on_reference_branch(trajectory: Trajectory) -> np.ndarray:
    """θ shifted by multiples of 2π to the branch of θ_d, so that equal headings plot on top of each other."""
    return trajectory.targets[:, 2] + wrap_angle(trajectory.states[:, 2] - trajectory.targets[:, 2])


def plot_stabilization_pose(trajectory: Trajectory, path: Path) -> Path:
    """Paper Fig. 2: x, y, θ of the robot versus time (target: the origin)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    heading = wrap_angle(trajectory.states[:, 2])
    for values, label in zip((trajectory.states[:, 0], trajectory.states[:, 1], heading), POSE_LABELS, strict=True):
        ax.plot(trajectory.times, values, label=label)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("pose q = (x, y, θ) (m, m, rad)")
    ax.set_title(f"Stabilization from {_start(trajectory)} — {trajectory.policy}, {timing(trajectory.times)}")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_tracking_poses(trajectory: Trajectory, path: Path) -> Path:
    """Paper Fig. 5: actual versus desired x, y, θ over time."""
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 6.0), sharex=True)
    actual = [trajectory.states[:, 0], trajectory.states[:, 1], _heading_on_reference_branch(trajectory)]
    for index, ax in enumerate(axes):
        ax.plot(trajectory.times, actual[index], label="actual")
        ax.plot(trajectory.times, trajectory.targets[:, index], "--", label="desired")
        ax.set_ylabel(POSE_LABELS[index])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"Tracking: actual vs desired pose — {trajectory.policy}, {timing(trajectory.times)}")
    axes[-1].set_xlabel("time t (s)")
    return _save(fig, path)


def plot_tracking_path(trajectories: Sequence[Trajectory], path: Path) -> Path:
    """Paper Fig. 6: the path of each controller in the plane (one panel each, coloured by time, colour bar "t (s)",
    start o / end □) over the desired path q_d (faint dashed grey, open start / end markers)."""
    count = len(trajectories)
    columns = min(count, 3)
    rows = -(-count // columns)
    fig, axes = plt.subplots(
        rows, columns, figsize=(3.6 * columns + 1.2, 3.9 * rows + 0.9), sharex=True, sharey=True, squeeze=False
    )
    fig.set_layout_engine("constrained")
    norm = Normalize(0.0, max(float(t.times[-1]) for t in trajectories))
    for ax, trajectory in zip(axes.flat, trajectories, strict=False):
        faint_reference(ax, trajectory.targets[:, :2])
        line = time_coloured_path(ax, trajectory.states[:, :2], trajectory.times, norm)
        ax.set_title(trajectory.policy)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal", adjustable="box")  # shared axes: one scale for every controller
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("y (m)")
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    fig.colorbar(line, ax=axes, label="t (s)", shrink=0.9)
    handles = path_legend_handles()
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles) if columns > 1 else 3, fontsize=8)
    fig.suptitle(f"Tracking path, coloured by time — {_timings(trajectories)}")
    return _save(fig, path)


def plot_storage(trajectories: Sequence[Trajectory], path: Path) -> Path:
    """Closed-loop storage function Ĥ(t) (log scale) of every trajectory that has one.

    The samples where Ĥ rose over the previous step (as counted by :func:`pbc_eval.harness.storage_rises`) are
    marked ▲, and each legend entry gives their count and the largest rise. Theorem 1's dĤ/dt = −ȳᵀCȳ ≤ 0 holds in
    continuous time; with the input held over each step of dt (zero-order hold) the sampled Ĥ can rise slightly,
    which a note under the axes says.
    """
    fig, ax = plt.subplots(figsize=(7.2, 4.6))
    shown = [t for t in trajectories if t.storage is not None]
    for trajectory in shown:
        values = np.asarray(trajectory.storage, dtype=np.float64)
        max_rise, rises = storage_rises(values)
        label = f"{trajectory.task} — {trajectory.policy}: " + (
            f"{_count(rises, 'rise')}, max +{max_rise:.2g} J" if rises else "no rise"
        )
        (line,) = ax.semilogy(trajectory.times, np.maximum(values, 1e-12), label=label)
        steps = storage_rise_steps(values)
        if steps.size:
            ax.semilogy(
                trajectory.times[steps],
                np.maximum(values[steps], 1e-12),
                "^",
                ms=3.5,
                color=line.get_color(),
                alpha=0.8,
                ls="none",
            )
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], marker="^", ms=4, color="0.3", ls="none", label="Ĥ rose over a step"))
    ax.legend(handles=handles, loc="best", fontsize=8)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("storage Ĥ (J)")
    ax.set_title(f"Closed-loop storage Ĥ(t) = ½|p̄|² + W(q̄) — {_timings(shown or trajectories)}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    dts = ", ".join(dict.fromkeys(f"{t.times[1] - t.times[0]:.4g}" for t in shown if t.times.size > 1))
    ax.text(
        0.0,
        -0.17,
        "▲ Ĥ rose over a step: a sampled-data (zero-order-hold) effect. Theorem 1's dĤ/dt = −ȳᵀCȳ ≤ 0 holds\n"
        f"in continuous time; with the input held constant over each step of dt = {dts or '?'} s,\n"
        "the sampled Ĥ can rise slightly (count and largest rise per curve in the legend).",
        transform=ax.transAxes,
        va="top",
        fontsize=8,
    )
    return _save(fig, path)


def _count(number: int, noun: str) -> str:
    """``"1 rise"``, ``"110 rises"``."""
    return f"{number} {noun}" + ("" if number == 1 else "s")


def plot_comparison(trajectories: Sequence[Trajectory], path: Path) -> Path:
    """Position and heading error versus time, one line per controller (log scale)."""
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
    for trajectory in trajectories:
        axes[0].semilogy(trajectory.times, np.maximum(trajectory.position_error, 1e-6), label=trajectory.policy)
        axes[1].semilogy(trajectory.times, np.maximum(trajectory.heading_error, 1e-6), label=trajectory.policy)
    axes[0].set_ylabel("position error |p − p_d| (m)")
    axes[1].set_ylabel("heading error |θ − θ_d| (rad)")
    axes[1].set_xlabel("time t (s)")
    axes[0].set_title(f"{trajectories[0].task}: controllers from {_start(trajectories[0])}, {_timings(trajectories)}")
    axes[0].legend(loc="best")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def _start(trajectory: Trajectory) -> str:
    x, y, theta = trajectory.states[0, :3]
    return f"({x:.3g}, {y:.3g}, {theta:.3g})"


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def write_figures(trajectories: Sequence[Trajectory], out_dir: Path, scenario: str = "paper") -> list[Path]:
    """All figures for the trajectories of ``scenario`` (default: the paper scenarios), into ``out_dir``.

    Writes ``fig2_stabilize_<policy>.png``, ``fig5_track_<policy>.png``, ``fig6_track_path.png``,
    ``storage.png`` (policies with Ĥ) and ``compare_<task>.png``.
    """
    out_dir = Path(out_dir)
    chosen = [t for t in trajectories if t.scenario == scenario]
    paths: list[Path] = []
    by_task: dict[str, list[Trajectory]] = {}
    for trajectory in chosen:
        by_task.setdefault(trajectory.task, []).append(trajectory)
    for trajectory in by_task.get("stabilize", []):
        paths.append(plot_stabilization_pose(trajectory, out_dir / f"fig2_stabilize_{_safe(trajectory.policy)}.png"))
    track = by_task.get("track", [])
    for trajectory in track:
        paths.append(plot_tracking_poses(trajectory, out_dir / f"fig5_track_{_safe(trajectory.policy)}.png"))
    if track:
        paths.append(plot_tracking_path(track, out_dir / "fig6_track_path.png"))
    with_storage = [t for t in chosen if t.storage is not None]
    if with_storage:
        paths.append(plot_storage(with_storage, out_dir / "storage.png"))
    for task, group in by_task.items():
        paths.append(plot_comparison(group, out_dir / f"compare_{_safe(task)}.png"))
    return paths
