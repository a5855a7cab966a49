"""Plants that no table names: the shipped SAC residuals against their base (the tuned PBC) on plants outside the
training distribution, one departure at a time, beyond the two out-of-distribution scenarios of the comparison.

Every plant lies outside ``randomized`` (``pbc_envs.scenarios.TRAINING_RANDOMIZATION``, ``TRAINING_DELAY``) in at
least one parameter (tested); the controllers keep the paper's model (``nominal_params``), as in ``heavy``:

| plant | departure |
|---|---|
| ``delay-3``, ``delay-4``, ``delay-6`` | a control delay of 3, 4, 6 steps (150, 200, 300 ms; training: 0–2) |
| ``light-0.4`` | m, I, J × 0.4 (training: 0.7–1.8) |
| ``heavy-2.5`` | m, I, J × 2.5 |
| ``yaw-heavy`` | m × 1.3, I × 0.6, J × 2.4: an inertia ratio no plant of ``randomized`` has |
| ``damping-4`` | the damping R₂₂ = diag(10, 5) × 4 (training: 0.01–1.5) |

Each agent's five training seeds and the base run the same ``starts`` seeded starts (seed 99, disjoint from the
test starts of seeds 0 and 7, the selection starts of seed 1000 and the tuning starts of seeds 2000 and 3000), with
the statistics of the comparison (:func:`agents.protocol.compare.row_statistics`: rliable IQM change against the base
with its 95 % stratified-bootstrap interval, and the worst seed's change of the mean RMSE).

    python experiments/stress_plants.py --out docs/results/stress-plants    # about 3 min on one core
    python experiments/stress_plants.py --starts 2 --plants delay-4 --tasks track --out /tmp/stress

Writes ``<out>/stress_plants.json`` and ``<out>/stress_plants.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import tyro

from agents.protocol.compare import row_statistics
from agents.protocol.grid import run_dir
from agents.registry import load_agent
from agents.scoring import scenario_scores
from pbc_envs.scenarios import DAMPING, PAPER_PARAMS
from pbc_eval.files import atomic_write_text

TASKS = ("track", "stabilize")
#: plant name -> env kwargs (module docstring)
PLANTS: dict[str, dict[str, Any]] = {
    "delay-3": {"control_delay": 3},
    "delay-4": {"control_delay": 4},
    "delay-6": {"control_delay": 6},
    "light-0.4": {"params": PAPER_PARAMS.scaled(m=0.4, I=0.4, J=0.4), "nominal_params": PAPER_PARAMS},
    "heavy-2.5": {"params": PAPER_PARAMS.scaled(m=2.5, I=2.5, J=2.5), "nominal_params": PAPER_PARAMS},
    "yaw-heavy": {"params": PAPER_PARAMS.scaled(m=1.3, I=0.6, J=2.4), "nominal_params": PAPER_PARAMS},
    "damping-4": {"damping": tuple(4.0 * d for d in DAMPING)},
}


@dataclass(frozen=True)
class Column:
    """A table column: the agent of :mod:`agents.protocol.compare` trained on ``scenario`` (shipped as
    ``models/<task>/<name>``, found by :func:`agents.protocol.grid.run_dir`)."""

    label: str
    agent: str
    scenario: str = "randomized"


#: ``--agents`` key -> its column.
AGENTS = {
    "residual-sac": Column("residual SAC", "residual-tuned-sac"),
    "residual-sac-guarded": Column("residual SAC trained guarded", "residual-tuned-sac-guarded"),
    "residual-sac-guarded-traction": Column(
        "residual SAC trained guarded, traction world", "residual-tuned-sac-guarded", "randomized-traction"
    ),
}
BASE = "pbc-tuned"
STARTS_SEED = 99


@dataclass
class Args:
    """Arguments of ``experiments/stress_plants.py``."""

    tasks: tuple[str, ...] = TASKS
    """tasks to stress"""
    plants: tuple[str, ...] = tuple(PLANTS)
    """plants (keys of PLANTS)"""
    starts: int = 48
    """seeded starts per plant (seed 99)"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds of each agent"""
    agents: tuple[str, ...] = ("residual-sac", "residual-sac-guarded")
    """the agents' columns (keys of AGENTS)"""
    models: Path = Path("models")
    """the shipped agents (``models``, their index) or a comparison's training folder"""
    out: Path = Path("results/stress-plants")
    """where the JSON and the table go"""


def check_args(args: Args) -> None:
    unknown = sorted(set(args.plants) - set(PLANTS)) + sorted(set(args.tasks) - set(TASKS))
    unknown += sorted(set(args.agents) - set(AGENTS))
    if unknown:
        raise SystemExit(
            f"--plants must be among {list(PLANTS)}, --tasks among {list(TASKS)} and --agents among {list(AGENTS)}, "
            f"got {unknown}"
        )
    if args.starts < 1 or not args.seeds:
        raise SystemExit(f"--starts must be >= 1 and --seeds non-empty, got {args.starts} and {args.seeds}")


def stress(args: Args) -> dict[str, Any]:
    """Per task and plant: the base row and each agent's row (:func:`agents.protocol.compare.row_statistics`)."""
    results: dict[str, Any] = {"settings": {**asdict(args), "starts_seed": STARTS_SEED}}
    for task in args.tasks:
        agents = {
            column.label: [
                load_agent(run_dir(args.models, task, column.agent, seed, column.scenario) / "model.zip")
                for seed in args.seeds
            ]
            for column in (AGENTS[key] for key in args.agents)
        }
        results[task] = {}
        for plant in args.plants:
            base = scenario_scores(BASE, task, PLANTS[plant], args.starts, STARTS_SEED)
            rows = {BASE: row_statistics([base])}
            for column, policies in agents.items():
                scores = [scenario_scores(policy, task, PLANTS[plant], args.starts, STARTS_SEED) for policy in policies]
                rows[column] = row_statistics(scores, base)
            results[task][plant] = rows
    return results


def _failures(row: dict[str, Any]) -> str:
    return f", {row['failures']} failures" if row["failures"] else ""


def markdown(results: dict[str, Any]) -> str:
    settings = results["settings"]
    lines = [
        f"Single robot, position RMSE from {settings['starts']} seeded starts (seed {settings['starts_seed']}) per "
        f"plant, agents' training seeds {list(settings['seeds'])}: the base's IQM (m), then per agent the IQM change "
        "against the base [95 % CI] (rliable) and, in brackets, the worst seed's change of the mean RMSE; failures: "
        f"episodes that ended early, of {settings['starts']} (base) and {settings['starts'] * len(settings['seeds'])} "
        "(agent).",
    ]
    labels = [AGENTS[key].label for key in settings.get("agents", Args().agents)]
    for task in settings["tasks"]:
        header = "| plant | " + " | ".join([BASE, *labels]) + " |"
        lines += ["", f"**{task}**", "", header, "|---|" + "---|" * (1 + len(labels))]
        for plant, rows in results[task].items():
            cells = [f"{rows[BASE]['iqm_rmse']['iqm']:.3f}" + _failures(rows[BASE])]
            for column in labels:
                change, worst = rows[column]["change_vs_base"], rows[column]["worst_seed_change"]
                cells.append(
                    f"{100 * change['change']:+.1f} % [{100 * change['low']:+.1f}, {100 * change['high']:+.1f}] "
                    f"({100 * worst:+.1f} %)" + _failures(rows[column])
                )
            lines.append(f"| `{plant}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    args = tyro.cli(Args)
    check_args(args)
    start = time.perf_counter()
    results = stress(args)
    results["settings"]["wall_s"] = round(time.perf_counter() - start, 1)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "stress_plants.json", json.dumps(results, indent=2, default=str) + "\n")
    atomic_write_text(args.out / "stress_plants.md", markdown(results))
    print(markdown(results))


if __name__ == "__main__":
    main()
