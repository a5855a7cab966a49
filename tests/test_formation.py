"""The PettingZoo formation env (pbc_envs.formation_v0) and the formation PBC (baselines.pbc_formation)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from scipy.integrate import solve_ivp

import pbc_envs  # noqa: F401 - registers the single-robot envs
from baselines import PBCFormation, PBCStabilizer, PBCTracker
from baselines.pbc_formation import (
    FollowerTracker,
    follower_potential_gradient,
    follower_stabilizer_input,
    follower_stabilizer_storage,
    formation_target_rate,
)
from baselines.pbc_stabilizer import StabilizerGains, stabilizer_input, stabilizer_storage, stabilizer_terms
from baselines.pbc_tracker import TrackerGains, tracker_input, tracker_storage
from pbc_envs import dynamics, formation_v0, tasks
from pbc_envs.references import CircleReference, ShiftedReference
from pbc_eval.formation import run_formation_scenario

PARAMS = dynamics.RobotParams()
STAB = StabilizerGains()
TRACK = TrackerGains()
C = np.diag(STAB.damping_gain)
SQRT_M = np.sqrt([PARAMS.mass_tilde, PARAMS.inertia_tilde])


def _no_warnings(record):
    return [str(w.message) for w in record]


# --- PettingZoo API --------------------------------------------------------------------------------------


#: The leader's paper PBC of each mode, passed in as the scripted leader (the env does not import baselines).
LEADERS = {"stabilize": PBCStabilizer(), "track": PBCTracker()}


@pytest.mark.parametrize("mode", formation_v0.MODES)
@pytest.mark.parametrize("scripted", [False, True])
def test_parallel_api(mode, scripted):
    leader = LEADERS[mode] if scripted else False
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        parallel_api_test(formation_v0.parallel_env(mode=mode, scripted_leader=leader), num_cycles=300)
    assert _no_warnings(record) == []


@pytest.mark.parametrize("mode", formation_v0.MODES)
def test_aec_api_with_scripted_leader(mode):
    # With the leader as an agent PettingZoo's AEC test only notes that "leader" has no _<number> suffix and a
    # different observation size than the followers (by design); with followers only it is silent.
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        api_test(formation_v0.env(mode=mode, scripted_leader=LEADERS[mode]), num_cycles=100)
    assert _no_warnings(record) == []
    assert formation_v0.raw_env(mode=mode).possible_agents == ["leader", "follower_0", "follower_1"]


def test_registry():
    from pettingzoo.env_registry.registration import make

    par_env = make("parallel", "pbc_envs/Formation-v0", mode="track")
    assert isinstance(par_env, formation_v0.FormationParallelEnv) and par_env.mode == "track"
    assert make("aec", "pbc_envs/Formation-v0").possible_agents[0] == "leader"


@pytest.mark.parametrize("mode", formation_v0.MODES)
def test_spaces_cached_bounded_and_observations_inside(mode):
    env = formation_v0.parallel_env(mode=mode)
    obs, _ = env.reset(seed=3)
    dims = {"stabilize": (8, 16), "track": (20, 28)}[mode]
    assert env.observation_space("leader").shape == (dims[0],)
    assert env.observation_space("follower_0").shape == (dims[1],)
    rng = np.random.default_rng(0)
    for _ in range(50):
        for agent in env.agents:
            space = env.observation_space(agent)
            assert space is env.observation_space(agent) and env.action_space(agent) is env.action_space(agent)
            assert space.dtype == np.float32 and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
            assert obs[agent].dtype == np.float32 and space.contains(obs[agent])
            assert env.action_space(agent) == gym.spaces.Box(-1, 1, (2,), np.float32)
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})


def test_leader_observation_is_the_single_robot_observation():
    env = formation_v0.parallel_env(mode="track", dt=0.01)
    obs, _ = env.reset(seed=0)
    leader = env.states[0]
    sample = env.reference(0.0)
    np.testing.assert_array_equal(
        obs["leader"], tasks.track_observation(leader[None], sample.pose, sample.velocity, sample.acceleration)[0]
    )
    # The follower's own block holds the reference shifted by r_i; the leader block Δq, ν_L, r_i.
    shifted = ShiftedReference(env.reference, env.offsets[1])(0.0)
    expected = tasks.track_observation(env.states[2][None], shifted.pose, shifted.velocity, shifted.acceleration)
    np.testing.assert_allclose(obs["follower_1"][:20], expected[0], atol=1e-6)
    relative, leader_nu, offsets = formation_v0.split_leader_block(obs["follower_1"])
    np.testing.assert_allclose(relative[:2], leader[:2] - env.states[2, :2], atol=1e-6)
    np.testing.assert_allclose(leader_nu, leader[3:], atol=1e-6)
    np.testing.assert_allclose(offsets, env.offsets[1], atol=1e-6)


def test_one_step_is_batched_rk4():
    env = formation_v0.parallel_env(mode="stabilize", dt=0.01)
    env.reset(seed=1)
    before = env.states.copy()
    actions = {"leader": np.array([0.3, -0.2]), "follower_0": np.array([1.0, 0.5]), "follower_1": np.array([-1, 0])}
    env.step(actions)
    inputs = np.stack([actions[a] for a in env.robots]) * env.action_limits
    expected = dynamics.rk4_step(before, inputs, PARAMS, 0.01, env.config.substeps)
    np.testing.assert_allclose(env.states, expected, rtol=1e-12, atol=1e-12)


# --- reset, infos, determinism -----------------------------------------------------------------------------


def test_reset_options_states_and_infos():
    env = formation_v0.parallel_env(mode="stabilize")
    states = {"leader": [1.0, 2.0, 0.1, 0.0, 0.0], "follower_1": [0.0, -1.0, 0.0, 0.5, 0.0]}
    _, infos = env.reset(seed=0, options={"states": states})
    np.testing.assert_array_equal(infos["leader"]["state"], states["leader"])
    np.testing.assert_array_equal(infos["follower_1"]["state"], states["follower_1"])
    info = infos["follower_1"]
    assert info["state"].dtype == np.float64 and info["state"].shape == (5,) and info["time"] == 0.0
    target = np.array([1.0, 2.0, 0.1]) + env.offsets[1]
    np.testing.assert_allclose(info["target"], target)
    assert info["formation_error"] == pytest.approx(np.hypot(*(np.array([0.0, -1.0]) - target[:2])))
    assert infos["leader"]["max_formation_error"] >= info["formation_error"]
    _, _, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert infos["leader"]["time"] == pytest.approx(env.dt)
    with pytest.raises(ValueError, match="unknown agents"):
        env.reset(options={"states": {"follower_7": [0, 0, 0, 0, 0]}})
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"states": {"leader": [0, 0, 0]}})


def _rollout(seed, steps=250, mode="track"):
    env = formation_v0.parallel_env(mode=mode, dt=0.01)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    trace = [np.concatenate([obs[a] for a in env.agents])]
    for _ in range(steps):
        obs, rewards, _, _, infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        trace.append(np.concatenate([*(obs[a] for a in env.possible_agents), list(rewards.values())]))
    return np.concatenate(trace), env.states.copy()


@pytest.mark.parametrize("mode", formation_v0.MODES)
def test_determinism_over_250_joint_steps(mode):
    first, final = _rollout(7, mode=mode)
    again, final_again = _rollout(7, mode=mode)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(final, final_again)
    other, _ = _rollout(8, mode=mode)
    assert not np.array_equal(first, other)


def test_episode_ends_together_and_step_after_end_raises():
    env = formation_v0.parallel_env(mode="stabilize", max_cycles=3)
    env.reset(seed=0)
    for _ in range(3):
        _, _, terms, truncs, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert truncs == {"leader": True, "follower_0": True, "follower_1": True} and not any(terms.values())
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0, options={"states": {"follower_0": [9.99, 0, 0, 5.0, 0]}})
    _, rewards, terms, _, infos = env.step({"leader": [0, 0], "follower_0": [1, 0], "follower_1": [0, 0]})
    assert all(terms.values()) and infos["follower_0"]["out_of_arena"] and not infos["leader"]["out_of_arena"]
    # The episode ends for all: every agent's failing step earns 0 and forfeits the steps left (reward v2).
    assert rewards == {"leader": 0.0, "follower_0": 0.0, "follower_1": 0.0}


def test_bad_actions():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing action"):
        env.step({"leader": [0, 0]})
    with pytest.raises(ValueError, match="unknown"):
        env.step({"leader": [0, 0], "follower_0": [0, 0], "follower_1": [0, 0], "ghost": [0, 0]})
    with pytest.raises(ValueError, match="finite"):
        env.step({"leader": [np.nan, 0], "follower_0": [0, 0], "follower_1": [0, 0]})
    with pytest.raises(ValueError, match="shape"):
        env.step({"leader": [0, 0, 0], "follower_0": [0, 0], "follower_1": [0, 0]})


# --- arguments ---------------------------------------------------------------------------------------------


def test_bad_arguments():
    with pytest.raises(TypeError):
        formation_v0.parallel_env(n_robots=3)
    with pytest.raises(TypeError):
        formation_v0.env(speed=1)
    with pytest.raises(ValueError, match="relative heading 0"):
        formation_v0.parallel_env(offsets=[(1.0, 0.0, 0.3), (0.0, 1.0, 0.0)])
    with pytest.raises(ValueError, match="heading must be 0"):
        ShiftedReference(CircleReference(), (1.0, 0.0, 0.1))
    with pytest.raises(ValueError, match="offsets must have shape"):
        formation_v0.parallel_env(offsets=[1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        formation_v0.parallel_env(offsets=[(np.inf, 0.0)])
    with pytest.raises(ValueError, match="arena_size"):
        formation_v0.parallel_env(offsets=[(11.0, 0.0)])
    with pytest.raises(ValueError, match="offsets must be given"):
        formation_v0.parallel_env(n_followers=3)
    with pytest.raises(ValueError, match="n_followers"):
        formation_v0.parallel_env(n_followers=3, offsets=[(1, 0), (2, 0)])
    with pytest.raises(ValueError, match="mode"):
        formation_v0.parallel_env(mode="orbit")
    with pytest.raises(ValueError, match="dt"):
        formation_v0.parallel_env(dt=0.0)
    with pytest.raises(ValueError, match="max_cycles"):
        formation_v0.parallel_env(max_cycles=0)
    with pytest.raises(ValueError, match="render_mode"):
        formation_v0.parallel_env(render_mode="ascii")
    with pytest.raises(ValueError, match="scripted_leader"):
        formation_v0.parallel_env(scripted_leader="yes")
    with pytest.raises(ValueError, match="True is not accepted"):  # the env does not import the controllers
        formation_v0.parallel_env(scripted_leader=True)
    with pytest.raises(ValueError, match="action_limits"):
        formation_v0.parallel_env(action_limits=(0.0, 1.0))
    with pytest.raises(ValueError, match="damping"):
        formation_v0.parallel_env(damping=-1.0)
    assert formation_v0.parallel_env(dt=0.01).max_cycles == 6000  # 60 s
    assert formation_v0.parallel_env(offsets=[(1.0, 2.0)]).offsets.tolist() == [[1.0, 2.0, 0.0]]


def test_five_followers_with_custom_offsets_track_the_formation():
    offsets = [(-2.0, 0.0), (2.0, 0.0), (0.0, -2.0), (-2.0, -2.0), (2.0, -2.0)]
    env = formation_v0.parallel_env(mode="track", offsets=offsets, n_followers=5, dt=0.05, max_cycles=3600)
    obs, infos = env.reset(seed=4)
    assert env.agents == ["leader"] + [f"follower_{i}" for i in range(5)]
    assert env.observation_space("follower_4").shape == (28,)
    policy = PBCFormation.for_env(env)
    for _ in range(3600):  # 180 s; measured errors at 180 s: 0.005-0.024 m (random start, seed 4)
        obs, _, terms, truncs, infos = env.step(policy.act(obs))
        assert not any(terms.values())
    assert all(truncs.values())
    last = np.array([infos[f"follower_{i}"]["formation_error"] for i in range(5)])
    assert np.max(last) < 0.05


def test_scripted_leader_matches_the_leader_as_agent():
    scripted = formation_v0.parallel_env(mode="stabilize", dt=0.01, scripted_leader=PBCStabilizer())
    full = formation_v0.parallel_env(mode="stabilize", dt=0.01)
    obs_s, _ = scripted.reset(seed=5)
    obs_f, _ = full.reset(seed=5)
    assert scripted.possible_agents == ["follower_0", "follower_1"]
    assert "leader" not in obs_s and scripted.observation_spaces.keys() == {"follower_0", "follower_1"}
    policy_s, policy_f = PBCFormation.for_env(scripted), PBCFormation.for_env(full)
    for _ in range(100):
        obs_s, *_ = scripted.step(policy_s.act(obs_s))
        obs_f, *_ = full.step(policy_f.act(obs_f))
    np.testing.assert_array_equal(scripted.states, full.states)
    custom = formation_v0.parallel_env(scripted_leader=lambda obs: np.zeros(2))
    custom.reset(seed=0)
    start = custom.states[0].copy()
    custom.step({a: np.zeros(2) for a in custom.agents})
    np.testing.assert_array_equal(custom.states[0], start)  # at rest, no input


def test_render_rgb_array_headless():
    env = formation_v0.parallel_env(mode="track", render_mode="rgb_array")
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    frame = env.render()
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8 and (frame < 250).any()
    env.close()


# --- controller ---------------------------------------------------------------------------------------------


def test_contract_and_predict():
    env = formation_v0.parallel_env(mode="track", dt=0.01)
    obs, infos = env.reset(seed=0)
    policy = PBCFormation.for_env(env)
    actions = policy.act(obs)
    assert set(actions) == set(env.agents)
    obs, rewards, terms, truncs, infos = env.step(actions)
    batch = np.stack([obs["follower_0"], obs["follower_1"]])
    predicted, state = policy.predict(batch, deterministic=True)
    assert predicted.shape == (2, 2) and predicted.dtype == np.float32 and state is None
    np.testing.assert_array_equal(predicted[1], policy.act(obs)["follower_1"])
    np.testing.assert_array_equal(policy.predict(obs["follower_0"])[0], predicted[0])
    aec = formation_v0.env(mode="track")
    assert PBCFormation.for_env(aec).mode == "track"
    with pytest.raises(TypeError, match="formation"):
        PBCFormation.for_env(gym.make("pbc_envs/DiffDriveTrack-v2"))


def test_follower_law_is_the_single_robot_law_in_slot_coordinates():
    rng = np.random.default_rng(2)
    q, nu = rng.normal(size=(6, 3)), rng.normal(size=(6, 2))
    offsets = np.c_[rng.normal(size=(6, 2)), np.zeros(6)]
    s, c = np.sin(0.7), np.cos(0.7)
    # Leader at rest at the origin: the follower is the stabilizer of q - r (slot) or of q with target r (world).
    resting = np.zeros((6, 3))
    np.testing.assert_allclose(
        follower_stabilizer_input(q, nu, resting, offsets, s, c, STAB, PARAMS),
        stabilizer_input(q - offsets, nu, s, c, STAB, PARAMS),
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(
        follower_stabilizer_input(q, nu, resting, np.zeros((6, 3)), s, c, STAB, PARAMS, slot_centred=False),
        stabilizer_input(q, nu, s, c, STAB, PARAMS),
        rtol=1e-12,
    )
    # Tracking follower = tracker on (q - r; q_d) (slot) or (q; q_d + r) (world).
    sample = CircleReference()(1.3)
    leader = np.zeros((6, 5))
    q_d = np.broadcast_to(sample.pose, (6, 3))
    obs = np.concatenate(
        [
            tasks.track_observation(np.c_[q, nu], q_d + offsets, sample.velocity, sample.acceleration),
            formation_v0.leader_block(np.c_[q, nu], leader[0], offsets),
        ],
        axis=1,
    ).astype(np.float64)
    q32 = tasks.split_track_observation(obs[:, :14])[0]
    expected = tracker_input(q32 - offsets, nu, q_d, sample.velocity, sample.acceleration, TRACK, PARAMS)
    np.testing.assert_allclose(FollowerTracker(PARAMS).control(obs), expected, rtol=1e-4, atol=1e-4)
    world = tracker_input(q32, nu, q_d + offsets, sample.velocity, sample.acceleration, TRACK, PARAMS)
    np.testing.assert_allclose(FollowerTracker(PARAMS, slot_centred=False).control(obs), world, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("slot_centred", [True, False])
def test_target_rate_is_the_time_derivative_of_psi_at_the_target(slot_centred):
    rng = np.random.default_rng(3)
    leader = rng.normal(size=5)
    offsets = np.array([[-2.0, -2.0, 0.0], [2.0, 2.0, 0.0]])
    rate = formation_target_rate(leader[:3], leader[3:], offsets, np.sin(0.4), np.cos(0.4), STAB, PARAMS, slot_centred)

    def psi_target(t):
        q_l = leader[:3] + t * dynamics.vector_field(leader, np.zeros(2), PARAMS)[:3]
        target = q_l if slot_centred else q_l + offsets
        target = np.broadcast_to(target, (2, 3))
        return stabilizer_terms(target, np.zeros((2, 2)), np.sin(0.4 + t), np.cos(0.4 + t), STAB, PARAMS)[2]

    h = 1e-6
    np.testing.assert_allclose(rate, (psi_target(h) - psi_target(-h)) / (2 * h), rtol=1e-6, atol=1e-7)


# --- continuous-time energy: solve_ivp on the closed loop ---------------------------------------------------


def _stabilize_closed_loop(t, x, offsets, slot_centred):
    states = x[:15].reshape(3, 5)
    q, nu = states[:, :3], states[:, 3:]
    s, c = np.sin(t), np.cos(t)
    u = np.empty((3, 2))
    u[:1] = stabilizer_input(q[:1], nu[:1], s, c, STAB, PARAMS)
    leader_q = np.broadcast_to(q[0], (2, 3))
    u[1:] = follower_stabilizer_input(q[1:], nu[1:], leader_q, offsets, s, c, STAB, PARAMS, 0.0, slot_centred)
    own = q[1:] - offsets if slot_centred else q[1:]
    gamma_l = stabilizer_terms(q[:1], nu[:1], s, c, STAB, PARAMS)[0]
    gamma_f = stabilizer_terms(own, nu[1:], s, c, STAB, PARAMS)[0]
    y_l = nu[:1] + gamma_l / SQRT_M
    y_f = nu[1:] + gamma_f / SQRT_M
    gradient = follower_potential_gradient(q[1:], leader_q, offsets, s, c, STAB, PARAMS, slot_centred)
    rate = formation_target_rate(q[0], nu[0], offsets, s, c, STAB, PARAMS, slot_centred)
    weights = STAB.component_weights
    power_leader = -np.einsum("ni,ij,nj->n", y_l, C, y_l)
    power_followers = -np.einsum("ni,ij,nj->n", y_f, C, y_f) - np.sum(gradient * rate, axis=-1)
    rate_norm = np.sqrt(np.sum(weights * rate**2, axis=-1))
    derivative = dynamics.vector_field(states, u, PARAMS).ravel()
    return np.concatenate([derivative, power_leader, power_followers, rate_norm])


def _storages(x, t, offsets, slot_centred):
    states = x[:15].reshape(3, 5)
    s, c = np.sin(t), np.cos(t)
    leader = stabilizer_storage(states[:1, :3], states[:1, 3:], s, c, STAB, PARAMS)
    leader_q = np.broadcast_to(states[0, :3], (2, 3))
    followers = follower_stabilizer_storage(
        states[1:, :3], states[1:, 3:], leader_q, offsets, s, c, STAB, PARAMS, slot_centred
    )
    return np.concatenate([leader, followers])


@pytest.mark.parametrize("slot_centred", [True, False])
def test_stabilization_storages_follow_the_cascade_balance(slot_centred):
    """Leader: dĤ_L/dt = −ȳ_LᵀCȳ_L ≤ 0. Follower: dĤ_i/dt = −ȳ_iᵀCȳ_i − ∇W_iᵀṡ_i and
    √Ĥ_i(t) ≤ √Ĥ_i(0) + ∫|ṡ_i|_K/√2 (module docstring of baselines.pbc_formation)."""
    offsets = np.array(formation_v0.PAPER_OFFSETS["stabilize"])
    start = np.array(
        [formation_v0.PAPER_INITIAL_STATES["stabilize"][a] for a in ("leader", "follower_0", "follower_1")]
    )
    x0 = np.concatenate([start.ravel(), np.zeros(5)])
    times = np.linspace(0.0, 20.0, 2001)
    solution = solve_ivp(
        _stabilize_closed_loop,
        (0, 20.0),
        x0,
        "DOP853",
        t_eval=times,
        rtol=1e-10,
        atol=1e-12,
        args=(offsets, slot_centred),
    )
    assert solution.success
    storages = np.array([_storages(solution.y[:, k], t, offsets, slot_centred) for k, t in enumerate(times)])
    balance = solution.y[15:18].T  # ∫ power
    path_length = solution.y[18:20].T
    scale = storages[0].max()
    assert np.max(np.diff(storages[:, 0])) <= 1e-9 * scale  # leader never rises
    np.testing.assert_allclose(storages - storages[0], balance, atol=1e-7 * scale)
    bound = np.sqrt(storages[0, 1:]) + path_length / np.sqrt(2.0)
    assert np.all(np.sqrt(storages[:, 1:]) <= bound + 1e-9)
    assert np.max(np.diff(storages[:, 1:], axis=0)) > 1e-6  # followers' storage really is not monotone here


def test_follower_storage_is_monotone_with_the_leader_at_rest():
    offsets = np.array(formation_v0.PAPER_OFFSETS["stabilize"])
    start = np.array([[0, 0, 0, 0, 0], [1.0, -1.0, 0.5, 0.0, 0.0], [0.5, 2.5, -0.3, 0.2, 0.0]])
    x0 = np.concatenate([start.ravel(), np.zeros(5)])
    times = np.linspace(0.0, 15.0, 1501)
    solution = solve_ivp(
        _stabilize_closed_loop, (0, 15.0), x0, "DOP853", t_eval=times, rtol=1e-10, atol=1e-12, args=(offsets, True)
    )
    storages = np.array([_storages(solution.y[:, k], t, offsets, True) for k, t in enumerate(times)])
    np.testing.assert_allclose(solution.y[:5, -1], 0.0, atol=1e-12)  # the leader stays at its equilibrium
    assert np.max(np.diff(storages[:, 1:], axis=0)) <= 1e-9 * storages[0].max()
    np.testing.assert_allclose(solution.y[18:20, -1], 0.0, atol=1e-12)  # ṡ = 0


def test_tracking_storages_never_rise_in_continuous_time():
    reference = CircleReference()
    offsets = np.array(formation_v0.PAPER_OFFSETS["track"])
    start = np.array([formation_v0.PAPER_INITIAL_STATES["track"][a] for a in ("leader", "follower_0", "follower_1")])

    def closed_loop(t, x):
        states = x.reshape(3, 5)
        sample = reference(t)
        q = states[:, :3] - np.vstack([np.zeros(3), offsets])  # slot coordinates
        u = tracker_input(q, states[:, 3:], sample.pose, sample.velocity, sample.acceleration, TRACK, PARAMS)
        return dynamics.vector_field(states, u, PARAMS).ravel()

    times = np.linspace(0.0, 15.0, 1501)
    solution = solve_ivp(closed_loop, (0, 15.0), start.ravel(), "DOP853", t_eval=times, rtol=1e-10, atol=1e-12)
    storages = []
    for k, t in enumerate(times):
        states = solution.y[:, k].reshape(3, 5)
        sample = reference(t)
        q = states[:, :3] - np.vstack([np.zeros(3), offsets])
        storages.append(tracker_storage(q, states[:, 3:], sample.pose, sample.velocity, TRACK, PARAMS))
    storages = np.array(storages)
    assert np.max(np.diff(storages, axis=0)) <= 1e-8 * storages[0].max()


# --- the paper scenarios (Figs. 3, 7, 8), 300 s at dt = 0.01 ------------------------------------------------


# One xdist worker runs every test of a mode's fixture (its xdist_group), the other mode's on the other worker: each
# 300 s scenario is simulated once, both at the same time.
TRACK_SCENARIO = pytest.mark.xdist_group("formation_track_scenario")
STABILIZE_SCENARIO = pytest.mark.xdist_group("formation_stabilize_scenario")


@pytest.fixture(scope="module")
def track_scenario():
    return run_formation_scenario("track", seconds=300.0, dt=0.01)


@pytest.fixture(scope="module")
def stabilize_scenario():
    return run_formation_scenario("stabilize", seconds=300.0, dt=0.01)


@pytest.mark.slow
@TRACK_SCENARIO
def test_scenario_series_shapes(track_scenario, tmp_path):
    from pbc_eval.formation_figures import plot_formation

    result = track_scenario
    assert result.states.shape == (30001, 3, 5) and result.targets.shape == (30001, 3, 3)
    assert result.formation_errors.shape == (30001, 2) and result.actions.shape == (30000, 3, 2)
    written = plot_formation(result, tmp_path)
    assert [p.name for p in written] == ["fig7_formation_track.png", "fig8_formation_paths.png"]
    assert all(p.stat().st_size > 10_000 for p in written)


@pytest.mark.slow
@STABILIZE_SCENARIO
def test_stabilization_figures(stabilize_scenario, tmp_path):
    from pbc_eval.formation_figures import plot_formation

    written = plot_formation(stabilize_scenario, tmp_path / "fig3.png")
    assert [p.name for p in written] == ["fig3.png", "fig3_paths.png"]
    assert all(p.stat().st_size > 10_000 for p in written)


@pytest.mark.slow
@TRACK_SCENARIO
def test_leader_tracks_as_in_the_single_robot_env(track_scenario):
    result = track_scenario
    env = gym.make("pbc_envs/DiffDriveTrack-v2", dt=0.01, max_episode_steps=6000)
    obs, _ = env.reset(seed=0, options={"state": list(formation_v0.PAPER_INITIAL_STATES["track"]["leader"])})
    policy = PBCTracker.for_env(env)
    single = [env.unwrapped.state.copy()]
    for _ in range(6000):
        obs, *_ = env.step(policy.predict(obs)[0])
        single.append(env.unwrapped.state.copy())
    np.testing.assert_allclose(result.states[:6001, 0], np.array(single), atol=1e-9)


@pytest.mark.slow
@TRACK_SCENARIO
def test_tracking_formation_errors_at_60_s_as_measured(track_scenario):
    # The paper gains from PAPER_INITIAL_STATES: follower_1 is still 0.75 m off at 60 s (not within 0.5 m); both
    # reach a few millimetres by 300 s (test below).
    np.testing.assert_allclose(track_scenario.error_at(60.0), [0.1318, 0.7533], atol=5e-4)


@pytest.mark.slow
@TRACK_SCENARIO
def test_tracking_formation_converges(track_scenario):
    result = track_scenario
    print("track formation errors at 0/60/300 s:", result.error_at(0), result.error_at(60), result.error_at(300))
    assert np.all(result.error_at(300.0) < 0.02)
    assert np.max(result.formation_errors[-1000:]) < 0.02


@pytest.mark.slow
@STABILIZE_SCENARIO
def test_stabilization_formation_errors_as_measured(stabilize_scenario):
    # The paper gains: 1.80/1.80 m at 0 s, 1.25/0.08 m at 60 s (follower_0's error not halved), 1.38/0.20 m at
    # 300 s: the time-periodic stabilizer is slow (paper IV.A).
    result = stabilize_scenario
    np.testing.assert_allclose(result.error_at(60.0), [1.2456, 0.0828], atol=5e-4)
    np.testing.assert_allclose(result.error_at(300.0), [1.3791, 0.2046], atol=5e-4)


@pytest.mark.slow
@STABILIZE_SCENARIO
def test_stabilization_scenario_numbers_and_leader_storage(stabilize_scenario):
    result = stabilize_scenario
    print("stabilize formation errors at 0/60/300 s:", result.error_at(0), result.error_at(60), result.error_at(300))
    # Leader: Ĥ evaluated in float64 from the states never rises per step at dt = 0.01 (ZOH, sampled).
    states = result.states[:, 0]
    t = result.times
    storage = stabilizer_storage(states[:, :3], states[:, 3:], np.sin(t), np.cos(t), STAB, PARAMS)
    assert np.max(np.diff(storage)) <= 1e-5
    assert storage[-1] < 0.5 * storage[0]
    # The whole formation stays bounded and the mean formation error does not grow over 300 s.
    assert np.all(np.isfinite(result.formation_errors)) and np.max(result.formation_errors) < 5.0
    assert np.mean(result.error_at(300.0)) < np.mean(result.error_at(0.0))


@pytest.mark.slow
@TRACK_SCENARIO
def test_tracking_leader_storage_per_step_is_sampled_data_only(track_scenario):
    # The tracker's Ĥ is exact only in continuous time (tested above with solve_ivp); under ZOH at dt = 0.01
    # it may rise by a few 1e-4 per step in the first seconds. Record the size so a regression shows.
    result = track_scenario
    sample = CircleReference()(result.times)
    states = result.states[:, 0]
    storage = tracker_storage(states[:, :3], states[:, 3:], sample.pose, sample.velocity, TRACK, PARAMS)
    rises = np.diff(storage)
    print("track leader: largest per-step rise of Ĥ", rises.max(), "at t =", result.times[np.argmax(rises)])
    assert rises.max() <= 1e-3 and storage[-1] < 1e-3 * storage[0]


def test_misspelled_reset_option_is_an_error():
    env = formation_v0.parallel_env(mode="track")
    with pytest.raises(ValueError, match="only 'states'"):
        env.reset(seed=0, options={"state": {"leader": [0.0, 0.0, 0.0, 0.0, 0.0]}})
