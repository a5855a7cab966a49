"""Reproduce the paper's single-robot scenarios with the PBC: Fig. 2 (stabilization), Figs. 5–6 (tracking).

Writes PNG figures and a metrics table (CSV + Markdown) to ``--out``. Run: ``python scripts/paper_figures.py``.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import matplotlib
import numpy as np
import tyro

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import pbc_envs  # noqa: E402,F401 - registers the envs
from baselines import PBCStabilizer, PBCTracker  # noqa: E402


@dataclass
class Args:
    out: Path = Path("results/paper")
    """output folder for figures and tables"""
    dt: float = 0.01
    """control period of the simulations (s)"""
    seconds: float = 60.0
    """simulated time of the paper figures (s)"""
    long_seconds: float = 300.0
    """longer stabilization run, to show how slow the time-periodic law is (s)"""
    seed: int = 0
    """seed passed to env.reset (the scenarios start from fixed states, so it only fixes the RNG stream)"""


STABILIZE_START = [1.0, 1.0, np.pi / 4, 0.0, 0.0]  # Fig. 2: the paper does not give it; chosen and documented
TRACK_START = [0.0, 0.0, 0.0, 0.0, 0.0]  # Figs. 5–6: the robot starts at the circle's centre


def simulate(env_id: str, policy_class, start, seconds: float, dt: float, seed: int) -> dict[str, np.ndarray]:
    """Run one closed-loop episode and return time series of states, actions, storage and reference."""
    env = gym.make(env_id, dt=dt, max_episode_steps=int(round(seconds / dt)))
    obs, info = env.reset(seed=seed, options={"state": start})
    policy = policy_class.for_env(env)
    series = {"time": [0.0], "state": [info["state"]], "storage": [policy.storage_function(obs)], "action": []}
    if "reference" in info:
        series["reference"] = [info["reference"]]
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        series["time"].append(info["time"])
        series["state"].append(info["state"])
        series["storage"].append(policy.storage_function(obs))
        series["action"].append(action)
        if "reference" in info:
            series["reference"].append(info["reference"])
    result = {key: np.asarray(value) for key, value in series.items()}
    result["inputs"] = result["action"] * env.unwrapped.action_limits
    return result


def wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def metrics(name: str, run: dict[str, np.ndarray], target: np.ndarray | None = None) -> dict[str, float | str]:
    states = run["state"]
    target = run["reference"] if target is None else np.broadcast_to(target, (len(states), 3))
    position_error = np.hypot(*(states[:, :2] - target[:, :2]).T)
    heading_error = wrap(states[:, 2] - target[:, 2])
    storage_rise = np.diff(run["storage"])
    return {
        "scenario": name,
        "seconds": float(run["time"][-1]),
        "initial_position_error_m": float(position_error[0]),
        "final_position_error_m": float(position_error[-1]),
        "final_heading_error_rad": float(abs(heading_error[-1])),
        "position_rmse_m": float(np.sqrt(np.mean(position_error**2))),
        "max_abs_u1_N": float(np.max(np.abs(run["inputs"][:, 0]))),
        "max_abs_u2_Nm": float(np.max(np.abs(run["inputs"][:, 1]))),
        "saturated_fraction": float(np.mean(np.any(np.abs(run["action"]) >= 1.0, axis=1))),
        "max_storage_rise_per_step": float(max(storage_rise.max(), 0.0)),
        "final_storage": float(run["storage"][-1]),
    }


def plot_poses(run, path: Path, title: str, reference=None) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(6, 6), sharex=True)
    labels = ["x (m)", "y (m)", "θ (rad)"]
    for index, axis in enumerate(axes):
        values = run["state"][:, index] if index < 2 else wrap(run["state"][:, 2])
        axis.plot(run["time"], values, label="actual")
        if reference is not None:
            desired = reference[:, index] if index < 2 else wrap(reference[:, 2])
            axis.plot(run["time"], desired, "--", label="desired")
        axis.set_ylabel(labels[index])
        axis.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    if reference is not None:
        axes[0].legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_path(run, path: Path) -> None:
    fig, axis = plt.subplots(figsize=(5, 5))
    axis.plot(run["reference"][:, 0], run["reference"][:, 1], "--", color="gray", label="desired")
    axis.plot(run["state"][:, 0], run["state"][:, 1], label="actual")
    axis.plot(*run["state"][0, :2], "o", label="start")
    axis.set_xlabel("x (m)")
    axis.set_ylabel("y (m)")
    axis.set_aspect("equal")
    axis.set_title("Fig. 6: actual vs desired path (PBC)")
    axis.legend()
    axis.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_storage(runs: dict[str, dict], path: Path) -> None:
    fig, axis = plt.subplots(figsize=(6, 3.5))
    for name, run in runs.items():
        axis.semilogy(run["time"], np.maximum(run["storage"], 1e-12), label=name)
    axis.set_xlabel("time (s)")
    axis.set_ylabel("storage Ĥ (J)")
    axis.set_title("Closed-loop storage function")
    axis.legend()
    axis.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_table(rows: list[dict], out: Path) -> str:
    with open(out / "paper_metrics.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    columns = [
        "scenario",
        "seconds",
        "initial_position_error_m",
        "final_position_error_m",
        "final_heading_error_rad",
        "max_abs_u1_N",
        "max_abs_u2_Nm",
        "saturated_fraction",
        "max_storage_rise_per_step",
    ]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        cells = [row[c] if isinstance(row[c], str) else f"{row[c]:.3g}" for c in columns]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    (out / "paper_metrics.md").write_text(table)
    return table


def main(args: Args) -> None:
    # Seeding: every scenario starts from a fixed state; args.seed goes to env.reset, the only RNG used.
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    stabilize = simulate(
        "pbc_envs/DiffDriveStabilize-v0", PBCStabilizer, STABILIZE_START, args.long_seconds, args.dt, args.seed
    )
    short = {
        key: value[: int(round(args.seconds / args.dt)) + (key != "action" and key != "inputs")]
        for key, value in stabilize.items()
    }
    track = simulate("pbc_envs/DiffDriveTrack-v0", PBCTracker, TRACK_START, args.seconds, args.dt, args.seed)

    plot_poses(short, args.out / "fig2_stabilization.png", "Fig. 2: stabilization of q = [x, y, θ] (PBC)")
    plot_poses(
        stabilize,
        args.out / "fig2_stabilization_long.png",
        f"Stabilization over {args.long_seconds:.0f} s (PBC, paper gains)",
    )
    plot_poses(track, args.out / "fig5_tracking_poses.png", "Fig. 5: actual vs desired poses (PBC)", track["reference"])
    plot_path(track, args.out / "fig6_tracking_path.png")
    plot_storage({"stabilize": short, "track": track}, args.out / "storage_function.png")

    origin = np.zeros(3)
    rows = [
        metrics(f"stabilize (Fig. 2) {args.seconds:.0f} s", short, origin),
        metrics(f"stabilize (Fig. 2) {args.long_seconds:.0f} s", stabilize, origin),
        metrics(f"track circle (Figs. 5-6) {args.seconds:.0f} s", track),
    ]
    table = write_table(rows, args.out)
    (args.out / "paper_config.json").write_text(
        json.dumps({**asdict(args), "out": str(args.out), "wall_seconds": time.perf_counter() - started}, indent=2)
    )
    print(table)
    print(f"figures and tables written to {args.out}/")


if __name__ == "__main__":
    main(tyro.cli(Args))
