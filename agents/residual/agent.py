"""The residual agent: :class:`ResidualAgent` (learner + base controller, SB3 ``predict`` on the raw env observation),
saved as one SB3 zip with its settings inside (:meth:`ResidualAgent.save`, the format of :mod:`agents.saved`) and
loaded back with its base controller rebuilt (:func:`load_saved`, the loader of the ``residual`` and ``pure`` kinds
of :mod:`agents.registry`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.residual.envs import ResidualVecEnv, ResidualWrapper, ZeroPolicy, base_controller_for
from agents.residual.features import (
    ObservationNormalizer,
    check_features,
    learner_observation,
    paper_observation,
    sensors_for,
    unbounded_extra,
)
from agents.residual.gate import check_slip_gate, gate_of
from agents.residual.guard import base_terms, check_guard, check_scale, combine
from agents.residual.memory import ActionHistory, check_history
from agents.saved import base_from_metadata, base_record, env_record, load_model, write_metadata
from pbc_envs import tasks

__all__ = ["ResidualAgent", "load_saved"]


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
        slip_gate: The wrapper's ``slip_gate`` (:mod:`agents.residual.gate`).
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
        slip_gate: float = 0.0,
    ) -> None:
        self.model = model
        self.base_policy = base_policy
        self.scale = check_scale(scale)
        self.include_base_action = bool(include_base_action)
        self.metadata = dict(metadata or {})
        self.features = check_features(features)
        self.normalizer = normalizer
        self.passivity_guard = check_guard(passivity_guard, base_policy)
        self.history = check_history(history)
        self.slip_gate = check_slip_gate(slip_gate, self.features, base_policy)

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
        return cls(
            model, base, scale, include, metadata, wrapper.features, normalizer, guard, history, wrapper.slip_gate
        )

    @property
    def sensors(self) -> Any:
        """The :class:`pbc_envs.sensors.Sensors` whose readings the agent's observations must carry
        (``features="sensors"``: :func:`pbc_eval.harness.evaluate` then wraps its envs in
        :mod:`pbc_envs.wrappers`), else None."""
        return sensors_for(self.features)

    @property
    def env_observation_dim(self) -> int | None:
        """Length of the env observation the agent acts on (its learner also sees the base action, the extra
        features and the memory); None if the learner has no observation space."""
        space = getattr(self.model, "observation_space", None)
        if space is None or not space.shape:
            return None
        return int(space.shape[0]) - 2 * self.include_base_action - unbounded_extra(self.features, self.history)

    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[NDArray[np.float32], Any]:
        """The executed action (float32, in [−1, 1]²) for one observation (obs_dim,) or a batch (N, obs_dim)."""
        sensed = np.asarray(observation, dtype=np.float32)
        observation = paper_observation(sensed, self.features)
        base_action, output = base_terms(self.base_policy, observation, self.passivity_guard)
        memory = self._memory(observation, state, episode_start)
        history = None if memory is None else memory.features().reshape(observation.shape[:-1] + (-1,))
        augmented = learner_observation(
            sensed, base_action, self.include_base_action, self.features, self.normalizer, history
        )
        residual, _ = self.model.predict(augmented, deterministic=deterministic)
        limits = getattr(self.base_policy, "action_limits", None)
        gate = gate_of(self.base_policy, sensed, self.slip_gate)
        executed = combine(base_action, residual, self.scale, self.passivity_guard, output, limits, gate)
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
        record = {}  # an agent of a single-robot task saved now runs on this package's env version
        if self.metadata.get("task") in tasks.OBSERVATION_LAYOUT and not self.metadata.get("formation"):
            record = env_record(self.metadata["task"])
        metadata = {
            **record,
            **self.metadata,
            "mode": "pure" if pure else "residual",
            "scale": self.scale,
            "include_base_action": self.include_base_action,
            "features": self.features,
            "history": self.history,
            "passivity_guard": self.passivity_guard,
            "slip_gate": self.slip_gate,
            "normalizer": None if self.normalizer is None else self.normalizer.as_dict(),
            **base_record(self.base_policy),
        }
        write_metadata(path, metadata)
        return path


def load_saved(path: str | Path, metadata: dict[str, Any], env: gym.Env | None = None, device: str = "cpu"):
    """Load a model saved by ``pbc-train`` (modes ``residual`` and ``pure``) or :meth:`ResidualAgent.save`, whose
    metadata is ``metadata`` (the loader of the ``residual`` and ``pure`` kinds: call
    :func:`agents.registry.load_agent`).

    Returns a :class:`ResidualAgent` for models saved by :meth:`ResidualAgent.save` (base controller rebuilt
    from the stored nominal parameters, or from ``env`` with ``for_env`` if given; a pure agent with features or
    normalization keeps its :class:`ZeroPolicy` base) and the bare SB3 model for plain pure-RL zips; all have
    ``predict`` on raw env observations.
    """
    model = load_model(path, metadata, device)
    if "base_policy" not in metadata:
        return model
    if metadata["base_policy"] == "ZeroPolicy":
        base = ZeroPolicy()
    elif env is None:
        base = base_from_metadata(metadata)
    elif metadata["base_policy"] in ("PBCStabilizer", "PBCTracker"):  # the env's nominal model, the stored gains
        stored = base_from_metadata(metadata)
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
        float(metadata.get("slip_gate", 0.0)),
    )
