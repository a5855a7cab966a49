"""Issue 20, learned damping: every damping learner keeps Theorem 1's energy balance (random untrained networks
along ``solve_ivp``), C(a) stays within its bounds, an untrained learner is its base, and ``pbc-train --mode
damping`` trains, saves and loads an agent that ``pbc-eval`` runs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from agents.certified.damping import LearnedDampingAgent, LearnedDampingWrapper
from agents.registry import load_agent
from agents.training.pbc_train import main as pbc_train
from baselines import PBCStabilizer, PBCTracker
from baselines.learned_damping import DampingParameterization, damping_input
from pbc_envs import formation_v0, tasks
from pbc_envs.dynamics import vector_field
from pbc_envs.scenarios import make_env

NETWORKS = 20


@pytest.mark.parametrize("preset", [(1.0, 5.0), ((65.861, 3.0), (3.0, 71.305))])
def test_damping_matrix_is_bounded_and_zero_gives_the_preset(preset):
    preset = np.diag(preset) if np.ndim(preset) == 1 else np.asarray(preset)
    parameterization = DampingParameterization.around(preset)
    np.testing.assert_allclose(parameterization.matrix(np.zeros(3)), preset, rtol=1e-12)
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, (5000, 3))  # beyond the box: clipped
    eigenvalues = np.linalg.eigvalsh(parameterization.matrix(actions))
    assert eigenvalues.min() >= parameterization.minimum * (1 - 1e-12)
    assert eigenvalues.max() <= parameterization.largest * (1 + 1e-12)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3)).reshape(3, -1).T
    assert np.linalg.eigvalsh(parameterization.matrix(corners)).max() > 2 * np.linalg.eigvalsh(preset).max()


def test_the_parameterization_refuses_bad_bounds():
    with pytest.raises(ValueError, match="symmetric positive definite"):
        DampingParameterization.around([[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match=r"minimum damping must be in \(0, 1\)"):
        DampingParameterization.around(np.diag([1.0, 5.0]), minimum=1.0)


def _random_agent(task: str, seed: int) -> LearnedDampingAgent:
    """An untrained PPO damping learner with random (not zeroed) weights: an arbitrary state-dependent C(o)."""
    from stable_baselines3 import PPO

    env = make_env(task, "nominal")
    base = (PBCStabilizer if task == "stabilize" else PBCTracker).for_env(env, gains="tuned")
    model = PPO("MlpPolicy", LearnedDampingWrapper(env, base), seed=seed, n_steps=64, batch_size=64)
    with torch.no_grad():
        for parameter in model.policy.parameters():
            parameter.normal_(0.0, 0.5)  # far from the zero-initialized learner: C(o) swings across its range
    return LearnedDampingAgent(model, base)


def _deterministic_actors(models):
    """The PPO policies' deterministic actions as one NumPy function of observations (n, k), row i through model i
    (its own weights: tanh MLP, then action_net), so that solve_ivp can call it thousands of times on the n closed
    loops at once; checked against each ``model.predict``."""

    def weights(module):
        return module.weight.detach().numpy().astype(np.float64), module.bias.detach().numpy().astype(np.float64)

    nets = [
        [layer for layer in m.policy.mlp_extractor.policy_net if isinstance(layer, torch.nn.Linear)] for m in models
    ]
    layers = [
        tuple(np.stack(part) for part in zip(*(weights(net[k]) for net in nets), strict=True))
        for k in range(len(nets[0]))
    ]
    head_weight, head_bias = (
        np.stack(part) for part in zip(*(weights(m.policy.action_net) for m in models), strict=True)
    )

    def actor(observation):
        hidden = observation
        for weight, bias in layers:
            hidden = np.tanh(np.einsum("noi,ni->no", weight, hidden) + bias)
        return np.einsum("noi,ni->no", head_weight, hidden) + head_bias

    return actor


def _observation(task: str, state: np.ndarray, t: float, reference) -> np.ndarray:
    return _observations(task, state[None], t, reference)[0]


def _observations(task: str, states: np.ndarray, t: float, reference) -> np.ndarray:
    """The task's observations (n, k) of states (n, 5) at time t (noise-free, unclipped)."""
    x, y, theta, v, omega = states.T
    if task == "stabilize":
        phase = np.full_like(x, t)
        return np.stack([x, y, np.cos(theta), np.sin(theta), v, omega, np.sin(phase), np.cos(phase)], axis=1)
    sample = reference(np.array(t))
    columns = (x, y, theta, v, omega, *sample.pose, *sample.velocity, *sample.acceleration)
    return np.stack(np.broadcast_arrays(*tasks.track_features(*columns)), axis=1).astype(np.float64)


def _storages_under_damping(law, damping, observe, starts: np.ndarray, seconds: float = 5.0) -> np.ndarray:
    """Ĥ (times, n) of ``law`` along tight solve_ivp trajectories of the nominal plant from ``starts`` (n, 5), each
    driven by the law with the damping matrices ``damping(obs)`` (n, 2, 2) (the input not clipped);
    ``observe(states, t)`` is the law's observations (n, k). The n closed loops are integrated as one system whose
    tolerance is the single loop's over √n: its error norm is the RMS over all components, so every loop's local
    error stays within what it would be integrated alone."""
    n = len(starts)

    def rhs(t, flat):
        states = flat.reshape(n, 5)
        obs = observe(states, t)
        return vector_field(states, damping_input(law, obs, damping(obs)), law.params).ravel()

    times = np.linspace(0.0, seconds, round(50 * seconds) + 1)
    tolerance = 1e-9 / np.sqrt(n)
    solution = solve_ivp(
        rhs, (0.0, seconds), starts.ravel(), t_eval=times, rtol=tolerance, atol=tolerance, method="DOP853"
    )
    assert solution.success
    return np.array([law.storage(observe(z.reshape(n, 5), t)) for t, z in zip(times, solution.y.T, strict=True)])


def _storages_under_learned_damping(agents, observe, starts: np.ndarray) -> np.ndarray:
    """:func:`_storages_under_damping` (5 s) of the agents' common base law, loop i with the damping agent i's
    network picks; checks first that the batched actor is each model's deterministic action."""
    actor = _deterministic_actors([agent.model for agent in agents])
    probe = observe(starts, 0.3)
    batched = np.clip(actor(probe), -1, 1)
    for i, agent in enumerate(agents):
        predicted, _ = agent.model.predict(probe[i].astype(np.float32), deterministic=True)
        np.testing.assert_allclose(batched[i], predicted, atol=1e-5)
    parameterization = agents[0].parameterization
    corners = np.array(np.meshgrid(*[[-1.0, 0.0, 1.0]] * 3)).reshape(3, -1).T
    for agent in agents:  # one parameterization for all: the base law's C₀
        np.testing.assert_array_equal(agent.parameterization.matrix(corners), parameterization.matrix(corners))
    return _storages_under_damping(
        agents[0].base_policy, lambda obs: parameterization.matrix(actor(obs)), observe, starts
    )


@pytest.mark.long
@pytest.mark.parametrize("task", ["stabilize", "track"])
def test_any_damping_learner_keeps_the_storage_non_increasing_along_solve_ivp(task):
    """20 random networks per task: along tight solve_ivp trajectories of the nominal plant (no saturation: the
    input is not clipped) the base law's Ĥ never rises by more than 1e-9, and its rate is −ȳᵀC(o)ȳ."""
    env = make_env(task, "nominal")
    reference = getattr(env.unwrapped, "reference", None)
    agents = [_random_agent(task, seed) for seed in range(NETWORKS)]
    starts = np.array([0.8, -0.6, 0.9, 0.3, -0.2]) * (1 + 0.05 * np.arange(NETWORKS))[:, None]
    storages = _storages_under_learned_damping(
        agents, lambda states, t: _observations(task, states, t, reference), starts
    )
    assert np.max(np.diff(storages, axis=0)) <= 1e-9, np.max(np.diff(storages, axis=0), axis=0)
    assert np.all(storages[-1] < storages[0])


def test_an_untrained_learner_is_its_base():
    env = make_env("track", "nominal")
    base = PBCTracker.for_env(env, gains="tuned")
    observation = env.reset(seed=3)[0][None].astype(np.float64)
    C0 = np.broadcast_to(base.gains.damping_matrix, (1, 2, 2))
    np.testing.assert_allclose(damping_input(base, observation, C0), base.control(observation), rtol=1e-12)


@pytest.mark.slow
def test_pbc_train_mode_damping_trains_saves_and_loads(tmp_path, capsys):
    """A smoke training (PPO, 1024 steps): the saved zip loads as a LearnedDampingAgent that keeps its base's
    storage and runs in the env; its first evaluation is the base's (zero-initialized learner)."""
    import json

    pbc_train(
        ["--task", "stabilize", "--mode", "damping", "--algo", "ppo", "--n-envs", "2", "--n-steps", "64",
         "--batch-size", "64", "--n-epochs", "1", "--timesteps", "512", "--eval-every", "256",
         "--eval-episodes", "2", "--no-progress", "--out", str(tmp_path)]
    )  # fmt: skip
    (run,) = tmp_path.iterdir()
    assert run.name == "stabilize-nominal-damping-tuned-ppo-s0"
    summary = json.loads((run / "summary.json").read_text())
    env = make_env("stabilize", "nominal")
    agent = load_agent(run / "model.zip", env)
    assert isinstance(agent, LearnedDampingAgent)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        action, _ = agent.predict(obs)
        obs, *_ = env.step(action)
    assert agent.storage_function(obs) == agent.base_policy.storage_function(obs)
    base = PBCStabilizer.for_env(env, gains="tuned")
    from agents.training.pbc_train import Args, evaluate_agent

    base_scores = evaluate_agent(base, Args(task="stabilize", eval_episodes=2))
    assert summary["initial"]["rmse_position"] == pytest.approx(base_scores["rmse_position"], rel=1e-6)


@pytest.mark.long
def test_pbc_train_mode_shaping_searches_resumes_and_loads(tmp_path, capsys):
    """A smoke search (2 CMA-ES candidates × 16 episodes): the run folder, a resumed run that adds the missing
    candidates to the same study, and shape.json loading as a ShapedPBC through pbc-eval's loaders."""
    import json

    from baselines.learned_potential import ShapedPBC
    from pbc_eval.models import load_saved_policy

    per_candidate = 16 * 1200
    pbc_train(["--task", "track", "--mode", "shaping", "--timesteps", str(per_candidate), "--eval-episodes", "2",
               "--no-progress", "--out", str(tmp_path)])  # fmt: skip
    (run,) = tmp_path.iterdir()
    assert run.name == "track-nominal-shaping-tuned-s0"
    assert {"args.json", "evaluations.csv", "study.db", "shape.json", "summary.json"} <= {p.name for p in run.iterdir()}
    summary = json.loads((run / "summary.json").read_text())
    assert summary["candidates"] == 1 and summary["timesteps"] == per_candidate
    # a longer budget on the same folder continues the study: one more candidate, the first one kept
    (run / "summary.json").unlink()
    args = json.loads((run / "args.json").read_text())
    args["timesteps"] = 2 * per_candidate
    (run / "args.json").write_text(json.dumps(args))
    pbc_train(["--resume", str(run), "--no-progress"])
    rows = (run / "evaluations.csv").read_text().splitlines()
    assert rows[0] == "step,wall_s,training_cost"
    assert [r.split(",")[0] for r in rows[1:]] == [str(per_candidate), str(2 * per_candidate)]
    assert json.loads((run / "summary.json").read_text())["candidates"] == 2
    policy = load_saved_policy(run / "shape.json")
    assert isinstance(policy, ShapedPBC)
    env = make_env("track", "nominal")
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    with pytest.raises(SystemExit):
        pbc_train(["--mode", "shaping", "--vector-env"])
    assert "--mode shaping searches the PBC's potential with CMA-ES" in capsys.readouterr().err


def test_mode_damping_refuses_learner_features(capsys):
    with pytest.raises(SystemExit) as exit_info:
        pbc_train(["--mode", "damping", "--history", "1"])
    assert exit_info.value.code == 2
    assert "--mode damping acts on the env's observation" in capsys.readouterr().err


@pytest.mark.slow
def test_pbc_train_mode_damping_on_the_vector_path_with_normalization(tmp_path):
    """The vector path (native vector env, VecNormalize): the saved agent carries the normalizer and, loaded,
    acts as the trained learner did (the first evaluation is the base's)."""
    import json

    pbc_train(
        ["--task", "track", "--mode", "damping", "--algo", "ppo", "--vector-env", "--n-envs", "8", "--n-steps", "32",
         "--batch-size", "128", "--n-epochs", "1", "--timesteps", "512", "--eval-every", "256", "--eval-episodes", "2",
         "--eval-seconds", "5", "--normalize-observation", "--normalize-reward", "--no-progress",
         "--out", str(tmp_path)]
    )  # fmt: skip
    (run,) = tmp_path.iterdir()
    agent = load_agent(run / "model.zip")
    assert isinstance(agent, LearnedDampingAgent) and agent.normalizer is not None
    summary = json.loads((run / "summary.json").read_text())
    base = PBCTracker.for_env(make_env("track", "nominal"), gains="tuned")
    from agents.training.pbc_train import Args, evaluate_agent

    assert summary["initial"]["rmse_position"] == pytest.approx(
        evaluate_agent(base, Args(task="track", eval_episodes=2, eval_seconds=5.0))["rmse_position"], rel=1e-6
    )


ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
#: The shipped damping-tuned agents (``models/<task>/damping-ppo/s<seed>``) and their table.
SHIPPED, SHIPPED_TABLE = ROOT / "models", ROOT / "docs" / "results" / "damping"


@pytest.mark.long
@pytest.mark.parametrize("task", ["stabilize", "track"])
def test_the_shipped_damping_agents_keep_the_certificate_along_solve_ivp(task):
    """Every shipped seed (its selected model, normalizer included): Ĥ never rises above 1e-9 along solve_ivp."""
    env = make_env(task, "nominal")
    reference = getattr(env.unwrapped, "reference", None)
    for seed in range(5):
        agent = load_agent(SHIPPED / task / "damping-ppo" / f"s{seed}" / "model.zip")
        base, params = agent.base_policy, agent.base_policy.params

        def rhs(t, state, agent=agent, base=base, params=params):
            obs = _observation(task, state, t, reference)[None]
            return vector_field(state, damping_input(base, obs, agent.damping(obs))[0], params)

        times = np.linspace(0.0, 3.0, 151)
        start = np.array([0.8, -0.6, 0.9, 0.3, -0.2])
        solution = solve_ivp(rhs, (0.0, 3.0), start, t_eval=times, rtol=1e-9, atol=1e-9, method="DOP853")
        storages = [
            base.storage(_observation(task, z, t, reference)[None])[0] for t, z in zip(times, solution.y.T, strict=True)
        ]
        assert solution.success and np.max(np.diff(storages)) <= 1e-9


def test_a_shipped_damping_agent_reproduces_its_table_entry():
    import json

    from agents.scoring import scenario_scores

    results = json.loads((SHIPPED_TABLE / "comparison.json").read_text())
    starts, seed = results["settings"]["test_starts"], results["settings"]["test_seed"]
    agent = load_agent(SHIPPED / "track" / "damping-ppo" / "s3" / "model.zip")  # a seed that left its base
    row = results["track"]["scenarios"]["combined"]["damping-tuned"]
    scores = scenario_scores(agent, "track", "combined", starts, seed)
    assert scores["rmse_position"] == pytest.approx(row["per_seed_rmse"][3], rel=1e-9)


# --- learned potential (energy shaping) ---


@pytest.mark.long
@pytest.mark.parametrize("task", ["stabilize", "track"])
def test_any_learned_potential_keeps_the_storage_non_increasing_along_solve_ivp(task):
    """20 random shapes φ per task: w_φ ≥ 0 with w_φ(0) = 0 and ∇w_φ(0) = 0, and along solve_ivp the shaped
    storage Ĥ_φ = Ĥ₀ + w_φ never rises above 1e-9 (dĤ_φ/dt = −ȳᵀCȳ)."""
    from baselines.learned_potential import PotentialShape, ShapedPBC

    env = make_env(task, "nominal")
    reference = getattr(env.unwrapped, "reference", None)
    law = (PBCStabilizer if task == "stabilize" else PBCTracker).for_env(env, gains="paper")
    rng = np.random.default_rng(7)
    for seed in range(NETWORKS):
        shape = PotentialShape.from_vector(rng.normal(0.0, 1.0, PotentialShape.size()))
        np.testing.assert_allclose(shape.value(np.zeros((1, 4))), 0.0, atol=1e-15)
        np.testing.assert_allclose(shape.gradient(np.zeros((1, 4))), 0.0, atol=1e-15)
        assert shape.value(rng.normal(size=(100, 4))).min() >= 0.0
        policy = ShapedPBC(law, shape)

        def rhs(t, state, policy=policy):
            return vector_field(state, policy.control(_observation(task, state, t, reference)[None])[0], law.params)

        times = np.linspace(0.0, 5.0, 251)
        start = np.array([0.8, -0.6, 0.9, 0.3, -0.2]) * (1 + 0.05 * seed)
        solution = solve_ivp(rhs, (0.0, 5.0), start, t_eval=times, rtol=1e-10, atol=1e-10, method="DOP853")
        storages = np.array(
            [
                policy.storage(_observation(task, z, t, reference)[None])[0]
                for t, z in zip(times, solution.y.T, strict=True)
            ]
        )
        assert solution.success and np.max(np.diff(storages)) <= 1e-9 * (1 + storages[0]), seed


def test_a_zero_shape_is_the_preset():
    from baselines.learned_potential import PotentialShape, ShapedPBC

    env = make_env("track", "nominal")
    law = PBCTracker.for_env(env, gains="tuned")
    theta = np.random.default_rng(0).normal(size=PotentialShape.size())
    theta[-16:] = 0.0  # B = 0
    obs = env.reset(seed=2)[0][None].astype(np.float64)
    shaped = ShapedPBC(law, PotentialShape.from_vector(theta))
    np.testing.assert_array_equal(shaped.control(obs), law.control(obs))
    np.testing.assert_array_equal(shaped.storage(obs), law.storage(obs))


POTENTIALS = ROOT / "docs" / "results" / "potential"


def test_the_shipped_potentials_keep_the_certificate_and_reproduce_their_table_entry():
    import json

    from agents.scoring import scenario_scores
    from baselines.learned_potential import PotentialShape, ShapedPBC

    results = json.loads((POTENTIALS / "results.json").read_text())
    record = json.loads((SHIPPED / "track" / "potential-cmaes" / "s2" / "shape.json").read_text())  # learned shape kept
    assert record["selected"] == "learned"
    law = PBCTracker.for_env(make_env("track", "nominal"), gains="tuned")
    policy = ShapedPBC(law, PotentialShape.from_vector(np.array(record["theta"]), hidden=record["hidden"]))
    scores = scenario_scores(policy, "track", "combined", results["settings"]["test_starts"], 0)
    assert scores["rmse_position"] == pytest.approx(
        results["track"]["scenarios"]["combined"]["per_seed_rmse"][2], rel=1e-9
    )
    reference = make_env("track", "nominal").unwrapped.reference

    def rhs(t, state):
        return vector_field(state, policy.control(_observation("track", state, t, reference)[None])[0], law.params)

    times = np.linspace(0.0, 5.0, 251)
    solution = solve_ivp(rhs, (0.0, 5.0), np.array([0.8, -0.6, 0.9, 0.3, -0.2]), t_eval=times, rtol=1e-10, atol=1e-10)
    storages = [
        policy.storage(_observation("track", z, t, reference)[None])[0]
        for t, z in zip(times, solution.y.T, strict=True)
    ]
    assert solution.success and np.max(np.diff(storages)) <= 1e-9 * (1 + storages[0])


@pytest.mark.slow
def test_a_damping_run_resumed_from_its_last_training_state_ends_with_the_same_policy(tmp_path):
    import shutil
    import zipfile

    arguments = ["--task", "track", "--mode", "damping", "--algo", "ppo", "--vector-env", "--n-envs", "8",
                 "--n-steps", "32", "--batch-size", "128", "--n-epochs", "1", "--timesteps", "1024",
                 "--eval-every", "512", "--eval-episodes", "2", "--eval-seconds", "5", "--normalize-observation",
                 "--checkpoint-every", "256",
                 "--no-progress"]  # fmt: skip
    pbc_train([*arguments, "--out", str(tmp_path / "whole")])
    (whole,) = (tmp_path / "whole").iterdir()
    cut = tmp_path / "cut" / whole.name
    shutil.copytree(whole, cut)
    for name in ("summary.json", "model.zip"):
        (cut / name).unlink()
    shutil.rmtree(cut / "checkpoints")
    shutil.copytree(
        whole / "checkpoints",
        cut / "checkpoints",
        ignore=lambda _, names: [n for n in names if "768" not in n and "512" not in n],
    )
    pbc_train(["--resume", str(cut), "--no-progress"])
    with zipfile.ZipFile(whole / "model.zip") as a, zipfile.ZipFile(cut / "model.zip") as b:
        assert a.read("policy.pth") == b.read("policy.pth")


def test_shaped_and_leader_tracking_laws_check_their_inputs():
    from baselines import PBCFormation, StabilizerGains
    from baselines.learned_potential import PotentialShape, ShapedPBC
    from pbc_envs import formation_v0

    law = PBCStabilizer.for_env(make_env("stabilize", "nominal"))
    shaped = ShapedPBC(law, PotentialShape.from_vector(np.zeros(PotentialShape.size())))
    with pytest.raises(ValueError, match=r"expects observations of shape \(8,\)"):
        shaped.predict(np.zeros(20, np.float32))
    env = formation_v0.parallel_env(mode="stabilize", follower_observation="leader_state")
    with pytest.raises(TypeError, match="must be PositionTrackingGains"):
        PBCFormation.for_env(env, follower_law="leader-tracking", follower_gains=StabilizerGains())
    with pytest.raises(TypeError, match="must be TrackerGains"):
        PBCFormation.for_env(env, follower_law="leader-pose-tracking", follower_gains=StabilizerGains())


# --- the formation followers' damping learner ---


def _follower_track_observation(state: np.ndarray, t: float, reference, offset: np.ndarray) -> np.ndarray:
    return _follower_track_observations(state[None], t, reference, offset)[0]


def _follower_track_observations(states: np.ndarray, t: float, reference, offset: np.ndarray) -> np.ndarray:
    """Track-mode follower observations (n, 28) of follower states (n, 5): the track observation against the
    leader's reference shifted by r_i, then the leader block with the leader on its reference (the follower law reads
    only r_i from it)."""
    sample = reference(np.array(t))
    shifted = np.asarray(sample.pose) + offset
    own = tasks.track_features(*states.T, *shifted, *sample.velocity, *sample.acceleration)
    leader = np.concatenate([sample.pose, sample.velocity])
    own = np.stack(np.broadcast_arrays(*own), axis=1).astype(np.float64)
    return np.concatenate([own, formation_v0.leader_block(states, leader, offset[None])], axis=1)


def _random_follower_agent(seed: int):
    """An untrained PPO follower damping learner (tuned follower law, track mode) with random weights."""
    from stable_baselines3 import PPO

    from agents.formation.followers import FollowerDampingVecEnv, formation_damping_agent

    vec = FollowerDampingVecEnv(n_copies=1, gains="tuned", mode="track")
    model = PPO("MlpPolicy", vec, seed=seed, n_steps=64, batch_size=64)
    with torch.no_grad():
        for parameter in model.policy.parameters():
            parameter.normal_(0.0, 0.5)
    return formation_damping_agent(model, vec), vec


@pytest.mark.long
def test_any_follower_damping_learner_keeps_the_followers_storage_non_increasing_along_solve_ivp():
    """20 random shared networks on the track-mode follower law (the tracker on the leader's reference shifted by
    r_i): along tight solve_ivp trajectories of the nominal plant the follower's Ĥ_i never rises by more than
    1e-9, and it ends lower than it started."""
    offset = np.array([-2.0, -2.0, 0.0])
    agents, vecs = zip(*(_random_follower_agent(seed) for seed in range(NETWORKS)), strict=True)
    reference = vecs[0].copies[0].reference
    times = np.linspace(0.0, 5.0, 11)
    for vec in vecs:  # every learner's env follows the same reference
        np.testing.assert_array_equal(vec.copies[0].reference(times).pose, reference(times).pose)
    starts = np.array([-1.2, -2.6, 0.4, 0.3, -0.2]) * (1 + 0.05 * np.arange(NETWORKS))[:, None]
    storages = _storages_under_learned_damping(
        agents, lambda states, t: _follower_track_observations(states, t, reference, offset), starts
    )
    assert np.max(np.diff(storages, axis=0)) <= 1e-9, np.max(np.diff(storages, axis=0), axis=0)
    assert np.all(storages[-1] < storages[0])


def test_the_follower_damping_env_executes_the_follower_law_with_the_chosen_damping():
    """Action 0 executes the follower law (C(0) = C₀ up to rounding); any action executes u₀ + (C₀ − C(a))ȳ, the
    same input the agent's predict gives on the raw follower observations."""
    from agents.formation.followers import FollowerDampingVecEnv

    agent, vec = _random_follower_agent(0)
    assert isinstance(vec, FollowerDampingVecEnv) and vec.action_space.shape == (3,) and vec.num_envs == 2
    vec.reset()
    raw = vec._raw.astype(np.float64)
    vec._actions = np.zeros((2, 3), np.float32)
    np.testing.assert_allclose(vec.executed_actions(), vec.base_policy.follower.predict(raw)[0], atol=1e-6)
    actions = np.array([[0.5, -0.3, 0.9], [-1.0, 1.0, 0.0]], np.float32)
    vec._actions = actions
    law = vec.base_policy.follower
    expected = damping_input(law, raw, vec.parameterization.matrix(actions)) / law.action_limits
    np.testing.assert_allclose(vec.executed_actions(), np.clip(expected, -1, 1), atol=1e-6)
    learner_actions = agent.model.predict(raw.astype(np.float32), deterministic=True)[0]
    vec._actions = learner_actions
    np.testing.assert_allclose(agent.predict(raw)[0], vec.executed_actions(), atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("learner", ["damping", "shaping"])
def test_formation_certified_experiment_trains_selects_and_tests(tmp_path, learner):
    """experiments/formation_residual.py --learner damping / shaping, tiny: a run folder with the selected agent,
    the table with the learner's rows."""
    import json
    import sys
    from pathlib import Path

    import forked

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "formation-damping"
    command = [sys.executable, str(root / "experiments" / "formation_residual.py"), "--learner", learner]
    command += ["--seeds", "0", "--timesteps", "1024", "--eval-every", "512", "--eval-starts", "1"]
    command += ["--trials", "2", "--training-starts", "1"]
    command += ["--test-starts", "2", "--n-copies", "2", "--scenarios", "nominal", "--out", str(out)]
    command += ["--runs", str(tmp_path / "runs")]
    forked.run(command, cwd=root, check=True)
    results = json.loads((out / "formation_residual.json").read_text())
    row = results["table"]["nominal"]["learner"]
    assert len(row["per_start_rmse"]) == 1 and len(row["per_start_rmse"][0]) == 2
    assert f"| {learner} IQM" in (out / "formation_residual.md").read_text()
    saved = "shape.json" if learner == "shaping" else "model.zip"
    assert (tmp_path / "runs" / f"track-randomized-{learner}-tuned-s0" / saved).is_file()


@pytest.mark.long
def test_any_learned_follower_potential_keeps_the_followers_storage_non_increasing_along_solve_ivp():
    """20 random shapes φ on the track-mode follower law (tuned): along solve_ivp the shaped follower storage
    Ĥ_φ = Ĥ₀ + w_φ(z_i) never rises above 1e-9; a zero shape is the follower law bit for bit."""
    from agents.formation.followers import scripted_formation_env
    from baselines.learned_potential import PotentialShape, ShapedPBC

    env, pbc = scripted_formation_env("tuned", mode="track")
    law, reference, offset = pbc.follower, env.reference, np.array([-2.0, -2.0, 0.0])
    observations = np.stack([env.reset(seed=3)[0][name] for name in env.possible_agents]).astype(np.float64)
    zero = ShapedPBC(law, PotentialShape.from_vector(np.zeros(PotentialShape.size())))
    np.testing.assert_array_equal(zero.control(observations), law.control(observations))
    rng = np.random.default_rng(11)
    for seed in range(NETWORKS):
        policy = ShapedPBC(law, PotentialShape.from_vector(rng.normal(0.0, 1.0, PotentialShape.size())))

        def rhs(t, state, policy=policy):
            obs = _follower_track_observation(state, t, reference, offset)[None]
            return vector_field(state, policy.control(obs)[0], law.params)

        times = np.linspace(0.0, 5.0, 251)
        start = np.array([-1.2, -2.6, 0.4, 0.3, -0.2]) * (1 + 0.05 * seed)
        solution = solve_ivp(rhs, (0.0, 5.0), start, t_eval=times, rtol=1e-10, atol=1e-10, method="DOP853")
        storages = np.array(
            [
                policy.storage(_follower_track_observation(z, t, reference, offset)[None])[0]
                for t, z in zip(times, solution.y.T, strict=True)
            ]
        )
        assert solution.success and np.max(np.diff(storages)) <= 1e-9 * (1 + storages[0]), seed
        assert storages[-1] < storages[0]


def _shipped_formation_run(folder_name: str):
    """``experiments/formation_residual.py`` (imported as a module), the ``Args`` of the shipped run in
    (its agents in ``models/formation-track/``, its table in ``docs/results/<folder_name>``) and its results file."""
    import json
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    folder = root / "docs" / "results" / folder_name
    results = json.loads((folder / "formation_residual.json").read_text())
    sys.path.insert(0, str(root / "experiments"))
    try:
        import formation_residual as experiment
    finally:
        sys.path.pop(0)
    args = experiment.Args(
        **{**results["args"], "runs": root / "models", "out": folder, "seeds": tuple(results["args"]["seeds"])}
    )
    return experiment, args, results


@pytest.mark.parametrize("learner", ["residual", "damping", "shaping"])
def test_the_shipped_formation_learners_reproduce_their_table(learner):
    """Each shipped formation learner: the selected agent of one seed that left its base (else the base PBC, which
    such a seed is: bit for bit, or up to the rounding of C(0) = C₀ for damping) reproduces its per-start formation
    RMSE of the nominal table on two starts."""
    from agents.formation.followers import env_kwargs, formation_scores

    experiment, args, results = _shipped_formation_run(f"formation-{learner}")
    row = results["table"]["nominal"]
    seeds = list(results["selected_step"])
    moved = [k for k, seed in enumerate(seeds) if results["selected_step"][seed] != results["curves"][seed][0][0]]
    index = moved[0] if moved else 0
    seed = int(seeds[index])
    run = experiment.run_folder(args, seed)
    agent = experiment.load_run(run, experiment.learner_env(args, seed) if learner != "shaping" else None, args)
    scores = formation_scores(agent if moved else None, env_kwargs(args.mode, "nominal"), [0, 1], args.base)
    np.testing.assert_allclose(scores["per_start_rmse"], row["learner"]["per_start_rmse"][index][:2], rtol=1e-6)


def test_the_shipped_follower_damping_agents_keep_the_certificate_along_solve_ivp():
    """Every shipped formation damping seed (its selected model, normalizer included) on the follower law: the
    follower's Ĥ_i never rises above 1e-9 along a tight solve_ivp trajectory of the nominal plant."""
    experiment, args, _ = _shipped_formation_run("formation-damping")
    offset = np.array([-2.0, -2.0, 0.0])
    for seed in args.seeds:
        vec = experiment.learner_env(args, seed)
        agent = experiment.load_run(experiment.run_folder(args, seed), vec, args)
        reference = vec.copies[0].reference
        storages = _storages_under_damping(
            agent.base_policy,
            agent.damping,
            lambda states, t, reference=reference: _follower_track_observations(states, t, reference, offset),
            np.array([[-1.2, -2.6, 0.4, 0.3, -0.2]]),
            seconds=2.0,
        )
        assert np.max(np.diff(storages, axis=0)) <= 1e-9, seed
