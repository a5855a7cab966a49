"""The paper's PBC laws: PDE (14), the energy balance of Theorem 1 and the policy protocol."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import pbc_envs  # noqa: F401 - registers the envs
from baselines import PBCStabilizer, PBCTracker, StabilizerGains, TrackerGains
from baselines.pbc_stabilizer import stabilizer_input, stabilizer_storage, stabilizer_terms
from baselines.pbc_tracker import tracker_input, tracker_storage, tracking_coordinates
from pbc_envs import dynamics
from pbc_envs.dynamics import RobotParams
from pbc_envs.references import CircleReference, LineReference

PARAMS = RobotParams()
SQRT_M = np.sqrt([PARAMS.mass_tilde, PARAMS.inertia_tilde])
STEP = 1e-6


def stabilizer_psi(q, t, gains):
    w = gains.gamma_frequency
    return stabilizer_terms(q, np.zeros(q.shape[:-1] + (2,)), np.sin(w * t), np.cos(w * t), gains, PARAMS)[2]


@pytest.mark.parametrize("gains", [StabilizerGains(), StabilizerGains(gamma_amplitude=2.5, gamma_frequency=0.7)])
def test_stabilizer_psi_solves_pde_14(gains):
    rng = np.random.default_rng(0)
    w = gains.gamma_frequency
    for _ in range(20):
        q, t = rng.normal(size=3) * 2, rng.uniform(0, 20)
        gamma, _, psi, jacobian = stabilizer_terms(
            q[None], np.zeros((1, 2)), np.sin(w * t), np.cos(w * t), gains, PARAMS
        )
        psi_t = (stabilizer_psi(q[None], t + STEP, gains) - stabilizer_psi(q[None], t - STEP, gains)) / (2 * STEP)
        flow = dynamics.kinematic_matrix(q[2], PARAMS.d) @ (gamma[0] / SQRT_M)  # J12 M^{-1/2} γ
        np.testing.assert_allclose(jacobian[0] @ flow - psi_t[0], 0.0, atol=1e-6)
        # The analytic Jacobian is the derivative of Ψ.
        numeric = np.stack(
            [
                (stabilizer_psi((q + STEP * e)[None], t, gains) - stabilizer_psi((q - STEP * e)[None], t, gains))[0]
                / (2 * STEP)
                for e in np.eye(3)
            ],
            axis=-1,
        )
        np.testing.assert_allclose(jacobian[0], numeric, atol=1e-6)


@pytest.mark.parametrize("reference", [CircleReference(), LineReference(theta0=0.4)], ids=["circle", "line"])
def test_tracker_psi_solves_pde_14(reference):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, t = rng.normal(size=3) * 2, rng.uniform(0, 20)
        sample = reference(t)
        psi_t = (
            tracking_coordinates(q[None], reference(t + STEP).pose[None])[0]
            - tracking_coordinates(q[None], reference(t - STEP).pose[None])[0]
        ) / (2 * STEP)
        _, jacobian = tracking_coordinates(q[None], sample.pose[None])
        # γ = −M^{1/2} ν_d, so J12 M^{-1/2} γ = −J12 ν_d.
        flow = -dynamics.kinematic_matrix(q[2], PARAMS.d) @ sample.velocity
        np.testing.assert_allclose(jacobian[0] @ flow - psi_t, 0.0, atol=1e-6)
        numeric = np.stack(
            [
                (
                    tracking_coordinates((q + STEP * e)[None], sample.pose[None])[0]
                    - tracking_coordinates((q - STEP * e)[None], sample.pose[None])[0]
                )[0]
                / (2 * STEP)
                for e in np.eye(3)
            ],
            axis=-1,
        )
        np.testing.assert_allclose(jacobian[0], numeric, atol=1e-6)
        # Ψ is 2π-periodic in θ: a heading error of 2π is no error.
        shifted = q + np.array([0.0, 0.0, 2 * np.pi])
        np.testing.assert_allclose(
            tracking_coordinates(shifted[None], sample.pose[None])[0],
            tracking_coordinates(q[None], sample.pose[None])[0],
            atol=1e-12,
        )


class StabilizerLoop:
    gains = StabilizerGains()
    damping = np.diag([1.0, 5.0])

    def inputs(self, state, t):
        w = self.gains.gamma_frequency
        return stabilizer_input(state[None, :3], state[None, 3:], np.sin(w * t), np.cos(w * t), self.gains, PARAMS)[0]

    def storage(self, state, t):
        w = self.gains.gamma_frequency
        return stabilizer_storage(state[None, :3], state[None, 3:], np.sin(w * t), np.cos(w * t), self.gains, PARAMS)[0]

    def output(self, state, t):
        w = self.gains.gamma_frequency
        gamma = np.array([self.gains.gamma_amplitude * np.sin(state[2]) * np.sin(w * t), 0.0])
        return state[3:] + gamma / SQRT_M


class TrackerLoop:
    gains = TrackerGains()
    damping = np.diag([1.0, 5.0])
    reference = CircleReference()

    def inputs(self, state, t):
        s = self.reference(t)
        return tracker_input(
            state[None, :3], state[None, 3:], s.pose[None], s.velocity[None], s.acceleration[None], self.gains, PARAMS
        )[0]

    def storage(self, state, t):
        s = self.reference(t)
        return tracker_storage(state[None, :3], state[None, 3:], s.pose[None], s.velocity[None], self.gains, PARAMS)[0]

    def output(self, state, t):
        return state[3:] - self.reference(t).velocity


def tuned(loop, law):
    """The loop with the law's tuned preset: the search keeps K > 0 and C ≻ 0, so Theorem 1 still holds."""
    loop.gains = law.preset("tuned")
    loop.damping = loop.gains.damping_matrix
    return loop


@pytest.mark.parametrize(
    "loop",
    [StabilizerLoop(), TrackerLoop(), tuned(StabilizerLoop(), PBCStabilizer), tuned(TrackerLoop(), PBCTracker)],
    ids=["stabilizer", "tracker", "stabilizer-tuned", "tracker-tuned"],
)
def test_continuous_closed_loop_dissipates_exactly(loop):
    rng = np.random.default_rng(2)
    # Pointwise: dĤ/dt along the closed-loop vector field equals −ȳᵀCȳ.
    for _ in range(10):
        state, t = rng.normal(size=5), rng.uniform(0, 30)
        field = dynamics.vector_field(state, loop.inputs(state, t), PARAMS)
        rate = (loop.storage(state + STEP * field, t + STEP) - loop.storage(state - STEP * field, t - STEP)) / (
            2 * STEP
        )
        y = loop.output(state, t)
        assert rate == pytest.approx(-y @ loop.damping @ y, rel=1e-5, abs=1e-7)
    # Along a trajectory integrated tightly, Ĥ never increases beyond integration tolerance.
    solution = solve_ivp(
        lambda t, s: dynamics.vector_field(s, loop.inputs(s, t), PARAMS),
        (0.0, 30.0),
        [1.0, 1.0, np.pi / 4, 0.0, 0.0],
        method="DOP853",
        rtol=1e-10,
        atol=1e-12,
        t_eval=np.linspace(0, 30, 3001),
    )
    storage = np.array([loop.storage(s, t) for s, t in zip(solution.y.T, solution.t, strict=True)])
    assert np.max(np.diff(storage)) <= 1e-8
    assert storage[-1] < storage[0]


def rollout_storage(env_id, state, dt, seconds, policy_class):
    env = gym.make(env_id, dt=dt, max_episode_steps=int(round(seconds / dt)))
    obs, _ = env.reset(seed=0, options={"state": state})
    policy = policy_class.for_env(env)
    storage, saturated = [policy.storage_function(obs)], 0
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = policy.predict(obs, deterministic=True)
        saturated += bool(np.any(np.abs(action) >= 1.0))
        obs, _, terminated, truncated, info = env.step(action)
        storage.append(policy.storage_function(obs))
    assert not terminated
    return np.array(storage), info, saturated


def test_stabilizer_storage_never_rises_in_env_at_dt_001():
    storage, info, saturated = rollout_storage(
        "pbc_envs/DiffDriveStabilize-v2", [1.0, 1.0, np.pi / 4, 0, 0], 0.01, 60.0, PBCStabilizer
    )
    assert np.max(np.diff(storage)) <= 1e-5
    assert saturated == 0
    # Fig. 2 scenario: slow but real progress toward the origin (measured: |p| 1.41 → 0.61 m at 60 s).
    assert np.hypot(*info["state"][:2]) < 0.7


def test_tracker_storage_in_env_is_a_sampled_data_effect():
    # Under zero-order hold the tracker's Ĥ can rise per step by O(dt^3): ≈4e-4 at dt = 0.01 (the feedforward
    # M ν̇_d changes within a step), ≈4e-6 at dt = 0.0025. The continuous-time loop dissipates exactly (above).
    coarse, _, _ = rollout_storage("pbc_envs/DiffDriveTrack-v2", [0.0, 0.0, 0.0, 0, 0], 0.01, 20.0, PBCTracker)
    fine, info, saturated = rollout_storage(
        "pbc_envs/DiffDriveTrack-v2", [0.0, 0.0, 0.0, 0, 0], 0.0025, 20.0, PBCTracker
    )
    assert np.max(np.diff(fine)) <= 1e-5
    assert np.max(np.diff(coarse)) > 10 * np.max(np.diff(fine))
    assert saturated == 0
    assert fine[-1] < 0.2 * fine[0]  # measured: 9.07 → 1.18 over 20 s


def test_tracker_reaches_the_circle_in_the_paper_scenario():
    storage, info, saturated = rollout_storage(
        "pbc_envs/DiffDriveTrack-v2", [0.0, 0.0, 0.0, 0, 0], 0.05, 60.0, PBCTracker
    )
    assert saturated == 0
    # Measured: 1.0 m → 0.18 m position error at 60 s with the paper's gains.
    assert info["tracking_error"] < 0.25
    assert abs(info["heading_error"]) < 0.3


@pytest.mark.parametrize(
    ("env_id", "policy_class"),
    [("pbc_envs/DiffDriveStabilize-v2", PBCStabilizer), ("pbc_envs/DiffDriveTrack-v2", PBCTracker)],
)
def test_policy_protocol_and_batches(env_id, policy_class):
    env = gym.make(env_id)
    policy = policy_class.for_env(env)
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(16)])
    batch, state = policy.predict(observations, deterministic=True)
    assert state is None and batch.shape == (16, 2) and batch.dtype == np.float32
    rows = np.stack([policy.predict(obs, deterministic=True)[0] for obs in observations])
    np.testing.assert_array_equal(batch, rows)
    assert isinstance(policy.storage_function(observations[0]), float)
    assert policy.storage_function(observations).shape == (16,)
    assert env.action_space.contains(batch[0])


def test_for_env_reads_nominal_params_and_limits():
    nominal = RobotParams(m=2.0)
    env = gym.make(
        "pbc_envs/DiffDriveStabilize-v2", nominal_params=nominal, action_limits=(40.0, 20.0), phase_frequency=0.5
    )
    policy = PBCStabilizer.for_env(env)
    assert policy.params is nominal
    np.testing.assert_array_equal(policy.action_limits, [40.0, 20.0])
    assert policy.gains.gamma_frequency == 0.5


def test_invalid_gains():
    with pytest.raises(ValueError, match="gamma_frequency"):
        StabilizerGains(gamma_frequency=0.0)
    with pytest.raises(ValueError, match="damping_gain"):
        TrackerGains(damping_gain=(1.0, -1.0))
    with pytest.raises(ValueError, match="position_weight"):
        TrackerGains(position_weight=np.nan)


def test_policy_rejects_observations_of_another_task():
    stabilizer = PBCStabilizer.for_env(gym.make("pbc_envs/DiffDriveStabilize-v2"))
    track_obs, _ = gym.make("pbc_envs/DiffDriveTrack-v2").reset(seed=0)
    with pytest.raises(ValueError, match=r"expects observations of shape \(8,\)"):
        stabilizer.predict(track_obs)
    with pytest.raises(ValueError, match=r"\(N, 20\)"):
        PBCTracker.for_env(gym.make("pbc_envs/DiffDriveTrack-v2")).storage_function(np.zeros((3, 8)))


def test_for_env_refuses_a_phase_frequency_the_env_does_not_observe():
    env = gym.make("pbc_envs/DiffDriveStabilize-v2", phase_frequency=0.5)
    assert PBCStabilizer.for_env(env, StabilizerGains(gamma_amplitude=2.0)).gains.gamma_frequency == 0.5
    with pytest.raises(ValueError, match="phase_frequency"):
        PBCStabilizer.for_env(env, StabilizerGains(gamma_frequency=3.0))
