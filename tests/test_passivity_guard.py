"""The passivity-guarded residual: ȳᵀΔu ≤ 0 for any residual, so the PBC's storage never rises (continuous time).

The closed loops are integrated with ``solve_ivp`` with the residual evaluated inside the right-hand side, from
the state's observation, as in ``tests/test_controllers.py::test_continuous_closed_loop_dissipates_exactly``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from agents.registry import load_agent
from agents.residual.agent import ResidualAgent
from agents.residual.envs import ResidualWrapper, ZeroPolicy
from agents.residual.guard import combine, guard_residual
from baselines import PBCStabilizer, PBCTracker
from baselines.kanayama import KanayamaTracker
from pbc_envs import dynamics, tasks
from pbc_envs.dynamics import RobotParams
from pbc_envs.references import CircleReference
from pbc_envs.scenarios import make_env

PARAMS = RobotParams()
#: Large enough that neither the PBC nor PBC + residual saturates along the trajectories below (asserted).
LIMITS = np.array([1e4, 1e4])
#: The residual's share of the normalized range: |Δu| ≤ 1e4 · 2e-4 = 2 N, 2 N·m, of the order of the PBC's input.
#: (The guarded field is not Lipschitz at ȳ = 0: a residual much stronger than the PBC's potential force can hold
#: ȳ at 0 in a sliding mode, with Ĥ constant, where an adaptive solver at rtol 1e-9 crawls. Hence short horizons
#: and residuals comparable to u_PBC.)
SCALE = 2e-4
STEP = 1e-6


def energy(g: np.ndarray, delta: np.ndarray) -> np.ndarray:
    return np.sum(np.asarray(g, np.float64) * np.asarray(delta, np.float64), axis=-1)


# --- (a) guard_residual by value ---------------------------------------------------------------------------------


def test_guard_projects_onto_the_half_space_and_stays_in_the_box():
    rng = np.random.default_rng(0)
    limits = np.array([100.0, 50.0])
    base = rng.uniform(-1, 1, (2000, 2)).astype(np.float32)
    delta = rng.normal(scale=0.5, size=(2000, 2))
    output = rng.normal(size=(2000, 2))
    guarded = guard_residual(base, delta, output, limits)
    assert guarded.dtype == np.float32 and guarded.shape == (2000, 2)
    g = limits * output
    power = energy(g, guarded)  # = ȳᵀΔu
    assert np.all(power <= 1e-6 * np.linalg.norm(g, axis=-1) * np.linalg.norm(guarded, axis=-1))
    assert np.all(np.abs(base.astype(np.float64) + guarded) <= 1.0 + 1e-6)
    injecting = energy(g, delta) > 0
    assert 0.3 < injecting.mean() < 0.7  # both cases are exercised
    # Where the residual injected energy, the projection lands on the boundary gᵀΔa = 0 (then maybe shrinks).
    np.testing.assert_allclose(power[injecting], 0.0, atol=1e-4)
    # The executed action of the guarded combine is PBC + the guarded delta, inside the box.
    executed = combine(base, delta / 0.3, 0.3, True, output, limits)
    assert np.all(np.abs(executed) <= 1.0)
    assert np.all(energy(g, executed.astype(np.float64) - base) <= 1e-5 * np.linalg.norm(g, axis=-1))


def test_guard_by_value():
    unit = np.ones(2)
    # Projection: Δa − (gᵀΔa/|g|²) g.
    np.testing.assert_allclose(guard_residual([0, 0], [0.5, 0.5], [1, 0], unit), [0.0, 0.5])
    np.testing.assert_allclose(guard_residual([0, 0], [0.4, 0.0], [1, 1], unit), [0.2, -0.2], rtol=1e-6)
    # The limits weigh ȳ: g = L ⊙ ȳ = (2, 1), gᵀΔa = 1 → Δa − g/5.
    np.testing.assert_allclose(guard_residual([0, 0], [0.5, 0.0], [1, 1], [2, 1]), [0.1, -0.2], rtol=1e-6)
    # Shrink, not clip: 0.9 + tΔa₁ ≤ 1 gives t = 0.2 along the whole vector.
    np.testing.assert_allclose(guard_residual([0.9, 0.0], [0.5, -0.2], [0, 1], unit), [0.1, -0.04], rtol=1e-6)
    # Why not clip: gᵀΔa = −0.1 ≤ 0, but the clipped change (0.1, 0.1) injects gᵀ = 0.3; the shrink keeps −0.02.
    g, base, delta = np.array([-1.0, 4.0]), np.array([0.9, 0.0], np.float32), np.array([0.5, 0.1])
    assert energy(g, combine(base, delta, 1.0) - base) == pytest.approx(0.3, abs=1e-6)
    assert energy(g, guard_residual(base, delta, g, unit)) == pytest.approx(-0.02, abs=1e-6)
    # ȳ = 0: every input gives ȳᵀΔu = 0, the residual passes (only the box applies).
    np.testing.assert_array_equal(guard_residual([0.0, 0.0], [0.3, -0.7], [0, 0], unit), np.float32([0.3, -0.7]))
    np.testing.assert_allclose(guard_residual([0.5, 0.0], [1.0, 0.5], [0, 0], unit), [0.5, 0.25])
    # A base action on the boundary and a residual pushing outward: nothing is left.
    np.testing.assert_array_equal(guard_residual([1.0, 0.0], [0.2, 0.3], [-1, 0], unit), [0.0, 0.0])


def test_guard_leaves_passive_residuals_unchanged_and_zero_bit_identical():
    rng = np.random.default_rng(1)
    limits = np.array([100.0, 50.0])
    base = rng.uniform(-0.5, 0.5, (500, 2)).astype(np.float32)
    output = rng.normal(size=(500, 2))
    delta = rng.normal(scale=0.2, size=(500, 2))
    g = limits * output
    delta = np.where(energy(g, delta)[:, None] > 0, -delta, delta)  # gᵀΔa ≤ 0
    delta = np.clip(delta, -0.5, 0.5)  # base + Δa inside the box
    keep = energy(g, delta) <= 0
    np.testing.assert_array_equal(guard_residual(base, delta, output, limits)[keep], delta[keep].astype(np.float32))
    # Zero residual: the guarded executed action is the PBC's, bit for bit (and equals the unguarded combine).
    zero = np.zeros((500, 2), np.float32)
    np.testing.assert_array_equal(guard_residual(base, zero, output, limits), zero)
    np.testing.assert_array_equal(combine(base, zero, 0.3, True, output, limits), base)
    np.testing.assert_array_equal(combine(base, zero, 0.3, True, output, limits), combine(base, zero, 0.3))


def test_guard_broadcasts_leading_axes():
    rng = np.random.default_rng(2)
    base = rng.uniform(-1, 1, (3, 4, 2)).astype(np.float32)
    delta, output = rng.normal(size=(3, 4, 2)), rng.normal(size=(3, 4, 2))
    batch = guard_residual(base, delta, output, (100.0, 50.0))
    assert batch.shape == (3, 4, 2)
    for index in np.ndindex(3, 4):
        np.testing.assert_array_equal(batch[index], guard_residual(base[index], delta[index], output[index], (100, 50)))
    with pytest.raises(ValueError, match="passive output"):
        combine(base, delta, 0.3, True)


def test_passive_output_is_the_velocity_gradient_of_the_storage():
    """ȳ = M^{-1} ∂Ĥ/∂ν (Ĥ = ½|M^{1/2}ν + γ|² + W) for the stabilizer, the tracker and both follower laws."""
    from baselines.pbc_formation import PBCFormation
    from pbc_envs import formation_v0

    rng = np.random.default_rng(4)
    cases = []
    for task, policy_class in (("stabilize", PBCStabilizer), ("track", PBCTracker)):
        env = make_env(task)
        cases.append((policy_class.for_env(env), np.stack([env.reset(seed=s)[0] for s in range(4)])))
        formation = formation_v0.parallel_env(mode=task)
        observations, _ = formation.reset(seed=0)
        follower = PBCFormation.for_env(formation).follower
        cases.append((follower, np.stack([v for k, v in observations.items() if k != "leader"])))
    inertia = np.array([PARAMS.mass_tilde, PARAMS.inertia_tilde])
    for policy, observations in cases:
        observations = observations.astype(np.float64)
        observations[:, 4:6] = rng.normal(size=(len(observations), 2))
        gradient = np.zeros((len(observations), 2))
        for column in (0, 1):
            shift = np.zeros(observations.shape[-1])
            shift[4 + column] = STEP
            after, before = policy.storage_function(observations + shift), policy.storage_function(observations - shift)
            gradient[:, column] = (after - before) / (2 * STEP)
        output = policy.passive_output(observations)
        assert output.shape == (len(observations), 2) and policy.passive_output(observations[0]).shape == (2,)
        np.testing.assert_allclose(output, gradient / inertia, rtol=1e-6, atol=1e-8)
    for tracker, observations in cases[2:]:  # the tracker and its follower law: ȳ = ν − ν_d
        expected = observations[:, 4:6].astype(np.float64) - observations[:, 10:12]
        np.testing.assert_allclose(tracker.passive_output(observations), expected, atol=1e-12)


# --- (b) the energy balance along continuous closed loops with random residual networks -------------------------


def random_residual(obs_dim: int, seed: int) -> torch.nn.Module:
    """An untrained residual actor: obs → tanh(MLP(obs)) ∈ (−1, 1)², seeded, weights ×3 so it reaches ±1."""
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(obs_dim, 32), torch.nn.Tanh(), torch.nn.Linear(32, 2), torch.nn.Tanh()
    ).double()
    with torch.no_grad():
        for layer in net:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.mul_(3.0)
    return net


class StabilizeLoop:
    policy = PBCStabilizer(PARAMS, LIMITS)
    initial = [1.0, 1.0, np.pi / 4, 0.5, 0.0]  # moving: ȳ(0) ≠ 0

    def observe(self, state, t):
        """The env's observation of (state, t) in float64: the columns of ``tasks.stabilize_observation``."""
        w = self.policy.gains.gamma_frequency
        return np.stack(np.broadcast_arrays(*tasks.stabilize_features(*np.asarray(state).T, w * np.asarray(t))), -1)

    def env_observation(self, state, t):
        return tasks.stabilize_observation(state, t, self.policy.gains.gamma_frequency)


class TrackLoop:
    policy = PBCTracker(PARAMS, LIMITS)
    reference = CircleReference()
    initial = [0.0, 0.0, 0.0, 0.0, 0.0]

    def observe(self, state, t):
        """The env's observation of (state, t) in float64: the columns of ``tasks.track_observation``."""
        s = self.reference(t)
        columns = (*np.asarray(state).T, *s.pose.T, *s.velocity.T, *s.acceleration.T)
        return np.stack(np.broadcast_arrays(*tasks.track_features(*columns)), -1)

    def env_observation(self, state, t):
        s = self.reference(t)
        return tasks.track_observation(state, s.pose, s.velocity, s.acceleration)


LOOPS = [StabilizeLoop(), TrackLoop()]


def closed_loop_terms(loop, net, guard: bool, state, t):
    """u_PBC, the residual input Δu (guarded or not) and ȳ at (state, t), all from the observation."""
    obs = loop.observe(state, t)
    u_pbc = loop.policy.control(obs[None])[0]
    with torch.no_grad():
        delta = SCALE * net(torch.from_numpy(obs)).numpy()
    output = loop.policy.passive_output(obs)
    if guard:
        delta = guard_residual(u_pbc / LIMITS, delta, output, LIMITS).astype(np.float64)
    return u_pbc, LIMITS * delta, output


def integrate(loop, net, guard: bool, seconds: float = 6.0):
    def field(t, state):
        u_pbc, residual_input, _ = closed_loop_terms(loop, net, guard, state, t)
        return dynamics.vector_field(state, u_pbc + residual_input, PARAMS)

    t_eval = np.linspace(0.0, seconds, 2001)
    solution = solve_ivp(field, (0.0, seconds), loop.initial, method="DOP853", rtol=1e-9, atol=1e-11, t_eval=t_eval)
    assert solution.success
    storage = loop.policy.storage_function(loop.observe(solution.y.T, solution.t))
    return solution, storage


def test_observation_helpers_are_the_env_observations():
    rng = np.random.default_rng(3)
    for loop in LOOPS:
        states, times = rng.normal(size=(5, 5)), rng.uniform(0, 30, 5)
        for state, t in zip(states, times, strict=True):
            np.testing.assert_allclose(loop.observe(state, t), loop.env_observation(state, t), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("loop", LOOPS, ids=["stabilizer", "tracker"])
def test_guarded_random_residuals_never_raise_the_storage(loop):
    damping = loop.policy.gains.damping_matrix
    rises = {True: [], False: []}
    for seed in (0, 1):
        net = random_residual(loop.policy.observation_dim, seed)
        solutions = {}
        for guard in (True, False):
            solution, storage = integrate(loop, net, guard)
            solutions[guard] = solution
            rises[guard].append(float(np.max(np.diff(storage))))
            observations = loop.observe(solution.y.T, solution.t)
            assert np.max(np.abs(observations[:, :2])) < 10.0
            assert np.max(np.abs(loop.policy.control(observations) / LIMITS)) < 0.5  # nothing saturates
        # Pointwise along the guarded trajectory: ȳᵀΔu ≤ 0 and dĤ/dt (central differences along the closed-loop
        # vector field) = −ȳᵀCȳ + ȳᵀΔu ≤ −ȳᵀCȳ.
        injected = []
        for state, t in zip(solutions[True].y.T[1::100], solutions[True].t[1::100], strict=True):
            u_pbc, residual_input, output = closed_loop_terms(loop, net, True, state, t)
            field = dynamics.vector_field(state, u_pbc + residual_input, PARAMS)
            after = loop.policy.storage_function(loop.observe(state + STEP * field, t + STEP))
            before = loop.policy.storage_function(loop.observe(state - STEP * field, t - STEP))
            rate, power = (after - before) / (2 * STEP), output @ residual_input
            assert power <= 1e-6 * np.linalg.norm(output) * np.linalg.norm(residual_input)
            assert rate == pytest.approx(-output @ damping @ output + power, rel=1e-4, abs=1e-7)
            assert rate <= -output @ damping @ output + 1e-7
            injected.append(output @ closed_loop_terms(loop, net, False, state, t)[1])
        assert max(injected) > 0.0  # the unguarded residual would have injected energy at some of these points
    print(f"max Ĥ rise per sample (dt = 3 ms), guarded: {rises[True]}, unguarded: {rises[False]}")
    # Guarded: Ĥ never rises beyond the integration tolerance; the same residuals unguarded do raise it.
    assert max(rises[True]) <= 1e-8
    assert min(rises[False]) > 1e-4


# --- (c) one code path: wrapper, vec-env and agent; save/load -------------------------------------------------------


def untrained_sac(env, seed: int = 0):
    from stable_baselines3 import SAC

    return SAC("MlpPolicy", env, policy_kwargs={"net_arch": [16, 16]}, seed=seed, device="cpu")  # random weights


@pytest.mark.parametrize("task", ["stabilize", "track"])
def test_wrapper_vec_env_and_agent_agree_with_the_guard(task, tmp_path):
    import gymnasium as gym
    from stable_baselines3 import PPO

    from agents.residual.envs import ResidualVecEnv
    from pbc_envs.sb3 import SB3VecEnvAdapter
    from pbc_envs.scenarios import TASK_IDS, scenario_kwargs

    wrapper = ResidualWrapper(make_env(task, "noisy"), scale=0.5, passivity_guard=True)
    model = PPO("MlpPolicy", wrapper, policy_kwargs={"net_arch": [16, 16]}, seed=1, device="cpu")
    agent = ResidualAgent.from_wrapper(model, wrapper, metadata={"algo": "ppo", "task": task})
    plain = ResidualAgent.from_wrapper(model, ResidualWrapper(make_env(task, "noisy"), scale=0.5))
    assert agent.passivity_guard and not plain.passivity_guard
    base, limits = wrapper.base_policy, wrapper.base_policy.action_limits
    dim = base.observation_dim

    obs, _ = wrapper.reset(seed=0)
    raw, executed = [], []
    for _ in range(40):
        raw.append(obs[:dim])
        residual, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = wrapper.step(residual)
        executed.append(info["executed_action"])
        assert not (terminated or truncated)
    raw, executed = np.stack(raw), np.stack(executed)
    # The agent on the same raw observations: one at a time and batched, the wrapper's executed actions.
    np.testing.assert_array_equal(np.stack([agent.predict(o, deterministic=True)[0] for o in raw]), executed)
    np.testing.assert_allclose(agent.predict(raw, deterministic=True)[0], executed, rtol=0, atol=1e-6)
    # On these and on random starts: the guarded actions never inject energy; the unguarded ones do somewhere.
    env = make_env(task, "noisy")
    probe = np.concatenate([raw, np.stack([env.reset(seed=s)[0] for s in range(32)])])
    guarded, base_actions = agent.predict(probe, deterministic=True)[0], base.predict(probe)[0]
    g = limits * base.passive_output(probe)  # ȳᵀΔu = gᵀ(a − a_PBC)
    assert np.all(energy(g, guarded.astype(np.float64) - base_actions) <= 1e-5 * np.linalg.norm(g, axis=-1))
    unguarded = plain.predict(probe, deterministic=True)[0]
    assert np.any(energy(g, unguarded.astype(np.float64) - base_actions) > 0)
    assert not np.array_equal(guarded, unguarded)

    # The vec-env: its executed actions are the agent's on its raw observations.
    native = gym.make_vec(
        TASK_IDS[task], num_envs=3, vectorization_mode="vector_entry_point", **scenario_kwargs(task, "noisy")
    )
    vec = ResidualVecEnv(SB3VecEnvAdapter(native), None, 0.5, True, "none", passivity_guard=True)
    vec.seed(5)
    observations = vec.reset()
    for _ in range(20):
        actions, _ = model.predict(observations, deterministic=True)
        expected = agent.predict(observations[:, :dim], deterministic=True)[0]
        observations, _, _, infos = vec.step(actions)
        np.testing.assert_allclose(np.stack([i["executed_action"] for i in infos]), expected, rtol=0, atol=1e-6)
    vec_agent = ResidualAgent.from_wrapper(model, vec)
    assert vec_agent.passivity_guard
    np.testing.assert_allclose(vec_agent.predict(raw, deterministic=True)[0], executed, rtol=0, atol=1e-6)

    # save → load keeps the flag (and an unguarded agent stays unguarded).
    loaded = load_agent(agent.save(tmp_path / "guarded"))
    assert isinstance(loaded, ResidualAgent) and loaded.passivity_guard
    np.testing.assert_array_equal(loaded.predict(raw, deterministic=True)[0], agent.predict(raw, deterministic=True)[0])
    plain.metadata = {"algo": "ppo", "task": task}
    assert not load_agent(plain.save(tmp_path / "plain")).passivity_guard


def test_guard_needs_a_base_with_a_passive_output():
    env = make_env("track")
    for base in (ZeroPolicy(), KanayamaTracker.for_env(env)):
        with pytest.raises(ValueError, match="passivity_guard"):
            ResidualWrapper(env, base, scale=1.0, passivity_guard=True)
    wrapper = ResidualWrapper(env, ZeroPolicy(), scale=1.0)  # unguarded: fine
    model = untrained_sac(wrapper)
    with pytest.raises(ValueError, match="passivity_guard"):
        ResidualAgent(model, ZeroPolicy(), 1.0, False, passivity_guard=True)
    with pytest.raises(NotImplementedError):
        KanayamaTracker.for_env(env).passive_output(env.reset(seed=0)[0])


def test_train_args_pass_the_guard_through():
    from agents.training.pbc_train import Args, make_training_env

    env = make_training_env(Args(task="stabilize", passivity_guard=True), seed=0)
    inner = env
    while not isinstance(inner, ResidualWrapper):
        inner = inner.env
    assert inner.passivity_guard
    with pytest.raises(ValueError, match="passivity_guard"):
        make_training_env(Args(task="stabilize", mode="pure", passivity_guard=True))
