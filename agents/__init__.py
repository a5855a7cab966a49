"""Learners on top of the PBC baselines (stable-baselines3 + torch), one subpackage per concern:

* :mod:`agents.residual` — the residual learner: its envs, input features, memory, passivity guard, SB3 helpers
  and the saved residual (or pure) agent.
* :mod:`agents.certified` — the certified learners, whose every policy keeps Theorem 1's energy balance: learned
  damping (:mod:`agents.certified.damping`) and the learned potential searched by CMA-ES
  (:mod:`agents.certified.shaping`).
* :mod:`agents.formation` — the formation followers' shared learners (:mod:`agents.formation.followers`).
* :mod:`agents.training` — ``pbc-train`` (:mod:`agents.training.pbc_train`, ``python -m agents.training``), its
  argument checks, training-only rewards, the scenario mixture and the resumable checkpoints.
* :mod:`agents.protocol` — the comparison protocol (``python -m agents.protocol.compare``), its grid, statistics
  and the Ray backend.
* :mod:`agents.zoo` — RL Baselines3 Zoo glue (the names ``hyperparams/*.yml`` point at).

Below them, shared by several: :mod:`agents.saved` (the saved-agent format), :mod:`agents.scoring` (scores and the
no-harm selection rule) and :mod:`agents.registry` (the saved-agent kinds and their one loader). The top layer: it
uses ``pbc_envs``, ``baselines`` and ``pbc_eval``; ``pbc_eval`` loads the saved agents through the
``pbc_eval.policy_loaders`` entry point (:func:`agents.registry.load_if_agent`).

Importing the package registers its learner kinds by the module of their loader, imported only when a file of that
kind is loaded (``gymnasium.register`` style); the learner modules do not import the registry.
"""

from agents.registry import register_kind

register_kind("residual", "agents.residual.agent:load_saved")
register_kind("pure", "agents.residual.agent:load_saved")
register_kind("damping", "agents.certified.damping:load_saved")
register_kind("pbc-envs learned potential", "agents.certified.shaping:load_saved")  # shape.json (--mode shaping)
