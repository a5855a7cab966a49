"""Figures of the formation scenarios: paper Fig. 3 (stabilization), Fig. 7 (tracking poses) and Fig. 8 (paths).

Input is a :class:`pbc_eval.formation.FormationResult` from
:func:`pbc_eval.formation.run_formation_scenario`; matplotlib runs headless (Agg). Robots are named as in the
env's API (``leader``, ``follower_0``, …); titles give the duration and dt; paths are coloured by time (colour bar
"t (s)", the helpers of :mod:`pbc_eval.figures`) with start (o) and end (□) markers.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from pbc_eval.figures import faint_reference, path_legend_handles, time_coloured_path, timing  # noqa: E402
from pbc_eval.formation import FormationResult  # noqa: E402

__all__ = ["plot_formation", "plot_formation_poses", "plot_formation_paths"]

_POSE_LABELS = ("x (m)", "y (m)", "θ (rad)")
_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def plot_formation_poses(result: FormationResult, path: str | Path) -> Path:
    """Poses x, y, θ of every robot vs time, with its target (dashed): Fig. 3 (stabilize) or Fig. 7 (track)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(4, 1, figsize=(7.5, 9.0), sharex=True)
    for index, robot in enumerate(result.robots):
        color = _COLORS[index % len(_COLORS)]
        for k, axis in enumerate(axes[:3]):
            axis.plot(result.times, result.states[:, index, k], color=color, label=robot)
            axis.plot(result.times, result.targets[:, index, k], color=color, linestyle="--", linewidth=0.9)
    for k, axis in enumerate(axes[:3]):
        axis.set_ylabel(_POSE_LABELS[k])
        axis.grid(True, alpha=0.3)
    for index, robot in enumerate(result.robots[1:]):
        color = _COLORS[(index + 1) % len(_COLORS)]
        axes[3].plot(result.times, result.formation_errors[:, index], color=color, label=robot)
    axes[3].set_ylabel("|p_i − p_L − r_i| (m)")
    axes[3].set_xlabel("time t (s)")
    axes[3].grid(True, alpha=0.3)
    axes[3].legend(loc="upper right", fontsize=8)
    axes[0].legend(loc="upper right", fontsize=8, ncol=len(result.robots))
    name = "Fig. 3: coordinated stabilization" if result.mode == "stabilize" else "Fig. 7: coordinated tracking"
    axes[0].set_title(f"{name}, {timing(result.times)}\n(solid: robot, dashed: its target, q* or q_L + r_i)")
    axes[3].set_title("formation error of each follower", fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def plot_formation_paths(result: FormationResult, path: str | Path) -> Path:
    """Paths of all robots in the plane, coloured by time (colour bar "t (s)"), with start (o) and end (□) markers,
    each robot named at its start, the reference q_d faint with its start and end (tracking) and the final formation
    (black): Fig. 8."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axis = plt.subplots(figsize=(7.4, 6.8), layout="constrained")
    track = result.mode == "track" and len(result.reference)
    if track:
        faint_reference(axis, result.reference[:, :2])
    norm = Normalize(0.0, float(result.times[-1]))
    for index, robot in enumerate(result.robots):
        xy = result.states[:, index, :2]
        line = time_coloured_path(axis, xy, result.times, norm, lw=1.1)
        axis.annotate(
            robot,
            xy[0],
            xytext=(6, 6),
            textcoords="offset points",
            fontsize=9,
            fontweight="bold",
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.6", "alpha": 0.85},
            zorder=6,
        )
    final = result.states[-1, :, :2]
    axis.plot(np.append(final[:, 0], final[0, 0]), np.append(final[:, 1], final[0, 1]), color="k", linewidth=0.7)
    figure.colorbar(line, ax=axis, label="t (s)", shrink=0.85)
    axis.set_xlabel("x (m)")
    axis.set_ylabel("y (m)")
    axis.set_aspect("equal", adjustable="datalim")
    axis.grid(True, alpha=0.3)
    handles = path_legend_handles(reference=bool(track))
    handles.append(Line2D([], [], color="k", linewidth=0.7, label="final formation"))
    axis.legend(handles=handles, loc="best", fontsize=8)
    title = "Fig. 8: paths of the network" if result.mode == "track" else "Paths, coordinated stabilization"
    axis.set_title(f"{title}, coloured by time — {timing(result.times)}")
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
