"""Reference controllers for the pbc-envs tasks, all with stable-baselines3's ``predict`` protocol.

One module per law (``pbc_stabilizer``, ``pbc_tracker``, ``pbc_formation``, ``kanayama``, ``polar``), the shared
Theorem 1 input (``theorem1``), the classical velocity loop, the gain presets (``policy``) and the CBF-QP safety filter
on any policy's actions (``safety_filter``). The package
depends on ``pbc_envs`` only.
"""

from typing import Any

from baselines.pbc_formation import PBCFormation
from baselines.pbc_stabilizer import PBCStabilizer, StabilizerGains
from baselines.pbc_tracker import PBCTracker, TrackerGains
from baselines.policy import ObservationPolicy
from baselines.safety_filter import SafetyFilter, SafetyGains

__all__ = [
    "PBCStabilizer",
    "PBCTracker",
    "PBCFormation",
    "StabilizerGains",
    "TrackerGains",
    "ObservationPolicy",
    "SafetyFilter",
    "SafetyGains",
    "pbc_for_env",
]


def pbc_for_env(
    env: Any, gains: Any = "paper", sampled_data: bool = False
) -> PBCStabilizer | PBCTracker | PBCFormation:
    """The paper's PBC for any pbc-envs env, with gains ``gains`` (``"paper"``, ``"tuned"`` or a gains object) and
    optionally in its sampled-data form (:mod:`baselines.sampled_data`):
    :class:`PBCFormation` for the formation env (its ``predict`` is the follower law), :class:`PBCStabilizer`
    or :class:`PBCTracker` for a single-robot env or a vector env (told apart by the stabilizer's
    ``phase_frequency``)."""
    if hasattr(env, "possible_agents"):
        return PBCFormation.for_env(env, gains=gains, sampled_data=sampled_data)
    law = PBCStabilizer if hasattr(env.unwrapped, "phase_frequency") else PBCTracker
    return law.for_env(env, gains, sampled_data=sampled_data)
