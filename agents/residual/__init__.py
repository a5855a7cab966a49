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

The pieces, each in its own module (import from the module that defines a name):

* :class:`~agents.residual.envs.ResidualWrapper` — a Gymnasium wrapper whose action is the residual; any SB3
  algorithm trains on it.
* :class:`~agents.residual.envs.ResidualVecEnv` — the same semantics as an SB3 ``VecEnvWrapper`` over a batched
  env (e.g. :class:`pbc_envs.sb3.SB3VecEnvAdapter` over the native vector envs): one batched PBC call per step.
* :func:`~agents.residual.features.learner_observation` — the learner's input, in one place:
  :math:`o' = [o,\ a_\mathrm{PBC}(o),\ \phi(o)]` with optional features :math:`\phi` (``features="tracking_error"``:
  the tracking error in the reference frame, :func:`~agents.residual.features.tracking_error_features`), optionally
  normalized (:class:`~agents.residual.features.ObservationNormalizer`, the frozen statistics of SB3's
  ``VecNormalize``). The PBC always sees the raw observation.
* :class:`~agents.residual.memory.ActionHistory` — the learner memory (``history``): the last executed actions and
  velocities and a leaky error integral.
* :class:`~agents.residual.envs.ZeroPolicy` — base action 0: with ``scale=1`` and no base action in the input, the
  "residual" agent is plain (pure) RL on the same features, so both modes share one code path.
* :func:`~agents.residual.training.zero_init_residual` — zero the last actor layer of an SB3 SAC, TD3 or PPO model
  (with :class:`~agents.residual.training.ActorBurnIn`, the SB3 model helpers).
* :class:`~agents.residual.agent.ResidualAgent` — learner + base controller with SB3's ``predict`` on the *raw* env
  observation, so the evaluation harness runs it like any policy; :meth:`ResidualAgent.save`, loaded back by
  :func:`agents.registry.load_agent` (the ``residual`` and ``pure`` kinds: :func:`~agents.residual.agent.load_saved`).
* :func:`~agents.residual.guard.guard_residual` — the passivity guard (``passivity_guard=True`` on the wrapper, the
  vec-env and the agent): the residual input never injects energy into the PBC's shaped storage,
  :math:`\bar y^\top\Delta u \le 0` (:func:`~agents.residual.guard.combine`: how the residual meets the PBC).
* :func:`~agents.residual.gate.slip_gate` — the slip gate (``slip_gate=`` width, with ``features="sensors"``): the
  residual times :math:`\gamma(\varsigma)` of the wheels' measured slip, so a robot that grips executes its PBC.
"""
