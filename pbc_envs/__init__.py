"""pbc-envs: port-Hamiltonian differential-drive robot environments and passivity-based control baselines.

Importing the package registers the Gymnasium envs ``pbc_envs/DiffDriveStabilize-v2`` and
``pbc_envs/DiffDriveTrack-v2`` (with their native vector versions for ``gym.make_vec``). The envs end their
episodes themselves after ``episode_seconds`` (60 s at any ``dt``), so no ``TimeLimit`` is registered.

The house: :mod:`pbc_envs.dynamics` (the plant, readable NumPy) and :mod:`pbc_envs.tasks` (observation, reward
and failure equations) are pure functions; :mod:`pbc_envs.robot_tasks` puts them together as one object per task
(``StabilizeTask``, ``TrackTask``: bounds, observe, reward, terminal, initial states, perturbations, one batched
step through the private compiled kernel ``pbc_envs._kernels``); the single envs (:mod:`pbc_envs.envs`), the
native vector envs (:mod:`pbc_envs.vector`) and the formation envs (:mod:`pbc_envs.formation_v0`; with bodies,
obstacles and layouts :mod:`pbc_envs.formation_v1`, registered as ``pbc_envs/Formation-v1`` on import) are thin
shells over those objects. Nothing here imports the controllers (``baselines``) or the agents.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from pbc_envs.actuator import Actuator
from pbc_envs.dynamics import RobotParams
from pbc_envs.envs.stabilize import DiffDriveStabilizeEnv
from pbc_envs.envs.track import DiffDriveTrackEnv
from pbc_envs.references import CircleReference, LineReference, Reference
from pbc_envs.robot_tasks import EPISODE_SECONDS
from pbc_envs.sensors import Sensors
from pbc_envs.traction import Traction

__all__ = [
    "RobotParams",
    "Traction",
    "Actuator",
    "Sensors",
    "DiffDriveStabilizeEnv",
    "DiffDriveTrackEnv",
    "Reference",
    "CircleReference",
    "LineReference",
    "EPISODE_SECONDS",
]
__version__ = "0.1.0"

_ENVS = {
    "pbc_envs/DiffDriveStabilize-v2": "pbc_envs.envs.stabilize:DiffDriveStabilizeEnv",
    "pbc_envs/DiffDriveTrack-v2": "pbc_envs.envs.track:DiffDriveTrackEnv",
}
# Native vector envs (pbc_envs.vector) for gym.make_vec(..., vectorization_mode="vector_entry_point").
_VECTOR_ENVS = {
    "pbc_envs/DiffDriveStabilize-v2": "pbc_envs.vector:DiffDriveStabilizeVectorEnv",
    "pbc_envs/DiffDriveTrack-v2": "pbc_envs.vector:DiffDriveTrackVectorEnv",
}

for _env_id, _entry_point in _ENVS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point=_entry_point,
            vector_entry_point=_VECTOR_ENVS[_env_id],
        )
