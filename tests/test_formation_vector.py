"""FormationVectorEnv: B formations stepped together equal B single formation envs, step for step."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pbc_envs import formation_v0, formation_v1
from pbc_envs.formation_vector import FormationVectorEnv

B = 3
STEPS = 50
#: Per-agent info keys of the single env and the vector env's per-agent arrays.
AGENT_KEYS = ("state", "energy", "target", "pose_error", "heading_error", "diverged", "out_of_arena", "speed_limit")


def scripted_leader(mode: str) -> Any:
    from baselines.pbc_formation import PBCFormation

    return PBCFormation.for_env(formation_v0.parallel_env(mode=mode)).leader


def assert_formation_equal(vec: FormationVectorEnv, row: int, obs, infos, ref_obs, ref_infos, rewards=None, ref=None):
    """Formation ``row`` of the vector env's output equals a single env's, exactly."""
    keys = AGENT_KEYS + (("collision", "min_clearance") if vec.version == "v1" else ())
    for column, name in enumerate(vec.possible_agents):
        single = ref_obs[name]
        np.testing.assert_array_equal(obs[row, column, : single.shape[0]], single, err_msg=f"{row} {name}")
        assert not obs[row, column, single.shape[0] :].any()  # the leader's padding
        for key in keys:
            np.testing.assert_array_equal(infos[key][row, column], ref_infos[name][key], err_msg=f"{key} {name}")
        assert infos["time"][row] == ref_infos[name]["time"]
        if name != formation_v0.LEADER:
            follower = vec.followers.index(name)
            assert infos["formation_error"][row, follower] == ref_infos[name]["formation_error"]
        else:
            assert infos["max_formation_error"][row] == ref_infos[name]["max_formation_error"]
        if "target_out_of_arena" in ref_infos[name]:
            assert infos["target_out_of_arena"][row] == ref_infos[name]["target_out_of_arena"]
        if vec.version == "v1":
            assert infos["collision_terminated"][row] == ref_infos[name]["collision_terminated"]
        if rewards is not None:
            assert rewards[row, column] == ref[name], (row, name, rewards[row, column], ref[name])


def run_against_singles(version: str, seed: int = 3, steps: int = STEPS, **kwargs: Any) -> int:
    """Step a vector env and B single envs seeded ``seed + i`` with the same random actions; returns the number
    of episode ends seen (autoresets exercised)."""
    module = formation_v1 if version == "v1" else formation_v0
    vec = FormationVectorEnv(B, version=version, **kwargs)
    singles = [module.parallel_env(**kwargs) for _ in range(B)]
    obs, infos = vec.reset(seed=seed)
    for row, env in enumerate(singles):
        assert_formation_equal(vec, row, obs, infos, *env.reset(seed=seed + row))
    rng = np.random.default_rng(seed)
    done, ends = np.zeros(B, dtype=bool), 0
    for _ in range(steps):
        actions = rng.uniform(-1.2, 1.2, (B, vec.n_agents, 2))
        obs, rewards, terminations, truncations, infos = vec.step(actions)
        for row, env in enumerate(singles):
            if done[row]:  # NEXT_STEP autoreset: this formation starts over, its actions ignored
                ref_obs, ref_infos = env.reset()
                ref_rewards = dict.fromkeys(vec.possible_agents, 0.0)
                assert not terminations[row] and not truncations[row]
                done[row] = False
            else:
                step = {name: actions[row, column] for column, name in enumerate(vec.possible_agents)}
                ref_obs, ref_rewards, ref_terms, ref_truncs, ref_infos = env.step(step)
                assert terminations[row] == any(ref_terms.values())
                assert truncations[row] == any(ref_truncs.values())
                done[row] = terminations[row] or truncations[row]
                ends += int(done[row])
            assert_formation_equal(vec, row, obs, infos, ref_obs, ref_infos, rewards, ref_rewards)
    return ends


@pytest.mark.parametrize("layout", ["paper", "crossing", "obstacle-field"])
@pytest.mark.parametrize("mode", ["stabilize", "track"])
def test_v1_layouts_equal_single_envs(layout: str, mode: str) -> None:
    assert run_against_singles("v1", mode=mode, layout=layout, max_cycles=20) >= B  # two autoresets each


def test_narrow_passage_equals_single_envs_inside_the_arena() -> None:
    # the layout's starts (redrawn inside the arena) and its default episode (22 s) hold in the vector env too
    kwargs = {"mode": "track", "layout": "narrow-passage", "follower_observation": "leader_state"}
    run_against_singles("v1", **kwargs)
    vec = FormationVectorEnv(50, version="v1", **kwargs)
    vec.reset(seed=0)
    assert vec.max_cycles == round(formation_v1.PASSAGE_SECONDS / vec.config.dt)
    reach = np.abs(vec.states[..., :2]).max(axis=-1) + vec.robot_radii
    assert reach.max() <= vec.config.arena_size


def test_narrow_passage_with_the_tuned_leader_is_truncated_in_the_vector_env() -> None:
    from agents.formation.followers import formation_episodes

    kwargs = {"mode": "track", "layout": "narrow-passage", "follower_observation": "leader_state"}
    run = formation_episodes(None, kwargs, [0, 1, 2, 3, 12], "tuned", version="v1", avoidance=True)
    assert run["failures"] == 0
    assert run["steps"] == [round(formation_v1.PASSAGE_SECONDS / 0.05)] * 5


@pytest.mark.parametrize("mode", ["stabilize", "track"])
def test_scripted_leader_equals_single_envs(mode: str) -> None:
    kwargs = {"mode": mode, "layout": "obstacle-field", "max_cycles": 15, "scripted_leader": scripted_leader(mode)}
    assert run_against_singles("v1", **kwargs) >= B


def test_scripted_leader_callable_equals_single_envs() -> None:
    leader = scripted_leader("track")
    kwargs = {"mode": "track", "max_cycles": 15, "scripted_leader": lambda obs: leader.predict(obs)[0]}
    assert run_against_singles("v1", steps=20, **kwargs) >= B


def test_v0_with_perturbations_equals_single_envs() -> None:
    """formation_v0 with the leader's acceleration communicated, a random control delay, randomized plants and
    sensor noise: every per-formation generator draw and queue matches the single env's."""
    kwargs = {
        "mode": "track",
        "max_cycles": 15,
        "follower_observation": "leader_state",
        "control_delay": (0, 2),
        "randomization": {"m": (0.8, 1.2), "damping": (0.5, 2.0)},
        "observation_noise": 0.01,
        "scripted_leader": scripted_leader("track"),
    }
    assert run_against_singles("v0", **kwargs) >= B


def test_collision_termination_and_heterogeneous_equal_single_envs() -> None:
    kwargs = {"mode": "stabilize", "layout": "heterogeneous", "max_cycles": 30, "terminate_on_collision": True}
    kwargs["init_position_range"] = 1.0
    assert run_against_singles("v1", steps=40, **kwargs) >= 1


def test_diverged_formation_ends_alone() -> None:
    vec = FormationVectorEnv(B, mode="stabilize", max_cycles=50)
    vec.reset(seed=0)
    vec.states[1, 2, 0] = np.nan  # follower_1 of formation 1 diverged
    _, rewards, terminations, truncations, infos = vec.step(np.zeros((B, vec.n_agents, 2)))
    assert terminations.tolist() == [False, True, False] and not truncations.any()
    assert infos["diverged"][1].tolist() == [False, False, True] and not infos["diverged"][[0, 2]].any()
    assert (rewards[1] == 0.0).all() and (rewards[[0, 2]] > 0.0).all()
    obs, rewards, terminations, _, infos = vec.step(np.zeros((B, vec.n_agents, 2)))  # formation 1 starts over
    assert (
        not terminations.any() and (rewards[1] == 0.0).all() and infos["time"].tolist() == [2 * vec.dt, 0.0, 2 * vec.dt]
    )
    assert np.isfinite(obs).all()


def test_determinism_and_seed_lists() -> None:
    def rollout(seed: Any) -> list[np.ndarray]:
        vec = FormationVectorEnv(B, mode="track", layout="obstacle-field", max_cycles=5)
        out = [vec.reset(seed=seed)[0], vec.obstacles.copy()]
        for _ in range(12):
            out.append(vec.step(np.full((B, vec.n_agents, 2), 0.3))[0])
        return out

    first, again, listed = rollout(7), rollout(7), rollout([7, 8, 9])
    for a, b, c in zip(first, again, listed, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    assert not np.array_equal(rollout(8)[0], first[0])


def test_partial_reset_mask() -> None:
    vec = FormationVectorEnv(B, mode="stabilize", layout="crossing", max_cycles=100)
    obs, _ = vec.reset(seed=1)
    stepped = vec.step(np.zeros((B, vec.n_agents, 2)))[0]
    mask = np.array([False, True, False])
    partial, infos = vec.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(partial[[0, 2]], stepped[[0, 2]])
    assert infos["time"].tolist() == [vec.dt, 0.0, vec.dt]
    single = formation_v1.parallel_env(mode="stabilize", layout="crossing", max_cycles=100)
    single.reset(seed=2)
    expected = single.reset()[0]  # formation 1's second episode
    np.testing.assert_array_equal(partial[1, 1], expected["follower_0"])


def test_spaces_and_padding() -> None:
    vec = FormationVectorEnv(4, mode="track", layout="paper")
    single = formation_v1.parallel_env(mode="track", layout="paper")
    assert vec.observation_space.shape == (4, 3, single.observation_space("follower_0").shape[0])
    assert vec.action_space.shape == (4, 3, 2) and vec.leader_obs_dim == 20
    obs, _ = vec.reset(seed=0)
    assert obs in vec.observation_space and vec.single_observation_space == single.observation_space("follower_0")
    assert vec.nominal_params == single.nominal_params and vec.dt == single.dt  # controller-facing attributes
    scripted = FormationVectorEnv(2, mode="track", scripted_leader=scripted_leader("track"))
    assert scripted.possible_agents == ["follower_0", "follower_1"] and scripted.action_space.shape == (2, 2, 2)


@pytest.mark.parametrize(
    ("actions", "error", "match"),
    [
        (np.zeros((B, 2, 2)), ValueError, r"actions must have shape \(3, 3, 2\)"),
        (np.full((B, 3, 2), np.nan), ValueError, "actions must be finite"),
        (np.full((B, 3, 2), np.inf), ValueError, "actions must be finite"),
        ("left", TypeError, "actions"),
    ],
)
def test_action_validation(actions: Any, error: type[Exception], match: str) -> None:
    vec = FormationVectorEnv(B, mode="stabilize")
    vec.reset(seed=0)
    before = vec.states.copy()
    with pytest.raises(error, match=match):
        vec.step(actions)
    np.testing.assert_array_equal(vec.states, before)  # a refused step changes nothing


def test_argument_validation() -> None:
    with pytest.raises(TypeError, match="unexpected keyword|typo|not_an_argument"):
        FormationVectorEnv(2, not_an_argument=1)
    with pytest.raises(ValueError, match="num_formations"):
        FormationVectorEnv(0)
    with pytest.raises(ValueError, match="version"):
        FormationVectorEnv(2, version="v2")
    with pytest.raises(ValueError, match="render_mode"):
        FormationVectorEnv(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="layout"):
        FormationVectorEnv(2, layout="maze")
    with pytest.raises(ValueError, match="reset_mask|states"):
        FormationVectorEnv(2).reset(options={"states": {}})
    with pytest.raises(RuntimeError, match="reset"):
        FormationVectorEnv(2).step(np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="seed"):
        FormationVectorEnv(2).reset(seed=[1, 2, 3])


def test_docstring_example() -> None:
    import doctest

    from pbc_envs import formation_vector

    assert doctest.testmod(formation_vector, raise_on_error=False).failed == 0


def test_pickle_and_deepcopy_continue_the_same_episodes() -> None:
    import copy
    import pickle

    vec = FormationVectorEnv(2, mode="track", observation_noise=0.01)
    vec.reset(seed=0)
    clones = [pickle.loads(pickle.dumps(vec)), copy.deepcopy(vec)]
    actions = np.full((2, 3, 2), 0.2)
    expected = vec.step(actions)[0]
    for clone in clones:
        np.testing.assert_array_equal(clone.step(actions)[0], expected)
