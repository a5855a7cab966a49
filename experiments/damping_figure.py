"""What the certified damping learners learned: C(o) along a test trajectory, beside the preset's C₀.

For each task, the first shipped ``damping-tuned`` seed whose selection left its base (``models/<task>/damping-ppo``)
runs the
paper scenario of the nominal plant for 60 s; the figure shows the eigenvalues of the C(o) it executes and the
preset's (constant), and the position error of both laws.

    python experiments/damping_figure.py --runs models --out docs/results/damping/damping_along_trajectory.png
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from agents.protocol.grid import run_dir
from agents.registry import load_agent
from baselines import PBCStabilizer, PBCTracker
from pbc_envs.scenarios import make_env
from pbc_eval.harness import TASKS, scenario_set


@dataclass
class Args:
    """Arguments of ``experiments/damping_figure.py``."""

    runs: Path = Path("models")
    """the shipped agents (``models``, their index) or a comparison's training folder with damping-tuned runs"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds to pick from"""
    out: Path = Path("docs/results/damping/damping_along_trajectory.png")
    seconds: float = 60.0


def first_trained_seed(runs: Path, task: str, seeds: tuple[int, ...]) -> tuple[int, Path]:
    """The seed and run folder of the first seed whose selected model is not its base (selected step > 0)."""
    folders = [(seed, run_dir(runs, task, "damping-tuned", seed)) for seed in seeds]
    for seed, folder in folders:
        if json.loads((folder / "summary.json").read_text())["selected_step"] > 0:
            return seed, folder
    return folders[0]


def rollout(policy, env, task: str, start, steps: int, damping=None) -> tuple[np.ndarray, np.ndarray]:
    """Position errors and (if ``damping`` is given) the eigenvalues of C(o) at every step."""
    obs, _ = env.reset(seed=start.seed, options={"state": list(start.initial_state)})
    errors, eigenvalues = [], []
    for _ in range(steps):
        if damping is not None:
            eigenvalues.append(np.linalg.eigvalsh(damping(obs)))
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        errors.append(info[TASKS[task].error_key])
        if terminated or truncated:
            break
    return np.asarray(errors), np.asarray(eigenvalues)


def main(args: Args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for column, (task, law) in enumerate((("track", PBCTracker), ("stabilize", PBCStabilizer))):
        env = make_env(task, "nominal")
        steps = round(args.seconds / env.unwrapped.dt)
        seed, folder = first_trained_seed(args.runs, task, args.seeds)
        agent = load_agent(folder / "model.zip", env)
        base = law.for_env(env, gains="tuned")
        start = scenario_set(task, 0, seed=0)[0]  # the paper scenario
        errors, eigenvalues = rollout(agent, env, task, start, steps, agent.damping)
        base_errors, _ = rollout(base, env, task, start, steps)
        times = np.arange(1, len(eigenvalues) + 1) * env.unwrapped.dt
        preset = np.linalg.eigvalsh(base.gains.damping_matrix)
        for index, style in ((0, "tab:blue"), (1, "tab:orange")):
            axes[0, column].plot(times, eigenvalues[:, index], color=style, label=f"λ{index + 1}(C(o)), learned")
            axes[0, column].axhline(preset[index], color=style, linestyle="--", label=f"λ{index + 1}(C₀), preset")
        axes[0, column].set(title=f"{task}: C(o) on the paper scenario (seed {seed})", xlabel="t (s)",
                            ylabel="eigenvalue of C")  # fmt: skip
        axes[0, column].legend(fontsize=8)
        axes[1, column].semilogy(times[: len(errors)], errors, label="learned damping")
        axes[1, column].semilogy(times[: len(base_errors)], base_errors, "--", label="tuned PBC (C₀)")
        axes[1, column].set(xlabel="t (s)", ylabel="position error (m)")
        axes[1, column].legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    plt.close(fig)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main(tyro.cli(Args))
