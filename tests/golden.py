"""Saved rollouts that pin the envs' trajectories bit for bit (``tests/data/golden_rollouts.npz``).

Refactors of the env plumbing must not change a single trajectory, or agents trained before them would meet a
different plant. :func:`record` replays fixed seeds through the single envs, the native vector env and the
formation env, with seeded random actions and the paper-gain PBC, under the nominal plant and under every kind
of perturbation; ``tests/test_golden.py`` compares a fresh recording with the saved one exactly.

    python tests/golden.py        # rewrite the saved rollouts (only when a change of trajectories is intended)
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

import pbc_envs  # noqa: F401  (registers the envs)
from baselines import PBCFormation, pbc_for_env
from pbc_envs import formation_v0
from pbc_envs.scenarios import TASK_IDS, scenario_kwargs

GOLDEN_FILE = Path(__file__).parent / "data" / "golden_rollouts.npz"
STEPS = 300
SCENARIOS = ("nominal", "combined", "randomized")


def _single(task: str, scenario: str, seed: int, policy: str) -> dict[str, np.ndarray]:
    env = gym.make(TASK_IDS[task], **scenario_kwargs(task, scenario))
    law = pbc_for_env(env)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    record = {"obs": [obs], "state": [info["state"]], "reward": [], "done": []}
    for _ in range(STEPS):
        action = law.predict(obs)[0] if policy == "pbc" else rng.uniform(-1, 1, 2).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        record["obs"].append(obs)
        record["state"].append(info["state"])
        record["reward"].append(reward)
        record["done"].append((terminated, truncated))
        if terminated or truncated:
            obs, info = env.reset()
    return {key: np.asarray(value) for key, value in record.items()}


def _vector(task: str, scenario: str) -> dict[str, np.ndarray]:
    envs = gym.make_vec(
        TASK_IDS[task],
        num_envs=8,
        vectorization_mode="vector_entry_point",
        max_episode_steps=100,
        **scenario_kwargs(task, scenario),
    )
    rng = np.random.default_rng(7)
    obs, info = envs.reset(seed=3)
    record = {"obs": [obs], "state": [info["state"]], "reward": [], "done": []}
    for _ in range(STEPS):
        obs, reward, terminated, truncated, info = envs.step(rng.uniform(-1.5, 1.5, (8, 2)))
        record["obs"].append(obs)
        record["state"].append(info["state"])
        record["reward"].append(reward)
        record["done"].append(np.stack([terminated, truncated], axis=-1))
    return {key: np.asarray(value) for key, value in record.items()}


def _formation(mode: str, seed: int) -> dict[str, np.ndarray]:
    env = formation_v0.parallel_env(mode=mode)
    policy = PBCFormation.for_env(env)
    observations, _ = env.reset(seed=seed)
    record = {"obs": [], "reward": [], "error": []}
    for _ in range(STEPS):
        if not env.agents:
            break
        observations, rewards, _, _, _ = env.step(policy.act(observations))
        record["obs"].append(np.concatenate([observations[agent] for agent in sorted(observations)]))
        record["reward"].append([rewards[agent] for agent in sorted(rewards)])
        record["error"].append(env.formation_errors())
    return {key: np.asarray(value) for key, value in record.items()}


def record() -> dict[str, np.ndarray]:
    """Every saved rollout, flattened to ``"<case>/<field>"`` arrays."""
    cases: dict[str, dict[str, np.ndarray]] = {}
    for task in ("stabilize", "track"):
        for scenario in SCENARIOS:
            for policy in ("pbc", "random"):
                cases[f"{task}/{scenario}/{policy}"] = _single(task, scenario, seed=11, policy=policy)
            cases[f"vector/{task}/{scenario}"] = _vector(task, scenario)
    for mode in ("stabilize", "track"):
        cases[f"formation/{mode}"] = _formation(mode, seed=5)
    return {f"{case}/{field}": value for case, fields in cases.items() for field, value in fields.items()}


if __name__ == "__main__":
    GOLDEN_FILE.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN_FILE, **record())
    print(f"wrote {GOLDEN_FILE}")
