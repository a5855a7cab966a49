"""Joint steps per second of ``pbc_envs.formation_v0`` next to MPE2 ``simple_spread_v3`` (N = 3, continuous).

Both are PettingZoo parallel envs with three agents, stepped with fixed random actions (sampling cost excluded)
in the same process, after a warm-up (numba compilation, caches), in interleaved rounds. MPE2 runs with its
default ``max_cycles=25`` and without resets; the ratio uses the faster of the two (goal: >= 5x).

Usage: ``python benchmarks/formation_vs_mpe2.py [--steps 5000] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _fixed_actions(par_env, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    actions = {}
    for agent in par_env.possible_agents:
        space = par_env.action_space(agent)
        actions[agent] = rng.uniform(space.low, space.high).astype(np.float32)
    return actions


def time_steps(par_env, actions: dict, steps: int, seed: int = 0) -> float:
    """Joint ``step`` calls per second over ``steps`` steps (resets, when an episode ends, are counted in)."""
    par_env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        par_env.step(actions)
        if not par_env.agents:
            par_env.reset()
    return steps / (time.perf_counter() - start)


def compare(envs: dict, steps: int, repeats: int) -> dict[str, float]:
    """Best rate of each env over ``repeats`` interleaved rounds (so machine load hits all of them alike)."""
    actions = {name: _fixed_actions(par_env, 0) for name, par_env in envs.items()}
    for name, par_env in envs.items():  # warm-up: numba compilation, caches
        time_steps(par_env, actions[name], 300)
    best = dict.fromkeys(envs, 0.0)
    for _ in range(repeats):
        for name, par_env in envs.items():
            best[name] = max(best[name], time_steps(par_env, actions[name], steps))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from mpe2 import simple_spread_v3

    from pbc_envs import _kernels, formation_v0

    envs = {
        "mpe2 simple_spread_v3 (N=3, continuous)": simple_spread_v3.parallel_env(N=3, continuous_actions=True),
        "  same, max_cycles=10**6 (no resets)": simple_spread_v3.parallel_env(
            N=3, continuous_actions=True, max_cycles=10**6
        ),
    }
    for mode in formation_v0.MODES:
        envs[f"pbc_envs formation_v0 ({mode}, 3 robots)"] = formation_v0.parallel_env(mode=mode)
    rates = compare(envs, args.steps, args.repeats)
    print(
        f"numba kernels: {_kernels.NUMBA_ENABLED}; {args.steps} joint steps, best of {args.repeats} interleaved rounds"
    )
    baseline = next(iter(rates.values()))
    for name, rate in rates.items():
        print(f"{name:45s} {rate:10.0f} joint steps/s   {rate / baseline:5.2f}x mpe2")
    mpe_best = max(list(rates.values())[:2])
    worst = min(list(rates.values())[2:]) / mpe_best
    print(f"ratio (slowest formation mode / faster mpe2 variant): {worst:.2f}x (goal >= 5x)")


if __name__ == "__main__":
    main()
