"""RL Baselines3 Zoo on the envs: the hyperparameter files, agents.zoo, and real Zoo train / enjoy / optimize runs."""

from __future__ import annotations

import argparse
import math
import re
import sys
import warnings
from pathlib import Path

import forked
import gymnasium as gym
import numpy as np
import pytest
import yaml
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.gym_patches import PatchedTimeLimit
from rl_zoo3.utils import ALGOS, create_test_env, get_saved_hyperparams

import pbc_envs  # noqa: F401 - registers the env ids
from agents import zoo
from agents.protocol.compare import AGENTS, PPO_SETTINGS, SAC_SETTINGS, TIMESTEPS
from agents.protocol.compare import Args as CompareArgs
from agents.protocol.grid import TRAINING_SCENARIO
from agents.registry import load_agent
from agents.residual.envs import ResidualWrapper, ZeroPolicy
from agents.training.pbc_train import Args as TrainArgs
from baselines import PBCStabilizer, PBCTracker
from pbc_envs import tasks
from pbc_envs.scenarios import TASK_IDS, scenario_kwargs

# Importing rl_zoo3 replaces Gymnasium's TimeLimit in the whole process (rl_zoo3.gym_patches); other test files check
# Gymnasium's own semantics in this same process, so the original comes back here and the Zoo's patch applies only
# around the tests of this file (fixture below).
_ZOO_PATCHED = (gym.wrappers, gym.wrappers.common, gym.envs.registration)
for _module in _ZOO_PATCHED:
    _module.TimeLimit = PatchedTimeLimit.__mro__[1]


@pytest.fixture(autouse=True)
def zoo_time_limit(monkeypatch):
    """The Zoo's patched TimeLimit, as in a Zoo process, for the tests of this file only."""
    for module in _ZOO_PATCHED:
        monkeypatch.setattr(module, "TimeLimit", PatchedTimeLimit)


ROOT = Path(__file__).resolve().parents[1]
HYPERPARAMS = ROOT / "hyperparams"
FILES = sorted(HYPERPARAMS.glob("*.yml"))
TASK_OF = {env_id: task for task, env_id in TASK_IDS.items()}
#: file -> (algorithm, the compare.py agent whose settings it holds)
AGENT_OF = {
    "ppo.yml": ("ppo", "pure"),
    "ppo_residual.yml": ("ppo", "residual-tuned"),
    "sac.yml": ("sac", "pure-sac"),
    "sac_residual.yml": ("sac", "residual-tuned-sac"),
    "sac_residual_guarded.yml": ("sac", "residual-tuned-sac-guarded"),
}
CASES = [(path.name, env_id) for path in FILES for env_id in yaml.safe_load(path.read_text())]


def read(name: str) -> dict:
    return yaml.safe_load((HYPERPARAMS / name).read_text())


def settings(flags: list[str]) -> dict[str, str | bool]:
    """``pbc-train`` flags as a dict (``--flag`` alone: True; several values joined by spaces; a later flag wins)."""
    out: dict[str, str | bool] = {}
    for i, flag in enumerate(flags):
        if flag.startswith("--"):
            values = []
            for value in flags[i + 1 :]:
                if value.startswith("--"):
                    break
                values.append(value)
            out[flag[2:]] = " ".join(values) if values else True
    return out


def listed(value):
    """Tuples as lists, recursively (YAML has no tuples)."""
    if isinstance(value, dict):
        return {k: listed(v) for k, v in value.items()}
    return [listed(v) for v in value] if isinstance(value, (list, tuple)) else value


def learner_wrapper(entry: dict) -> tuple[str, dict]:
    names = [(name, kwargs) for name, kwargs in zoo._wrapper_entries(entry) if name in zoo.LEARNER_WRAPPERS]
    assert len(names) == 1, entry.get("env_wrapper")
    return names[0]


# ---------------------------------------------------------------------------------------------------------------
# The hyperparameter files (no training)
# ---------------------------------------------------------------------------------------------------------------


def test_files_cover_both_envs_for_ppo_and_sac_pure_and_residual():
    assert [path.name for path in FILES] == [
        "ppo.yml",
        "ppo_residual.yml",
        "sac.yml",
        "sac_residual.yml",
        "sac_residual_guarded.yml",
    ]
    for path in FILES:
        assert sorted(yaml.safe_load(path.read_text())) == sorted(TASK_IDS.values()), path.name


@pytest.mark.parametrize(("name", "env_id"), CASES)
def test_zoo_reads_builds_and_zero_initialises(name, env_id, tmp_path):
    """What the Zoo does before learn(): read and preprocess the entry, build the env stack and the model, run the
    callbacks' training start. The untrained residual then executes the PBC's action."""
    algo = name.split("_")[0].removesuffix(".yml")
    manager = ExperimentManager(argparse.Namespace(), algo, env_id, str(tmp_path), config=str(HYPERPARAMS / name))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        hyperparams, _ = manager.read_hyperparameters()
        hyperparams, manager.env_wrapper, callbacks, manager.vec_env_wrapper = manager._preprocess_hyperparams(
            hyperparams
        )
        env = manager.create_envs(1, no_log=True)
        # one env, not the file's 16 or 64: a rollout of one minibatch (PPO), a small replay buffer (SAC)
        if algo == "ppo":
            hyperparams["n_steps"] = hyperparams["batch_size"]
        else:
            hyperparams["buffer_size"] = 1000
        model = ALGOS[algo](env=env, seed=0, device="cpu", **hyperparams)
        for callback in callbacks:
            callback.init_callback(model)
            callback.on_training_start(locals(), globals())
        observation = env.reset()
        residual, _ = model.predict(observation, deterministic=True)
        _, _, _, infos = env.step(residual)
    assert [str(w.message) for w in record] == []
    assert manager.normalize  # VecNormalize outside the learner wrapper: the PBC sees the raw observation
    inner = env.envs[0]
    while not isinstance(inner, ResidualWrapper):
        inner = inner.env
    if "residual" in name:
        assert [type(c) for c in callbacks] == [zoo.ZeroInitResidual]
        log_std = model.policy.log_std if algo == "ppo" else model.policy.actor.log_std.bias
        np.testing.assert_array_equal(log_std.detach().numpy(), callbacks[0].initial_log_std)
        np.testing.assert_array_equal(residual, 0.0)
        np.testing.assert_array_equal(infos[0]["executed_action"], infos[0]["base_action"])
        assert type(inner.base_policy) is {"track": PBCTracker, "stabilize": PBCStabilizer}[TASK_OF[env_id]]
    else:
        assert callbacks == [] and isinstance(inner.base_policy, ZeroPolicy) and inner.scale == 1.0
    env.close()


@pytest.mark.parametrize(("name", "env_id"), [case for case in CASES if case[0] in AGENT_OF])
def test_files_hold_the_comparison_settings(name, env_id):
    """The Zoo files follow agents/protocol/compare.py: the learner, the agent's residual settings, the training
    scenario."""
    task = TASK_OF[env_id]
    algo, agent = AGENT_OF[name]
    entry = read(name)[env_id]
    learner = settings([*(PPO_SETTINGS if algo == "ppo" else SAC_SETTINGS), *AGENTS[agent][1][task]])
    flags = settings(AGENTS[agent][1][task])
    assert AGENTS[agent][0] == algo
    assert entry["n_timesteps"] == CompareArgs().timesteps * TIMESTEPS[agent][task]
    assert entry["n_envs"] == int(learner["n-envs"])
    rate = float(learner["learning-rate"])
    assert entry["learning_rate"] == (f"lin_{rate}" if learner.get("learning-rate-decay") == "linear" else rate)
    assert entry["gamma"] == float(learner["gamma"])
    if algo == "ppo":
        assert entry["n_steps"] == int(learner["n-steps"]) and entry["batch_size"] == int(learner["batch-size"])
        assert entry["n_epochs"] == int(learner["n-epochs"])
        assert entry["normalize"] is True and learner["normalize-observation"] and learner["normalize-reward"]
        log_std = float(flags["initial-log-std"])
        assert f"log_std_init={log_std}" in entry["policy_kwargs"]
        assert entry["clip_range"] == float(learner.get("clip-range", 0.2))
        assert entry.get("target_kl") == (float(learner["target-kl"]) if "target-kl" in learner else None)
    else:
        assert entry["normalize"] == "dict(norm_obs=True, norm_reward=False)" and "normalize-reward" not in learner
        log_std = float(learner["initial-log-std"])
        assert entry["ent_coef"] == learner.get("ent-coef", TrainArgs.ent_coef)
        assert entry["buffer_size"] == max(entry["n_timesteps"], 1000)  # pbc-train's buffer: the whole run
    width = learner.get("net-arch", "64 64").split()
    assert f"net_arch=[{', '.join(width)}]" in entry["policy_kwargs"]
    wrapper, kwargs = learner_wrapper(entry)
    assert kwargs["history"] == int(learner["history"])
    if flags["mode"] == "residual":
        assert wrapper == "agents.zoo.residual"
        assert kwargs["base"] == flags["base"] and kwargs["scale"] == float(flags["residual-scale"])
        assert kwargs.get("reward_offset", 0.0) == float(flags.get("reward-offset", 0.0))
        assert kwargs.get("passivity_guard", False) == flags.get("passivity-guard", False)
        assert entry["callback"] == [{"agents.zoo.ZeroInitResidual": {"initial_log_std": log_std}}]
    else:
        assert wrapper == "agents.zoo.pure" and "callback" not in entry
    reward = {"cost_bound": float(flags["cost-bound"])} if "cost-bound" in flags else {}
    assert entry["env_kwargs"] == listed({**scenario_kwargs(task, TRAINING_SCENARIO), **reward})


def test_learner_wrappers_check_their_arguments():
    env = gym.make(TASK_IDS["stabilize"])
    with pytest.raises(ValueError, match="base must be"):
        zoo.residual(env, base="fast")
    with pytest.raises(ValueError, match="scale"):
        zoo.residual(env, scale=0.0)
    with pytest.raises(ValueError, match="features"):
        zoo.pure(env, features="nope")
    plain = zoo.residual(gym.make(TASK_IDS["stabilize"]), base="paper", scale=0.05, history=2)
    scaled = zoo.ScaleReward(zoo.residual(env, base="paper", scale=0.05, history=2), 0.1)
    assert scaled.observation_space.shape == (env.observation_space.shape[0] + 2 + 4 * 2 + 3,)
    plain.reset(seed=0), scaled.reset(seed=0)
    for _ in range(3):
        reward = plain.step(np.full(2, 0.5, np.float32))[1]
        assert 0 < reward <= 1 and scaled.step(np.full(2, 0.5, np.float32))[1] == pytest.approx(0.1 * reward)
    shifted = zoo.residual(gym.make(TASK_IDS["stabilize"]), base="paper", scale=0.05, reward_offset=-1.0)
    shifted.reset(seed=0)
    assert -1 <= shifted.step(np.zeros(2, np.float32))[1] < 0


def test_zero_init_callback_leaves_a_trained_model():
    """The Zoo's --trained-agent restarts learn()'s step count at 0: the callback looks at the update count."""
    import torch
    from stable_baselines3 import PPO

    env = zoo.residual(gym.make(TASK_IDS["stabilize"]), scale=0.05)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, device="cpu", seed=0)
    callback = zoo.ZeroInitResidual(initial_log_std=-0.5)
    callback.init_callback(model)
    callback.on_training_start({}, {})
    assert not model.policy.action_net.weight.any() and torch.all(model.policy.log_std == -0.5)
    with torch.no_grad():
        model.policy.action_net.weight.fill_(0.25)
    model._n_updates = 10
    callback.on_training_start({}, {})
    assert torch.all(model.policy.action_net.weight == 0.25)


# ---------------------------------------------------------------------------------------------------------------
# Real Zoo runs (processes, as a user types them; a few thousand env steps each)
# ---------------------------------------------------------------------------------------------------------------


def zoo_command(script: str, *args: str) -> list[str]:
    """``python -m rl_zoo3.<script> --gym-packages pbc_envs --num-threads 1 ARGS``."""
    return [sys.executable, "-m", f"rl_zoo3.{script}", "--gym-packages", "pbc_envs", "--num-threads", "1", *args]


def run_zoo(*commands: list[str]) -> list[str]:
    """Run Zoo commands side by side from the repository root (so ``agents`` is this checkout's); their stdout +
    stderr. Fails on an error or a warning in any."""
    processes = [forked.Forked(command, cwd=ROOT) for command in commands]  # tests/forked.py
    outputs = ["".join(process.communicate(timeout=300)) for process in processes]
    for command, process, output in zip(commands, processes, outputs, strict=True):
        assert process.returncode == 0, f"{' '.join(command)}\n{output[-4000:]}"
        assert "Warning" not in output, output[-4000:]
    return outputs


# One xdist worker runs every test of this fixture (xdist_group), so the runs are trained once (make test runs
# pytest-xdist with --dist loadgroup).
@pytest.fixture(scope="module")
def zoo_runs(tmp_path_factory):
    """Zoo training runs, side by side, a few thousand env steps each: residual PPO on track (2 envs, 2 updates, one
    evaluation), pure PPO and residual SAC on stabilize (1 env; a track env takes about a second to build, its
    reference being integrated); their run folders."""
    log = tmp_path_factory.mktemp("zoo")
    track, stabilize = TASK_IDS["track"], TASK_IDS["stabilize"]

    def train(algo: str, env_id: str, conf: str, folder: str, *args: str) -> list[str]:
        return zoo_command("train", "--algo", algo, "--env", env_id, "--conf-file", str(HYPERPARAMS / conf),
                           "--seed", "0", "-f", str(log / folder), *args)  # fmt: skip

    run_zoo(
        train("ppo", track, "ppo_residual.yml", "residual-ppo", "-n", "2048", "--eval-freq", "2048",
              "--eval-episodes", "1", "-params", "n_envs:2", "n_steps:512", "batch_size:256"),
        train("ppo", stabilize, "ppo.yml", "pure-ppo", "-n", "1024", "--eval-freq", "-1",
              "-params", "n_envs:1", "n_steps:1024", "batch_size:256"),
        train("sac", stabilize, "sac_residual.yml", "residual-sac", "-n", "600", "--eval-freq", "-1",
              "-params", "n_envs:1", "learning_starts:200"),
    )  # fmt: skip
    return {
        "residual-ppo": log / "residual-ppo" / "ppo" / "pbc_envs-DiffDriveTrack-v2_1",
        "pure-ppo": log / "pure-ppo" / "ppo" / "pbc_envs-DiffDriveStabilize-v2_1",
        "residual-sac": log / "residual-sac" / "sac" / "pbc_envs-DiffDriveStabilize-v2_1",
    }


@pytest.mark.slow
@pytest.mark.xdist_group("zoo_runs")
def test_zoo_train_writes_its_run_folders(zoo_runs):
    """The slash in the env id becomes a dash in every Zoo path; the files enjoy and load need are there."""
    for key, run in zoo_runs.items():
        name = run.name.rsplit("_", 1)[0]
        stats = run / name
        for path in (run / f"{name}.zip", stats / "config.yml", stats / "args.yml", stats / "vecnormalize.pkl"):
            assert path.is_file(), path
        config = yaml.load((stats / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
        assert learner_wrapper(config)[0] == ("agents.zoo.pure" if key.startswith("pure") else "agents.zoo.residual")
        model = ALGOS[key.split("-")[1]].load(run / f"{name}.zip", device="cpu")
        assert model.num_timesteps >= {"pure-ppo": 1024, "residual-ppo": 2048, "residual-sac": 600}[key]
    residual = zoo_runs["residual-ppo"]
    assert (residual / "best_model.zip").is_file() and (residual / "evaluations.npz").is_file()


@pytest.mark.slow
@pytest.mark.xdist_group("zoo_runs")
def test_zoo_enjoy_replays_a_residual_episode(zoo_runs):
    """enjoy rebuilds the run's env stack from its folder (wrapper, frozen VecNormalize) and replays the model; a
    10 s episode (--env-kwargs adds to the run's env_kwargs)."""
    (out,) = run_zoo(zoo_command("enjoy", "--algo", "ppo", "--env", TASK_IDS["track"], "-f",
                                 str(zoo_runs["residual-ppo"].parents[1]), "--exp-id", "1", "--no-render", "-n", "200",
                                 "--seed", "3", "--env-kwargs", "episode_seconds:10.0"))  # fmt: skip
    rewards = [float(value) for value in re.findall(r"Episode Reward: (\S+)", out)]
    assert len(rewards) == 1 and math.isfinite(rewards[0]) and -2000 < rewards[0] < 0, out[-2000:]
    assert "Episode Length 200" in out


@pytest.mark.slow
@pytest.mark.parametrize("key", ["residual-ppo", "residual-sac"])
@pytest.mark.xdist_group("zoo_runs")
def test_zoo_agent_acts_as_the_zoo_env_stack(zoo_runs, key):
    """Replay through the env stack the Zoo's enjoy builds (wrapper + frozen VecNormalize from the run folder):
    every executed action is clip(a_PBC + s·a_RL) with a_RL the saved model's, and agents.zoo.load's agent gives
    the same action bit for bit from the raw observation (memory kept as its SB3 state)."""
    run = zoo_runs[key]
    name = run.name.rsplit("_", 1)[0]
    hyperparams, stats = get_saved_hyperparams(str(run / name), test_mode=True)
    env_kwargs = hyperparams.pop("env_kwargs")
    env = create_test_env(name.replace("pbc_envs-", "pbc_envs/"), stats_path=stats, seed=7, should_render=False,
                          hyperparams=hyperparams, env_kwargs=env_kwargs)  # fmt: skip
    agent = zoo.load(run)
    scale = {"residual-ppo": 0.3, "residual-sac": 0.05}[key]
    assert agent.scale == scale and agent.history == 1 and agent.normalizer is not None
    raw_dim = {"track": tasks.TRACK_OBS_DIM, "stabilize": tasks.STABILIZE_OBS_DIM}[agent.metadata["task"]]
    observation, state, moved = env.reset(), None, False
    for step in range(150):
        raw = env.get_original_obs()[0, :raw_dim]
        residual, _ = agent.model.predict(observation, deterministic=True)
        action, state = agent.predict(raw, state=state, episode_start=step == 0, deterministic=True)
        observation, _, _, infos = env.step(residual)
        info = infos[0]
        np.testing.assert_array_equal(info["residual_action"], residual[0])
        expected = np.clip(info["base_action"] + np.float32(scale) * residual[0], -1.0, 1.0)
        np.testing.assert_array_equal(info["executed_action"], expected)
        np.testing.assert_array_equal(action, info["executed_action"])
        moved |= bool(np.any(residual != 0.0))
    assert moved  # trained: the residual is no longer exactly 0
    env.close()


@pytest.mark.slow
@pytest.mark.xdist_group("zoo_runs")
def test_zoo_run_exports_to_a_project_agent(zoo_runs, tmp_path):
    """agents.zoo.export: a project agent zip (load_agent, pbc-eval's loader) that acts as the Zoo run's agent, bit
    for bit: the base gains, nominal model, normalization and memory survive the round trip."""
    from agents.registry import load_if_agent
    from pbc_eval.models import load_saved_policy, policy_observation_dim, register_loader

    run = zoo_runs["residual-ppo"]
    path = zoo.export(run, tmp_path / "agent")
    exported, direct = load_agent(path), zoo.load(run)
    register_loader(load_if_agent)  # what the entry point does in an up-to-date install
    assert policy_observation_dim(load_saved_policy(path)) == tasks.TRACK_OBS_DIM  # pbc-eval --policy runs it
    assert exported.metadata["source"] == "rl_zoo3" and exported.metadata["task"] == "track"
    assert type(exported.base_policy) is PBCTracker and exported.base_policy.gains == PBCTracker.preset("tuned")
    env = gym.make(TASK_IDS["track"])
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(8)])
    np.testing.assert_array_equal(
        exported.predict(observations, deterministic=True)[0], direct.predict(observations, deterministic=True)[0]
    )
    observation, states = env.reset(seed=11)[0], [None, None]  # along a rollout: the memory as the SB3 state
    for step in range(50):
        actions = []
        for i, agent in enumerate((exported, direct)):
            action, states[i] = agent.predict(observation, states[i], episode_start=step == 0, deterministic=True)
            actions.append(action)
        np.testing.assert_array_equal(*actions)
        observation = env.step(actions[0])[0]
    assert states[0].integral.any()
    pure = zoo.load(zoo_runs["pure-ppo"])  # pure with the learner memory: a ResidualAgent on ZeroPolicy
    assert isinstance(pure.base_policy, ZeroPolicy) and pure.scale == 1.0 and not pure.include_base_action


@pytest.mark.slow
def test_zoo_optimize_runs_two_trials(tmp_path):
    """--optimize on the residual SAC file: two tiny trials, the trials' report. SAC, because its cost here is bounded
    by the 50 updates after learning_starts whatever the sampler draws; the Zoo's PPO sampler draws n_steps up to
    4096 per env and minibatches down to 4 (20 epochs: 20,000 updates)."""
    (out,) = run_zoo(zoo_command("train", "--algo", "sac", "--env", TASK_IDS["stabilize"], "--conf-file",
                                 str(HYPERPARAMS / "sac_residual.yml"), "--optimize", "--n-trials", "2",
                                 "--n-timesteps", "300", "--n-evaluations", "1", "--eval-episodes", "1",
                                 "--no-optim-plots", "--seed", "0", "-params", "n_envs:1", "learning_starts:250",
                                 "-f", str(tmp_path)))  # fmt: skip
    assert "Number of finished trials:  2" in out, out[-3000:]
    reports = list((tmp_path / "sac").glob("report_pbc_envs-DiffDriveStabilize-v2_2-trials-300-*.csv"))
    assert len(reports) == 1
    lines = reports[0].read_text().splitlines()
    assert len(lines) == 3 and all("COMPLETE" in line for line in lines[1:])
