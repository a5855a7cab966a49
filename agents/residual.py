r"""Residual reinforcement learning on top of the passivity-based controllers.

The executed action is

.. math::

    a = \operatorname{clip}\bigl(a_\mathrm{PBC}(o) + s\,a_\mathrm{RL}(o'),\,-1,\,1\bigr), \qquad
    o' = [o,\ a_\mathrm{PBC}(o)] \ \text{(or } o' = o\text{)},

with :math:`o` the env's observation (noisy if the env adds sensor noise: the PBC and the learner see the same
measurement), :math:`s` = ``scale`` and :math:`a_\mathrm{RL} \in [-1, 1]^2` the learner's action. The learner's
last actor layer starts at zero (:func:`zero_init_residual`), so its deterministic action is exactly 0 and an
untrained residual agent executes :math:`\operatorname{clip}(a_\mathrm{PBC} + s \cdot 0) = a_\mathrm{PBC}` bit for
bit. :class:`ActorBurnIn` optionally freezes the actor for the first N environment steps while the critic learns
the value of the PBC (Silver et al. 2018, *Residual Policy Learning*).

Pieces:

* :class:`ResidualWrapper` — a Gymnasium wrapper whose action is the residual; any SB3 algorithm trains on it.
* :class:`ResidualVecEnv` — the same semantics as an SB3 ``VecEnvWrapper`` over a batched env (e.g.
  :class:`pbc_envs.sb3.SB3VecEnvAdapter` over the native vector envs): one batched PBC call per step.
* :func:`learner_observation` — the learner's input, in one place: :math:`o' = [o,\ a_\mathrm{PBC}(o),\
  \phi(o)]` with optional features :math:`\phi` (``features="tracking_error"``: the tracking error in the
  reference frame, :func:`tracking_error_features`), optionally normalized (:class:`ObservationNormalizer`, the
  frozen statistics of SB3's ``VecNormalize``). The PBC always sees the raw observation.
* :class:`ZeroPolicy` — base action 0: with ``scale=1`` and no base action in the input, the "residual" agent is
  plain (pure) RL on the same features, so both modes share one code path.
* :func:`zero_init_residual` — zero the last actor layer of an SB3 SAC, TD3 or PPO model.
* :class:`ResidualAgent` — learner + base controller with SB3's ``predict`` on the *raw* env observation, so the
  evaluation harness runs it like any policy; :meth:`ResidualAgent.save` / :func:`load_agent`.
* :func:`guard_residual` — the passivity guard (``passivity_guard=True`` on the wrapper, the vec-env and the agent):
  the residual input never injects energy into the PBC's shaped storage, :math:`\bar y^\top\Delta u \le 0`.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from pbc_envs import tasks
from pbc_envs.dynamics import RobotParams
from pbc_envs.tasks import TRACK_OBS_DIM
from pbc_eval.models import AGENT_METADATA

__all__ = [
    "base_controller_for",
    "FEATURES",
    "tracking_error_features",
    "learner_observation",
    "ObservationNormalizer",
    "ZeroPolicy",
    "guard_residual",
    "combine",
    "ResidualWrapper",
    "ResidualVecEnv",
    "zero_init_residual",
    "ActorBurnIn",
    "ResidualAgent",
    "load_agent",
    "ALGORITHMS",
]

#: Metadata file stored inside the SB3 zip.
METADATA_NAME = AGENT_METADATA  # the entry pbc_eval.models recognizes


def _algorithms() -> dict[str, type]:
    from stable_baselines3 import PPO, SAC, TD3

    return {"sac": SAC, "td3": TD3, "ppo": PPO}


ALGORITHMS = ("sac", "td3", "ppo")


def base_controller_for(env: gym.Env, gains: str = "paper"):
    """The PBC for an env with the gains preset ``gains`` (``"paper"`` or ``"tuned"``):
    :class:`~baselines.PBCStabilizer` or :class:`~baselines.PBCTracker` (single robot, or a vector env of one),
    :class:`~baselines.pbc_formation.PBCFormation` (formation env; its ``predict`` is the follower law)."""
    from baselines import pbc_for_env

    return pbc_for_env(env, gains)


def _check_scale(scale: float) -> float:
    scale = float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0 (fraction of the action range), got {scale!r}")
    return scale


def guard_residual(
    base_action: ArrayLike, residual_delta: ArrayLike, output: ArrayLike, action_limits: ArrayLike
) -> NDArray[np.float32]:
    r"""The passivity-guarded residual: an action change :math:`\Delta a` whose input never injects energy.

    With the base action :math:`a_\mathrm{PBC} \in [-1, 1]^2`, the passive output :math:`\bar y` of the PBC's
    storage :math:`\hat H` (:meth:`baselines.policy.ObservationPolicy.passive_output`) and the action limits
    :math:`L`, the residual input is :math:`\Delta u = L \odot \Delta a`, so :math:`\bar y^\top\Delta u =
    g^\top\Delta a` with :math:`g = L \odot \bar y`. The guard returns

    .. math::

        \Delta a' = t\,\Bigl(\Delta a - \frac{\max(g^\top\Delta a,\ 0)}{|g|^2}\,g\Bigr), \qquad
        t = \max\{\tau \in [0, 1] : a_\mathrm{PBC} + \tau\,\Delta a_\pi \in [-1, 1]^2\},

    (:math:`\Delta a_\pi` the bracket; :math:`g = 0` leaves :math:`\Delta a` unchanged: then every input gives
    :math:`\bar y^\top\Delta u = 0`): the Euclidean projection onto the half-space :math:`g^\top\Delta a \le 0`,
    then the largest shrink that keeps the executed action in the box. The half-space is a cone through 0, so the
    shrink keeps :math:`g^\top\Delta a' \le 0`, and :math:`t \ge 0` exists because :math:`a_\mathrm{PBC}` is
    inside the box. Theorem 1 (:mod:`baselines.theorem1`) then gives, for *any* residual, in continuous time under
    the nominal model,

    .. math::

        \frac{d\hat H}{dt} = -\bar y^\top C\bar y + \bar y^\top\Delta u' \le -\bar y^\top C\bar y .

    A residual that already satisfies :math:`g^\top\Delta a \le 0` and keeps the action in the box is returned
    unchanged (0 stays exactly 0). Computed in float64; the float32 result meets the inequality up to its rounding
    (:math:`|g^\top\Delta a'| \lesssim 10^{-7}|g||\Delta a'|` where the projection is active).

    Args:
        base_action: :math:`a_\mathrm{PBC}`, shape (…, 2), inside [−1, 1]².
        residual_delta: :math:`\Delta a` = scale · a_RL, shape (…, 2).
        output: :math:`\bar y` at the observation that gave ``base_action``, shape (…, 2).
        action_limits: :math:`L` (N, N·m), shape (2,).

    Returns:
        :math:`\Delta a'`, float32, the broadcast shape of the inputs.
    """
    base = np.asarray(base_action, dtype=np.float64)
    delta = np.asarray(residual_delta, dtype=np.float64)
    g = np.asarray(action_limits, dtype=np.float64) * np.asarray(output, dtype=np.float64)
    power = np.sum(g * delta, axis=-1, keepdims=True)  # gᵀΔa = ȳᵀΔu
    norm2 = np.sum(g * g, axis=-1, keepdims=True)
    excess = np.where(power > 0.0, power, 0.0) / np.where(norm2 > 0.0, norm2, 1.0)
    projected = delta - excess * g
    # largest t in [0, 1] with |a_PBC + t Δa|_∞ ≤ 1, per component: t ≤ (±1 − a_i)/Δa_i where Δa_i ≠ 0
    room = np.where(projected > 0.0, 1.0 - base, -1.0 - base)
    ratio = np.where(projected != 0.0, room / np.where(projected != 0.0, projected, 1.0), 1.0)
    shrink = np.clip(np.min(ratio, axis=-1, keepdims=True), 0.0, 1.0)
    return (shrink * projected).astype(np.float32)


def combine(
    base_action: NDArray,
    residual_action: NDArray,
    scale: float,
    passivity_guard: bool = False,
    output: NDArray | None = None,
    action_limits: ArrayLike | None = None,
) -> NDArray[np.float32]:
    """The executed action, float32: ``clip(base + scale · residual, −1, 1)`` (base + scale · 0 is base, bit for bit).

    With ``passivity_guard``: ``clip(base + guard_residual(base, scale · residual, output, action_limits), −1, 1)``
    (:func:`guard_residual`; the clip only absorbs float32 rounding), which needs ``output`` (ȳ) and
    ``action_limits``.
    """
    base_action = np.asarray(base_action, dtype=np.float32)
    residual = np.asarray(residual_action, dtype=np.float32)
    if not passivity_guard:
        return np.clip(base_action + np.float32(scale) * residual, -1.0, 1.0).astype(np.float32)
    if output is None or action_limits is None:
        raise ValueError("combine with passivity_guard=True needs the passive output and the action limits")
    delta = guard_residual(base_action, np.float32(scale) * residual, output, action_limits)
    return np.clip(base_action + delta, -1.0, 1.0).astype(np.float32)


def _check_guard(passivity_guard: bool, base_policy: Any) -> bool:
    """``passivity_guard`` as a bool, checking that the base policy has a passive output and action limits."""
    if not passivity_guard:
        return False
    from baselines.policy import ObservationPolicy

    has_output = callable(getattr(base_policy, "passive_output", None))
    if isinstance(base_policy, ObservationPolicy):
        has_output = type(base_policy).output is not ObservationPolicy.output
    if not has_output or getattr(base_policy, "action_limits", None) is None:
        raise ValueError(
            f"passivity_guard=True needs a base policy with passive_output (the PBC's passive output ȳ) and "
            f"action_limits; {type(base_policy).__name__} has none"
        )
    return True


def base_terms(base_policy: Any, observation: NDArray, passivity_guard: bool = False):
    """``(a_PBC(o) float32, ȳ(o) or None)``: what :func:`combine` needs from the base policy, for one observation
    or a batch (ȳ only with ``passivity_guard``). The wrapper, the vec-env and the agent all call this."""
    base_action, _ = base_policy.predict(observation, deterministic=True)
    base_action = np.asarray(base_action, dtype=np.float32)
    output = np.asarray(base_policy.passive_output(observation), dtype=np.float64) if passivity_guard else None
    return base_action, output


#: Extra learner features: their names and how many columns each appends.
FEATURES = {"none": 0, "tracking_error": 4}


def _check_features(features: str) -> str:
    if features not in FEATURES:
        raise ValueError(f"features must be one of {sorted(FEATURES)}, got {features!r}")
    return features


def tracking_error_features(observation: ArrayLike) -> NDArray[np.float32]:
    r"""The tracking error in the reference frame, read from a ``DiffDriveTrack-v2`` observation (columns 14–17,
    :func:`pbc_envs.tasks.track_features`):

    .. math::

        \phi = [e_x,\ e_y,\ \sin e_\theta,\ \cos e_\theta - 1], \qquad
        \begin{bmatrix} e_x \\ e_y \end{bmatrix} = R(\theta_d)^\top (p - p_d), \quad e_\theta = \theta - \theta_d,

    (zero on the reference). Shape (…, 4), float32.
    """
    obs = np.asarray(observation, dtype=np.float32)
    if obs.shape[-1] < TRACK_OBS_DIM:
        raise ValueError(
            f"tracking_error features need a track observation ({TRACK_OBS_DIM} columns), got {obs.shape[-1]}"
        )
    return obs[..., 14:18] - np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)


class ObservationNormalizer:
    """Frozen observation normalization of SB3's ``VecNormalize``: clip((o' − μ)/√(σ² + ε), −c, c).

    Args:
        mean: μ, shape (d,). var: σ², shape (d,). clip: c > 0. epsilon: ε ≥ 0.
    """

    def __init__(self, mean: ArrayLike, var: ArrayLike, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        self.mean = np.array(mean, dtype=np.float64)
        self.var = np.array(var, dtype=np.float64)
        if self.mean.shape != self.var.shape or self.mean.ndim != 1:
            raise ValueError(f"mean and var must be 1-D of one shape, got {self.mean.shape}, {self.var.shape}")
        self.clip, self.epsilon = float(clip), float(epsilon)

    @classmethod
    def from_vec_normalize(cls, vec_normalize: Any) -> ObservationNormalizer:
        """A copy of a ``VecNormalize``'s current statistics."""
        rms = vec_normalize.obs_rms
        return cls(rms.mean, rms.var, vec_normalize.clip_obs, vec_normalize.epsilon)

    def __call__(self, observation: NDArray) -> NDArray[np.float32]:
        normalized = np.clip((observation - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)
        return normalized.astype(np.float32)

    def as_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "clip": self.clip, "epsilon": self.epsilon}


class ZeroPolicy:
    """A base policy whose action is always 0 (pure RL through the residual code path: scale 1, no base input)."""

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic=True):
        observation = np.asarray(observation)
        return np.zeros(observation.shape[:-1] + (2,), dtype=np.float32), state


#: Observation columns that vanish at the target, per task (by observation width): stabilize x, y, sin θ; track
#: e_x, e_y, sin e_θ (the reference-frame errors).
ERROR_COLUMNS = {
    tasks.STABILIZE_OBS_DIM: (0, 1, 3),
    tasks.TRACK_OBS_DIM: (14, 15, 16),
    # formation followers (pbc_envs.formation_v0): a tracking follower's own block is the track observation
    # against its slot reference; a stabilizing follower integrates the leader's relative pose (Δx, Δy, sin Δθ)
    tasks.TRACK_OBS_DIM + 8: (14, 15, 16),
    tasks.STABILIZE_OBS_DIM + 8: (8, 9, 11),
}
#: Time constant of the learner memory's leaky error integral, in control steps (10 s at dt = 0.05 s).
INTEGRAL_STEPS = 200.0


class ActionHistory:
    r"""The learner's memory, per row: the last ``length`` executed actions and the body velocities they were chosen
    at, and a leaky integral of the error columns :data:`ERROR_COLUMNS`,

    .. math::

        h_t = [a_{t-1}, \dots, a_{t-k},\ \nu_{t-1}, \dots, \nu_{t-k},\ z_t], \qquad
        z_{t+1} = (1 - 1/T)\, z_t + e_t \quad (T = \text{INTEGRAL\_STEPS}),

    4k + 3 columns. A memoryless residual trained on randomized plants can only apply the *average* correction:
    it removes the steady error of a heavy plant and adds one to the nominal plant. With z the learner can act
    like integral action (high gain at low frequency, the steady error of any plant driven out) and with the past
    actions and velocities see how the plant answers its inputs. At an episode start the actions and z are 0 and
    the velocities the current ones. One class serves the wrapper, the vec-env and the agent (as its SB3 ``state``).

    Args:
        length: k ≥ 1. batch: number of rows.
    """

    def __init__(self, length: int, batch: int) -> None:
        self.length = int(length)
        self.actions = np.zeros((batch, self.length, 2), np.float32)
        self.velocities = np.zeros((batch, self.length, 2), np.float32)
        self.integral = np.zeros((batch, 3), np.float32)

    def reset(self, observations: NDArray, rows: NDArray[np.bool_] | None = None) -> None:
        """Start the episodes of ``rows`` (default: all) at the velocities of ``observations`` (N, obs_dim)."""
        rows = np.ones(len(self.actions), dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        self.actions[rows] = 0.0
        self.velocities[rows] = np.asarray(observations, dtype=np.float32)[rows, None, 4:6]
        self.integral[rows] = 0.0

    def push(self, executed: NDArray, observations: NDArray) -> None:
        """Record the actions executed at ``observations`` (the ones they were chosen from)."""
        observations = np.asarray(observations, dtype=np.float32)
        self.actions = np.concatenate([np.asarray(executed, np.float32)[:, None], self.actions[:, :-1]], axis=1)
        self.velocities = np.concatenate([observations[:, None, 4:6], self.velocities[:, :-1]], axis=1)
        errors = observations[:, list(ERROR_COLUMNS[observations.shape[-1]])]
        self.integral = np.float32(1.0 - 1.0 / INTEGRAL_STEPS) * self.integral + errors

    def features(self) -> NDArray[np.float32]:
        """h_t, shape (N, 4k + 3)."""
        n = len(self.actions)
        return np.concatenate([self.actions.reshape(n, -1), self.velocities.reshape(n, -1), self.integral], axis=1)

    def copy(self) -> ActionHistory:
        clone = ActionHistory(self.length, len(self.actions))
        clone.actions, clone.velocities = self.actions.copy(), self.velocities.copy()
        clone.integral = self.integral.copy()
        return clone


def _check_history(history: int) -> int:
    if isinstance(history, bool) or int(history) != history or not 0 <= history <= 64:
        raise ValueError(f"history must be an integer in [0, 64] (steps of executed actions), got {history!r}")
    return int(history)


def augment_observation(
    observation: NDArray,
    base_action: NDArray,
    include_base_action: bool,
    features: str = "none",
    history: NDArray | None = None,
) -> NDArray[np.float32]:
    """o' = [o, a_PBC(o) (if ``include_base_action``), φ(o) (if ``features`` != "none"), h (if ``history`` is
    given: :meth:`ActionHistory.features`)], float32, for one observation or a batch."""
    raw = observation
    observation = np.asarray(observation, dtype=np.float32)
    parts = [observation]
    if include_base_action:
        parts.append(np.asarray(base_action, dtype=np.float32))
    if features == "tracking_error":
        parts.append(tracking_error_features(raw))
    if history is not None:
        parts.append(history.reshape(observation.shape[:-1] + (-1,)))
    return observation if len(parts) == 1 else np.concatenate(parts, axis=-1)


def learner_observation(
    observation: NDArray,
    base_action: NDArray,
    include_base_action: bool,
    features: str = "none",
    normalizer: ObservationNormalizer | None = None,
    history: NDArray | None = None,
) -> NDArray[np.float32]:
    """What the learner sees: :func:`augment_observation`, then the frozen normalization if given."""
    augmented = augment_observation(observation, base_action, include_base_action, features, history)
    return augmented if normalizer is None else normalizer(augmented)


def _unbounded_extra(features: str, history: int) -> int:
    """Learner inputs after the observation and the base action: the features and the memory (unbounded)."""
    return FEATURES[features] + (4 * history + 3 if history else 0)


def _learner_space(space: gym.spaces.Box, include_base_action: bool, features: str, history: int = 0) -> gym.spaces.Box:
    low, high = space.low, space.high
    if include_base_action:
        low, high = np.concatenate([low, -np.ones(2, np.float32)]), np.concatenate([high, np.ones(2, np.float32)])
    extra = np.full(_unbounded_extra(features, history), np.inf, np.float32)
    if extra.size:
        low, high = np.concatenate([low, -extra]), np.concatenate([high, extra])
    return gym.spaces.Box(low, high, dtype=np.float32)


class ResidualWrapper(gym.Wrapper):
    """The env seen by a residual learner: its action is the correction added to the base controller's.

    Args:
        env: A single-robot env (``DiffDriveStabilize-v2`` / ``DiffDriveTrack-v2``, wrappers allowed).
        base_policy: Object with SB3 ``predict`` on the env's observation (default: the paper PBC for ``env``).
        scale: s > 0, the residual's share of the normalized action range.
        include_base_action: Append the base action to the observation.
        features: Extra learner features (:data:`FEATURES`; ``"tracking_error"``: track task only).
        passivity_guard: Execute the guarded residual (:func:`guard_residual`): the residual never injects energy
            into the base PBC's storage (the base needs ``passive_output``).
        history: Append the learner memory (:class:`ActionHistory`: the last ``history`` executed actions and
            velocities and the leaky error integral; 0: none).

    ``info`` of every step gains ``base_action``, ``residual_action`` and ``executed_action``.
    """

    def __init__(
        self,
        env: gym.Env,
        base_policy: Any = None,
        scale: float = 0.2,
        include_base_action: bool = True,
        features: str = "none",
        passivity_guard: bool = False,
        history: int = 0,
    ) -> None:
        super().__init__(env)
        self.base_policy = base_policy if base_policy is not None else base_controller_for(env)
        self.scale = _check_scale(scale)
        self.include_base_action = bool(include_base_action)
        self.features = _check_features(features)
        self.passivity_guard = _check_guard(passivity_guard, self.base_policy)
        self.history = _check_history(history)
        self.action_space = gym.spaces.Box(-1.0, 1.0, env.action_space.shape, np.float32)
        self.observation_space = _learner_space(
            env.observation_space, self.include_base_action, self.features, self.history
        )
        self._base_action = np.zeros(2, np.float32)
        self._output = None
        self._memory = ActionHistory(self.history, 1) if self.history else None
        self._observation = None

    def _augment(self, observation: NDArray) -> NDArray[np.float32]:
        self._observation = observation
        self._base_action, self._output = base_terms(self.base_policy, observation, self.passivity_guard)
        history = None if self._memory is None else self._memory.features()[0]
        return augment_observation(observation, self._base_action, self.include_base_action, self.features, history)

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        if self._memory is not None:
            self._memory.reset(np.asarray(observation)[None])
        return self._augment(observation), info

    def step(self, action):
        residual = np.asarray(action, dtype=np.float32)
        base_action = self._base_action
        limits = getattr(self.base_policy, "action_limits", None)
        executed = combine(base_action, residual, self.scale, self.passivity_guard, self._output, limits)
        if self._memory is not None:
            self._memory.push(executed[None], np.asarray(self._observation)[None])
        observation, reward, terminated, truncated, info = self.env.step(executed)
        info = {**info, "base_action": base_action, "residual_action": residual, "executed_action": executed}
        return self._augment(observation), reward, terminated, truncated, info


class ResidualVecEnv(VecEnvWrapper):
    """:class:`ResidualWrapper` for a batch: an SB3 ``VecEnvWrapper`` whose actions are the N residuals.

    Step: ``executed = combine(a_PBC(o), a_RL, scale)`` for all N rows at once (one batched ``predict``), with
    ``o`` the raw observations of the wrapped ``VecEnv`` (the PBC never sees a normalized input: put
    ``VecNormalize`` *outside* this wrapper). The returned observations are :func:`augment_observation` of the
    new raw ones; ``infos[i]["terminal_observation"]`` is augmented the same way (with the base action of that
    terminal observation), so value bootstrapping on truncation sees what the policy would.

    Args:
        venv: An SB3 ``VecEnv`` of a single-robot task (e.g. :class:`pbc_envs.sb3.SB3VecEnvAdapter`).
        base_policy: Batched SB3 ``predict`` on the raw observations (default: the paper PBC of the task, built
            with ``for_env`` from the adapter's native env).
        scale: s > 0. include_base_action: append a_PBC. features: see :data:`FEATURES`.
        passivity_guard: Execute the guarded residual (:func:`guard_residual`), as :class:`ResidualWrapper`.
        history: Append the last ``history`` executed actions and velocities (:class:`ActionHistory`), per row;
            a finished episode's terminal observation sees its own history, the next one starts afresh.

    ``infos[i]`` gains ``executed_action`` (the action the plant received, before any delay).
    """

    def __init__(
        self,
        venv: Any,
        base_policy: Any = None,
        scale: float = 0.2,
        include_base_action: bool = True,
        features: str = "none",
        passivity_guard: bool = False,
        history: int = 0,
    ) -> None:
        if base_policy is None:
            inner = venv
            while not hasattr(inner, "env") and hasattr(inner, "venv"):
                inner = inner.venv
            base_policy = base_controller_for(inner.env)
        self.base_policy = base_policy
        self.scale = _check_scale(scale)
        self.include_base_action = bool(include_base_action)
        self.features = _check_features(features)
        self.passivity_guard = _check_guard(passivity_guard, base_policy)
        self.history = _check_history(history)
        space = _learner_space(venv.observation_space, self.include_base_action, self.features, self.history)
        super().__init__(venv, observation_space=space, action_space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
        self._base_actions = np.zeros((self.num_envs, 2), np.float32)
        self._outputs = None
        self._memory = ActionHistory(self.history, self.num_envs) if self.history else None
        self._observations = None

    def _base(self, observations: NDArray) -> NDArray[np.float32]:
        return base_terms(self.base_policy, observations)[0]

    def _history(self) -> NDArray[np.float32] | None:
        return None if self._memory is None else self._memory.features()

    def _augment(self, observations: NDArray) -> NDArray[np.float32]:
        self._observations = observations
        self._base_actions, self._outputs = base_terms(self.base_policy, observations, self.passivity_guard)
        return augment_observation(
            observations, self._base_actions, self.include_base_action, self.features, self._history()
        )

    def reset(self):
        observations = self.venv.reset()
        if self._memory is not None:
            self._memory.reset(observations)
        return self._augment(observations)

    def step_async(self, actions: NDArray) -> None:
        residual = np.asarray(actions, dtype=np.float32)
        limits = getattr(self.base_policy, "action_limits", None)
        executed = combine(self._base_actions, residual, self.scale, self.passivity_guard, self._outputs, limits)
        self._executed = executed
        if self._memory is not None:
            self._memory.push(executed, self._observations)
        self.venv.step_async(executed)

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        history = self._history()
        for index, info in enumerate(infos):
            info["executed_action"] = self._executed[index]
            if "terminal_observation" in info:
                terminal = np.asarray(info["terminal_observation"])[None]
                base = self._base(terminal)
                own = None if history is None else history[index : index + 1]
                augmented = augment_observation(terminal, base, self.include_base_action, self.features, own)
                info["terminal_observation"] = augmented[0]
        if self._memory is not None and np.any(dones):
            self._memory.reset(observations, np.asarray(dones, dtype=bool))
        return self._augment(observations), rewards, dones, infos


def zero_init_residual(model: Any, initial_log_std: float | None = -1.0) -> Any:
    """Zero the last actor layer of an SB3 SAC, TD3 or PPO model so its deterministic action is exactly 0.

    SAC: ``actor.mu`` weights and bias = 0 (tanh(0) = 0); the state-dependent ``log_std`` layer gets zero weights
    and bias ``initial_log_std`` (exploration std e^{initial_log_std} before the squash). TD3: the last ``Linear``
    of ``actor.mu`` and of ``actor_target.mu``. PPO: ``action_net`` = 0 and ``log_std`` = ``initial_log_std``.
    ``initial_log_std=None`` leaves the exploration noise as SB3 initialised it. Returns ``model``.
    """
    import torch

    policy = model.policy
    with torch.no_grad():
        if hasattr(policy, "action_net"):  # PPO / A2C
            policy.action_net.weight.zero_()
            policy.action_net.bias.zero_()
            if initial_log_std is not None:
                policy.log_std.fill_(initial_log_std)
        elif hasattr(policy.actor, "log_std"):  # SAC
            policy.actor.mu.weight.zero_()
            policy.actor.mu.bias.zero_()
            if initial_log_std is not None and isinstance(policy.actor.log_std, torch.nn.Linear):
                policy.actor.log_std.weight.zero_()
                policy.actor.log_std.bias.fill_(initial_log_std)
        else:  # TD3 / DDPG
            for actor in (policy.actor, policy.actor_target):
                last = [layer for layer in actor.mu if isinstance(layer, torch.nn.Linear)][-1]
                last.weight.zero_()
                last.bias.zero_()
    return model


def _actor_parameters(model: Any) -> list:
    policy = model.policy
    if hasattr(policy, "action_net"):  # PPO: the actor branch of the shared optimizer
        params = list(policy.action_net.parameters()) + [policy.log_std]
        params += list(policy.mlp_extractor.policy_net.parameters())
        if not policy.share_features_extractor:
            params += list(policy.pi_features_extractor.parameters())
        return params
    return list(policy.actor.parameters())


class ActorBurnIn(BaseCallback):
    """SB3 callback: keep the actor fixed for the first ``steps`` env steps while the critic trains.

    The optimizers that hold actor parameters drop those parameters' gradients before each step during the
    burn-in (so Adam leaves them, and its moments, untouched); after ``steps`` training proceeds normally.
    """

    def __init__(self, steps: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(steps, bool) or int(steps) != steps or steps < 0:
            raise ValueError(f"burn-in steps must be an integer >= 0, got {steps!r}")
        self.steps = int(steps)

    def _on_training_start(self) -> None:
        actor_params = {id(p) for p in _actor_parameters(self.model)}
        modules = self.model.policy.modules()
        optimizers = {id(module.optimizer): module.optimizer for module in modules if hasattr(module, "optimizer")}
        self._restore = []
        for optimizer in optimizers.values():
            owned = [p for group in optimizer.param_groups for p in group["params"] if id(p) in actor_params]
            if owned:
                self._restore.append((optimizer, optimizer.step))
                optimizer.step = self._gated(optimizer.step, owned)

    def _on_training_end(self) -> None:
        for optimizer, step in self._restore:
            optimizer.step = step
        self._restore = []

    def _gated(self, step, params):
        def gated_step(*args, **kwargs):
            if self.model.num_timesteps < self.steps:
                for p in params:
                    p.grad = None
            return step(*args, **kwargs)

        return gated_step

    def _on_step(self) -> bool:
        return True


class ResidualAgent:
    """A trained (or untrained) learner combined with its base controller, acting on raw env observations.

    ``predict(obs)`` = ``combine(a_PBC(obs), learner.predict(o'), scale, passivity_guard, …)`` (by default
    ``clip(a_PBC(obs) + scale · learner.predict(o'), −1, 1)``) with ``o'`` =
    :func:`learner_observation` (``[obs, a_PBC(obs)]`` by default) for one observation or a batch: the SB3
    protocol, so :func:`pbc_eval.harness.evaluate` runs it like the PBC. With a :class:`ZeroPolicy` base,
    ``scale=1`` and no base action in the input it is a pure-RL agent on the same features.

    Args:
        model: An SB3 model trained on :class:`ResidualWrapper` / :class:`ResidualVecEnv` (any ``predict``).
        base_policy: The base controller (SB3 ``predict``).
        scale: The wrapper's ``scale``.
        include_base_action: The wrapper's ``include_base_action``.
        metadata: Stored with :meth:`save` (task, algorithm, scenario, …).
        features: The wrapper's ``features``.
        normalizer: Frozen ``VecNormalize`` statistics the learner was trained with (None: raw input).
        passivity_guard: The wrapper's ``passivity_guard`` (:func:`guard_residual`).
        history: The wrapper's ``history``; then ``predict`` keeps the :class:`ActionHistory` as its SB3 ``state``
            (pass ``state`` and ``episode_start`` back as for a recurrent policy; ``state=None`` starts afresh).
    """

    def __init__(
        self,
        model: Any,
        base_policy: Any,
        scale: float = 0.2,
        include_base_action: bool = True,
        metadata: dict[str, Any] | None = None,
        features: str = "none",
        normalizer: ObservationNormalizer | None = None,
        passivity_guard: bool = False,
        history: int = 0,
    ) -> None:
        self.model = model
        self.base_policy = base_policy
        self.scale = _check_scale(scale)
        self.include_base_action = bool(include_base_action)
        self.metadata = dict(metadata or {})
        self.features = _check_features(features)
        self.normalizer = normalizer
        self.passivity_guard = _check_guard(passivity_guard, base_policy)
        self.history = _check_history(history)

    @classmethod
    def from_wrapper(
        cls,
        model: Any,
        wrapper: ResidualWrapper | ResidualVecEnv,
        metadata: dict[str, Any] | None = None,
        normalizer: ObservationNormalizer | None = None,
    ):
        """Build from the model and the :class:`ResidualWrapper` or :class:`ResidualVecEnv` it was trained on."""
        base, scale, include = wrapper.base_policy, wrapper.scale, wrapper.include_base_action
        guard, history = wrapper.passivity_guard, wrapper.history
        return cls(model, base, scale, include, metadata, wrapper.features, normalizer, guard, history)

    @property
    def env_observation_dim(self) -> int | None:
        """Length of the env observation the agent acts on (its learner also sees the base action, the extra
        features and the memory); None if the learner has no observation space."""
        space = getattr(self.model, "observation_space", None)
        if space is None or not space.shape:
            return None
        return int(space.shape[0]) - 2 * self.include_base_action - _unbounded_extra(self.features, self.history)

    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[NDArray[np.float32], Any]:
        """The executed action (float32, in [−1, 1]²) for one observation (obs_dim,) or a batch (N, obs_dim)."""
        observation = np.asarray(observation, dtype=np.float32)
        base_action, output = base_terms(self.base_policy, observation, self.passivity_guard)
        memory = self._memory(observation, state, episode_start)
        history = None if memory is None else memory.features().reshape(observation.shape[:-1] + (-1,))
        augmented = learner_observation(
            observation, base_action, self.include_base_action, self.features, self.normalizer, history
        )
        residual, _ = self.model.predict(augmented, deterministic=deterministic)
        limits = getattr(self.base_policy, "action_limits", None)
        executed = combine(base_action, residual, self.scale, self.passivity_guard, output, limits)
        if memory is None:
            return executed, state
        memory.push(executed.reshape(-1, 2), observation.reshape(-1, observation.shape[-1]))
        return executed, memory

    def _memory(self, observation: NDArray, state: Any, episode_start: Any) -> ActionHistory | None:
        """The history to act on: ``state`` (copied, rows restarted where ``episode_start``) or a fresh one."""
        if not self.history:
            return None
        rows = observation.reshape(-1, observation.shape[-1])
        if not isinstance(state, ActionHistory) or len(state.actions) != len(rows):
            memory = ActionHistory(self.history, len(rows))
            memory.reset(rows)
            return memory
        memory = state.copy()
        if episode_start is not None and np.any(episode_start):
            memory.reset(rows, np.broadcast_to(np.asarray(episode_start, dtype=bool), (len(rows),)))
        return memory

    def save(self, path: str | Path) -> Path:
        """Save as one SB3 zip (``.zip`` appended if missing) with the residual settings inside."""
        path = Path(path)
        path = path if path.suffix == ".zip" else path.with_suffix(path.suffix + ".zip")
        self.model.save(path)
        pure = isinstance(self.base_policy, ZeroPolicy)
        metadata = {
            **self.metadata,
            "mode": "pure" if pure else "residual",
            "scale": self.scale,
            "include_base_action": self.include_base_action,
            "features": self.features,
            "history": self.history,
            "passivity_guard": self.passivity_guard,
            "normalizer": None if self.normalizer is None else self.normalizer.as_dict(),
            "base_policy": type(self.base_policy).__name__,
            "base_gains": _gains_dict(self.base_policy),
            "nominal_params": _params_dict(getattr(self.base_policy, "params", RobotParams())),
            "action_limits": [float(v) for v in getattr(self.base_policy, "action_limits", (100.0, 50.0))],
        }
        write_metadata(path, metadata)
        return path


def _gains_dict(policy: Any) -> dict[str, Any] | None:
    gains = getattr(policy, "gains", None)
    return None if gains is None else dataclasses.asdict(gains)


def _params_dict(params: RobotParams) -> dict[str, float]:
    return {name: float(getattr(params, name)) for name in ("d", "l", "r", "m", "I", "J")}


#: Version of the single-robot envs' reward and episode rules the agents are trained on (``DiffDrive*-v2``).
ENV_VERSION = 2


def env_record(task: str) -> dict[str, Any]:
    """What a saved agent records of the env it was trained on: ``env_id``, ``env_version``, ``package_version``
    and ``observation_layout`` (the env observation's columns, before the learner's own inputs)."""
    from pbc_envs import __version__
    from pbc_envs.scenarios import TASK_IDS

    return {
        "env_id": TASK_IDS[task],
        "env_version": ENV_VERSION,
        "package_version": __version__,
        "observation_layout": list(tasks.OBSERVATION_LAYOUT[task]),
    }


def write_metadata(path: str | Path, metadata: dict[str, Any]) -> None:
    """Add (or replace) the agent metadata file inside an SB3 zip."""
    with zipfile.ZipFile(path, "a") as archive:
        if METADATA_NAME in archive.namelist():
            raise ValueError(f"{path} already holds {METADATA_NAME}")
        archive.writestr(METADATA_NAME, json.dumps(metadata, indent=2, sort_keys=True))


def load_if_agent(path: Path):
    """The ``pbc_eval.policy_loaders`` entry point: :func:`load_agent` for a zip with agent metadata, else None
    (a plain SB3 zip is left to the evaluation package's own loader)."""
    try:
        metadata = read_metadata(path)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None
    return load_agent(path) if metadata else None


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The agent metadata stored in an SB3 zip (empty for a plain SB3 model)."""
    with zipfile.ZipFile(path) as archive:
        if METADATA_NAME not in archive.namelist():
            return {}
        return json.loads(archive.read(METADATA_NAME))


def _base_from_metadata(metadata: dict[str, Any]):
    from baselines import PBCStabilizer, PBCTracker

    classes = {"PBCStabilizer": PBCStabilizer, "PBCTracker": PBCTracker}
    name = metadata.get("base_policy")
    if name == "ZeroPolicy":
        return ZeroPolicy()
    if name not in classes:
        raise ValueError(f"unknown base_policy {name!r} in the agent metadata (expected one of {sorted(classes)})")
    law = classes[name]
    stored = metadata.get("base_gains")  # absent in agents saved before the presets: the paper's gains
    gains = (
        None
        if stored is None
        else law.gains_class(**{k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()})
    )
    return law(RobotParams(**metadata["nominal_params"]), tuple(metadata["action_limits"]), gains)


def check_env_version(metadata: dict[str, Any], path: str | Path) -> None:
    """Compare the env a saved agent records (:func:`env_record`) with this package's: the same version passes;
    another version loads with a warning saying so where the observation layout is unchanged (the action space
    is the same in every version), and is refused with a ``ValueError`` naming both versions where it is not.
    Agents saved before the record were trained on version 1 (same observation layout as version 2)."""
    import warnings

    task = metadata.get("task")
    if task not in tasks.OBSERVATION_LAYOUT or metadata.get("formation"):
        return
    current = env_record(task)
    version = int(metadata.get("env_version", 1))
    if version == current["env_version"]:
        return
    trained_on = metadata.get("env_id", current["env_id"].replace(f"-v{current['env_version']}", f"-v{version}"))
    layout = list(metadata.get("observation_layout", current["observation_layout"]))
    if layout != current["observation_layout"]:
        raise ValueError(
            f"{path}: trained on {trained_on} (env version {version}), this package runs {current['env_id']} "
            f"(version {current['env_version']}) and their observation layouts differ: retrain the agent"
        )
    warnings.warn(
        f"{path}: trained on {trained_on} (env version {version}), running on {current['env_id']} (version "
        f"{current['env_version']}): the observation and action spaces are unchanged, so it loads (the reward "
        "and episode rules may differ)",
        stacklevel=3,
    )


def load_agent(path: str | Path, env: gym.Env | None = None, device: str = "cpu"):
    """Load a model saved by ``pbc-train`` or :meth:`ResidualAgent.save`.

    Returns a :class:`ResidualAgent` for models saved by :meth:`ResidualAgent.save` (base controller rebuilt
    from the stored nominal parameters, or from ``env`` with ``for_env`` if given; a pure agent with features or
    normalization keeps its :class:`ZeroPolicy` base) and the bare SB3 model for plain pure-RL zips; all have
    ``predict`` on raw env observations.
    """
    path = Path(path)
    if not path.exists() and path.with_suffix(path.suffix + ".zip").exists():
        path = path.with_suffix(path.suffix + ".zip")
    metadata = read_metadata(path)
    check_env_version(metadata, path)
    algo = metadata.get("algo")
    algorithms = _algorithms()
    if algo not in algorithms:
        raise ValueError(f"{path}: algo must be one of {list(algorithms)} in the metadata, got {algo!r}")
    model = algorithms[algo].load(path, device=device)
    if "base_policy" not in metadata:
        return model
    if metadata["base_policy"] == "ZeroPolicy" or env is None:
        base = _base_from_metadata(metadata)
    elif metadata["base_policy"] in ("PBCStabilizer", "PBCTracker"):  # the env's nominal model, the stored gains
        stored = _base_from_metadata(metadata)
        base = type(stored).for_env(env, stored.gains)
    else:  # the formation law, rebuilt from the env
        base = base_controller_for(env)
    normalizer = metadata.get("normalizer")
    return ResidualAgent(
        model,
        base,
        metadata["scale"],
        metadata["include_base_action"],
        metadata,
        metadata.get("features", "none"),
        None if normalizer is None else ObservationNormalizer(**normalizer),
        bool(metadata.get("passivity_guard", False)),
        int(metadata.get("history", 0)),
    )
