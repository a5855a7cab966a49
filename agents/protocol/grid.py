"""The comparison grid's vocabulary, shared by the serial runner (:mod:`agents.protocol.compare`) and the Ray backend
(:mod:`agents.protocol.sweep`): run names, the test jobs and how a job's saved agent is loaded (the function that
scores a policy on the test starts is :func:`agents.scoring.scenario_scores`). A run is found by :func:`run_dir`, in a
training folder or among the shipped agents (:mod:`agents.pretrained`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents import pretrained

__all__ = [
    "TRAINING_SCENARIO",
    "TRAINABLE_SCENARIOS",
    "BASELINES",
    "run_name",
    "run_dir",
    "log_path",
    "EvalJob",
    "guarded",
    "load_policy",
]

#: The scenario the agents of the grid train on by default (:mod:`pbc_envs.scenarios`; ``--training-scenario``).
TRAINING_SCENARIO = "randomized"
#: The scenarios an agent of the grid may train on: the training distributions, never a test scenario.
TRAINABLE_SCENARIOS = ("randomized", "randomized-traction")
#: The PBC presets and the classical law of each task (built-in names of :func:`pbc_eval.harness.make_policy`).
BASELINES = {"track": ["pbc", "pbc-tuned", "kanayama"], "stabilize": ["pbc", "pbc-tuned", "polar"]}


def run_name(task: str, agent: str, seed: int, scenario: str = TRAINING_SCENARIO) -> str:
    """The run's folder: ``<task>-<training scenario>-<agent>-s<seed>``."""
    return f"{task}-{scenario}-{agent}-s{seed}"


def run_dir(runs: Path, task: str, agent: str, seed: int, scenario: str = TRAINING_SCENARIO) -> Path:
    """The folder of a run: ``<runs>/<run name>`` (:func:`run_name`) in a training folder; where ``runs`` holds the
    shipped agents' index (``models/``, :mod:`agents.pretrained`), the shipped agent trained as ``agent`` on
    ``scenario``: ``<runs>/<task>/<pretrained name>/s<seed>`` (a run that is not shipped: a folder that does not
    exist)."""
    if (Path(runs) / pretrained.INDEX_NAME).is_file():
        name = pretrained.shipped_name(task, agent, scenario, runs)
        if name is not None:
            return pretrained.folder(runs, task, name, seed)
    return Path(runs) / run_name(task, agent, seed, scenario)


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
    """The agent with :func:`agents.residual.guard.guard_residual` on: its residual never injects energy into Ĥ."""
    from agents.residual.agent import ResidualAgent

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
        slip_gate=agent.slip_gate,
    )


def load_policy(path: str | Path, guard: bool = False) -> Any:
    """The saved agent at ``path`` (:func:`agents.registry.load_agent`), :func:`guarded` if ``guard``."""
    from agents.registry import load_agent

    agent = load_agent(path)
    return guarded(agent) if guard else agent
