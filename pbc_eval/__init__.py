"""pbc_eval: evaluation of controllers and agents on the pbc-envs tasks (the harness behind ``pbc-eval``).

* :mod:`pbc_eval.harness` — :func:`evaluate` (per-episode records and a summary table) and :func:`evaluate_batch`
  (one vector env for all starts), the metrics as pure functions, seeded scenario sets, built-in policies;
* :mod:`pbc_eval.models` — loading saved agents (SB3 zips; ``pbc-train`` agents through a registered loader);
* :mod:`pbc_eval.formation` — the paper's formation scenarios and their table rows;
* :mod:`pbc_eval.figures`, :mod:`pbc_eval.formation_figures` — the paper's figures from recorded runs;
* :mod:`pbc_eval.cli` — the ``pbc-eval`` command.

It depends on ``pbc_envs`` (the envs) and ``baselines`` (the control laws), never on ``agents``.
"""

from __future__ import annotations

from pbc_eval.harness import evaluate, evaluate_batch, make_policy, scenario_set
from pbc_eval.models import load_saved_policy

__all__ = ["evaluate", "evaluate_batch", "make_policy", "scenario_set", "load_saved_policy"]
