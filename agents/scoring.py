"""How the learners are scored, shared by training, the certified learners' searches and the comparison protocol:
:func:`scenario_scores` (a policy on seeded starts of one scenario) and :func:`no_harm_score` (the model
selection rule that keeps the base rather than an agent worse than it somewhere it was checked).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["scenario_scores", "NO_HARM_WEIGHT", "no_harm_score"]

#: Weight of a rise above the base in :func:`no_harm_score`.
NO_HARM_WEIGHT = 10.0


def scenario_scores(
    policy: Any, task: str, scenario: str, test_starts: int, test_seed: int, episode_seconds: float | None = None
) -> dict[str, Any]:
    """One policy under one scenario from the ``test_starts`` seeded starts of ``test_seed``, batched
    (:func:`pbc_eval.harness.evaluate_batch`): per-start lists ``rmse_position``, ``final_position_error``
    (m) and ``failed``, plus their means and the failure count. ``episode_seconds``: the env's episode length
    (None: its default, 60 s)."""
    from pbc_envs.scenarios import scenario_kwargs
    from pbc_eval.harness import evaluate_batch, scenario_set

    seeds = [s.seed for s in scenario_set(task, test_starts, seed=test_seed, include_paper=False)]
    kwargs = scenario_kwargs(task, scenario)
    if episode_seconds is not None:
        kwargs["episode_seconds"] = episode_seconds
    metrics = evaluate_batch(policy, task, seeds, kwargs)
    return {
        "per_start_rmse": [float(v) for v in metrics["rmse_position"]],
        "per_start_final_error": [float(v) for v in metrics["final_position_error"]],
        "rmse_position": float(np.mean(metrics["rmse_position"])),
        "final_position_error": float(np.mean(metrics["final_position_error"])),
        "failures": int(np.sum(metrics["failed"])),
    }


def no_harm_score(rmse: dict[str, float], base_rmse: dict[str, float]) -> float:
    """``mean_s ρ_s + 10 Σ_s max(0, ρ_s − 1)`` with ``ρ_s = RMSE_s / RMSE_s(base)`` over the validation scenarios
    s (lower is better; the base itself scores 1): gains on average count, a loss on any scenario counts ten
    times, so selection keeps the base rather than an agent that is worse than it somewhere it was checked."""
    ratios = np.array([rmse[name] / max(base_rmse[name], 1e-12) for name in base_rmse])
    return float(ratios.mean() + NO_HARM_WEIGHT * np.maximum(ratios - 1.0, 0.0).sum())
