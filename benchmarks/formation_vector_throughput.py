"""Rollout collection of the formation followers in follower-steps per second, on one core (issue 31, item 4).

Every path collects transitions the way a PPO rollout does: per step, one shared SB3 ``MlpPolicy`` (PPO's
default actor-critic, 64-64 tanh) ``predict`` on all followers' observations, then one env step. Paths, timed in
interleaved rounds in this one process (best of ``--repeats``; load from other jobs hits each alike), after a
warm-up (numba compilation, torch):

* ``vector``: :class:`pbc_envs.formation_vector.FormationVectorEnv` with B formations (default 256) of
  ``formation_v1`` (track mode, layout ``"paper"``, 3 followers, the leader scripted with its paper PBC, whose
  batched ``predict`` runs inside the step);
* ``vector, env only``: the same with zero actions and no policy (what the env costs);
* ``adapter``: the followers' SB3 ``VecEnv`` :class:`agents.formation.followers.FollowerResidualVecEnv` on the
  vector env (``n_copies`` B, formation_v0, 3 followers: the PBC base action, residual and infos included);
* ``single loop``: the old path: ``formation_v1.parallel_env`` copies (default 16) stepped one by one in a Python
  loop, one batched ``predict`` over all their followers per step (what ``FollowerResidualVecEnv`` did before);
* ``MPE2``: ``mpe2.simple_spread_v3`` (N = 3, continuous) through its PettingZoo parallel API with the same
  policy size on its 3 agents (agent-steps/s);
* ``SuperSuit``: ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` of the single env, when supersuit is
  importable (it is not a dependency; otherwise reported as not measured).

Goal: ``vector`` (env + shared policy inference) >= 20,000 follower-steps/s on one core.

Usage: ``python benchmarks/formation_vector_throughput.py [--formations 256] [--repeats 3] [--quick]``
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

#: The goal of issue 31 (vector env + shared policy inference, one core).
GOAL = 20_000.0
#: Three followers behind the leader (track mode): the paper's two slots and one behind.
OFFSETS = ((-3.0, -3.0), (3.0, -3.0), (0.0, -5.0))


def shared_policy(observation_space: Any, action_space: Any) -> Any:
    """PPO's default ``MlpPolicy`` (64-64 tanh actor-critic) on these spaces, on the CPU."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    return ActorCriticPolicy(observation_space, action_space, lambda _: 3e-4).to("cpu").eval()


def formation_kwargs(leader: Any) -> dict[str, Any]:
    return {"mode": "track", "layout": "paper", "offsets": OFFSETS, "scripted_leader": leader}


def scripted_leader() -> Any:
    from baselines.pbc_formation import PBCFormation
    from pbc_envs import formation_v0

    return PBCFormation.for_env(formation_v0.parallel_env(mode="track", offsets=OFFSETS)).leader


def vector_path(formations: int, with_policy: bool) -> tuple[Callable[[int], None], int]:
    """``run(steps)`` of the vector env (+ the policy) and the follower-steps per step."""
    from pbc_envs.formation_vector import FormationVectorEnv

    env = FormationVectorEnv(formations, version="v1", **formation_kwargs(scripted_leader()))
    policy = shared_policy(env.single_observation_space, env.single_action_space)
    observations, _ = env.reset(seed=0)
    fixed = np.zeros(env.action_space.shape, np.float32)  # near the untrained policy's (few episode ends)
    per_step = formations * env.n_agents

    def run(steps: int) -> None:
        nonlocal observations
        for _ in range(steps):
            if with_policy:
                actions = policy.predict(observations.reshape(per_step, -1), deterministic=True)[0]
                actions = actions.reshape(env.action_space.shape)
            else:
                actions = fixed
            observations = env.step(actions)[0]

    return run, per_step


def adapter_path(formations: int) -> tuple[Callable[[int], None], int]:
    """``run(steps)`` of ``FollowerResidualVecEnv`` (SB3 VecEnv on the vector env) + the policy."""
    from agents.formation.followers import FollowerResidualVecEnv

    env = FollowerResidualVecEnv(n_copies=formations, mode="track", offsets=OFFSETS)
    policy = shared_policy(env.observation_space, env.action_space)
    observations = env.reset()

    def run(steps: int) -> None:
        nonlocal observations
        for _ in range(steps):
            env.step_async(policy.predict(observations, deterministic=True)[0])
            observations = env.step_wait()[0]

    return run, env.num_envs


def single_loop_path(copies: int) -> tuple[Callable[[int], None], int]:
    """``run(steps)`` of ``copies`` single formation_v1 envs in a Python loop + one batched predict per step."""
    from pbc_envs import formation_v1

    kwargs = formation_kwargs(scripted_leader())
    envs = [formation_v1.parallel_env(**kwargs) for _ in range(copies)]
    names = envs[0].possible_agents
    policy = shared_policy(envs[0].observation_space(names[0]), envs[0].action_space(names[0]))
    observations = [env.reset(seed=seed)[0] for seed, env in enumerate(envs)]

    def run(steps: int) -> None:
        for _ in range(steps):
            batch = np.stack([obs[name] for obs in observations for name in names])
            actions = policy.predict(batch, deterministic=True)[0]
            for index, env in enumerate(envs):
                step = {name: actions[index * len(names) + k] for k, name in enumerate(names)}
                observations[index] = env.step(step)[0]
                if not env.agents:
                    observations[index] = env.reset()[0]

    return run, copies * len(names)


def mpe2_path() -> tuple[Callable[[int], None], int]:
    """``run(steps)`` of MPE2 ``simple_spread_v3`` (N = 3, continuous) + the same policy size on its agents."""
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=3, continuous_actions=True, max_cycles=25)
    names = env.possible_agents
    policy = shared_policy(env.observation_space(names[0]), env.action_space(names[0]))
    observations = env.reset(seed=0)[0]

    def run(steps: int) -> None:
        nonlocal observations
        for _ in range(steps):
            actions = policy.predict(np.stack([observations[name] for name in names]), deterministic=True)[0]
            observations = env.step(dict(zip(names, actions, strict=True)))[0]
            if not env.agents:
                observations = env.reset()[0]

    return run, len(names)


def supersuit_path(formations: int) -> tuple[Callable[[int], None], int]:
    """``run(steps)`` of SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` (B copies)."""
    import supersuit  # noqa: F401 - ImportError when not installed (it is not a dependency)

    from pbc_envs import formation_v1

    env = formation_v1.parallel_env(**formation_kwargs(scripted_leader()))
    vec = supersuit.pettingzoo_env_to_vec_env_v1(env)
    vec = supersuit.concat_vec_envs_v1(vec, formations, num_cpus=0, base_class="stable_baselines3")
    policy = shared_policy(vec.observation_space, vec.action_space)
    observations = vec.reset()

    def run(steps: int) -> None:
        nonlocal observations
        for _ in range(steps):
            observations = vec.step(policy.predict(observations, deterministic=True)[0])[0]

    return run, vec.num_envs


def measure(formations: int = 256, copies: int = 16, repeats: int = 3, quick: bool = False) -> dict[str, Any]:
    """Every path's best rate (follower- or agent-steps/s) over ``repeats`` interleaved rounds.

    Returns ``{"rates": {path: rate}, "skipped": {path: reason}}``."""
    import torch

    torch.set_num_threads(1)
    paths: dict[str, tuple[Callable[[int], None], int]] = {}
    skipped: dict[str, str] = {}
    paths[f"vector x{formations} + policy"] = vector_path(formations, True)
    paths[f"vector x{formations}, env only"] = vector_path(formations, False)
    paths[f"FollowerResidualVecEnv x{formations} + policy"] = adapter_path(formations)
    paths[f"single formation_v1 loop x{copies} + policy"] = single_loop_path(copies)
    try:
        paths["MPE2 simple_spread_v3 + policy"] = mpe2_path()
    except ImportError as error:  # pragma: no cover - optional bench extra
        skipped["MPE2 simple_spread_v3 + policy"] = f"not measured: {error}"
    try:
        paths[f"SuperSuit concat_vec_envs x{formations} + policy"] = supersuit_path(formations)
    except ImportError as error:
        skipped["SuperSuit pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1"] = f"not measured: {error}"

    seconds = 0.3 if quick else 1.5  # per path and round
    steps: dict[str, int] = {}
    for name, (run, _) in paths.items():  # warm-up and step counts of about `seconds`
        run(3)
        start = time.perf_counter()
        run(5)
        elapsed = (time.perf_counter() - start) / 5
        steps[name] = max(5, int(seconds / elapsed))
    rates = dict.fromkeys(paths, 0.0)
    for _ in range(repeats):
        for name, (run, per_step) in paths.items():
            start = time.perf_counter()
            run(steps[name])
            rates[name] = max(rates[name], steps[name] * per_step / (time.perf_counter() - start))
    return {"rates": rates, "skipped": skipped}


def report(result: dict[str, Any], formations: int) -> tuple[list[tuple[str, str, str]], str]:
    """Rows ``(path, rate, ratio to MPE2)`` and the goal line."""
    rates = result["rates"]
    mpe = rates.get("MPE2 simple_spread_v3 + policy")
    rows = []
    for name, rate in rates.items():
        ratio = f"{rate / mpe:.2f}x MPE2" if mpe else ""
        rows.append((name, f"{rate:,.0f} steps/s", ratio))
    for name, reason in result["skipped"].items():
        rows.append((name, reason, ""))
    ours = rates[f"vector x{formations} + policy"]
    loop = next(rate for name, rate in rates.items() if name.startswith("single formation_v1 loop"))
    met = "met" if ours >= GOAL else "NOT met"
    goal = (
        f"rollout collection (vector x{formations} + shared policy) >= {GOAL:,.0f} follower-steps/s on one core: "
        f"{ours:,.0f} {met} ({ours / loop:.1f}x the single-env loop)"
    )
    return rows, goal


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formations", type=int, default=256)
    parser.add_argument("--copies", type=int, default=16, help="single envs of the old path")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="shorter rounds (a smoke run, noisier figures)")
    args = parser.parse_args()
    result = measure(args.formations, args.copies, args.repeats, args.quick)
    rows, goal = report(result, args.formations)
    width = max(len(row[0]) for row in rows)
    print("follower-steps/s (MPE2: agent-steps/s), one core, best of interleaved rounds")
    for name, rate, ratio in rows:
        print(f"{name:{width}s}  {rate:>22s}  {ratio}")
    print("Goal: " + goal)


if __name__ == "__main__":
    main()
