"""A slipping trajectory beside the no-slip one: the tuned PBC, the residuals trained in the traction world and the NMPC
on a slippery floor, against the tuned PBC on the paper's plant; and the axle's lateral slip velocity over time.

One start, 60 s at dt = 0.05, ``--scenario`` (``wet``): by default the tracking test start (seed 0's ninth,
:data:`SLIPPING_START`) where that floor costs the tuned PBC most, an illustration of the cliff, not a sample;
``--paper-start`` takes the paper's start (where the wet floor costs it nothing).

    python experiments/traction_figure.py                      # about 1 min
    python experiments/traction_figure.py --scenario ice --out /tmp/figure
    python experiments/traction_figure.py --agents residual-sac-guarded-traction models/track/x/s0/final.zip

Writes ``<out>/traction_<task>_<scenario>.png`` (paths left, lateral slip s(t) right) and ``<out>/traction_figure.json``
(per policy: position RMSE, peak |s|).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from pbc_envs.scenarios import make_env
from pbc_eval.files import atomic_write_text
from pbc_eval.harness import TASKS, make_policy, sensed_envs

#: The ninth tracking test start of seed 0 (``scenario_set("track", 12, seed=0)``): the tuned PBC's RMSE is 0.14 m
#: on the paper's plant and 2.7 m on ``wet`` (the other eleven: 0.9–1.6× their no-slip RMSE but one, 7.4×).
SLIPPING_START = 2597619198

#: The policies of the figure: label -> (policy, scenario it runs on; None: the figure's slippery floor).
BASELINE_POLICIES: dict[str, tuple[str, str | None]] = {
    "tuned PBC, no slip": ("pbc-tuned", "nominal"),
    "tuned PBC": ("pbc-tuned", None),
    "NMPC (nominal model)": ("nmpc", None),
}


@dataclass
class Args:
    """Arguments of ``experiments/traction_figure.py``."""

    task: str = "track"
    """task (track or stabilize)"""
    scenario: str = "wet"
    """the slippery scenario (pbc_envs.scenarios)"""
    agents: tuple[str, ...] = ("residual-sac-guarded-gated-traction",)
    """the learners: pretrained agents' names (agents.pretrained) or saved agents' paths (.zip)"""
    seed: int = 0
    """the learners' training seed (a pretrained name)"""
    start_seed: int = SLIPPING_START
    """the seeded start (the env's reset seed)"""
    paper_start: bool = False
    """the paper's start instead of ``start_seed``"""
    out: Path = Path("docs/results/traction-figure")
    """where the figure and its JSON go"""


def rollout(policy: Any, task: str, scenario: str, start_seed: int | None) -> dict[str, np.ndarray]:
    """One episode (``start_seed`` None: the paper's start): the plant's states (``info["state"]``, 5 or 8 entries)
    and the targets, per step."""
    env = make_env(task, scenario)
    policy = make_policy(policy, env, task)
    env = sensed_envs(policy, env)  # a learner that reads the wheel encoders and the IMU (pbc_envs.sensors)
    options = None if start_seed is not None else {"state": list(TASKS[task].paper_state)}
    obs, info = env.reset(seed=start_seed if start_seed is not None else 0, options=options)
    states, errors, start = [info["state"]], [info[TASKS[task].error_key]], [True]
    references = [info.get("reference", np.zeros(3))]
    done = False
    while not done:
        action, _ = policy.predict(obs, deterministic=True, episode_start=np.array(start))
        start = [False]
        obs, _, terminated, truncated, info = env.step(action)
        states.append(info["state"])
        errors.append(info[TASKS[task].error_key])
        references.append(info.get("reference", np.zeros(3)))
        done = terminated or truncated
    return {"states": np.array(states), "errors": np.array(errors), "references": np.array(references)}


def learner(agent: str, args: Args) -> tuple[str, Any]:
    """The figure's label and the learner of ``agent``: a pretrained name, else a saved agent's path."""
    if agent.endswith(".zip"):
        from agents.registry import load_agent

        path = Path(agent)
        return f"{path.parent.parent.name}/{path.parent.name}/{path.stem}", load_agent(agent)
    from agents import pretrained

    return f"{agent}/s{args.seed}", pretrained.load(args.task, agent, seed=args.seed)


def main(args: Args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    start = None if args.paper_start else args.start_seed
    runs = {
        label: rollout(policy, args.task, scenario or args.scenario, start)
        for label, (policy, scenario) in BASELINE_POLICIES.items()
    }
    for agent in args.agents:
        label, policy = learner(agent, args)
        runs[label] = rollout(policy, args.task, args.scenario, start)
    figure, (paths, slip) = plt.subplots(1, 2, figsize=(11, 4.5))
    first = next(iter(runs.values()))
    if args.task == "track":
        paths.plot(first["references"][:, 0], first["references"][:, 1], "k--", lw=1, label="reference")
    summary: dict[str, Any] = {"start_seed": start}
    for label, run in runs.items():
        states = run["states"]
        paths.plot(states[:, 0], states[:, 1], lw=1.4, label=label)
        lateral = states[:, 5] if states.shape[1] > 5 else np.zeros(len(states))
        times = np.arange(len(states)) * 0.05
        slip.plot(times, lateral, lw=1.2, label=label)
        summary[label] = {
            "rmse_position": float(np.sqrt(np.mean(run["errors"] ** 2))),
            "peak_lateral_slip": float(np.max(np.abs(lateral))),
        }
    paths.set(xlabel="x (m)", ylabel="y (m)", title=f"{args.task} on '{args.scenario}': paths", aspect="equal")
    slip.set(xlabel="t (s)", ylabel="lateral slip velocity s (m/s)", title="the axle's sideways slide")
    figure.legend(*paths.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    figure.tight_layout(rect=(0, 0.12, 1, 1))
    args.out.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out / f"traction_{args.task}_{args.scenario}.png", dpi=120)
    plt.close(figure)
    atomic_write_text(args.out / "traction_figure.json", json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main(tyro.cli(Args))
