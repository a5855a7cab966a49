"""The saved-agent format every learner kind shares: one stable-baselines3 zip with a JSON metadata entry inside
(:data:`METADATA_NAME`, :func:`write_metadata`, :func:`read_metadata`).

The metadata records the SB3 algorithm (``algo``: :data:`ALGORITHMS`, :func:`load_model`), the learner kind
(``mode``, which :mod:`agents.registry` dispatches on), the base law (:func:`base_record`, rebuilt by
:func:`base_from_metadata`) and the env the agent was trained on (:func:`env_record`, compared with this package's by
:func:`check_env_version`). The kinds' own settings (scale, features, normalizer, …) sit beside these keys.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
import zipfile
from pathlib import Path
from typing import Any

from pbc_envs import tasks
from pbc_envs.dynamics import RobotParams
from pbc_eval.models import AGENT_METADATA

__all__ = [
    "METADATA_NAME",
    "ENV_VERSION",
    "ALGORITHMS",
    "algorithms",
    "load_model",
    "env_record",
    "check_env_version",
    "write_metadata",
    "read_metadata",
    "gains_record",
    "params_record",
    "base_record",
    "base_from_metadata",
]

#: Metadata file stored inside the SB3 zip.
METADATA_NAME = AGENT_METADATA  # the entry pbc_eval.models recognizes
#: Version of the single-robot envs' reward and episode rules the agents are trained on (``DiffDrive*-v2``).
ENV_VERSION = 2
#: The SB3 algorithms a saved agent may name (its ``algo``).
ALGORITHMS = ("sac", "td3", "ppo")


def algorithms() -> dict[str, type]:
    """The SB3 algorithm class of each name in :data:`ALGORITHMS` (imports stable-baselines3)."""
    from stable_baselines3 import PPO, SAC, TD3

    return {"sac": SAC, "td3": TD3, "ppo": PPO}


def load_model(path: str | Path, metadata: dict[str, Any], device: str = "cpu") -> Any:
    """The SB3 model of a saved agent, by the algorithm its metadata names; ``ValueError`` for another one."""
    algo = metadata.get("algo")
    classes = algorithms()
    if algo not in classes:
        raise ValueError(f"{path}: algo must be one of {list(classes)} in the metadata, got {algo!r}")
    return classes[algo].load(path, device=device)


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


def check_env_version(metadata: dict[str, Any], path: str | Path) -> None:
    """Compare the env a saved agent records (:func:`env_record`) with this package's: the same version passes;
    another version loads with a warning saying so where the observation layout is unchanged (the action space
    is the same in every version), and is refused with a ``ValueError`` naming both versions where it is not.
    Agents saved before the record were trained on version 1 (same observation layout as version 2)."""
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


def write_metadata(path: str | Path, metadata: dict[str, Any]) -> None:
    """Add (or replace) the agent metadata file inside an SB3 zip."""
    with zipfile.ZipFile(path, "a") as archive:
        if METADATA_NAME in archive.namelist():
            raise ValueError(f"{path} already holds {METADATA_NAME}")
        archive.writestr(METADATA_NAME, json.dumps(metadata, indent=2, sort_keys=True))


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The agent metadata stored in an SB3 zip (empty for a plain SB3 model)."""
    with zipfile.ZipFile(path) as archive:
        if METADATA_NAME not in archive.namelist():
            return {}
        return json.loads(archive.read(METADATA_NAME))


def gains_record(policy: Any) -> dict[str, Any] | None:
    """The base law's gains as a dict (None for a base without gains)."""
    gains = getattr(policy, "gains", None)
    return None if gains is None else dataclasses.asdict(gains)


def params_record(params: RobotParams) -> dict[str, float]:
    """The nominal robot parameters a base law was built for."""
    return {name: float(getattr(params, name)) for name in ("d", "l", "r", "m", "I", "J")}


def base_record(policy: Any) -> dict[str, Any]:
    """What a saved agent stores of its base law: ``base_policy`` (its class name), ``base_gains``,
    ``nominal_params`` and ``action_limits`` (a base without parameters or limits: the defaults)."""
    return {
        "base_policy": type(policy).__name__,
        "base_gains": gains_record(policy),
        "nominal_params": params_record(getattr(policy, "params", RobotParams())),
        "action_limits": [float(v) for v in getattr(policy, "action_limits", (100.0, 50.0))],
    }


def base_from_metadata(metadata: dict[str, Any]) -> Any:
    """The Theorem 1 base law a saved agent records (:func:`base_record`): :class:`~baselines.PBCStabilizer` or
    :class:`~baselines.PBCTracker` with the stored gains (absent: the paper's), nominal model and action limits."""
    from baselines import PBCStabilizer, PBCTracker

    classes = {"PBCStabilizer": PBCStabilizer, "PBCTracker": PBCTracker}
    name = metadata.get("base_policy")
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
