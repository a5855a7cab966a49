"""The CBF-QP safety filter (baselines.safety_filter): exact where no barrier is at stake, collision-free where the
policy alone collides, along the plant's own integrator at a small step."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("osqp")

from baselines.safety_filter import SafetyFilter, SafetyGains, pair_barriers  # noqa: E402
from pbc_envs.dynamics import RobotParams, rk4_step  # noqa: E402

PARAMS = RobotParams()
LIMITS = np.array([100.0, 50.0])


def _go_to(states: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """A plain PD law on the mass centre (the nominal policy that drives the robots into each other)."""
    theta, v, omega = states[:, 2], states[:, 3], states[:, 4]
    error = goals - states[:, :2]
    forward = error[:, 0] * np.cos(theta) + error[:, 1] * np.sin(theta)
    heading = np.arctan2(error[:, 1], error[:, 0]) - theta
    heading = np.arctan2(np.sin(heading), np.cos(heading))
    u = np.stack([20.0 * forward - 30.0 * v, 30.0 * heading - 30.0 * omega], -1)
    return np.clip(u / LIMITS, -1.0, 1.0)


def _run(filtered: bool, states: np.ndarray, goals: np.ndarray, obstacles=(), steps: int = 2000, dt: float = 0.005):
    safety = SafetyFilter(radii=0.5, obstacles=obstacles, params=PARAMS, action_limits=LIMITS)
    closest = np.inf
    for _ in range(steps):
        action = _go_to(states, goals)
        if filtered:
            action = safety.filter(states, action)
        states = rk4_step(states, action * LIMITS, PARAMS, dt)
        closest = min(closest, float(np.min(pair_barriers(states, 0.5, obstacles))))
    return states, closest


def test_the_filter_keeps_the_policy_action_where_no_barrier_is_at_stake():
    safety = SafetyFilter(radii=0.5)
    states = np.array([[0.0, 0.0, 0.0, 0.0, 0.0], [10.0, 0.0, np.pi, 0.0, 0.0]])
    actions = np.array([[0.3, -0.2], [0.1, 0.4]])
    np.testing.assert_array_equal(safety.filter(states, actions), actions)
    assert not safety.last_active and safety.last_slack == 0.0


@pytest.mark.long
def test_two_robots_driven_at_each_other_collide_without_the_filter_and_not_with_it():
    # head-on, slightly offset so the filtered robots can pass each other
    states = np.array([[-3.0, 0.05, 0.0, 0.0, 0.0], [3.0, -0.05, np.pi, 0.0, 0.0]])
    goals = np.array([[3.0, 0.0], [-3.0, 0.0]])
    _, closest_alone = _run(False, states, goals)
    final, closest = _run(True, states, goals)
    assert closest_alone < 0  # the discs overlap
    assert closest >= -1e-6  # h = |Δp|² − (2ρ)² never below 0 (the margin δ is not spent)


@pytest.mark.long
def test_a_robot_driven_through_an_obstacle_goes_around_it():
    states = np.array([[-3.0, 0.02, 0.0, 0.0, 0.0]])
    obstacle = [(0.0, 0.0, 0.6)]
    _, closest_alone = _run(False, states, np.array([[3.0, 0.0]]), obstacle)
    _, closest = _run(True, states, np.array([[3.0, 0.0]]), obstacle)
    assert closest_alone < 0 <= closest + 1e-6


def test_the_barrier_conditions_are_affine_in_the_actions_as_derived():
    # ḧ from finite differences of h along the plant equals the constraint row times a plus its free term
    safety = SafetyFilter(radii=0.4, gains=SafetyGains(k1=1.0, k0=0.25, margin=0.0))
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-2, 2, (3, 2)), rng.uniform(-3, 3, 3), rng.normal(size=(3, 2))])
    actions = rng.uniform(-1, 1, (3, 2))
    A, b = safety.constraints(states)
    step = 1e-4

    def h(k: int) -> np.ndarray:  # h after k steps of the plant under the held actions
        return pair_barriers(rk4_step(states, actions * LIMITS, PARAMS, k * step) if k else states, 0.4)

    f = [h(k) for k in range(4)]
    first = (-3 * f[0] + 4 * f[1] - f[2]) / (2 * step)  # second-order one-sided differences
    second = (2 * f[0] - 5 * f[1] + 4 * f[2] - f[3]) / step**2
    condition = second + 1.0 * first + 0.25 * f[0]
    np.testing.assert_allclose(A @ actions.ravel() - b, condition, rtol=1e-3, atol=1e-2)


def test_bad_arguments_are_refused_by_name():
    with pytest.raises(ValueError, match="radii"):
        SafetyFilter(radii=-1.0)
    with pytest.raises(ValueError, match="obstacles"):
        SafetyFilter(radii=0.5, obstacles=[(0.0, 0.0, -1.0)])
    with pytest.raises(ValueError, match="SafetyGains.k1"):
        SafetyGains(k1=0.0)


@pytest.mark.long
def test_the_filtered_formation_pbc_never_collides_where_the_plain_one_does():
    """formation_v1's crossing layout (followers start on the far side of the leader): the paper follower law
    collides; behind the filter no step reports a collision."""
    from baselines import PBCFormation
    from pbc_envs import formation_v1

    def collisions(filtered: bool) -> int:
        env = formation_v1.parallel_env(mode="track", layout="crossing", dt=0.05, max_cycles=400)
        policy = PBCFormation.for_env(env, gains="paper")
        if filtered:
            policy = SafetyFilter.for_env(env, policy)
        observations, infos = env.reset(seed=0)
        count = 0
        while env.agents:
            observations, _, _, _, infos = env.step(policy.act(env.v0_observations(observations)))
            count += sum(info["collision"] for info in infos.values())
        return count

    assert collisions(filtered=False) > 0
    assert collisions(filtered=True) == 0


def test_for_env_needs_a_formation_v1_env():
    from pbc_envs import formation_v0

    with pytest.raises(TypeError, match="formation_v1"):
        SafetyFilter.for_env(formation_v0.parallel_env(), policy=None)
