"""The avoiding leader (baselines.pbc_avoidance.AvoidanceLeader, ``PBCFormation.for_env(env, avoidance=True,
leader_avoidance=True)``): its storage along solve_ivp, an obstacle on its path in the env, refusals, defaults."""

import functools

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from baselines import PBCFormation
from baselines.pbc_avoidance import AvoidanceFollower, AvoidanceGains, AvoidanceLeader
from baselines.pbc_tracker import PBCTracker
from pbc_envs import dynamics, formation_v1

PARAMS = dynamics.RobotParams()
GAINS = AvoidanceGains()
RADIUS = formation_v1.body_radius(PARAMS)
# The straight line from the start to the origin (the stabilizing target) runs through this obstacle.
OBSTACLE = np.array([[-4.0, 0.0, 1.0]])
START = np.array([-9.0, 0.2, 0.0, 0.0, 0.0])


def _observation(state):
    """The stabilize observation in float64 (the env's is float32): [x, y, cos θ, sin θ, v, ω, sin wt, cos wt]."""
    x, y, theta, v, omega = state
    return np.array([[x, y, np.cos(theta), np.sin(theta), v, omega, 0.0, 1.0]])


def _integrate(law, seconds=40.0):
    def field(t, x):
        u = law.control(_observation(x))
        return dynamics.vector_field(x[None], u, PARAMS)[0]

    times = np.linspace(0.0, seconds, int(seconds * 50) + 1)
    solution = solve_ivp(field, (0.0, seconds), START, "DOP853", t_eval=times, rtol=1e-10, atol=1e-10)
    states = solution.y.T
    clearance = np.hypot(*(states[:, :2] - OBSTACLE[0, :2]).T) - OBSTACLE[0, 2] - RADIUS
    return solution, states, clearance


def test_resting_target_storage_never_rises_and_the_leader_goes_around_what_the_plain_point_law_hits():
    plain = AvoidanceLeader("stabilize", np.zeros((0, 3)), RADIUS, PARAMS, gains=GAINS)  # no obstacle: no barrier
    _, _, clearance = _integrate(plain)
    assert clearance[0] > 0 and clearance.min() < 0  # straight at the origin, through the obstacle
    law = AvoidanceLeader("stabilize", OBSTACLE, RADIUS, PARAMS, gains=GAINS)
    solution, states, clearance = _integrate(law)
    assert solution.success
    storages = np.array([law.storage(_observation(x))[0] for x in states])
    assert np.max(np.diff(storages)) <= 1e-9 * storages[0]  # static obstacle, target at rest: Ĥ_L is a storage
    assert 0 < clearance.min() < GAINS.detection_distance  # the barrier did the work
    assert np.hypot(*states[-1, :2]) < 0.5  # and the leader still reaches its target


def _track_kwargs(obstacle_time):
    """formation_v1 track (paper layout, nominal, dt = 0.05, 30 s) with one obstacle on the reference at
    ``obstacle_time`` s."""
    centre = formation_v1.parallel_env(mode="track", layout="paper").reference(obstacle_time).pose[:2]
    return {
        "mode": "track",
        "layout": "paper",
        "dt": 0.05,
        "max_cycles": 600,
        "follower_observation": "leader_state",
        "obstacles": [(float(centre[0]), float(centre[1]), 0.5)],
    }


def test_in_the_env_the_avoiding_leader_keeps_clear_of_an_obstacle_on_its_path_where_the_plain_leader_hits_it():
    from agents.formation.followers import formation_episodes

    kwargs, seeds = _track_kwargs(15.0), [0, 1, 2]
    before = formation_episodes(None, kwargs, seeds, "tuned", version="v1", avoidance=True)
    assert all(steps > 0 for steps in before["leader_obstacle_steps"])  # the tuned tracker drives through it
    after = formation_episodes(None, kwargs, seeds, "tuned", version="v1", avoidance=True, leader_avoidance=True)
    assert after["leader_obstacle_steps"] == [0, 0, 0]
    assert not any(after["collided"]) and after["failures"] == 0  # nor does any follower touch anything
    assert max(after["leader_error"]) < 2.0  # it goes around and comes back to its reference


def test_the_single_env_leader_reads_the_env_obstacles_and_vector_rows_are_per_formation():
    env = formation_v1.parallel_env(mode="track", layout="obstacle-field", follower_observation="leader_state")
    observations, _ = env.reset(seed=3)
    policy = PBCFormation.for_env(env, gains="tuned", avoidance=True, leader_avoidance=True)
    assert isinstance(policy.leader, AvoidanceLeader) and isinstance(policy.follower, AvoidanceFollower)
    assert policy.leader.radius == pytest.approx(float(env.robot_radii[0]))
    np.testing.assert_array_equal(policy.leader.obstacle_rows(1)[0], env.obstacle_array)
    env.reset(seed=4)  # seeded obstacles are redrawn: the leader reads the new ones
    np.testing.assert_array_equal(policy.leader.obstacle_rows(1)[0], env.obstacle_array)
    actions = policy.act(observations)
    assert actions["leader"].shape == (2,) and np.all(np.abs(actions["leader"]) <= 1)
    # (N, k, 3): one obstacle set per observation row, as a vector env's formations
    rows = np.stack([env.obstacle_array, env.obstacle_array + [1.0, 0.0, 0.0]])
    law = AvoidanceLeader("track", functools.partial(getattr, type("E", (), {"obstacles": rows}), "obstacles"), 1.0)
    assert law.obstacle_rows(2).shape == rows.shape
    with pytest.raises(ValueError, match="AvoidanceLeader.obstacles"):
        law.obstacle_rows(3)


def test_refusals_name_their_argument():
    env = formation_v1.parallel_env(mode="track", follower_observation="leader_state")
    with pytest.raises(ValueError, match="leader_avoidance=True needs avoidance=True"):
        PBCFormation.for_env(env, leader_avoidance=True)
    with pytest.raises(TypeError, match="leader_avoidance must be a bool"):
        PBCFormation.for_env(env, avoidance=True, leader_avoidance="yes")
    with pytest.raises(ValueError, match="mode"):
        AvoidanceLeader("hover", OBSTACLE, RADIUS)
    with pytest.raises(ValueError, match="radius"):
        AvoidanceLeader("track", OBSTACLE, 0.0)
    with pytest.raises(ValueError, match="obstacles"):
        AvoidanceLeader("track", [[0.0, 0.0]], RADIUS)
    from agents.formation.followers import formation_episodes

    with pytest.raises(ValueError, match="leader_avoidance=True needs avoidance=True"):
        formation_episodes(None, {"mode": "track"}, [0], "tuned", version="v1", leader_avoidance=True)
    from experiments import avoidance

    with pytest.raises(SystemExit, match="--leader-avoidance"):
        avoidance.check(avoidance.Args(leader_avoidance=True))  # both laws by default: refused


def test_off_by_default_the_leader_is_its_pbc_and_the_experiment_rows_are_as_shipped():
    env = formation_v1.parallel_env(mode="track", follower_observation="leader_state")
    policy = PBCFormation.for_env(env, gains="tuned", avoidance=True)
    assert type(policy.leader) is PBCTracker
    off = PBCFormation.for_env(env, gains="tuned", avoidance=True, leader_avoidance=False)
    observations, _ = env.reset(seed=0)
    for name, action in policy.act(observations).items():
        np.testing.assert_array_equal(action, off.act(observations)[name])
    from experiments import avoidance

    kwargs = avoidance.env_kwargs("track", "narrow-passage", "nominal", 0.05, 2.0)
    shipped = avoidance.configuration(kwargs, "avoidance", 2, GAINS)
    assert "leader_error" not in shipped and "leader_error" not in avoidance.summarize(shipped)
    before = avoidance.configuration(kwargs, "avoidance", 2, GAINS, "pbc")
    assert {key: before[key] for key in shipped} == shipped and len(before["leader_error"]) == 2


def test_in_the_vector_env_each_formation_leader_avoids_its_own_obstacles():
    """All starts batched (one leader ``predict`` per step, each row with its formation's seeded obstacles) count
    what each start run alone counts."""
    from agents.formation.followers import formation_episodes

    kwargs = {"mode": "track", "layout": "obstacle-field", "dt": 0.05, "max_cycles": 200}
    kwargs["follower_observation"] = "leader_state"
    seeds = [5, 6, 7]
    batched = formation_episodes(None, kwargs, seeds, "tuned", version="v1", avoidance=True, leader_avoidance=True)
    for k, seed in enumerate(seeds):
        alone = formation_episodes(None, kwargs, [seed], "tuned", version="v1", avoidance=True, leader_avoidance=True)
        for key in ("leader_obstacle_steps", "collision_steps", "leader_error", "mean_formation_error"):
            assert alone[key][0] == pytest.approx(batched[key][k], rel=1e-9, abs=1e-12), (seed, key)
