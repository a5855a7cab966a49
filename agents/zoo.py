"""RL Baselines3 Zoo (``rl_zoo3``) glue: the learner env, the residual initialisation, Zoo runs as project agents.

The Zoo builds every env as ``env_wrapper(Monitor(gym.make(env_id, **env_kwargs)))`` with the wrappers and their
keyword arguments named in a hyperparameter file (``hyperparams/*.yml``), and passes the file's ``callback``
entries to ``learn``. This module holds what those files point at:

* :func:`residual` — the Zoo ``env_wrapper`` of a residual learner: :class:`~agents.residual.envs.ResidualWrapper` on
  the PBC with the gains preset ``base`` (``"paper"`` or ``"tuned"``), the same wrapper ``pbc-train`` builds.
* :func:`pure` — the ``env_wrapper`` of a pure learner with the project's learner input (the memory ``history``,
  ``features``): the wrapper on :class:`~agents.residual.envs.ZeroPolicy` with scale 1 and no base action.
* :class:`ScaleReward` — training-only reward multiplier (``pbc-train --reward-scale``); put it after the learner
  wrapper. The Zoo's ``Monitor`` sits below every ``env_wrapper``, so ``monitor.csv`` and the Zoo's evaluations
  keep the env's reward.
* :class:`ZeroInitResidual` — the Zoo ``callback`` that zeroes the last actor layer before the first update
  (:func:`~agents.residual.training.zero_init_residual`): the untrained residual agent is its PBC bit for bit.
* :func:`load` — a Zoo run folder as a :class:`~agents.residual.agent.ResidualAgent` acting on raw env observations (its
  frozen ``VecNormalize`` statistics included), for :func:`pbc_eval.harness.evaluate_batch`; :func:`export`
  saves it as a project agent zip, which :func:`agents.registry.load_agent` and ``pbc-eval --policy`` read:

      python -m agents.zoo logs/ppo/pbc_envs-DiffDriveTrack-v2_1 models/zoo-track-residual.zip
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback

from agents.residual.envs import ResidualWrapper, ZeroPolicy, base_controller_for
from agents.residual.training import zero_init_residual

__all__ = ["residual", "pure", "ScaleReward", "ZeroInitResidual", "load", "export", "main"]


def residual(
    env: gym.Env,
    base: Literal["paper", "tuned"] = "tuned",
    scale: float = 0.3,
    include_base_action: bool = True,
    features: str = "none",
    passivity_guard: bool = False,
    history: int = 0,
    reward_offset: float = 0.0,
) -> gym.Env:
    """Zoo ``env_wrapper``: the residual learner's env, on the PBC of ``env`` with the gains preset ``base``.

    The arguments are :class:`~agents.residual.envs.ResidualWrapper`'s (``scale`` = ``pbc-train --residual-scale``);
    ``reward_offset`` (training only, ``pbc-train --reward-offset``) is added to every step's reward.
    """
    if base not in ("paper", "tuned"):
        raise ValueError(f"base must be 'paper' or 'tuned' (the PBC gains preset), got {base!r}")
    wrapper = ResidualWrapper(
        env, base_controller_for(env, base), scale, include_base_action, features, passivity_guard, history
    )
    return ScaleReward(wrapper, 1.0, reward_offset) if reward_offset else wrapper


def pure(env: gym.Env, features: str = "none", history: int = 0) -> ResidualWrapper:
    """Zoo ``env_wrapper``: a pure learner (the whole action) with the learner input of ``pbc-train --mode pure``."""
    return ResidualWrapper(env, ZeroPolicy(), 1.0, include_base_action=False, features=features, history=history)


class ScaleReward(gym.RewardWrapper):
    """Training-only: ``scale`` × (the env's reward + ``offset``) (``pbc-train --reward-scale``,
    ``--reward-offset``)."""

    def __init__(self, env: gym.Env, scale: float = 0.1, offset: float = 0.0) -> None:
        super().__init__(env)
        self.scale = float(scale)
        self.offset = float(offset)

    def reward(self, reward: float) -> float:
        return self.scale * (float(reward) + self.offset)


class ZeroInitResidual(BaseCallback):
    """Zoo ``callback``: zero the last actor layer of a fresh model when training starts.

    Args:
        initial_log_std: Exploration log-std set with the zeroing (PPO: ``log_std``; SAC: the bias of the
            state-dependent ``log_std`` layer); None keeps the model's (PPO: ``policy_kwargs`` ``log_std_init``).
            Give it for ``--optimize``: the Zoo's PPO sampler replaces ``policy_kwargs`` and with them
            ``log_std_init``.

    A model that has already been updated (the Zoo's ``--trained-agent``, whose ``learn`` restarts the step count
    at 0) is left as it is.
    """

    def __init__(self, initial_log_std: float | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.initial_log_std = None if initial_log_std is None else float(initial_log_std)

    def _on_training_start(self) -> None:
        if self.model._n_updates == 0:
            zero_init_residual(self.model, self.initial_log_std)

    def _on_step(self) -> bool:
        return True


#: The Zoo ``env_wrapper`` entries :func:`load` knows, by their dotted name.
LEARNER_WRAPPERS = {"agents.zoo.residual": "residual", "agents.zoo.pure": "pure"}


def _wrapper_entries(hyperparams: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """``[(dotted name, kwargs)]`` of a Zoo config's ``env_wrapper`` (a name, a ``{name: kwargs}`` or a list)."""
    entries = hyperparams.get("env_wrapper") or []
    entries = entries if isinstance(entries, list) else [entries]
    out = []
    for entry in entries:
        if isinstance(entry, dict):
            ((name, kwargs),) = entry.items()
            out.append((name, dict(kwargs or {})))
        else:
            out.append((entry, {}))
    return out


def _run_files(run: str | Path, best: bool) -> dict[str, Any]:
    """The files of a Zoo run folder ``<log folder>/<algo>/<env name>_<id>``: model, config, normalization."""
    import yaml

    run = Path(run)
    args_files = list(run.glob("*/args.yml"))
    if len(args_files) != 1:
        raise ValueError(f"{run} is not a Zoo run folder (expected one <env name>/args.yml inside)")
    stats = args_files[0].parent
    args = yaml.load(args_files[0].read_text(), Loader=yaml.UnsafeLoader)  # written by the Zoo (yaml.dump)
    config = yaml.load((stats / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    model = run / ("best_model.zip" if best else f"{stats.name}.zip")
    if not model.is_file():
        raise ValueError(f"no model {model} in the Zoo run {run}")
    return {"args": args, "config": dict(config), "model": model, "vecnormalize": stats / "vecnormalize.pkl"}


def load(run: str | Path, best: bool = False, device: str = "cpu"):
    """A Zoo run as an agent on raw env observations (SB3 ``predict``).

    Returns a :class:`~agents.residual.agent.ResidualAgent` when the run's learner saw more than the raw observation
    (:func:`residual` or :func:`pure` wrapper, or ``normalize``: the frozen observation statistics of its
    ``vecnormalize.pkl``), the bare SB3 model otherwise. The base PBC is rebuilt with ``for_env`` from the run's
    env and ``env_kwargs``, as the wrapper built it in training.

    Args:
        run: The run folder (``<log folder>/<algo>/<env name>_<id>``).
        best: Load ``best_model.zip`` (the Zoo's evaluation callback) instead of the final model.
    """
    from agents.residual.agent import ResidualAgent
    from agents.residual.features import ObservationNormalizer
    from agents.saved import algorithms
    from pbc_envs.scenarios import TASK_IDS

    files = _run_files(run, best)
    algo, env_id = files["args"]["algo"], files["args"]["env"]
    classes = algorithms()
    if algo not in classes:
        raise ValueError(f"Zoo run {run}: algorithm {algo!r} is not one of {list(classes)}")
    # off-policy: no replay buffer of the file's size for an agent that only acts (as the Zoo's enjoy does)
    options = {"buffer_size": 1} if algo in ("sac", "td3") else {}
    model = classes[algo].load(files["model"], device=device, **options)
    config = files["config"]
    learner = [
        (LEARNER_WRAPPERS[name], kwargs) for name, kwargs in _wrapper_entries(config) if name in LEARNER_WRAPPERS
    ]
    if len(learner) > 1:
        raise ValueError(f"Zoo run {run}: more than one learner wrapper in env_wrapper: {learner}")
    normalizer = None
    if config.get("normalize") and files["vecnormalize"].is_file():
        with files["vecnormalize"].open("rb") as f:
            statistics = pickle.load(f)  # a VecNormalize without its venv (SB3 pickles it so)
        if statistics.norm_obs:
            normalizer = ObservationNormalizer.from_vec_normalize(statistics)
    if not learner and normalizer is None:
        return model
    import pbc_envs  # noqa: F401 - registers the env ids

    env_kwargs = files["args"].get("env_kwargs") or config.get("env_kwargs") or {}
    kind, kwargs = learner[0] if learner else ("pure", {})
    env = gym.make(env_id, **env_kwargs)
    wrapper = residual(env, **kwargs) if kind == "residual" else pure(env, **kwargs)
    while not isinstance(wrapper, ResidualWrapper):  # under the training-only reward offset
        wrapper = wrapper.env
    task = {task_id: task for task, task_id in TASK_IDS.items()}.get(env_id)
    metadata = {"algo": algo, "task": task, "source": "rl_zoo3", "zoo_run": str(run), "zoo_model": files["model"].name}
    return ResidualAgent.from_wrapper(model, wrapper, metadata=metadata, normalizer=normalizer)


def export(run: str | Path, out: str | Path, best: bool = False) -> Path:
    """Save a Zoo run (:func:`load`) as one project agent zip (``load_agent``, ``pbc-eval --policy``); its path."""
    from agents.residual.agent import ResidualAgent
    from agents.saved import write_metadata

    agent = load(run, best)
    if isinstance(agent, ResidualAgent):
        return agent.save(out)
    out = Path(out)
    out = out if out.suffix == ".zip" else out.with_suffix(out.suffix + ".zip")
    agent.save(out)
    files = _run_files(run, best)
    write_metadata(out, {"algo": files["args"]["algo"], "source": "rl_zoo3", "zoo_run": str(run)})
    return out


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.zoo RUN OUT [--best]``: :func:`export`."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m agents.zoo", description="Export a Zoo run as a project agent zip."
    )
    parser.add_argument("run", type=Path, help="Zoo run folder: <log folder>/<algo>/<env name>_<id>")
    parser.add_argument("out", type=Path, help="agent zip to write (pbc-eval --policy OUT)")
    parser.add_argument("--best", action="store_true", help="export best_model.zip instead of the final model")
    args = parser.parse_args(argv)
    print(export(args.run, args.out, args.best))


if __name__ == "__main__":
    main()
