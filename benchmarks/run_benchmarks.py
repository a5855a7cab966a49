"""Speed of the pbc_envs envs next to Gymnasium's own, every figure measured in this one run.

Rows (steps per second, best of ``--repeats``, after a warm-up that includes numba compilation; the vector and
formation rows in interleaved rounds so that load from other jobs hits each env alike; all single-threaded):

* single env through ``gym.make`` (default wrappers: PassiveEnvChecker, OrderEnforcing, TimeLimit) vs
  ``Pendulum-v1`` (goal >= 0.8x);
* native vector env (``vectorization_mode="vector_entry_point"``) at 1, 64, 1024, 4096 envs vs Gymnasium's
  ``CartPoleVectorEnv`` at the same sizes, in env-steps/s (goal at 4096: >= 0.3x);
* memory per env of the vector env at 4096 envs (everything building, resetting and stepping it leaves allocated,
  its spaces and one step's outputs included, measured with tracemalloc) vs ``CartPoleVectorEnv``'s (goal <= 4x);
* PBC ``predict`` on 4096 observations vs one 4096-env vector step (goal: predict is cheaper);
* start-up: constructing each env (``gym.make``; the formation env in track mode) in a fresh process — the first
  construction (reference headings read from the disk cache, and with ``PBC_ENVS_CACHE=0``, solved) and the next
  ones — vs ``gym.make("Pendulum-v1")`` the same way (goals: first <= 100 ms, later <= 20 ms);
* formation_v0 vs MPE2 ``simple_spread_v3`` (from ``benchmarks/formation_vs_mpe2.py``) when available;
* rollout collection of the formation followers (from ``benchmarks/formation_vector_throughput.py``): the vector
  formation env (256 formation_v1 formations, 3 followers each, scripted leader) plus a shared SB3 PPO
  ``MlpPolicy``'s batched ``predict``, in follower-steps/s on one core, vs MPE2 ``simple_spread_v3`` with the
  same policy size (agent-steps/s) and vs the old path (single envs in a Python loop), interleaved
  (goal: >= 20,000 follower-steps/s).

Actions are fixed samples (their sampling is not timed); episode ends and autoresets are counted in.

Usage: ``python benchmarks/run_benchmarks.py [--quick] [--repeats 3] [--markdown]``
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import tracemalloc
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import pbc_envs  # noqa: E402,F401 - registers the envs
from baselines import PBCStabilizer, PBCTracker  # noqa: E402
from pbc_envs import _kernels  # noqa: E402

SINGLE = ["pbc_envs/DiffDriveStabilize-v2", "pbc_envs/DiffDriveTrack-v2"]
VECTOR_SIZES = [1, 64, 1024, 4096]


def best_rate(run, steps: int, repeats: int) -> float:
    """Best of ``repeats`` runs of ``run(steps)``, in calls per second."""
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        run(steps)
        best = max(best, steps / (time.perf_counter() - start))
    return best


def single_env_rate(env_id: str, steps: int, repeats: int) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    action = env.action_space.sample()

    def run(n):
        for _ in range(n):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

    run(200)
    return best_rate(run, steps, repeats)


def vector_env(env_id: str, num_envs: int):
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point")


def vector_env_rates(env_ids: list[str], num_envs: int, steps: int, repeats: int) -> list[float]:
    """Env-steps per second (vector steps/s × num_envs) of each env, best of ``repeats`` interleaved rounds
    (so load from other jobs hits every env alike)."""
    runs = []
    for env_id in env_ids:
        env = vector_env(env_id, num_envs)
        env.reset(seed=0)
        env.action_space.seed(0)
        actions = env.action_space.sample()

        def run(n, env=env, actions=actions):
            for _ in range(n):
                env.step(actions)

        run(20)
        runs.append(run)
    best = [0.0] * len(runs)
    for _ in range(repeats):
        for index, run in enumerate(runs):
            best[index] = max(best[index], best_rate(run, steps, 1) * num_envs)
    return best


def memory_per_env(env_id: str, num_envs: int = 4096) -> float:
    """Bytes per env allocated by building, resetting and stepping a vector env (tracemalloc)."""
    tracemalloc.start()
    env = vector_env(env_id, num_envs)
    env.reset(seed=0)
    result = env.step(env.action_space.sample())
    current, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    del env, result
    return current / num_envs


def predict_vs_step(env_id: str, policy_class, repeats: int, num_envs: int = 4096) -> tuple[float, float]:
    """(seconds per predict on num_envs observations, seconds per num_envs-env vector step)."""
    env = vector_env(env_id, num_envs)
    obs, _ = env.reset(seed=0)
    policy = policy_class.for_env(env)
    actions = policy.predict(obs)[0]
    predict = 1.0 / best_rate(lambda n: [policy.predict(obs) for _ in range(n)], 20, repeats)
    step = 1.0 / best_rate(lambda n: [env.step(actions) for _ in range(n)], 20, repeats)
    return predict, step


_STARTUP = """
import sys, time
import gymnasium as gym
import pbc_envs
from pbc_envs import formation_v0
if sys.argv[1] == "formation":
    make = lambda: formation_v0.parallel_env(mode="track")
else:
    make = lambda: gym.make(sys.argv[1])
times = []
for _ in range(4):
    start = time.perf_counter()
    make()
    times.append(time.perf_counter() - start)
print(times[0], min(times[1:]))
"""


def startup_seconds(env_id: str, cached: bool = True) -> tuple[float, float]:
    """(first, later) construction time of ``env_id`` (or ``"formation"``) in a fresh process, imports excluded."""
    import subprocess

    env = dict(os.environ) if cached else {**os.environ, "PBC_ENVS_CACHE": "0"}
    out = subprocess.run([sys.executable, "-c", _STARTUP, env_id], capture_output=True, text=True, env=env, check=True)
    first, later = map(float, out.stdout.split())
    return first, later


def verdict(met: bool) -> str:
    return "met" if met else "NOT met"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="fewer steps (a smoke run, noisier figures)")
    parser.add_argument("--markdown", action="store_true", help="also print the table as Markdown")
    args = parser.parse_args()
    single_steps = 3000 if args.quick else 20000
    vector_steps = {1: 2000, 64: 1000, 1024: 200, 4096: 60} if not args.quick else {1: 300, 64: 200, 1024: 30, 4096: 10}

    rows: list[tuple[str, str, str, str]] = []  # (what, ours, reference, ratio)
    goals: list[str] = []
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, gymnasium {gym.__version__}, "
        f"numba kernels: {_kernels.NUMBA_ENABLED}, cpus: {os.cpu_count()}, "
        f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '')!r}"
    )

    startup_seconds("pbc_envs/DiffDriveTrack-v2")  # fills the disk cache of the reference headings
    pendulum_first, pendulum_later = startup_seconds("Pendulum-v1")
    for env_id in [*SINGLE, "formation"]:
        name = env_id.split("/")[-1]
        for cached in (True, False):
            first, later = startup_seconds(env_id, cached)
            label = "" if cached else ", PBC_ENVS_CACHE=0"
            reference = f"Pendulum-v1 {1e3 * pendulum_first:.1f} ms"
            rows.append((f"start-up {name}, first{label}", f"{1e3 * first:.1f} ms", reference,
                         f"{first / pendulum_first:.1f}x"))  # fmt: skip
            if cached:
                reference = f"Pendulum-v1 {1e3 * pendulum_later:.2f} ms"
                rows.append((f"start-up {name}, later", f"{1e3 * later:.2f} ms", reference,
                             f"{later / pendulum_later:.1f}x"))  # fmt: skip
                goals.append(f"start-up {name}: first {1e3 * first:.1f} ms <= 100 ms {verdict(first <= 0.1)}, "
                             f"later {1e3 * later:.2f} ms <= 20 ms {verdict(later <= 0.02)}")  # fmt: skip

    pendulum = single_env_rate("Pendulum-v1", single_steps, args.repeats)
    for env_id in SINGLE:
        ours = single_env_rate(env_id, single_steps, args.repeats)
        name = env_id.split("/")[1]
        rows.append(
            (
                f"single {name} (gym.make)",
                f"{ours:,.0f} steps/s",
                f"Pendulum-v1 {pendulum:,.0f}",
                f"{ours / pendulum:.2f}x",
            )
        )
        goals.append(f"single {name} >= 0.8x Pendulum-v1: {ours / pendulum:.2f}x {verdict(ours / pendulum >= 0.8)}")

    for num_envs in VECTOR_SIZES:
        cartpole, *ours_rates = vector_env_rates(
            ["CartPole-v1", *SINGLE], num_envs, vector_steps[num_envs], args.repeats
        )
        for env_id, ours in zip(SINGLE, ours_rates, strict=True):
            name = env_id.split("/")[1]
            rows.append(
                (
                    f"vector {name} x{num_envs}",
                    f"{ours:,.0f} env-steps/s",
                    f"CartPoleVectorEnv {cartpole:,.0f}",
                    f"{ours / cartpole:.2f}x",
                )
            )
            if num_envs == 4096:
                ratio = ours / cartpole
                goals.append(f"vector {name} @4096 >= 0.3x CartPoleVectorEnv: {ratio:.2f}x {verdict(ratio >= 0.3)}")

    cartpole_memory = memory_per_env("CartPole-v1")
    for env_id in SINGLE:
        ours = memory_per_env(env_id)
        rows.append(
            (
                f"memory per env {env_id.split('/')[1]} (4096 envs)",
                f"{ours:,.0f} B",
                f"CartPoleVectorEnv {cartpole_memory:,.0f} B",
                f"{ours / cartpole_memory:.2f}x",
            )
        )
        ratio = ours / cartpole_memory
        name = env_id.split("/")[1]
        goals.append(f"memory per env {name} <= 4x CartPoleVectorEnv: {ratio:.2f}x {verdict(ratio <= 4)}")

    for env_id, policy_class in zip(SINGLE, (PBCStabilizer, PBCTracker), strict=True):
        predict, step = predict_vs_step(env_id, policy_class, args.repeats)
        name = policy_class.__name__
        rows.append(
            (
                f"{name}.predict(4096 obs)",
                f"{predict * 1e3:.2f} ms",
                f"one x4096 step {step * 1e3:.2f} ms",
                f"{predict / step:.2f}x",
            )
        )
        goals.append(f"{name}.predict(4096) < one vector step: {predict / step:.2f}x {verdict(predict < step)}")

    if (Path(__file__).resolve().parent.parent / "pbc_envs" / "formation_v0.py").exists():
        try:
            import formation_vs_mpe2
            from mpe2 import simple_spread_v3

            from pbc_envs import formation_v0

            steps = 1000 if args.quick else 5000
            envs = {"mpe2": simple_spread_v3.parallel_env(N=3, continuous_actions=True, max_cycles=25)}
            for mode in formation_v0.MODES:
                envs[mode] = formation_v0.parallel_env(mode=mode)
            rates = formation_vs_mpe2.compare(envs, steps, args.repeats)  # interleaved rounds
            mpe = rates.pop("mpe2")
            for mode, ours in rates.items():
                rows.append(
                    (
                        f"formation_v0 {mode} (3 robots)",
                        f"{ours:,.0f} joint steps/s",
                        f"MPE2 simple_spread_v3 {mpe:,.0f}",
                        f"{ours / mpe:.2f}x",
                    )
                )
        except ImportError as error:  # pragma: no cover - optional bench extra
            print(f"formation vs MPE2 skipped: {error}")

        import formation_vector_throughput as throughput

        formations = 256
        result = throughput.measure(formations, repeats=args.repeats, quick=args.quick)
        mpe_rate = result["rates"].get("MPE2 simple_spread_v3 + policy")
        for name, rate in result["rates"].items():
            if name.startswith("MPE2"):
                continue
            reference = f"MPE2 + policy {mpe_rate:,.0f}" if mpe_rate else "MPE2 not measured"
            ratio = f"{rate / mpe_rate:.2f}x" if mpe_rate else ""
            rows.append((f"rollout {name}", f"{rate:,.0f} follower-steps/s", reference, ratio))
        for name, reason in result["skipped"].items():
            rows.append((f"rollout {name}", reason, "", ""))
        goals.append(throughput.report(result, formations)[1])

    width = max(len(row[0]) for row in rows)
    for what, ours, reference, ratio in rows:
        print(f"{what:{width}s}  {ours:>24s}  {reference:>34s}  {ratio:>7s}")
    print("\nGoals:")
    for goal in goals:
        print("  " + goal)
    if args.markdown:
        print("\n| Measurement | pbc_envs | Reference | Ratio |\n|---|---|---|---|")
        for row in rows:
            print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
