"""``pbc-train``: train a residual (on top of the PBC) or pure RL agent with stable-baselines3, in one readable file.

CleanRL style: every setting is a field of :class:`Args` (parsed by tyro), the script reads top to bottom.

    pbc-train --task track --algo ppo --vector-env --n-envs 64 --mode residual --base tuned --history 1 \
        --scenario randomized --timesteps 1000000 --seed 0 --out runs

writes ``runs/<task>-<scenario>-<mode>[-<base>]-<algo>-s<seed>/`` (:func:`default_run_name`):

* ``model.zip`` — the agent (with ``--keep-best``: of the best periodic evaluation), loadable with
  :func:`agents.registry.load_agent` and ``pbc-eval --policy PATH``;
* ``checkpoints/step_<n>.zip`` every ``--checkpoint-every`` steps;
* ``evaluations.csv`` — ``step, wall_s, mean_return, std_return, rmse_position, final_position_error, failures`` of
  the deterministic agent from ``--eval-episodes`` seeded starts (``--eval-seed``) under the training scenario
  (:func:`evaluate_agent`, batched), at step 0 (the untrained agent: the PBC for a residual one) and every
  ``--eval-every`` steps;
* ``monitor.csv`` (training episode returns), ``tb/`` (TensorBoard), ``args.json``, ``summary.json``.

The reward is the env's (v2: 0 < r ≤ 1 per step, a failure forfeits the steps left), plus ``--reward-offset``, times
``--reward-scale`` (and with ``--cost-bound``, a sharper cost).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from agents.scoring import no_harm_score
from pbc_envs.robot_tasks import EPISODE_SECONDS

try:  # the training dependencies are the `train` extra; without them the command says so in one line
    import stable_baselines3  # noqa: F401
except ImportError as missing:  # pragma: no cover - exercised by the plain-install check
    if __name__ == "__main__" or "pbc-train" in sys.argv[0] or sys.argv[0].endswith("__main__.py"):
        raise SystemExit(f"pbc-train needs the training extra: pip install 'pbc-envs[train]' ({missing})") from None
    raise

__all__ = [
    "Args",
    "check_args",
    "parse_args",
    "make_training_env",
    "make_vector_training_env",
    "build_model",
    "evaluate_agent",
    "train",
    "main",
]


@dataclass
class Args:
    """Arguments of ``pbc-train``."""

    task: Literal["track", "stabilize"] = "track"
    """single-robot task"""
    algo: Literal["sac", "td3", "ppo"] = "sac"
    """stable-baselines3 algorithm"""
    mode: Literal["residual", "pure", "damping", "shaping"] = "residual"
    """residual: learn a correction on top of the PBC; pure: learn the whole action; damping: learn the PBC's
    damping matrix C(o) ≻ 0 (certified: dĤ/dt = −ȳᵀC(o)ȳ for any policy, agents.certified.damping; single-env and
    vector paths); shaping: learn an extra potential w_φ ≥ 0 of the PBC by CMA-ES (certified for any φ,
    agents.certified.shaping: --timesteps is the budget of candidates × their episodes, --eval-episodes the
    selection starts; writes shape.json)"""
    base: Literal["paper", "tuned"] = "tuned"
    """gains preset of the PBC the residual corrects (mode residual) or whose damping is learned (mode damping)"""
    scenario: str = "nominal"
    """mismatch scenario (pbc_envs.scenarios): nominal, heavy, damped, noisy, delayed, combined, randomized"""
    timesteps: int = 20_000
    """environment steps to train for"""
    seed: int = 0
    """seed of the learner and of the training env"""
    out: Path = Path("runs")
    """output directory (a run folder is created inside)"""
    run_name: str | None = None
    """run folder name (default: <task>-<scenario>-<mode>-<algo>-s<seed>)"""
    residual_scale: float = 0.3
    """residual share of the normalized action range (mode residual)"""
    include_base_action: bool = True
    """append the PBC action to the learner's observation (mode residual)"""
    residual_penalty: float = 0.0
    """training only (mode residual): subtract this × |a_RL|² from each step's reward, so the learner moves away
    from the PBC only where that pays"""
    passivity_guard: bool = False
    """mode residual: project the residual input so it never injects energy into the PBC's storage (ȳᵀΔu ≤ 0,
    :func:`agents.residual.guard.guard_residual`); stored in the saved agent"""
    burn_in: int = 0
    """critic burn-in: env steps with the actor frozen (mode residual)"""
    net_arch: tuple[int, ...] = (64, 64)
    """hidden layers of actor and critic"""
    learning_rate: float = 1e-3
    """optimizer step size"""
    learning_rate_decay: Literal["constant", "linear"] = "constant"
    """linear: the step size falls linearly from --learning-rate to 0 over --timesteps (the RL Zoo's ``lin_``
    schedules), so a long PPO run does not lose a good policy to late large updates"""
    gamma: float = 0.98
    """discount factor"""
    learning_starts: int = 1000
    """SAC/TD3: random-action steps before learning"""
    gradient_steps: int = 1
    """SAC/TD3: gradient steps per vector-env step (SB3's ``gradient_steps``; -1: as many as env steps collected,
    i.e. ``n_envs``, the single-env ratio of one update per transition)"""
    reward_scale: float = 0.1
    """training-only reward multiplier (keeps value targets O(10); evaluations use the env's reward)"""
    reward_offset: float = 0.0
    """vector env only, training only: add this to every step's reward before the scale (−1 removes the v2
    alive unit, so the learner's values are the cost alone, as in the residual's own signal; a failure then
    forfeits negative rewards, so use it only where the base never fails: residual mode)"""
    cost_bound: float = 0.0
    """training only: the training envs' ``cost_bound`` b of the reward ``1 − tanh(c / b)`` (0: the env's default,
    10). A smaller b makes the reward sharper near the goal (its slope in c is 1/b there), for learners that must be
    precise; evaluations and model selection use the env's default reward and the position RMSE"""
    ent_coef: str = "auto_0.01"
    """SAC entropy coefficient ("auto_<initial>" adapts it; the initial value must stay well below the per-step
    reward, or the entropy bonus dominates the objective)"""
    initial_log_std: float = -1.0
    """initial exploration log-std of the learner (SAC/PPO)"""
    clip_range: float = 0.2
    """PPO clip range"""
    target_kl: float = 0.0
    """PPO: stop a rollout's epochs early once the approximate KL divergence to the rollout's policy exceeds
    1.5 × this (SB3's ``target_kl``; 0: never), a bound on how far one update may move the policy"""
    n_envs: int = 1
    """parallel training envs (PPO)"""
    nominal_share: float = 0.0
    """vector env only: share of the ``n_envs`` robots that run the nominal plant beside the training scenario's
    (:class:`agents.training.mixture.ConcatVecEnv`), so a correction that only pays on mismatched plants is charged
    what it costs the nominal one"""
    vector_env: bool = False
    """train on the native vector env (``n_envs`` robots in one batched env, through
    :class:`pbc_envs.sb3.SB3VecEnvAdapter` and :class:`agents.residual.envs.ResidualVecEnv`) instead of ``n_envs``
    single envs"""
    history: int = 0
    """learner memory (both modes): the last k executed actions and velocities and a leaky integral of the error
    (agents.residual.memory.ActionHistory), so a learner trained on randomized plants can remove any plant's steady
    error"""
    features: Literal["none", "tracking_error", "sensors"] = "none"
    """extra learner input (both modes): tracking_error = [e_x, e_y, sin e_θ, cos e_θ − 1] in the reference frame;
    sensors = a robot's wheel encoders and IMU [e_L, e_R, ω, a_x, a_y] (pbc_envs.sensors, appended to the env's
    observation by pbc_envs.wrappers; the PBC still reads the paper's observation only)"""
    slip_gate: float = 0.0
    """residual mode with ``--features sensors``: the slip gate's width w (m/s; 0: none): the residual is multiplied
    by γ(ς) ∈ [0, 1) of the wheels' measured slip ς, 0 below w/2, so it acts only while the wheels slip and a robot
    that grips executes its PBC (agents.residual.gate)"""
    normalize_observation: bool = False
    """vector env only: normalize the learner's input with running statistics (VecNormalize; the PBC sees the raw
    observation); the saved agent stores the frozen statistics"""
    normalize_reward: bool = False
    """vector env only, training only: VecNormalize's return-based reward scaling"""
    n_steps: int = 0
    """PPO rollout steps per env (0: max(64, 2048 // n_envs))"""
    batch_size: int = 64
    """PPO minibatch size"""
    n_epochs: int = 10
    """PPO epochs per rollout"""
    keep_best: bool = False
    """model.zip is the agent of the best periodic evaluation (training-time evaluation seeds, never the final
    test seeds); the last one is final.zip"""
    select_on: Literal["return", "rmse", "no-harm"] = "return"
    """with keep_best: best = highest mean return, or lowest mean position RMSE, of the periodic evaluation;
    no-harm (mode residual): lowest :func:`no_harm_score` over the training scenario and
    ``--validation-scenarios``, each RMSE relative to the untrained agent's (the PBC base, step 0), a rise above
    the base on any of them charged 10 times, so an agent that is worse than its base somewhere is not kept"""
    validation_scenarios: tuple[str, ...] = ()
    """extra scenarios of every periodic evaluation (same starts), e.g. nominal; their position RMSE is written to
    evaluations.csv as ``rmse_position@<scenario>`` and enters ``--select-on no-harm``"""
    eval_every: int = 5000
    """evaluate every this many env steps (0: only at the start and the end)"""
    eval_episodes: int = 32
    """seeded random starts of the training-time evaluations (model selection, learning curves)"""
    eval_seed: int = 1000
    """seed of those starts (disjoint from the test starts, seed 0, and the gain-tuning starts, seed 2000)"""
    eval_seconds: float = EPISODE_SECONDS
    """length of each of those episodes (s): the envs' 60 s; shorter ones select on the first seconds only (the
    tests' seconds-long runs)"""
    checkpoint_every: int = 50_000
    """every this many env steps: an agent checkpoint (``checkpoints/step_<n>.zip``) and a training state to
    resume from (``checkpoints/state_<n>.pkl``, the newest two kept; 0: none, and no resume)"""
    resume: Path | None = None
    """continue this run folder from its newest training state (its ``args.json`` gives every other argument)"""
    overwrite: bool = False
    """replace an existing run folder (without it, an existing folder is refused)"""
    progress: bool = True
    """show a progress bar"""
    device: str = "cpu"
    """torch device"""
    torch_threads: int = 1
    """torch CPU threads (1 is fastest for these small networks on a shared machine)"""


def _check_passivity_guard(args: Args) -> None:
    if args.passivity_guard and args.mode != "residual":
        raise ValueError("passivity_guard needs mode residual (it guards the residual on top of the PBC)")


def training_reward_kwargs(args: Args) -> dict[str, float]:
    """The env arguments that shape the training reward only (``cost_bound``), empty for the env's default."""
    return {"cost_bound": args.cost_bound} if args.cost_bound else {}


def make_training_env(args: Args, seed: int | None = None):
    """The env the learner acts in: the scenario's env, wrapped in :class:`ResidualWrapper` in residual mode."""
    from stable_baselines3.common.monitor import Monitor

    from agents.residual.envs import ResidualWrapper, ZeroPolicy, base_controller_for
    from agents.residual.features import sensors_for
    from agents.training.rewards import ResidualPenalty
    from pbc_envs.scenarios import make_env
    from pbc_envs.wrappers import SensedObservation

    _check_passivity_guard(args)
    env = make_env(args.task, args.scenario, **training_reward_kwargs(args))
    sensors = sensors_for(args.features)
    if sensors is not None:
        env = SensedObservation(env, sensors)
    if args.reward_scale != 1.0:
        env = gym.wrappers.TransformReward(env, lambda reward: args.reward_scale * reward)
    if args.mode == "damping":
        from agents.certified.damping import LearnedDampingWrapper

        env = LearnedDampingWrapper(env, base_controller_for(env, args.base))
    elif args.mode == "residual":
        env = ResidualWrapper(
            env,
            base_controller_for(env, args.base),
            scale=args.residual_scale,
            include_base_action=args.include_base_action,
            features=args.features,
            passivity_guard=args.passivity_guard,
            history=args.history,
            slip_gate=args.slip_gate,
        )
        if args.residual_penalty:
            penalty = args.residual_penalty * args.reward_scale
            env = ResidualPenalty(env, penalty)
    elif args.features != "none" or args.history:
        env = ResidualWrapper(
            env, ZeroPolicy(), scale=1.0, include_base_action=False, features=args.features, history=args.history
        )
    env = Monitor(env)
    env.reset(seed=seed)
    return env


def make_vector_training_env(args: Args):
    """The vector path: native vector env → SB3 adapter → training reward → :class:`ResidualVecEnv` (PBC + residual,
    or :class:`~agents.residual.envs.ZeroPolicy` + the whole action in pure mode) → VecMonitor → VecNormalize (optional,
    on the learner's input only)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from agents.residual.envs import ResidualVecEnv, ZeroPolicy, base_controller_for
    from agents.residual.features import sensors_for
    from agents.training.rewards import VecResidualPenalty, VecRewardScale
    from pbc_envs.sb3 import SB3VecEnvAdapter
    from pbc_envs.scenarios import TASK_IDS, scenario_kwargs
    from pbc_envs.wrappers import SensedVectorObservation

    _check_passivity_guard(args)
    nominal_rows = round(args.nominal_share * args.n_envs)

    sensors = sensors_for(args.features)

    def native_env(scenario: str, rows: int):
        kwargs = {**scenario_kwargs(args.task, scenario), **training_reward_kwargs(args)}
        env = gym.make_vec(TASK_IDS[args.task], num_envs=rows, vectorization_mode="vector_entry_point", **kwargs)
        return env if sensors is None else SensedVectorObservation(env, sensors)

    native = native_env(args.scenario, args.n_envs - nominal_rows)
    adapter: Any = SB3VecEnvAdapter(native)
    if nominal_rows:
        from agents.training.mixture import ConcatVecEnv

        adapter = ConcatVecEnv([adapter, SB3VecEnvAdapter(native_env("nominal", nominal_rows))])
    env = VecRewardScale(adapter, args.reward_scale, args.reward_offset)
    if args.mode == "damping":
        from agents.certified.damping import VecLearnedDamping

        env = VecLearnedDamping(env, base_controller_for(native, args.base))
    elif args.mode == "residual":
        base = base_controller_for(native, args.base)
        env = ResidualVecEnv(
            env,
            base,
            args.residual_scale,
            args.include_base_action,
            args.features,
            args.passivity_guard,
            args.history,
            slip_gate=args.slip_gate,
        )
        if args.residual_penalty:
            env = VecResidualPenalty(env, args.residual_penalty * args.reward_scale)
    else:
        env = ResidualVecEnv(env, ZeroPolicy(), 1.0, False, args.features, history=args.history)
    env = VecMonitor(env)
    if args.normalize_observation or args.normalize_reward:
        env = VecNormalize(
            env, norm_obs=args.normalize_observation, norm_reward=args.normalize_reward, gamma=args.gamma
        )
    env.seed(args.seed)
    return env


def learning_rate(args: Args) -> Any:
    """SB3's ``learning_rate``: the constant, or a schedule of SB3's remaining progress (1 → 0)."""
    if args.learning_rate_decay == "constant":
        return args.learning_rate
    from stable_baselines3.common.utils import LinearSchedule

    return LinearSchedule(args.learning_rate, 0.0, 1.0)


def build_model(args: Args, env: Any, tensorboard_log: str | None = None):
    """The SB3 model for ``args`` (zero-initialized last actor layer in residual mode)."""
    from agents.residual.training import zero_init_residual
    from agents.saved import algorithms

    algorithm = algorithms()[args.algo]
    policy_kwargs: dict[str, Any] = {"net_arch": list(args.net_arch)}
    kwargs: dict[str, Any] = {"learning_rate": learning_rate(args), "gamma": args.gamma}
    if args.algo in ("sac", "td3"):
        kwargs.update(learning_starts=args.learning_starts, batch_size=256, buffer_size=max(args.timesteps, 1000),
                      gradient_steps=args.gradient_steps)  # fmt: skip
    if args.algo == "sac":
        kwargs["ent_coef"] = args.ent_coef
    if args.algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        kwargs["action_noise"] = NormalActionNoise(np.zeros(2), float(np.exp(args.initial_log_std)) * np.ones(2))
    if args.algo == "ppo":
        policy_kwargs["log_std_init"] = args.initial_log_std
        n_steps = args.n_steps or max(64, 2048 // args.n_envs)
        kwargs.update(n_steps=n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs, clip_range=args.clip_range)
        kwargs["target_kl"] = args.target_kl or None
    model = algorithm(
        "MlpPolicy",
        env,
        policy_kwargs=policy_kwargs,
        seed=args.seed,
        device=args.device,
        tensorboard_log=tensorboard_log,
        verbose=0,
        **kwargs,
    )
    if args.mode in ("residual", "damping"):  # the untrained learner is its base: zero residual, C(0) = C₀
        zero_init_residual(model, args.initial_log_std if args.algo != "td3" else None)
    return model


def as_agent(args: Args, model: Any, env: Any):
    """What acts on raw env observations: a :class:`ResidualAgent` (residual mode) or the model itself."""
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.certified.damping import LearnedDampingAgent, LearnedDampingWrapper, VecLearnedDamping
    from agents.residual.agent import ResidualAgent
    from agents.residual.envs import ResidualVecEnv, ResidualWrapper
    from agents.residual.features import ObservationNormalizer

    normalizer, wrapper = None, env
    while not isinstance(wrapper, (ResidualWrapper, ResidualVecEnv)):
        if isinstance(wrapper, (LearnedDampingWrapper, VecLearnedDamping)):
            return LearnedDampingAgent(model, wrapper.base_policy, metadata(args), normalizer)
        if isinstance(wrapper, VecNormalize) and wrapper.norm_obs:
            normalizer = ObservationNormalizer.from_vec_normalize(wrapper)
        if not hasattr(wrapper, "env") and not hasattr(wrapper, "venv"):
            return model  # pure mode on the raw observation
        wrapper = wrapper.venv if hasattr(wrapper, "venv") else wrapper.env
    return ResidualAgent.from_wrapper(model, wrapper, metadata=metadata(args), normalizer=normalizer)


def metadata(args: Args) -> dict[str, Any]:
    """What :func:`agents.registry.load_agent` needs, plus the training settings and the env it was trained on
    (:func:`agents.saved.env_record`: id, version, package version, observation layout)."""
    from agents.saved import env_record

    return {
        **env_record(args.task),
        "algo": args.algo,
        "mode": args.mode,
        "task": args.task,
        "scenario": args.scenario,
        "seed": args.seed,
        "timesteps": args.timesteps,
    }


#: Columns of ``evaluations.csv`` after ``step, wall_s`` (the keys of :func:`evaluate_agent`).
EVALUATION_COLUMNS = ("mean_return", "std_return", "rmse_position", "final_position_error", "failures")


def evaluate_agent(agent: Any, args: Args, scenario: str | None = None) -> dict[str, float]:
    """Deterministic evaluation on ``scenario`` (default: the training scenario) from ``--eval-episodes`` seeded
    starts (``--eval-seed``, never the test starts), batched (:func:`pbc_eval.harness.evaluate_batch`): mean/std
    return, mean position RMSE and final position error, failures."""
    from pbc_envs.scenarios import scenario_kwargs
    from pbc_eval.harness import evaluate_batch, scenario_set

    starts = scenario_set(args.task, args.eval_episodes, seed=args.eval_seed, include_paper=False)
    kwargs = scenario_kwargs(args.task, scenario or args.scenario)
    kwargs["episode_seconds"] = args.eval_seconds  # the default is the envs' own (no scenario sets another)
    metrics = evaluate_batch(agent, args.task, [s.seed for s in starts], kwargs)
    return {
        "mean_return": float(metrics["episode_return"].mean()),
        "std_return": float(metrics["episode_return"].std()),
        "rmse_position": float(metrics["rmse_position"].mean()),
        "final_position_error": float(metrics["final_position_error"].mean()),
        "failures": int(metrics["failed"].sum()),
    }


def save_agent(args: Args, model: Any, env: Any, path: Path) -> Path:
    """Save the model as one zip with the metadata :func:`agents.registry.load_agent` reads, atomically (a
    temporary zip beside it, then a rename)."""
    from agents.saved import write_metadata

    path = Path(path)
    temporary = path.with_name(f".{path.stem}.partial.zip")
    agent = as_agent(args, model, env)
    if agent is not model:
        agent.save(temporary)
    else:
        model.save(temporary)
        write_metadata(temporary, metadata(args))
    return temporary.replace(path)


def default_run_name(args: Args) -> str:
    """``<task>-<scenario>-<mode>[-<base>]-<algo>-s<seed>`` (the base preset in residual, damping and shaping mode;
    no algorithm in shaping mode: CMA-ES)."""
    if args.mode == "shaping":
        return f"{args.task}-{args.scenario}-shaping-{args.base}-s{args.seed}"
    mode = f"{args.mode}-{args.base}" if args.mode in ("residual", "damping") else "pure"
    return f"{args.task}-{args.scenario}-{mode}-{args.algo}-s{args.seed}"


def run_folder(args: Args) -> Path:
    """The run's folder: ``--resume RUN``, else ``<out>/<run name>``."""
    return Path(args.resume) if args.resume is not None else Path(args.out) / (args.run_name or default_run_name(args))


def train(args: Args) -> dict[str, Any]:
    """Train, evaluate periodically, checkpoint and save; returns the summary written to ``summary.json``.

    A fresh run refuses an existing folder unless ``--overwrite``; ``--resume`` continues a run from its newest
    training state (:mod:`agents.training.checkpoint`): the logs are cut back to that step and appended to, and the
    finished run is the one an uninterrupted run would have given. A finished run (``summary.json``) is not
    trained again.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from agents.residual.training import ActorBurnIn
    from agents.training import checkpoint

    check_args(args)
    torch.set_num_threads(args.torch_threads)
    run_dir = run_folder(args)
    evaluations = run_dir / "evaluations.csv"
    episodes_csv = run_dir / "monitor.csv"
    validation = [name for name in args.validation_scenarios if name != args.scenario]
    if args.resume is not None and (run_dir / "summary.json").exists():
        print(f"pbc-train: {run_dir} is finished (summary.json); nothing to do", file=sys.stderr)
        return json.loads((run_dir / "summary.json").read_text())

    if args.mode == "shaping":
        from agents.certified.shaping import train_run

        if args.overwrite and run_dir.exists():
            shutil.rmtree(run_dir)
        return train_run(args, run_dir)
    if args.resume is not None:
        model, progress, state = checkpoint.resume_point(run_dir)
        env = model.get_env()
        resumed_at = int(model.num_timesteps)
        checkpoint.truncate_csv(evaluations, resumed_at)
        checkpoint.truncate_csv(episodes_csv, resumed_at)
        checkpoint.truncate_tensorboard(run_dir / "tb", resumed_at)
        print(f"pbc-train: resuming {run_dir} at step {resumed_at} ({state.name})", file=sys.stderr)
    else:
        if args.overwrite and run_dir.exists():
            shutil.rmtree(run_dir)
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        checkpoint.atomic_write_text(run_dir / "args.json", json.dumps(dataclasses.asdict(args), default=str, indent=2))
        if args.vector_env:
            env = make_vector_training_env(args)
        else:
            env = make_training_env(args, seed=args.seed)
            if args.algo == "ppo" and args.n_envs > 1:
                from stable_baselines3.common.vec_env import DummyVecEnv

                env = DummyVecEnv(
                    [lambda i=i: make_training_env(args, seed=args.seed + 7919 * i) for i in range(args.n_envs)]
                )
        model = build_model(args, env, tensorboard_log=str(run_dir / "tb"))
        progress = {"best": {"score": -np.inf, "step": 0}, "base_rmse": {}, "elapsed": 0.0, "initial": None}
        header = ["step", "wall_s", *EVALUATION_COLUMNS, *(f"rmse_position@{n}" for n in validation)]
        checkpoint.atomic_write_text(evaluations, ",".join(header) + "\n")
        checkpoint.atomic_write_text(episodes_csv, "step,episode_return,episode_length\n")
    first_env = env.envs[0] if hasattr(env, "envs") else env
    best, base_rmse = progress["best"], progress["base_rmse"]
    start = time.perf_counter() - progress["elapsed"]

    def log_evaluation(step: int) -> dict[str, float]:
        agent = as_agent(args, model, first_env)
        scores = evaluate_agent(agent, args)
        rmse = {args.scenario: scores["rmse_position"]}
        rmse.update({name: evaluate_agent(agent, args, name)["rmse_position"] for name in validation})
        if step == 0:
            base_rmse.update(rmse)
        with evaluations.open("a", newline="") as f:
            row = [step, round(time.perf_counter() - start, 2)]
            csv.writer(f).writerow(row + [scores[k] for k in EVALUATION_COLUMNS] + [rmse[k] for k in validation])
        if step > 0:  # SB3 creates its logger in learn()
            model.logger.record("eval/mean_return", scores["mean_return"])
            model.logger.record("eval/rmse_position", scores["rmse_position"])
        if args.select_on == "return":
            score = scores["mean_return"]
        elif args.select_on == "rmse":
            score = -scores["rmse_position"]
        else:
            score = -no_harm_score(rmse, base_rmse)
        if args.keep_best and score > best["score"]:
            best.update(score=score, step=step, scores=scores)
            save_agent(args, model, first_env, run_dir / "best.zip")
        return scores

    class Periodic(BaseCallback):
        """Evaluation, agent checkpoints and the training-episode log on env-step boundaries; training states
        (resume points) at rollout boundaries."""

        def _on_step(self) -> bool:
            step = self.num_timesteps
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    with episodes_csv.open("a", newline="") as f:
                        csv.writer(f).writerow([step, info["episode"]["r"], info["episode"]["l"]])
            n = self.training_env.num_envs
            if args.eval_every and step % args.eval_every < n and step >= args.eval_every:
                log_evaluation(step)
            if args.checkpoint_every and step % args.checkpoint_every < n:
                save_agent(args, model, first_env, run_dir / "checkpoints" / f"step_{step}.zip")
            return True

        def _on_rollout_start(self) -> None:
            step = self.num_timesteps
            due = args.checkpoint_every and step // args.checkpoint_every > progress.get("saved_period", 0)
            if due and step < args.timesteps:
                progress.update(elapsed=time.perf_counter() - start, saved_period=step // args.checkpoint_every)
                checkpoint.save_state(run_dir, model, progress)

    if args.resume is None:
        progress["initial"] = log_evaluation(0)
    callbacks = [Periodic()]
    if args.mode == "residual" and args.burn_in:
        callbacks.append(ActorBurnIn(args.burn_in))
    model.learn(
        args.timesteps - model.num_timesteps,
        callback=CallbackList(callbacks),
        progress_bar=args.progress,
        tb_log_name="run",
        reset_num_timesteps=args.resume is None,
    )
    train_seconds = time.perf_counter() - start
    final = log_evaluation(model.num_timesteps) if not args.eval_every or args.timesteps % args.eval_every else None
    if final is None:
        with evaluations.open() as f:
            last = list(csv.DictReader(f))[-1]
        final = {k: float(last[k]) for k in EVALUATION_COLUMNS}
    if args.keep_best:
        save_agent(args, model, first_env, run_dir / "final.zip")
        path = (run_dir / "best.zip").replace(run_dir / "model.zip")
    else:
        path = save_agent(args, model, first_env, run_dir / "model.zip")
    summary = {
        "run_dir": str(run_dir),
        "model": str(path),
        "timesteps": int(model.num_timesteps),
        "train_seconds": round(train_seconds, 1),
        "initial": progress["initial"],
        "final": final,
    }
    if args.keep_best:
        summary.update(selected_step=best["step"], selected=best["scores"])
    checkpoint.atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    return summary


def check_args(args: Args) -> None:
    """Reject bad arguments before anything is created: :class:`agents.training.arguments.UsageError` naming the first
    one and what it must be."""
    from agents.training.arguments import Rule, UsageError, check, flag
    from pbc_envs.scenarios import scenario_names

    devices = r"cpu|auto|mps|(cuda|xpu)(:\d+)?"
    check(
        args,
        {
            "scenario": Rule.one_of(scenario_names()),
            "timesteps": Rule.above(0),
            "seed": Rule.seed(),
            "out": Rule.folder(),
            "run_name": Rule(lambda v: v is None or (v not in ("", ".", "..") and "/" not in v), "a folder name"),
            "residual_scale": Rule.above(0),
            "residual_penalty": Rule.at_least(0),
            "burn_in": Rule.at_least(0),
            "net_arch": Rule(lambda v: v >= 1, ">= 1 (units per hidden layer)", empty_ok=True),
            "learning_rate": Rule.above(0),
            "gamma": Rule.between(0, 1),
            "learning_starts": Rule.at_least(0),
            "gradient_steps": Rule(lambda v: v == -1 or v >= 1, "-1 or an integer >= 1"),
            "reward_scale": Rule.above(0),
            "reward_offset": Rule.finite(),
            "cost_bound": Rule.at_least(0),
            "ent_coef": Rule(_valid_ent_coef, "auto, auto_<initial value > 0> or a number >= 0"),
            "initial_log_std": Rule.finite(),
            "clip_range": Rule.above(0),
            "target_kl": Rule.at_least(0),
            "n_envs": Rule.at_least(1),
            "nominal_share": Rule.between(0, 1, include_low=True, include_high=False),
            "history": Rule.at_least(0),
            "slip_gate": Rule.between(0, 1e3, include_low=True, include_high=True),
            "n_steps": Rule.at_least(0),
            "batch_size": Rule.at_least(1),
            "n_epochs": Rule.at_least(1),
            "eval_every": Rule.at_least(0),
            "eval_episodes": Rule.at_least(1),
            "eval_seconds": Rule.above(0),
            "eval_seed": Rule.seed(),
            "validation_scenarios": Rule(
                lambda v: v in scenario_names(), "one of " + ", ".join(scenario_names()), empty_ok=True
            ),
            "checkpoint_every": Rule.at_least(0),
            "device": Rule(lambda v: re.fullmatch(devices, v) is not None, "cpu, cuda, cuda:<index>, mps or auto"),
            "torch_threads": Rule.at_least(1),
        },
    )
    if args.slip_gate and (args.mode != "residual" or args.features != "sensors"):
        raise UsageError("--slip-gate needs --mode residual and --features sensors (it reads the wheel encoders)")
    if args.passivity_guard and args.mode != "residual":
        raise UsageError("--passivity-guard needs --mode residual (it guards the residual on top of the PBC)")
    if args.select_on == "no-harm" and args.mode == "pure":
        raise UsageError("--select-on no-harm needs --mode residual or damping (it compares with the PBC base, step 0)")
    if args.mode == "shaping":
        learner_flags = ("vector_env", "normalize_observation", "normalize_reward", "passivity_guard", "keep_best")
        reward_and_step = bool(args.cost_bound) or args.learning_rate_decay != "constant"
        learner_input = bool(args.history) or args.features != "none"
        if any(getattr(args, name) for name in learner_flags) or learner_input or reward_and_step:
            raise UsageError(
                "--mode shaping searches the PBC's potential with CMA-ES: drop --vector-env, --normalize-*, "
                "--passivity-guard, --keep-best, --history, --features, --cost-bound and --learning-rate-decay "
                "(--algo and the SB3 learner settings are not used)"
            )
    if args.mode == "damping" and (args.features != "none" or args.history):
        raise UsageError("--mode damping acts on the env's observation: drop --features and --history")
    if args.reward_offset and (not args.vector_env or args.mode == "pure"):
        raise UsageError(
            "--reward-offset needs --vector-env and --mode residual or damping (a failure would pay otherwise)"
        )
    if args.nominal_share and not args.vector_env:
        raise UsageError("--nominal-share needs --vector-env")
    if args.nominal_share and not 1 <= round(args.nominal_share * args.n_envs) < args.n_envs:
        raise UsageError(f"--nominal-share must leave both parts at least one of the {args.n_envs} robots")
    for name in ("normalize_observation", "normalize_reward"):
        if getattr(args, name) and not args.vector_env:
            raise UsageError(f"{flag(name)} needs --vector-env")
    if args.resume is not None and args.overwrite:
        raise UsageError("--resume and --overwrite exclude each other (continue the run, or replace it)")
    if args.resume is not None and not (Path(args.resume) / "args.json").is_file():
        raise UsageError(f"--resume must be a run folder with args.json (got {str(args.resume)!r})")
    folder = run_folder(args)
    if args.resume is None and not args.overwrite and folder.exists() and any(folder.iterdir()):
        raise UsageError(f"run folder {str(folder)!r} exists: --resume {folder} continues it, --overwrite replaces it")


def stored_args(run_dir: Path, **overrides: Any) -> Args:
    """The :class:`Args` of a run folder's ``args.json`` (lists back to tuples, paths to paths), updated by
    ``overrides``."""
    stored = json.loads((Path(run_dir) / "args.json").read_text())
    fields = {f.name: f for f in dataclasses.fields(Args)}
    values: dict[str, Any] = {}
    for name, value in stored.items():
        if name not in fields:
            continue
        default = getattr(Args(), name)
        if isinstance(value, list) or isinstance(default, tuple):
            value = tuple(value)
        elif name in ("out", "resume") and value is not None:
            value = Path(value)
        values[name] = value
    return Args(**{**values, **overrides})


def _valid_ent_coef(value: str) -> bool:
    """SB3's ``ent_coef``: ``auto``, ``auto_<initial value > 0>`` or a fixed coefficient ≥ 0."""
    if value == "auto":
        return True
    auto = value.startswith("auto_")
    try:
        number = float(value[len("auto_") :] if auto else value)
    except ValueError:
        return False
    return math.isfinite(number) and (number > 0 if auto else number >= 0)


def parse_args(argv: list[str] | None = None) -> Args:
    """``pbc-train``'s arguments from ``argv`` (default ``sys.argv[1:]``), checked (:func:`check_args`); raises
    :class:`agents.training.arguments.UsageError` with a one-line reason."""
    from agents.training.arguments import parse, plain

    args = parse(Args, argv, prog="pbc-train", description=plain(__doc__.split("\n\n")[0]))
    if args.resume is not None and (Path(args.resume) / "args.json").is_file():
        args = stored_args(args.resume, resume=Path(args.resume), progress=args.progress, overwrite=args.overwrite)
    check_args(args)
    return args


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``pbc-train``; bad arguments exit with status 2 and a one-line reason on stderr."""
    from agents.training.arguments import UsageError, exit_usage

    if (sys.argv[1:] if argv is None else argv) == ["--version"]:
        import pbc_envs

        print(f"pbc-train (pbc-envs {pbc_envs.__version__})")
        return
    try:
        args = parse_args(argv)
    except UsageError as error:
        exit_usage("pbc-train", error)
    summary = train(args)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
