"""formation_v1 (pbc_envs.formation_v1): formation_v0 plus robot bodies, obstacles, sensing and layouts."""

import math
import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from pbc_envs import RobotParams, formation_v0, formation_v1
from pbc_envs.scenarios import scenario_kwargs

LAYOUT_MODES = [
    (mode, layout)
    for layout in formation_v1.LAYOUTS
    for mode in formation_v0.MODES
    if not (layout == "narrow-passage" and mode == "stabilize")
]
AT_REST = (0.0, 0.0)


def _states(**positions):
    """options['states'] with every robot at rest, heading given or 0: name -> (x, y[, θ])."""
    return {name: (*xy[:2], xy[2] if len(xy) > 2 else 0.0, *AT_REST) for name, xy in positions.items()}


def _random_actions(env, rng):
    return {name: rng.uniform(-1, 1, 2).astype(np.float32) for name in env.agents}


@pytest.mark.parametrize(("mode", "layout"), LAYOUT_MODES)
def test_parallel_api(mode, layout):
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        parallel_api_test(formation_v1.parallel_env(mode=mode, layout=layout), num_cycles=100)
    assert [str(w.message) for w in record] == []


def test_registry_metadata_and_aec():
    from pettingzoo.env_registry.registration import aec_registry, parallel_registry

    assert "pbc_envs/Formation-v1" in parallel_registry and "pbc_envs/Formation-v1" in aec_registry
    env = formation_v1.parallel_env()
    assert env.metadata["name"] == "formation_v1"
    assert formation_v0.parallel_env().metadata["name"] == "formation_v0"
    aec = formation_v1.env(layout="obstacle-field")
    aec.reset(seed=0)
    assert aec.observation_space("follower_0").shape == aec.observe("follower_0").shape


@pytest.mark.parametrize(("mode", "layout"), LAYOUT_MODES)
def test_seeded_episodes_repeat(mode, layout):
    runs = []
    for _ in range(2):
        env = formation_v1.parallel_env(mode=mode, layout=layout)
        rng = np.random.default_rng(3)
        obs, _ = env.reset(seed=11)
        trace = [env.obstacle_array.copy(), *obs.values()]
        for _ in range(40):
            obs, rewards, *_ = env.step(_random_actions(env, rng))
            trace += [*obs.values(), np.array(list(rewards.values()))]
        runs.append(trace)
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("mode", formation_v0.MODES)
@pytest.mark.parametrize("follower_observation", formation_v0.FOLLOWER_OBSERVATIONS)
def test_v1_is_v0_plus_bodies(mode, follower_observation):
    # Without obstacles and with tiny bodies, v1's paper layout is v0 step for step: the same starts (nothing is
    # redrawn), rewards and infos, and every follower observation is v0's with the sensing block inserted.
    kwargs = {"mode": mode, "follower_observation": follower_observation}
    v0 = formation_v0.parallel_env(**kwargs)
    v1 = formation_v1.parallel_env(layout="paper", robot_radius=1e-6, obstacles=(), **kwargs)
    rng = np.random.default_rng(0)
    obs0, info0 = v0.reset(seed=4)
    obs1, info1 = v1.reset(seed=4)
    own, width = v1.observation_space("leader").shape[0], v1.sensing_dim
    for step in range(200):
        for name in v0.agents:
            if name == formation_v0.LEADER:
                np.testing.assert_array_equal(obs1[name], obs0[name])
            else:
                np.testing.assert_array_equal(obs1[name][:own], obs0[name][:own])
                np.testing.assert_array_equal(obs1[name][own + width :], obs0[name][own:])
            np.testing.assert_array_equal(v1.v0_observations(obs1)[name], obs0[name])
            np.testing.assert_array_equal(info1[name]["state"], info0[name]["state"])
        if not v0.agents:
            break
        actions = _random_actions(v0, rng)
        obs0, rew0, term0, trunc0, info0 = v0.step(actions)
        obs1, rew1, term1, trunc1, info1 = v1.step(actions)
        assert rew1 == rew0 and term1 == term0 and trunc1 == trunc0, step
        assert not any(info["collision"] for info in info1.values())


def test_robot_collision_and_exact_gap():
    env = formation_v1.parallel_env(robot_radius=0.5, obstacles=(), collision_cost=1.0)
    free = formation_v1.parallel_env(robot_radius=0.5, obstacles=(), collision_cost=0.0)
    overlapping = _states(leader=(0.0, 0.0), follower_0=(0.8, 0.0), follower_1=(5.0, 5.0))
    zero = {name: np.zeros(2, np.float32) for name in env.possible_agents}
    for env_ in (env, free):
        _, infos = env_.reset(seed=0, options={"states": overlapping})
    assert infos["leader"]["collision"] and infos["follower_0"]["collision"]
    assert infos["follower_0"]["min_clearance"] == pytest.approx(0.8 - 1.0)
    assert not infos["follower_1"]["collision"]
    assert infos["follower_1"]["min_clearance"] == pytest.approx(math.hypot(4.2, 5.0) - 1.0)
    # At rest under zero input the robots stay put: the penalty is exactly collision_cost for the colliding robots.
    _, rewards, *_, infos = env.step(zero)
    _, free_rewards, *_ = free.step(zero)
    assert infos["follower_0"]["collision"] and infos["follower_0"]["min_clearance"] == pytest.approx(-0.2)
    assert rewards["leader"] == pytest.approx(free_rewards["leader"] - 1.0)
    assert rewards["follower_0"] == pytest.approx(free_rewards["follower_0"] - 1.0)
    assert rewards["follower_1"] == free_rewards["follower_1"]
    assert all(-1.0 <= reward <= 1.0 for reward in rewards.values())
    _, infos = env.reset(seed=0, options={"states": _states(leader=(0, 0), follower_0=(1.7, 0), follower_1=(5, 5))})
    assert not infos["follower_0"]["collision"]
    assert infos["follower_0"]["min_clearance"] == pytest.approx(0.7)


def test_obstacle_contact_and_exact_gap():
    env = formation_v1.parallel_env(robot_radius=0.5, obstacles=[(3.0, 0.0, 1.0)])
    far = {"leader": (-6.0, -6.0), "follower_1": (6.0, -6.0)}
    _, infos = env.reset(seed=0, options={"states": _states(follower_0=(1.6, 0.0), **far)})
    assert infos["follower_0"]["collision"] and infos["follower_0"]["min_clearance"] == pytest.approx(-0.1)
    _, infos = env.reset(seed=0, options={"states": _states(follower_0=(1.0, 0.0), **far)})
    assert not infos["follower_0"]["collision"] and infos["follower_0"]["min_clearance"] == pytest.approx(0.5)


def test_sensing_block_nearest_first_padded_and_masked():
    env = formation_v1.parallel_env(
        robot_radius=0.5,
        obstacles=[(9.0, 9.0, 0.5), (0.0, 2.0, 0.5)],
        sensing_radius=3.0,
        max_neighbours=2,
        max_obstacles=3,
    )
    states = _states(follower_0=(0.0, 0.0, math.pi / 2), leader=(2.0, 0.0), follower_1=(0.0, -3.0))
    obs, _ = env.reset(seed=0, options={"states": states})
    own = env.observation_space("leader").shape[0]
    block = obs["follower_0"][own : own + env.sensing_dim].reshape(-1, formation_v1.SENSING_ROW_DIM)
    # Body frame of a robot heading +y: world (dx, dy) -> (dy, −dx).
    expected = [
        [0.0, -2.0, 1.0, 1.0],  # the leader, 2 m to the right: clearance 2 − 1
        [-3.0, 0.0, 2.0, 1.0],  # follower_1, 3 m behind
        [2.0, 0.0, 1.0, 1.0],  # the near obstacle, 2 m ahead
        [0.0, 0.0, 0.0, 0.0],  # the far one: beyond sensing_radius
        [0.0, 0.0, 0.0, 0.0],  # padding (only two obstacles)
    ]
    np.testing.assert_allclose(block, expected, atol=1e-6)
    assert env.sensing_dim == 4 * (2 + 3)
    assert env.observation_space("follower_0").contains(obs["follower_0"])


def test_sensing_radius_hides_far_neighbours():
    env = formation_v1.parallel_env(robot_radius=0.5, obstacles=(), sensing_radius=1.0, max_neighbours=1)
    states = _states(leader=(0.0, 0.0), follower_0=(1.8, 0.0), follower_1=(-6.0, 0.0))
    obs, _ = env.reset(seed=0, options={"states": states})
    own = env.observation_space("leader").shape[0]
    np.testing.assert_allclose(obs["follower_0"][own : own + 4], [-1.8, 0.0, 0.8, 1.0], atol=1e-6)
    np.testing.assert_array_equal(obs["follower_1"][own : own + 4], np.zeros(4))


@pytest.mark.parametrize("mode", formation_v0.MODES)
def test_obstacle_field_never_overlaps_a_start(mode):
    env = formation_v1.parallel_env(mode=mode, layout="obstacle-field")
    layouts = set()
    for seed in range(50):
        env.reset(seed=seed)
        obstacles = env.obstacle_array
        assert obstacles.shape == (formation_v1.FIELD_OBSTACLES, 3)
        _, robots, _, to_obstacles = formation_v1.clearances(env.states[:, :2], env.robot_radii, obstacles)
        assert to_obstacles.min() > 0.0 and robots.min() >= 0.0
        _, between, _, _ = formation_v1.clearances(obstacles[:, :2], obstacles[:, 2], np.zeros((0, 3)))
        assert between.min() > 0.0
        assert (np.abs(obstacles[:, :2]).max(axis=1) + obstacles[:, 2]).max() <= env.config.arena_size
        layouts.add(obstacles.tobytes())
    assert len(layouts) == 50


@pytest.mark.parametrize(("mode", "layout"), LAYOUT_MODES)
def test_random_starts_never_overlap(mode, layout):
    env = formation_v1.parallel_env(mode=mode, layout=layout)
    for seed in range(20):
        _, infos = env.reset(seed=seed)
        assert not any(info["collision"] for info in infos.values())


def test_crossing_starts_on_the_far_side():
    env = formation_v1.parallel_env(mode="track", layout="crossing", init_position_range=0.0, init_heading_range=0.0)
    env.reset(seed=0)
    np.testing.assert_allclose(env.states[1:, :2], env.states[0, :2] - env.offsets[:, :2])


def test_narrow_passage_is_narrower_than_the_formation():
    env = formation_v1.parallel_env(mode="track", layout="narrow-passage")
    (_, upper, rho), (_, lower, _) = env.obstacle_array
    gap = (upper - rho) - (lower + rho)
    radius = env.robot_radii.max()
    width = np.ptp(np.concatenate([[0.0], env.offsets[:, 1]])) + 2 * radius  # across the path (the line is along x)
    assert 2 * radius < gap < width
    assert env.leader_target(0)[1] == 0.0 and lower < 0.0 < upper  # the leader's line runs through the gap


@pytest.mark.parametrize(("mode", "layout"), LAYOUT_MODES)
def test_no_start_leaves_the_arena(mode, layout):
    # every robot's disc inside the arena at reset (|x|, |y| + R <= arena_size), 200 seeds per layout
    env = formation_v1.parallel_env(mode=mode, layout=layout)
    for seed in range(200):
        env.reset(seed=seed)
        reach = np.abs(env.states[:, :2]).max(axis=1) + env.robot_radii
        assert reach.max() <= env.config.arena_size, (seed, env.states[:, :2])


def test_given_starts_may_leave_the_arena():
    env = formation_v1.parallel_env(mode="track", layout="paper")
    env.reset(seed=0, options={"states": _states(follower_0=(-9.5, 0.0))})
    assert env.states[1, 0] == -9.5


def test_narrow_passage_default_episode_ends_before_a_target_nears_the_edge():
    dt = 0.05
    env = formation_v1.parallel_env(mode="track", layout="narrow-passage", dt=dt)
    assert env.max_cycles == round(formation_v1.PASSAGE_SECONDS / dt) == 440
    # on the line, the last step's targets lie more than a robot radius inside the arena
    leader = env.leader_target(env.max_cycles)
    assert np.abs(leader[:2] + env.offsets[:, :2]).max() < env.config.arena_size - env.robot_radii.max()
    assert formation_v1.parallel_env(mode="track", layout="narrow-passage", dt=0.01).max_cycles == 2200
    assert formation_v1.parallel_env(mode="track", layout="narrow-passage", max_cycles=50).max_cycles == 50
    assert formation_v1.parallel_env(mode="track", layout="narrow-passage", episode_seconds=30).max_cycles == 600
    assert formation_v1.parallel_env(mode="track", layout="paper").max_cycles == 1200  # the other layouts: 60 s


@pytest.mark.parametrize("seed", [0, 1, 2, 12])
def test_narrow_passage_with_the_tuned_leader_ends_by_truncation(seed):
    from baselines import PBCFormation

    env = formation_v1.parallel_env(mode="track", layout="narrow-passage", follower_observation="leader_state")
    policy = PBCFormation.for_env(env, gains="tuned", avoidance=True)
    observations, _ = env.reset(seed=seed)
    steps = 0
    while env.agents:
        observations, _, terminations, truncations, infos = env.step(policy.act(observations))
        steps += 1
    assert steps == env.max_cycles
    assert all(truncations.values()) and not any(terminations.values())
    assert not any(info["target_out_of_arena"] or info["out_of_arena"] for info in infos.values())


def test_heterogeneous_robots_follow_their_own_plants():
    # From rest with u2 = 0 the plant is v̇ = u1 / m̃: after one period v = u1 dt / m̃, robot by robot.
    params = RobotParams()
    robot_params = [params, params.scaled(m=2.0, J=0.5), params.scaled(l=0.5)]
    env = formation_v1.parallel_env(robot_params=robot_params, obstacles=())
    states = _states(leader=(0.0, 0.0), follower_0=(5.0, 0.0), follower_1=(-5.0, 0.0))
    env.reset(seed=0, options={"states": states})
    *_, infos = env.step({name: np.array([0.5, 0.0], np.float32) for name in env.agents})
    u1 = 0.5 * env.action_limits[0]
    for name, plant in zip(env.robots, robot_params, strict=True):
        assert infos[name]["state"][3] == pytest.approx(u1 * env.dt / plant.mass_tilde, rel=1e-12)
    np.testing.assert_allclose(env.robot_radii, [formation_v1.body_radius(p) for p in robot_params])
    assert env.robot_radii[2] == pytest.approx(math.hypot(1.2, 0.3))  # l = 0.6 m
    layout = formation_v1.parallel_env(layout="heterogeneous")
    masses = [p.m for p in layout.robot_params]
    assert masses == [params.m, params.m * 1.5, params.m * 0.6]


def test_default_radius_is_the_wheel_contact_disc():
    assert formation_v1.body_radius(RobotParams()) == pytest.approx(math.sqrt(1.2**2 + 0.6**2))
    np.testing.assert_allclose(formation_v1.parallel_env().robot_radii, math.sqrt(1.8))


@pytest.mark.parametrize("scenario", ["heavy", "damped", "noisy", "delayed", "combined", "randomized"])
@pytest.mark.parametrize("layout", ["heterogeneous", "narrow-passage", "obstacle-field"])
def test_scenarios_apply_on_top_of_layouts(scenario, layout):
    env = formation_v1.parallel_env(mode="track", layout=layout, **scenario_kwargs("track", scenario))
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=2)
    for _ in range(10):
        obs, rewards, *_ = env.step(_random_actions(env, rng))
        assert all(env.observation_space(name).contains(o) for name, o in obs.items())
        assert all(-env.collision_cost <= r <= 1.0 for r in rewards.values())


def test_terminate_on_collision_ends_the_episode_with_the_flag():
    env = formation_v1.parallel_env(robot_radius=0.5, obstacles=(), terminate_on_collision=True, collision_cost=2.0)
    env.reset(seed=0, options={"states": _states(leader=(0, 0), follower_0=(0.8, 0), follower_1=(5, 5))})
    _, rewards, terminations, truncations, infos = env.step({name: np.zeros(2, np.float32) for name in env.agents})
    assert all(terminations.values()) and not any(truncations.values()) and env.agents == []
    assert all(info["collision_terminated"] for info in infos.values())
    assert rewards == {"leader": -2.0, "follower_0": -2.0, "follower_1": 0.0}
    with pytest.raises(RuntimeError):
        env.step({})
    # Without the flag the same overlap only costs.
    env = formation_v1.parallel_env(robot_radius=0.5, obstacles=())
    env.reset(seed=0, options={"states": _states(leader=(0, 0), follower_0=(0.8, 0), follower_1=(5, 5))})
    _, _, terminations, _, infos = env.step({name: np.zeros(2, np.float32) for name in env.agents})
    assert not any(terminations.values()) and not any(info["collision_terminated"] for info in infos.values())


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"robot_radius": -0.5}, ValueError, "robot_radius"),
        ({"robot_radius": [0.5, 0.5]}, ValueError, "robot_radius"),
        ({"robot_radius": "big"}, TypeError, "robot_radius"),
        ({"obstacles": [(1.0, 2.0)]}, ValueError, "obstacles"),
        ({"obstacles": [(1.0, 2.0, -1.0)]}, ValueError, "obstacles"),
        ({"obstacles": [(100.0, 2.0, 1.0)]}, ValueError, "obstacles"),
        ({"obstacles": "rocks"}, TypeError, "obstacles"),
        ({"layout": "maze"}, ValueError, "layout"),
        ({"layout": "narrow-passage", "mode": "stabilize"}, ValueError, "narrow-passage"),
        ({"sensing_radius": 0.0}, ValueError, "sensing_radius"),
        ({"max_neighbours": 3}, ValueError, "max_neighbours"),
        ({"max_obstacles": -1}, ValueError, "max_obstacles"),
        ({"collision_cost": -1.0}, ValueError, "collision_cost"),
        ({"terminate_on_collision": "yes"}, TypeError, "terminate_on_collision"),
        ({"robot_params": [RobotParams()]}, ValueError, "robot_params"),
        ({"robot_params": [RobotParams(), RobotParams(), "heavy"]}, TypeError, r"robot_params\[2\]"),
        ({"robot_radious": 1.0}, TypeError, "robot_radious"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs, error, match):
    with pytest.raises(error, match=match):
        formation_v1.parallel_env(**kwargs)


def test_render_draws_bodies_and_obstacles():
    env = formation_v1.parallel_env(mode="track", layout="narrow-passage", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.dtype == np.uint8
    bare = formation_v1.parallel_env(mode="track", layout="narrow-passage", obstacles=(), render_mode="rgb_array")
    bare.reset(seed=0)
    assert (frame != bare.render()).any()
