"""Env speed of this checkout against another git revision, measured in the same run (refactors must not slow).

The other revision is checked out into a temporary ``git worktree``; both trees are timed in alternating fresh
subprocesses (each imports its own ``pbc_envs``), ``rounds`` times, and the best time of each is kept (the least
disturbed by other load). Measured: single-env steps per second through ``gym.make`` (stabilize, track; random
actions, autoreset), and the time of one native vector-env step at 4096 envs.

    python benchmarks/revision_speed.py --base 26badc5~1         # before the task-layer redesign
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parents[1]

#: Timed in a fresh interpreter with the tree to time first on sys.path; prints one JSON line.
PROBE = r"""
import json, sys, time
import numpy as np
import gymnasium as gym
import pbc_envs

def single(env_id, steps):
    env = gym.make(env_id)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 2)).astype(np.float32)
    for action in actions[:200]:  # warm-up (numba compilation, reference grid)
        env.step(action)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)

def vector(env_id, n, steps):
    envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n, 2))
    for action in actions[:5]:
        envs.step(action)
    start = time.perf_counter()
    for action in actions:
        envs.step(action)
    return (time.perf_counter() - start) / steps

steps = int(sys.argv[1])
print(json.dumps({
    "stabilize steps/s": single("pbc_envs/DiffDriveStabilize-v2", steps),
    "track steps/s": single("pbc_envs/DiffDriveTrack-v2", steps),
    "stabilize 4096-env step (ms)": 1e3 * vector("pbc_envs/DiffDriveStabilize-v2", 4096, 100),
    "track 4096-env step (ms)": 1e3 * vector("pbc_envs/DiffDriveTrack-v2", 4096, 100),
}))
"""


@dataclass
class Args:
    """Arguments of ``benchmarks/revision_speed.py``."""

    base: str = "HEAD~1"
    """the revision to compare against (any git revision)"""
    rounds: int = 3
    """alternating measurements of each tree (best kept)"""
    steps: int = 20_000
    """single-env steps per measurement"""


def measure(tree: Path, steps: int) -> dict[str, float]:
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    output = subprocess.run(
        [sys.executable, "-c", PROBE, str(steps)], cwd=tree, env=environment, capture_output=True, text=True
    )
    if output.returncode != 0:
        raise SystemExit(f"timing {tree} failed:\n{output.stderr}")
    return json.loads(output.stdout.strip().splitlines()[-1])


def main() -> None:
    args = tyro.cli(Args)
    with tempfile.TemporaryDirectory() as folder:
        base_tree = Path(folder) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(base_tree), args.base], cwd=ROOT, check=True)
        try:
            results: dict[str, list[dict[str, float]]] = {"base": [], "this": []}
            for _ in range(args.rounds):
                results["base"].append(measure(base_tree, args.steps))
                results["this"].append(measure(ROOT, args.steps))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=ROOT, check=True)
    print(f"this checkout vs {args.base}, best of {args.rounds} alternating rounds each")
    print(f"| measure | {args.base} | this | ratio (this / base; > 1 is faster for steps/s, slower for ms) |")
    print("|---|---|---|---|")
    for key in results["this"][0]:
        pick = max if key.endswith("steps/s") else min
        base = pick(run[key] for run in results["base"])
        this = pick(run[key] for run in results["this"])
        print(f"| {key} | {base:.4g} | {this:.4g} | {this / base:.3f} |")


if __name__ == "__main__":
    main()
