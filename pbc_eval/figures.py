"""Headless (matplotlib Agg) figures of evaluation trajectories: the paper's Figs. 2, 5, 6, Ĥ(t), comparisons.

Every function takes :class:`pbc_eval.harness.Trajectory` objects and writes one PNG; :func:`write_figures`
writes the whole set for the paper scenarios of an evaluation and returns the paths.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pbc_envs.tasks import wrap_angle  # noqa: E402
from pbc_eval.harness import Trajectory  # noqa: E402

__all__ = [
    "plot_stabilization_pose",
    "plot_tracking_poses",
    "plot_tracking_path",
    "plot_storage",
    "plot_comparison",
    "write_figures",
]

DPI = 80
POSE_LABELS = ("x (m)", "y (m)", "θ (rad)")


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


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
    ax.set_title(f"Stabilization from {_start(trajectory)} — {trajectory.policy}")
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
    axes[0].set_title(f"Tracking: actual vs desired pose — {trajectory.policy}")
    axes[-1].set_xlabel("time t (s)")
    return _save(fig, path)


def plot_tracking_path(trajectories: Sequence[Trajectory], path: Path) -> Path:
    """Paper Fig. 6: robot paths (one per trajectory) and the desired path in the plane."""
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    reference = trajectories[0].targets
    ax.plot(reference[:, 0], reference[:, 1], "k--", lw=1.2, label="desired", zorder=3)
    for trajectory in trajectories:
        ax.plot(trajectory.states[:, 0], trajectory.states[:, 1], lw=1.2, label=trajectory.policy)
        ax.plot(*trajectory.states[0, :2], "o", ms=4, color=ax.lines[-1].get_color())
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Tracking: actual vs desired path")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_storage(trajectories: Sequence[Trajectory], path: Path) -> Path:
    """Closed-loop storage function Ĥ(t) (log scale) of every trajectory that has one."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for trajectory in trajectories:
        if trajectory.storage is not None:
            values = np.maximum(trajectory.storage, 1e-12)
            ax.semilogy(trajectory.times, values, label=f"{trajectory.task} — {trajectory.policy}")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("storage Ĥ (J)")
    ax.set_title("Closed-loop storage function Ĥ(t) = ½|p̄|² + W(q̄)")
    ax.legend(loc="best")
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def plot_comparison(trajectories: Sequence[Trajectory], path: Path) -> Path:
    """Position and heading error versus time, one line per controller (log scale)."""
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
    for trajectory in trajectories:
        axes[0].semilogy(trajectory.times, np.maximum(trajectory.position_error, 1e-6), label=trajectory.policy)
        axes[1].semilogy(trajectory.times, np.maximum(trajectory.heading_error, 1e-6), label=trajectory.policy)
    axes[0].set_ylabel("position error |p − p_d| (m)")
    axes[1].set_ylabel("heading error |θ − θ_d| (rad)")
    axes[1].set_xlabel("time t (s)")
    axes[0].set_title(f"{trajectories[0].task}: controllers from {_start(trajectories[0])}")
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
