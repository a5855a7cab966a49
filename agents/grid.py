"""The comparison grid's vocabulary, shared by the serial runner (:mod:`agents.compare`) and the Ray backend
(:mod:`agents.sweep`): run names, the test jobs, and the one function that scores a policy on the test starts."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "TRAINING_SCENARIO",
    "BASELINES",
    "run_name",
    "log_path",
    "EvalJob",
    "guarded",
    "load_policy",
    "scenario_scores",
]

#: The scenario every agent of the grid trains on (:mod:`pbc_envs.scenarios`).
TRAINING_SCENARIO = "randomized"
#: The PBC presets and the classical law of each task (built-in names of :func:`pbc_eval.harness.make_policy`).
BASELINES = {"track": ["pbc", "pbc-tuned", "kanayama"], "stabilize": ["pbc", "pbc-tuned", "polar"]}


def run_name(task: str, agent: str, seed: int) -> str:
    """The run's folder: ``<task>-<training scenario>-<agent>-s<seed>``."""
    return f"{task}-{TRAINING_SCENARIO}-{agent}-s{seed}"


def log_path(runs: Path, command: list[str]) -> Path:
    """Where the output of a training command goes: ``<runs>/<run name>.log``."""
    return runs / f"{command[command.index('--run-name') + 1]}.log"


@dataclass(frozen=True)
class EvalJob:
    """One test of the grid: a policy of one task under one scenario (:func:`scenario_scores`)."""

    task: str
    scenario: str
    policy: str
    """a baseline name (:data:`BASELINES`) or the path of a saved agent (``model.zip``)"""
    guard: bool = False
    """the saved agent behind the passivity guard (:func:`guarded`)"""

    @property
    def saved(self) -> bool:
        """Whether the policy is a saved agent (else a baseline)."""
        return self.policy not in BASELINES[self.task]


def guarded(agent: Any) -> Any:
    """The agent with :func:`agents.residual.guard_residual` on: its residual never injects energy into Ĥ."""
    from agents.residual import ResidualAgent

    return ResidualAgent(
        agent.model,
        agent.base_policy,
        agent.scale,
        agent.include_base_action,
        agent.metadata,
        agent.features,
        agent.normalizer,
        passivity_guard=True,
        history=agent.history,
    )


def load_policy(path: str | Path, guard: bool = False) -> Any:
    """The saved agent at ``path`` (:func:`agents.residual.load_agent`), :func:`guarded` if ``guard``."""
    from agents.residual import load_agent

    agent = load_agent(path)
    return guarded(agent) if guard else agent


def scenario_scores(policy: Any, task: str, scenario: str, test_starts: int, test_seed: int) -> dict[str, Any]:
    """One policy under one scenario from the ``test_starts`` seeded starts of ``test_seed``, batched
    (:func:`pbc_eval.harness.evaluate_batch`): per-start lists ``rmse_position``, ``final_position_error``
    (m) and ``failed``, plus their means and the failure count."""
    from pbc_envs.scenarios import scenario_kwargs
    from pbc_eval.harness import evaluate_batch, scenario_set

    seeds = [s.seed for s in scenario_set(task, test_starts, seed=test_seed, include_paper=False)]
    metrics = evaluate_batch(policy, task, seeds, scenario_kwargs(task, scenario))
    return {
        "per_start_rmse": [float(v) for v in metrics["rmse_position"]],
        "per_start_final_error": [float(v) for v in metrics["final_position_error"]],
        "rmse_position": float(np.mean(metrics["rmse_position"])),
        "final_position_error": float(np.mean(metrics["final_position_error"])),
        "failures": int(np.sum(metrics["failed"])),
    }
