"""Regression tests of issue 11: atomic refusals, no hangs or inf, named arguments, pickling, state_space."""

from __future__ import annotations

import copy
import pickle
import time
import warnings

import numpy as np
import pytest
from pettingzoo.test import state_test

from baselines import PBCStabilizer, PBCTracker
from pbc_envs import formation_v0
from pbc_envs.dynamics import RobotParams
from pbc_envs.envs.stabilize import DiffDriveStabilizeEnv
from pbc_envs.envs.track import DiffDriveTrackEnv
from pbc_envs.vector import DiffDriveStabilizeVectorEnv


def test_refused_reset_leaves_the_single_env_untouched():
    env = DiffDriveStabilizeEnv()
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match=r"options\['state'\]"):
        env.reset(seed=3, options={"state": [20, 0, 0, 0, 0]})
    assert env.step(np.zeros(2))[4]["time"] == pytest.approx(0.55)


def test_refused_reset_does_not_revive_a_finished_formation_episode():
    env = formation_v0.parallel_env(max_cycles=2)
    env.reset(seed=0)
    for _ in range(2):
        env.step({agent: np.zeros(2) for agent in env.agents})
    assert env.agents == []
    with pytest.raises(ValueError, match="states"):
        env.reset(options={"states": {"leader": [99, 0, 0, 0, 0]}})
    assert env.agents == [] and env.time == pytest.approx(0.1)


@pytest.mark.parametrize(
    "make",
    [
        lambda: DiffDriveTrackEnv(render_mode="rgb_array"),
        lambda: formation_v0.parallel_env(mode="track", render_mode="rgb_array"),
    ],
)
def test_copy_and_pickle_after_render(make):
    env = make()
    env.reset(seed=0)
    frame = env.render()
    for clone in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        np.testing.assert_array_equal(clone.render(), frame)


@pytest.mark.parametrize("mode", formation_v0.MODES)
@pytest.mark.parametrize("scripted", [False, True])
def test_formation_state_test(mode, scripted):
    scripted_leader = {"stabilize": PBCStabilizer(), "track": PBCTracker()}[mode] if scripted else False
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        state_test(
            formation_v0.env(mode=mode, scripted_leader=scripted_leader),
            formation_v0.parallel_env(mode=mode, scripted_leader=scripted_leader),
            num_cycles=50,
        )
    assert [str(w.message) for w in record] == []


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"init_position_range": 1e300}, "init_position_range"),
        ({"init_velocity_range": 1e300}, "init_velocity_range"),
        ({"substeps": float("inf")}, "substeps"),
        ({"substeps": 1e20}, "substeps"),
        ({"substeps": 10**12}, "substeps"),
        ({"dt": 1e300}, "dt"),
        ({"dt": "0.05"}, "dt"),
        ({"dt": True}, "dt"),
        ({"action_limits": ("1", "2")}, "action_limits"),
        ({"observation_noise": True}, "observation_noise"),
        ({"damping": "a"}, "damping"),
        ({"reference": ["circle"]}, "reference"),
        ({"cost_bound": 0.0}, "cost_bound"),
        ({"cost_bound": 1e300}, "cost_bound"),
        ({"cost_bound": "10"}, "cost_bound"),
        ({"cost_bound": True}, "cost_bound"),
        ({"episode_seconds": 0.0}, "episode_seconds"),
        ({"episode_seconds": float("inf")}, "episode_seconds"),
        ({"episode_seconds": 1e300}, "episode_seconds"),
        ({"dt": 1e-4, "episode_seconds": 1001.0}, "episode_seconds"),
        ({"episode_seconds": [60.0]}, "episode_seconds"),
        ({"control_delay": 10_001}, "control_delay"),
        ({"control_delay": True}, "control_delay"),
        ({"control_delay": 1.0}, "control_delay"),
        ({"control_delay": (0, 10_001)}, "control_delay"),
        ({"control_delay": (True, 2)}, "control_delay"),
        ({"control_delay": (0, 2.0)}, "control_delay"),
        ({"control_delay": (2, 1)}, "control_delay"),
        ({"control_delay": (0, 1, 2)}, "control_delay"),
        ({"control_delay": "02"}, "control_delay"),
    ],
)
def test_hostile_constructor_arguments_are_refused_by_name(kwargs, name):
    started = time.perf_counter()
    with pytest.raises((TypeError, ValueError), match=name):
        DiffDriveTrackEnv(**kwargs)
    assert time.perf_counter() - started < 5.0


def test_episode_bounds_accept_their_limits():
    assert DiffDriveStabilizeEnv(dt=1e-4, episode_seconds=1000.0).config.episode_steps == 10**7
    assert DiffDriveStabilizeEnv(cost_bound=1e12, control_delay=(0, 10_000)).config.control_delay == (0, 10_000)
    assert DiffDriveStabilizeEnv(control_delay=[3, 3]).config.control_delay == 3


@pytest.mark.parametrize(
    ("value", "error"),
    [(True, TypeError), (np.bool_(False), TypeError), (1.5, TypeError), ((0, "1"), TypeError), (-1, ValueError)],
)
def test_control_delay_type_and_value_errors(value, error):
    with pytest.raises(error, match="control_delay"):
        DiffDriveTrackEnv(control_delay=value)


@pytest.mark.parametrize("value", ["2", [1, 2]])
def test_robot_params_refuse_non_numbers(value):
    with pytest.raises(TypeError, match="RobotParams.m"):
        RobotParams(m=value)


def test_huge_state_is_refused_and_formation_dt_bounded():
    env = DiffDriveStabilizeEnv()
    with pytest.raises(ValueError, match="velocity_limits"):
        env.reset(options={"state": [0, 0, 0, 1e200, 0]})
    with pytest.raises(ValueError, match="dt"):
        formation_v0.parallel_env(dt=1e-300)


@pytest.mark.parametrize("action", ["ab", [True, False], [1j, 0.0], np.array([1 + 1j, 0])])
def test_string_bool_complex_actions_are_type_errors(action):
    env = DiffDriveStabilizeEnv()
    env.reset(seed=0)
    with pytest.raises(TypeError, match="action"):
        env.step(action)


def test_formation_step_and_reset_messages_name_the_argument():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    for actions in (None, [np.zeros(2)] * 3, ["a", "b"]):
        with pytest.raises(TypeError, match="actions"):
            env.step(actions)
    with pytest.raises(TypeError, match="options"):
        env.reset(options=5)


def test_vector_reset_with_a_wrong_state_shape_names_the_option():
    env = DiffDriveStabilizeVectorEnv(num_envs=3)
    with pytest.raises(ValueError, match=r"options\['state'\].*\(5,\) or \(3, 5\)"):
        env.reset(seed=0, options={"state": np.zeros(4)})


def test_track_large_dt_and_long_formation_episodes_evaluate_the_reference_in_chunks():
    # A reset evaluates one chunk of the reference, at most 400 s of it (not the whole episode).
    env = DiffDriveTrackEnv(dt=1.0)
    env.reset(seed=0)
    assert env.task._grid.table.shape[0] == 400
    formation = formation_v0.parallel_env(mode="track", max_cycles=10**5)
    formation.reset(seed=0)
    assert formation.task._grid.table.shape[0] == 2048 and formation._paths is None
