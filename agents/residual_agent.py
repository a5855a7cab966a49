"""The residual agent and its save/load: :class:`ResidualAgent` (learner + base controller, SB3 ``predict`` on the
raw env observation), saved as one SB3 zip with its settings inside (:meth:`ResidualAgent.save`,
:func:`write_metadata`, :func:`read_metadata`, the env record :func:`env_record` / :func:`check_env_version`) and
loaded back with its base controller rebuilt (:func:`load_agent`; :func:`load_if_agent` is the
``pbc_eval.policy_loaders`` entry point).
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

from agents.residual_envs import ResidualVecEnv, ResidualWrapper, ZeroPolicy, base_controller_for
from agents.residual_features import ObservationNormalizer, _check_features, _unbounded_extra, learner_observation
from agents.residual_guard import _check_guard, _check_scale, base_terms, combine
from agents.residual_memory import ActionHistory, _check_history
from agents.residual_training import _algorithms
from pbc_envs import tasks
from pbc_envs.dynamics import RobotParams
from pbc_eval.models import AGENT_METADATA

__all__ = [
    "METADATA_NAME",
    "ENV_VERSION",
    "ResidualAgent",
    "env_record",
    "check_env_version",
    "write_metadata",
    "read_metadata",
    "load_if_agent",
    "load_agent",
]


#: Metadata file stored inside the SB3 zip.
METADATA_NAME = AGENT_METADATA  # the entry pbc_eval.models recognizes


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
    """The ``pbc_eval.policy_loaders`` entry point: :func:`load_agent` for a zip with agent metadata, the law of a
    ``pbc-train --mode shaping`` ``shape.json``, else None (a plain SB3 zip is left to the evaluation package's own
    loader)."""
    if Path(path).suffix == ".json":  # a learned potential of ``pbc-train --mode shaping``
        from agents.shaping import load_if_shape

        return load_if_shape(Path(path))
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
    if metadata.get("mode") == "damping":
        from agents.certified import LearnedDampingAgent

        stored = _base_from_metadata(metadata)
        base = stored if env is None else type(stored).for_env(env, stored.gains)
        stats = metadata.get("normalizer")
        return LearnedDampingAgent(model, base, metadata, None if stats is None else ObservationNormalizer(**stats))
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
