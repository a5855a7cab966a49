"""Joint steps per second of ``pbc_envs.formation_v0`` next to MPE2 ``simple_spread_v3`` (N = 3, continuous).

Both are PettingZoo parallel envs with three agents, stepped with fixed random actions (sampling cost excluded)
in the same process, after a warm-up (numba compilation, caches). Prints both rates and their ratio (goal: >= 5x).

Usage: ``python benchmarks/formation_vs_mpe2.py [--steps 5000] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def joint_steps_per_second(par_env, steps: int, repeats: int, seed: int = 0) -> float:
    """Best-of-``repeats`` joint ``step`` calls per second (resets, when an episode ends, are counted in)."""
    observations, _ = par_env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = {
        agent: rng.uniform(-1, 1, par_env.action_space(agent).shape).astype(np.float32)
        for agent in par_env.possible_agents
    }
    space = par_env.action_space(par_env.possible_agents[0])
    actions = {agent: np.clip(action, space.low, space.high) for agent, action in actions.items()}
    for _ in range(200):  # warm-up
        par_env.step(actions)
        if not par_env.agents:
            par_env.reset()
    best = 0.0
    for _ in range(repeats):
        par_env.reset(seed=seed)
        start = time.perf_counter()
        for _ in range(steps):
            par_env.step(actions)
            if not par_env.agents:
                par_env.reset()
        best = max(best, steps / (time.perf_counter() - start))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from mpe2 import simple_spread_v3

    from pbc_envs import dynamics, formation_v0

    mpe = simple_spread_v3.parallel_env(N=3, continuous_actions=True, max_cycles=25)
    rows = [("mpe2 simple_spread_v3 (N=3, continuous)", joint_steps_per_second(mpe, args.steps, args.repeats))]
    for mode in formation_v0.MODES:
        ours = formation_v0.parallel_env(mode=mode)
        rows.append(
            (f"pbc_envs formation_v0 ({mode}, 3 robots)", joint_steps_per_second(ours, args.steps, args.repeats))
        )
    print(f"numba kernels: {dynamics.NUMBA_ENABLED}; {args.steps} joint steps, best of {args.repeats}")
    baseline = rows[0][1]
    for name, rate in rows:
        print(f"{name:45s} {rate:10.0f} joint steps/s   {rate / baseline:5.2f}x mpe2")
    worst = min(rate for _, rate in rows[1:]) / baseline
    print(f"ratio (slowest formation mode / mpe2): {worst:.2f}x (goal >= 5x)")


if __name__ == "__main__":
    main()
