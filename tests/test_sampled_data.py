"""Issue 18: the leader-state follower laws (energy balance along ``solve_ivp``; the position law converges in
the env), the follower observation that communicates the leader's acceleration, and the sampled-data PBC (no
storage rise at the env's time step)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test
from scipy.integrate import solve_ivp

from agents.residual.guard import combine
from baselines import PBCFormation, PBCStabilizer, PBCTracker, pbc_for_env
from baselines.kanayama import KanayamaTracker
from baselines.pbc_formation import LeaderPoseTrackingFollower, LeaderTrackingFollower
from baselines.pbc_position_follower import PositionTrackingGains
from baselines.sampled_data import predicted_storage
from pbc_envs import formation_v0, tasks
from pbc_envs.dynamics import RobotParams, vector_field
from pbc_envs.scenarios import make_env
from pbc_eval.harness import scenario_set

RISE = 1e-9


# --- the env's follower observation ---------------------------------------------------------------------------------


@pytest.mark.parametrize("mode, width", [("stabilize", 18), ("track", 30)])
def test_leader_state_observation_passes_the_parallel_api_test(mode, width):
    env = formation_v0.parallel_env(mode=mode, follower_observation="leader_state")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=50)
    assert [str(w.message) for w in caught] == []
    assert env.observation_space("follower_0").shape == (width,)
    assert formation_v0.parallel_env(mode=mode).observation_space("follower_0").shape == (width - 2,)


def test_leader_acceleration_is_the_plant_equation_under_the_last_input():
    env = formation_v0.parallel_env(mode="stabilize", follower_observation="leader_state", dt=0.01)
    obs, _ = env.reset(seed=3)
    assert np.all(formation_v0.leader_acceleration(obs["follower_0"]) == 0.0)  # at rest, no input yet
    action = np.array([0.4, -0.3], np.float32)
    obs, *_ = env.step({name: action for name in env.agents})
    params = env.nominal_params
    expected = vector_field(env.states[0], action * env.action_limits, params)[3:]
    np.testing.assert_allclose(formation_v0.leader_acceleration(obs["follower_1"]), expected, rtol=1e-6)
    _, leader_nu, _ = formation_v0.split_leader_block(obs["follower_1"])  # the leader block is still last
    np.testing.assert_allclose(leader_nu, env.states[0, 3:], rtol=1e-6)


def test_follower_observation_is_checked():
    with pytest.raises(ValueError, match="follower_observation must be one of"):
        formation_v0.parallel_env(follower_observation="leader_velocity")


def test_leader_tracking_refuses_an_env_without_the_leader_state():
    env = formation_v0.parallel_env(mode="stabilize")
    with pytest.raises(ValueError, match=r"follower_observation='leader_state'") as error:
        PBCFormation.for_env(env, follower_law="leader-tracking")
    assert "follower_observation='relative_pose'" in str(error.value)
    with pytest.raises(ValueError, match="follower_law must be one of"):
        PBCFormation.for_env(env, follower_law="tracking")


# --- the leader-state laws: dĤ_i/dt ≤ 0 for every leader motion ---


def _follower_observation(follower, leader, leader_acceleration, offset, phase):
    own = tasks.stabilize_observation(follower[None], np.array([phase]), 1.0)[0].astype(np.float64)
    own[:6] = [follower[0], follower[1], np.cos(follower[2]), np.sin(follower[2]), follower[3], follower[4]]
    block = formation_v0.leader_block(follower[None], leader, np.asarray(offset)[None])[0]
    return np.concatenate([own, leader_acceleration, block])


def _position_law_rate(law, obs):
    """−ȳᵀCȳ − k_p k_e |e|²/√(1 + |e|²/ρ²) (baselines.pbc_position_follower), from the observation."""
    output = law.output(obs[None])[0]
    q, _, target, _, _ = law._split(obs[None])
    error = q[0, :2] - target[0]
    g = law.gains
    squared = error @ error
    return -output @ g.damping_matrix @ output - g.position_weight * g.approach_rate * squared / np.sqrt(
        1 + squared / g.approach_radius**2
    )


def _pose_law_rate(law, obs):
    """−(ν_i − ν_L)ᵀC(ν_i − ν_L) (baselines.pbc_formation, leader-pose-tracking)."""
    output = law.output(obs[None])[0]
    return -output @ law.gains.damping_matrix @ output


@pytest.mark.parametrize("law_name", ["leader-tracking", "leader-pose-tracking"])
@pytest.mark.parametrize("gains", ["paper", "tuned"])
def test_leader_state_law_storage_never_rises_along_solve_ivp(law_name, gains):
    """Leader on the stabilizer, follower on a leader-state law, exact leader acceleration: the follower's Ĥ
    decreases along a tight solve_ivp trajectory and its rate is the law's balance pointwise (−ȳᵀCȳ for the pose
    tracker; −ȳᵀCȳ − k_p k_e eᵀσ(e) for the position law, whose error also goes to 0)."""
    params = RobotParams()
    leader_law = PBCStabilizer(params, gains=PBCStabilizer.preset(gains))
    if law_name == "leader-tracking":
        follower_law = LeaderTrackingFollower("stabilize", params, gains=PositionTrackingGains())
        expected_rate = _position_law_rate
    else:
        follower_law = LeaderPoseTrackingFollower("stabilize", params, gains=PBCTracker.preset(gains))
        expected_rate = _pose_law_rate
    offset = (-2.0, -2.0, 0.0)
    limits = np.inf

    def terms(t, z):
        leader, follower = z[:5], z[5:]
        leader_obs = np.concatenate(
            [leader[:2], np.cos(leader[2:3]), np.sin(leader[2:3]), leader[3:], [np.sin(t), np.cos(t)]]
        )
        u_leader = np.clip(leader_law.control(leader_obs[None])[0], -limits, limits)
        leader_rate = vector_field(leader, u_leader, params)
        obs = _follower_observation(follower, leader, leader_rate[3:], offset, t)
        u_follower = follower_law.control(obs[None])[0]
        return leader_rate, vector_field(follower, u_follower, params), obs

    def rhs(t, z):
        leader_rate, follower_rate, _ = terms(t, z)
        return np.concatenate([leader_rate, follower_rate])

    start = np.concatenate([formation_v0.PAPER_INITIAL_STATES["stabilize"]["leader"], (-2.0, 0.5, 0.3, 0.2, -0.1)])
    times = np.linspace(0.0, 20.0, 2001)
    solution = solve_ivp(rhs, (0.0, 20.0), start, t_eval=times, rtol=1e-10, atol=1e-10, method="DOP853")
    assert solution.success
    storages, rates = [], []
    for t, z in zip(solution.t, solution.y.T, strict=True):
        _, follower_rate, obs = terms(t, z)
        storages.append(follower_law.storage(obs[None])[0])
        rates.append(expected_rate(follower_law, obs))
    storages = np.asarray(storages)
    assert np.max(np.diff(storages)) <= RISE * (1 + storages[0])
    assert storages[-1] < 0.9 * storages[0]
    if law_name == "leader-tracking":  # converges: Ĥ_i and the formation error go to 0 while the leader moves
        follower, leader = solution.y[5:, -1], solution.y[:5, -1]
        assert np.hypot(*(follower[:2] - leader[:2] - np.asarray(offset)[:2])) < 1e-3
        assert storages[-1] < 1e-4 * storages[0]
    # dĤ/dt by finite differences of the dense trajectory equals −ȳᵀCȳ
    numeric = np.gradient(storages, times)
    np.testing.assert_allclose(numeric[5:-5], np.asarray(rates)[5:-5], atol=2e-3 * (1 + np.max(np.abs(rates))))


@pytest.mark.long
@pytest.mark.parametrize("seed", [None, 1])
def test_leader_tracking_formation_converges_in_the_env(seed):
    """The issue's goal in the env (dt = 0.01, paper offsets): worst formation error ≤ 0.05 m at 60 s from the paper
    scenario and from reset(seed=1) (1.35 m → 2.11 m with the paper's law), no failure; the paper's law beside it
    from the same start ends far off."""
    finals = {}
    for law in ("leader-tracking", "paper"):
        env = formation_v0.parallel_env(
            mode="stabilize",
            dt=0.01,
            max_cycles=6000,
            follower_observation=("leader_state" if law == "leader-tracking" else "relative_pose"),
        )
        policy = PBCFormation.for_env(env, follower_law=law)
        options = {"states": formation_v0.PAPER_INITIAL_STATES["stabilize"]} if seed is None else None
        obs, _ = env.reset(seed=0 if seed is None else seed, options=options)
        while env.agents:
            obs, _, terminations, _, _ = env.step(policy.act(obs))
            assert not any(terminations.values())
        finals[law] = float(env.formation_errors().max())
    assert finals["leader-tracking"] <= 0.05
    assert finals["paper"] > 0.5


# --- the sampled-data option ---


def _episode(env, policy, start, steps, sampled):
    options = None if start.initial_state is None else {"state": list(start.initial_state)}
    obs, _ = env.reset(seed=start.seed, options=options)
    storages, flagged, errors = [policy.storage_function(obs)], [], []
    for _ in range(steps):
        action, _ = policy.predict(obs)
        flagged.append(bool(sampled and policy.last_infeasible[0]))
        obs, _, terminated, truncated, info = env.step(action)
        storages.append(policy.storage_function(obs))
        errors.append(info["pose_error"] if "pose_error" in info else info["tracking_error"])
        assert not terminated
    rises = np.diff(storages) > RISE
    return rises, np.asarray(flagged), float(np.sqrt(np.mean(np.square(errors))))


@pytest.mark.parametrize("task", ["stabilize", "track"])
@pytest.mark.parametrize("gains", ["paper", "tuned"])
def test_sampled_data_storage_never_rises_where_the_search_succeeds(task, gains):
    """Nominal plant, dt = 0.05: no storage rise above 1e-9 at a step the search did not flag, fewer rises than
    the continuous-time law, and the RMSE within 10 % of it."""
    env = make_env(task, "nominal")
    continuous = pbc_for_env(env, gains)
    sampled = pbc_for_env(env, gains, sampled_data=True)
    starts = scenario_set(task, 3, seed=0)
    totals = {"continuous": 0, "sampled": 0}
    for start in starts:
        rises_c, _, rmse_c = _episode(env, continuous, start, 400, False)
        rises_s, flagged, rmse_s = _episode(env, sampled, start, 400, True)
        assert not np.any(rises_s & ~flagged)
        assert rmse_s <= 1.1 * rmse_c
        totals["continuous"] += int(rises_c.sum())
        totals["sampled"] += int(rises_s.sum())
    assert totals["continuous"] > 0 and totals["sampled"] < totals["continuous"]


def test_sampled_data_formation_tracking_storage_never_rises_where_the_search_succeeds():
    env = formation_v0.parallel_env(mode="track", max_cycles=300)
    policy = PBCFormation.for_env(env, sampled_data=True)
    obs, _ = env.reset(seed=0, options={"states": formation_v0.PAPER_INITIAL_STATES["track"]})
    previous = policy.storage(obs)
    while env.agents:
        actions = policy.act(obs)
        flagged = {"leader": policy.leader.last_infeasible[0]}
        flagged.update(zip(["follower_0", "follower_1"], policy.follower.last_infeasible, strict=True))
        obs, *_ = env.step(actions)
        current = policy.storage(obs)
        for name, value in current.items():
            assert flagged[name] or value - previous[name] <= RISE, name
        previous = current


def test_sampled_data_prediction_is_the_envs_next_observation():
    env = make_env("track", "nominal")
    policy = PBCTracker.for_env(env, sampled_data=True)
    obs, _ = env.reset(seed=5)
    for _ in range(30):
        action, _ = policy.predict(obs)
        predicted = policy.advance(
            obs[None].astype(np.float64), (action.astype(np.float64) * policy.action_limits)[None]
        )
        obs, *_ = env.step(action)
        np.testing.assert_allclose(predicted[0], obs, atol=2e-6)


def test_the_discrete_guard_never_lets_the_next_storage_exceed_the_base_actions():
    env = make_env("stabilize", "nominal")
    base = PBCStabilizer.for_env(env, sampled_data=True)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    for _ in range(50):
        batch = obs[None].astype(np.float64)
        base_action = base.predict(obs)[0]
        residual = rng.uniform(-1, 1, 2).astype(np.float32)
        from agents.residual.guard import base_terms

        action_base, terms = base_terms(base, obs, passivity_guard=True)
        executed = combine(action_base, residual, 0.5, True, terms, base.action_limits)
        guarded = predicted_storage(base, batch, executed[None].astype(np.float64))[0]
        reference = predicted_storage(base, batch, base_action[None].astype(np.float64))[0]
        assert guarded <= reference + 1e-12
        obs, *_ = env.step(executed)


def test_sampled_data_needs_a_prediction_and_a_period():
    env = make_env("track", "nominal")
    with pytest.raises(ValueError, match="KanayamaTracker has none"):
        KanayamaTracker.for_env(env, sampled_data=True)
    with pytest.raises(ValueError, match="needs the control period dt > 0"):
        PBCTracker(sampled_data=True)
