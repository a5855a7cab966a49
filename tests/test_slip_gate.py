"""The slip gate (agents.residual.gate): γ(ς) as its formula says, shut on a plant whose wheels grip (the gated
residual is its PBC bit for bit there), open on ice, the same in the wrapper, the vector env and the saved agent,
and refused by name where it cannot read the encoders."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC

from agents.registry import load_agent
from agents.residual.agent import ResidualAgent
from agents.residual.envs import ResidualVecEnv, ResidualWrapper, ZeroPolicy
from agents.residual.features import SENSORS
from agents.residual.gate import slip_gate, wheel_slip_speed
from agents.residual.guard import combine
from agents.training.pbc_train import main as pbc_train
from baselines import PBCTracker
from pbc_envs.sb3 import SB3VecEnvAdapter
from pbc_envs.scenarios import TASK_IDS, make_env, scenario_kwargs
from pbc_envs.wrappers import SensedObservation, SensedVectorObservation

WIDTH = 0.3


class _Constant:
    """A learner whose residual is the same non-zero action everywhere (so any executed change is the gate's)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        observation = np.asarray(observation)
        return np.broadcast_to(np.float32([0.8, -0.6]), observation.shape[:-1] + (2,)).copy(), state


def _sensed(scenario: str) -> tuple[gym.Env, PBCTracker]:
    env = SensedObservation(make_env("track", scenario), SENSORS)
    return env, PBCTracker.for_env(env, "tuned")


def test_the_gate_is_its_formula():
    l_track = 1.2
    observation = np.zeros((5, 20 + SENSORS.dim))
    observation[:, 4:6] = [1.0, 0.5]  # v, ω: ground speeds 0.7 and 1.3 m/s
    slip = np.array([0.0, 0.5 * WIDTH, WIDTH, 1.5 * WIDTH, -2.0 * WIDTH])  # on the right wheel; the last one backwards
    observation[:, -SENSORS.dim] = 0.7
    observation[:, -SENSORS.dim + 1] = 1.3 + slip
    np.testing.assert_allclose(wheel_slip_speed(observation, l_track), np.abs(slip), atol=1e-12)
    gate = slip_gate(observation, l_track, WIDTH)
    assert gate.shape == (5, 1) and gate.dtype == np.float32
    expected = 1.0 - np.exp(-(np.maximum(np.abs(slip) - WIDTH / 2, 0.0) ** 2) / (WIDTH / 2) ** 2)
    np.testing.assert_allclose(gate[:, 0], expected, rtol=1e-6)
    assert gate[0, 0] == gate[1, 0] == 0.0 and gate[2, 0] == pytest.approx(1 - np.exp(-1), rel=1e-6)


@pytest.mark.parametrize("scenario", ["nominal", "lagging-motors"])
def test_on_wheels_that_grip_the_gated_residual_is_its_pbc_bit_for_bit(scenario):
    env, base = _sensed(scenario)
    wrapper = ResidualWrapper(env, base, scale=0.3, features="sensors", passivity_guard=True, slip_gate=WIDTH)
    wrapper.reset(seed=4)
    residual = _Constant().predict(np.zeros(3))[0]
    for _ in range(300):
        _, _, terminated, truncated, info = wrapper.step(residual)
        np.testing.assert_array_equal(info["executed_action"], info["base_action"])
        assert not (terminated or truncated)


def test_on_ice_the_gate_opens_and_the_residual_acts():
    env, base = _sensed("ice")
    wrapper = ResidualWrapper(env, base, scale=0.3, features="sensors", slip_gate=WIDTH)
    observation, _ = wrapper.reset(seed=5)
    residual = _Constant().predict(np.zeros(3))[0]
    opened = []
    for _ in range(600):
        sensed = observation[: 20 + SENSORS.dim]
        gate = slip_gate(sensed, base.params.l, WIDTH)
        observation, _, terminated, truncated, info = wrapper.step(residual)
        expected = combine(info["base_action"], residual, 0.3, gate=gate)
        np.testing.assert_array_equal(info["executed_action"], expected)
        opened.append(float(gate[0]))
        if terminated or truncated:
            break
    assert max(opened) > 0.5 and 0.0 in opened  # it opens while the wheels spin, and shuts again


def test_the_vector_env_and_the_agent_gate_as_the_wrapper_does():
    kwargs = scenario_kwargs("track", "ice")
    native = SensedVectorObservation(
        gym.make_vec(TASK_IDS["track"], num_envs=3, vectorization_mode="vector_entry_point", **kwargs), SENSORS
    )
    base = PBCTracker.for_env(native, "tuned")
    venv = ResidualVecEnv(SB3VecEnvAdapter(native), base, 0.3, True, "sensors", True, 0, slip_gate=WIDTH)
    agent = ResidualAgent(_Constant(), base, 0.3, True, features="sensors", passivity_guard=True, slip_gate=WIDTH)
    venv.seed(2)
    observations = venv.reset()
    gated = 0
    for _ in range(200):
        raw = observations[:, : 20 + SENSORS.dim]
        expected, _ = agent.predict(raw)
        np.testing.assert_array_equal(np.stack([agent.predict(row)[0] for row in raw]), expected)
        observations, _, _, infos = venv.step(_Constant().predict(raw)[0])
        np.testing.assert_array_equal(np.stack([info["executed_action"] for info in infos]), expected)
        gated += int(np.any(slip_gate(raw, base.params.l, WIDTH) > 0))
    assert gated > 0


def test_a_saved_gated_agent_loads_with_its_gate(tmp_path):
    env, base = _sensed("ice")
    wrapper = ResidualWrapper(env, base, scale=0.3, features="sensors", passivity_guard=True, slip_gate=WIDTH)
    model = SAC("MlpPolicy", wrapper, seed=0, learning_starts=0, buffer_size=100)
    agent = ResidualAgent.from_wrapper(model, wrapper, metadata={"task": "track", "algo": "sac"})
    assert agent.slip_gate == WIDTH
    loaded = load_agent(agent.save(tmp_path / "gated"))
    assert isinstance(loaded, ResidualAgent) and loaded.slip_gate == WIDTH and loaded.sensors == SENSORS
    observation, _ = env.reset(seed=1)
    for _ in range(50):
        ours, _ = loaded.predict(observation, deterministic=True)
        np.testing.assert_array_equal(ours, agent.predict(observation, deterministic=True)[0])
        observation, *_ = env.step(ours)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"slip_gate": WIDTH}, "slip_gate=0.3 reads the wheel encoders: it needs features='sensors'"),
        ({"slip_gate": -0.1, "features": "sensors"}, r"slip_gate must be 0 \(off\) or a gate width in \(0, 1000\]"),
        ({"slip_gate": float("nan"), "features": "sensors"}, "slip_gate must be 0"),
        ({"slip_gate": "wide", "features": "sensors"}, "slip_gate must be a number"),
        ({"slip_gate": WIDTH, "features": "sensors", "base_policy": ZeroPolicy()}, "needs a base PBC"),
    ],
)
def test_bad_gates_are_refused_by_name(kwargs, match):
    features = kwargs.get("features", "none")
    env = SensedObservation(make_env("track", "nominal"), SENSORS) if features == "sensors" else make_env("track")
    base = kwargs.pop("base_policy", None) or PBCTracker.for_env(env, "tuned")
    with pytest.raises((ValueError, TypeError), match=match):
        ResidualWrapper(env, base, **kwargs)


def test_pbc_train_refuses_a_gate_it_cannot_read(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        pbc_train(["--task", "track", "--mode", "residual", "--slip-gate", "0.3", "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "--slip-gate needs --mode residual and --features sensors" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
