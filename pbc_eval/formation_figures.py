"""Figures of the formation scenarios: paper Fig. 3 (stabilization), Fig. 7 (tracking poses) and Fig. 8 (paths).

Input is a :class:`pbc_eval.formation.FormationResult` from
:func:`pbc_eval.formation.run_formation_scenario`; matplotlib runs headless (Agg).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pbc_eval.formation import FormationResult  # noqa: E402

__all__ = ["plot_formation", "plot_formation_poses", "plot_formation_paths"]

_POSE_LABELS = ("x (m)", "y (m)", "θ (rad)")
_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _label(robot: str) -> str:
    return "L" if robot == "leader" else str(int(robot.rsplit("_", 1)[1]) + 1)


def plot_formation_poses(result: FormationResult, path: str | Path) -> Path:
    """Poses x, y, θ of every robot vs time, with its target (dashed): Fig. 3 (stabilize) or Fig. 7 (track)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(4, 1, figsize=(7.5, 9.0), sharex=True)
    for index, robot in enumerate(result.robots):
        color = _COLORS[index % len(_COLORS)]
        for k, axis in enumerate(axes[:3]):
            axis.plot(result.times, result.states[:, index, k], color=color, label=f"q_{_label(robot)}")
            axis.plot(result.times, result.targets[:, index, k], color=color, linestyle="--", linewidth=0.9)
    for k, axis in enumerate(axes[:3]):
        axis.set_ylabel(_POSE_LABELS[k])
        axis.grid(True, alpha=0.3)
    for index in range(result.formation_errors.shape[1]):
        color = _COLORS[(index + 1) % len(_COLORS)]
        axes[3].plot(
            result.times, result.formation_errors[:, index], color=color, label=f"|p_{index + 1} − p_L − r_{index + 1}|"
        )
    axes[3].set_ylabel("formation error (m)")
    axes[3].set_xlabel("time t (s)")
    axes[3].grid(True, alpha=0.3)
    axes[3].legend(loc="upper right", fontsize=8)
    axes[0].legend(loc="upper right", fontsize=8, ncol=len(result.robots))
    name = "Fig. 3: coordinated stabilization" if result.mode == "stabilize" else "Fig. 7: coordinated tracking"
    axes[0].set_title(f"{name} (solid: robot, dashed: target q* / q_L + r_i)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def plot_formation_paths(result: FormationResult, path: str | Path) -> Path:
    """Paths of all robots in the plane with start (o) and end (x) markers and the reference: Fig. 8."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axis = plt.subplots(figsize=(6.5, 6.5))
    if result.mode == "track":
        axis.plot(result.reference[:, 0], result.reference[:, 1], color="0.6", linestyle="--", label="reference q_d")
    for index, robot in enumerate(result.robots):
        color = _COLORS[index % len(_COLORS)]
        xy = result.states[:, index, :2]
        axis.plot(xy[:, 0], xy[:, 1], color=color, label=f"robot {_label(robot)}")
        axis.plot(*xy[0], marker="o", color=color)
        axis.plot(*xy[-1], marker="x", color=color, markersize=9)
    final = result.states[-1, :, :2]
    axis.plot(np.append(final[:, 0], final[0, 0]), np.append(final[:, 1], final[0, 1]), color="k", linewidth=0.6)
    axis.set_xlabel("x (m)")
    axis.set_ylabel("y (m)")
    axis.set_aspect("equal", adjustable="datalim")
    axis.grid(True, alpha=0.3)
    axis.legend(loc="best", fontsize=8)
    title = "Fig. 8: paths of the network" if result.mode == "track" else "Paths, coordinated stabilization"
    axis.set_title(f"{title} (o start, x end, black: final formation)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def plot_formation(result: FormationResult, path: str | Path) -> list[Path]:
    """Write the paper figures of ``result`` and return their paths.

    ``path`` is a directory (then the files are ``fig3_formation_stabilize.png`` and
    ``formation_stabilize_paths.png``, or ``fig7_formation_track.png`` and ``fig8_formation_paths.png``) or a
    ``.png`` file for the poses figure (the paths figure goes next to it as ``<stem>_paths.png``).
    """
    path = Path(path)
    if path.suffix.lower() == ".png":
        poses, paths = path, path.with_name(f"{path.stem}_paths.png")
    elif result.mode == "stabilize":
        poses, paths = path / "fig3_formation_stabilize.png", path / "formation_stabilize_paths.png"
    else:
        poses, paths = path / "fig7_formation_track.png", path / "fig8_formation_paths.png"
    return [plot_formation_poses(result, poses), plot_formation_paths(result, paths)]
