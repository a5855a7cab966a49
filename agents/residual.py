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

This module is the public face of the pieces below, each in its own module; it re-exports them all (import from
here).

* :class:`~agents.residual_envs.ResidualWrapper` — a Gymnasium wrapper whose action is the residual; any SB3
  algorithm trains on it.
* :class:`~agents.residual_envs.ResidualVecEnv` — the same semantics as an SB3 ``VecEnvWrapper`` over a batched
  env (e.g. :class:`pbc_envs.sb3.SB3VecEnvAdapter` over the native vector envs): one batched PBC call per step.
* :func:`~agents.residual_features.learner_observation` — the learner's input, in one place:
  :math:`o' = [o,\ a_\mathrm{PBC}(o),\ \phi(o)]` with optional features :math:`\phi` (``features="tracking_error"``:
  the tracking error in the reference frame, :func:`~agents.residual_features.tracking_error_features`), optionally
  normalized (:class:`~agents.residual_features.ObservationNormalizer`, the frozen statistics of SB3's
  ``VecNormalize``). The PBC always sees the raw observation.
* :class:`~agents.residual_memory.ActionHistory` — the learner memory (``history``): the last executed actions and
  velocities and a leaky error integral.
* :class:`~agents.residual_envs.ZeroPolicy` — base action 0: with ``scale=1`` and no base action in the input, the
  "residual" agent is plain (pure) RL on the same features, so both modes share one code path.
* :func:`~agents.residual_training.zero_init_residual` — zero the last actor layer of an SB3 SAC, TD3 or PPO model
  (with :class:`~agents.residual_training.ActorBurnIn`, the SB3 model helpers).
* :class:`~agents.residual_agent.ResidualAgent` — learner + base controller with SB3's ``predict`` on the *raw* env
  observation, so the evaluation harness runs it like any policy; :meth:`ResidualAgent.save` /
  :func:`~agents.residual_agent.load_agent`.
* :func:`~agents.residual_guard.guard_residual` — the passivity guard (``passivity_guard=True`` on the wrapper, the
  vec-env and the agent): the residual input never injects energy into the PBC's shaped storage,
  :math:`\bar y^\top\Delta u \le 0` (:func:`~agents.residual_guard.combine`: how the residual meets the PBC).
"""

from __future__ import annotations

# Everything the split-up module defined stays importable from here (its public API, the names other modules
# import, the private helpers some of them use, the classes old pickles name); ``__all__`` is the public API.
from agents.residual_agent import (  # noqa: F401
    ENV_VERSION,
    METADATA_NAME,
    ResidualAgent,
    _base_from_metadata,
    _gains_dict,
    _params_dict,
    check_env_version,
    env_record,
    load_agent,
    load_if_agent,
    read_metadata,
    write_metadata,
)
from agents.residual_envs import ResidualVecEnv, ResidualWrapper, ZeroPolicy, base_controller_for
from agents.residual_features import (  # noqa: F401
    FEATURES,
    ObservationNormalizer,
    _check_features,
    _learner_space,
    _unbounded_extra,
    augment_observation,
    learner_observation,
    tracking_error_features,
)
from agents.residual_guard import _check_guard, _check_scale, base_terms, combine, guard_residual  # noqa: F401
from agents.residual_memory import ERROR_COLUMNS, INTEGRAL_STEPS, ActionHistory, _check_history  # noqa: F401
from agents.residual_training import (  # noqa: F401
    ALGORITHMS,
    ActorBurnIn,
    _actor_parameters,
    _algorithms,
    zero_init_residual,
)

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
