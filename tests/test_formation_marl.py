"""The followers' learners on formation_v1 (``experiments/formation_marl.py``): the residual on the avoidance PBC,
pure IPPO, the clearance cost, the batched evaluation with its collision counts, and the script end to end."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("osqp")

from agents.formation.followers import (  # noqa: E402
    FollowerClearanceCost,
    FollowerResidualVecEnv,
    formation_episodes,
    formation_residual_agent,
)
from agents.residual.envs import ZeroPolicy  # noqa: E402
from baselines.pbc_formation import PBCFormation  # noqa: E402
from pbc_envs import formation_v1  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
V1 = {"mode": "track", "follower_observation": "leader_state"}


def untrained(vec: FollowerResidualVecEnv, zero: bool = True):
    from stable_baselines3 import PPO

    from agents.residual.training import zero_init_residual

    model = PPO("MlpPolicy", vec, n_steps=16, batch_size=16, seed=0, device="cpu")
    return zero_init_residual(model, -0.5) if zero else model


def test_untrained_residual_is_the_avoidance_pbc_exactly():
    vec = FollowerResidualVecEnv(3, gains="paper", version="v1", avoidance=True, layout="narrow-passage", **V1)
    agent = formation_residual_agent(untrained(vec), vec)
    vec.reset()
    law = PBCFormation.for_env(formation_v1.parallel_env(layout="narrow-passage", **V1), avoidance=True)
    for _ in range(5):
        raw = vec._raw.copy()
        np.testing.assert_array_equal(agent.predict(raw, deterministic=True)[0], law.predict(raw)[0])
        vec.step(np.zeros((vec.num_envs, 2), np.float32))
    kwargs = {"layout": "obstacle-field", "max_cycles": 40, **V1}
    base = formation_episodes(None, kwargs, [0, 1], "paper", version="v1", avoidance=True)
    learner = formation_episodes(agent, kwargs, [0, 1], "paper", version="v1", avoidance=True)
    assert learner == base


def test_pure_mode_ignores_the_base():
    vec = FollowerResidualVecEnv(2, scale=0.3, version="v1", avoidance=True, pure=True, layout="paper", **V1)
    assert isinstance(vec.base_policy, ZeroPolicy) and vec.scale == 1.0 and not vec.include_base_action
    assert vec.observation_space.shape == vec.formations.single_observation_space.shape
    observations = vec.reset()
    np.testing.assert_array_equal(observations, vec._raw)
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, (vec.num_envs, 2)).astype(np.float32)
    vec.step_async(actions)
    np.testing.assert_array_equal(vec.executed_actions(), np.clip(actions, -1.0, 1.0))
    # the same actions on a residual env would add the avoidance law's: the pure env's next states do not
    vec.step_wait()
    twin = FollowerResidualVecEnv(2, version="v1", pure=True, layout="paper", **V1)  # no avoidance base at all
    twin.reset()
    twin.step(actions)
    np.testing.assert_array_equal(twin._raw, vec._raw)


def test_v1_without_a_v1_base_is_refused():
    with pytest.raises(ValueError, match="avoidance=True"):
        FollowerResidualVecEnv(1, version="v1", layout="paper", **V1)


def test_collision_cost_enters_the_reward_as_documented():
    # bodies of 2.4 m (the slots, 4.24 m from the leader, overlap) and full throttle (pure): the followers collide
    kwargs = {"layout": "paper", "robot_radius": 2.4, "max_cycles": 30, "pure": True, **V1}
    free = FollowerResidualVecEnv(2, seed=3, version="v1", avoidance=True, collision_cost=0.0, **kwargs)
    costly = FollowerResidualVecEnv(2, seed=3, version="v1", avoidance=True, collision_cost=2.5, **kwargs)
    margin, weight = 0.5, 0.7
    shaped = FollowerClearanceCost(costly, margin, weight)
    free.reset(), shaped.reset()
    actions = np.ones((free.num_envs, 2), np.float32)
    collided = 0
    for _ in range(20):
        _, reward_free, _, infos_free = free.step(actions)
        _, reward, _, infos = shaped.step(actions)
        hit = np.array([info["collision"] for info in infos])
        clearance = np.array([info["min_clearance"] for info in infos])
        assert hit.tolist() == [info["collision"] for info in infos_free]
        expected = reward_free - 2.5 * hit - weight * np.clip(1.0 - clearance / margin, 0.0, 1.0)
        np.testing.assert_allclose(reward, expected, rtol=0, atol=1e-5)
        collided += int(hit.sum())
    assert collided > 0
    with pytest.raises(ValueError, match="margin"):
        FollowerClearanceCost(free, 0.0, 1.0)


def test_formation_episodes_counts_what_the_single_env_counts():
    """Collision steps, smallest clearance and RMSE per start as a loop over single envs (the counting of
    ``experiments/formation_v1_collisions.py``, followers only) finds them."""
    kwargs = {"layout": "crossing", "max_cycles": 120, **V1}
    seeds = [0, 1, 2]
    batched = formation_episodes(None, kwargs, seeds, "paper", version="v1", avoidance=True)
    for index, seed in enumerate(seeds):
        env = formation_v1.parallel_env(**kwargs)
        policy = PBCFormation.for_env(env, gains="paper", avoidance=True)
        observations, infos = env.reset(seed=seed)
        steps, clearance, errors = 0, np.inf, [env.formation_errors()]
        while True:
            followers = [infos[name] for name in env.followers]
            steps += any(info["collision"] for info in followers)
            clearance = min(clearance, min(info["min_clearance"] for info in followers))
            if not env.agents:
                break
            observations, _, _, _, infos = env.step(policy.act(observations))
            errors.append(env.formation_errors())
        rmse = float(np.sqrt(np.mean(np.square(errors), axis=0)).mean())
        assert batched["collision_steps"][index] == steps
        assert batched["min_clearance"][index] == pytest.approx(clearance, abs=1e-9)
        assert batched["per_start_rmse"][index] == pytest.approx(rmse, rel=1e-9)
    assert batched["collision_share"] == np.mean([s > 0 for s in batched["collision_steps"]])


def test_filtered_episodes_run_and_count_interventions():
    kwargs = {"layout": "crossing", "max_cycles": 60, **V1}
    result = formation_episodes(None, kwargs, [0, 1], "paper", version="v1", avoidance=True, filtered=True)
    assert len(result["per_start_rmse"]) == 2 and result["filter_interventions"] >= 0
    with pytest.raises(ValueError, match="v1"):
        formation_episodes(None, {"mode": "track"}, [0], "paper", filtered=True)


def _script(tmp_path: Path, name: str, *extra: str):
    sys.path.insert(0, str(ROOT))
    from experiments import formation_marl

    argv = ["formation_marl.py", "--seeds", "0", "--timesteps", "256", "--n-copies", "2", "--n-steps", "32"]
    argv += ["--eval-every", "128", "--eval-starts", "1", "--test-starts", "2", "--eval-seconds", "5"]
    argv += ["--runs", str(tmp_path / name / "runs"), "--out", str(tmp_path / name / "out"), *extra]
    old, sys.argv = sys.argv, argv
    try:
        formation_marl.main()
    finally:
        sys.argv = old
    return tmp_path / name


@pytest.mark.slow
def test_script_end_to_end_resumes_and_is_deterministic(tmp_path):
    first = _script(tmp_path, "a")
    for name in ("formation_marl.json", "formation_marl.md", "learning_curves.png"):
        assert (first / "out" / name).is_file()
    results = json.loads((first / "out" / "formation_marl.json").read_text())
    row = results["table"]["narrow-passage/nominal"]
    assert set(row) == {"pbc", "residual", "pure"}
    assert row["pbc"]["episodes"] == 2 and row["residual"]["episodes"] == 2
    for learner in ("residual", "pure"):
        assert (first / "runs" / f"narrow-passage-{learner}-s0" / "summary.json").is_file()
    # resumable: a second call skips the finished runs (their summaries are kept as they are)
    summary = (first / "runs" / "narrow-passage-pure-s0" / "summary.json").read_text()
    _script(tmp_path, "a")
    assert (first / "runs" / "narrow-passage-pure-s0" / "summary.json").read_text() == summary
    # determinism per seed: the same seed in another folder trains the same curve and the same parameters
    second = _script(tmp_path, "b")
    from stable_baselines3 import PPO

    for learner in ("residual", "pure"):
        a = json.loads((first / "runs" / f"narrow-passage-{learner}-s0" / "summary.json").read_text())
        b = json.loads((second / "runs" / f"narrow-passage-{learner}-s0" / "summary.json").read_text())
        assert a["curve"] == b["curve"] and a["selected_step"] == b["selected_step"]
        params = [
            PPO.load(folder / "runs" / f"narrow-passage-{learner}-s0" / "model.zip", device="cpu").policy.state_dict()
            for folder in (first, second)
        ]
        for key in params[0]:
            np.testing.assert_array_equal(params[0][key].numpy(), params[1][key].numpy())


def test_formation_episodes_on_v0_matches_formation_scores():
    """The batched evaluation on formation_v0 gives the deep-copy loop's per-start RMSE and failures (to rounding:
    the vector env computes the formation errors with its batched functions)."""
    from agents.formation.followers import env_kwargs, formation_scores

    kwargs = {**env_kwargs("track", "combined"), "max_cycles": 150}
    loop = formation_scores(None, kwargs, [0, 1, 2], "tuned")
    batched = formation_episodes(None, kwargs, [0, 1, 2], "tuned")
    np.testing.assert_allclose(batched["per_start_rmse"], loop["per_start_rmse"], rtol=1e-12)
    assert batched["failures"] == loop["failures"] and "collision_steps" not in batched
