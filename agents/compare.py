"""PBC vs residual RL vs pure RL (and the classical baselines) under model mismatch, over several training seeds.

    python -m agents.compare --seeds 0 1 2 --jobs 2                           # train what is missing (PPO preset)
    python -m agents.compare --no-train --runs models/runs                    # only evaluate existing runs

For every task × scenario × training seed it trains (``pbc-train``, in ``--jobs`` parallel processes) a residual and
a pure agent, then

* evaluates each final model, the PBC and the classical baselines with :func:`baselines.evaluation.evaluate` on
  the paper start + ``--eval-episodes`` seeded random starts (``--eval-seed``, disjoint from the training-time
  evaluation seed), and reports mean ± std over training seeds of the per-agent mean position RMSE and return;
* draws learning curves (deterministic evaluation return vs env steps, mean ± std over seeds) from each run's
  ``evaluations.csv`` with the PBC's return as a line;
* measures sample efficiency: the target return is halfway between the PBC's return and the better of the
  two modes' final mean returns (all on the training-time evaluation episodes); a run's steps-to-target is the
  first evaluation step whose return reaches the target (``inf`` if none does).

Writes ``<out>/comparison.json``, ``<out>/comparison.md`` and ``<out>/learning_curves_<task>_<scenario>.png``.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Args", "PRESETS", "MODE_SETTINGS", "main"]

#: Training settings per algorithm and mode (passed to ``pbc-train``): within an algorithm both modes get the same
#: learner, network, features, normalization and budget; the residual mode adds its scale (and, for SAC, a critic
#: burn-in ``--burn-in`` after the 1000 random-action learning-start steps and an optional ``--residual-penalty``).
#: ``sac``: the first round (single env). ``ppo``: the second round, on the native vector env (32 robots) with the
#: tracking-error features, normalized learner input and rewards, and model selection on the training-time
#: evaluation seeds (``--keep-best``; the final test seed is different).
_PPO_COMMON = ["--learning-rate", "3e-4", "--gamma", "0.99", "--vector-env", "--n-envs", "32", "--n-steps", "128"]
_PPO_COMMON += ["--batch-size", "1024", "--n-epochs", "5", "--initial-log-std", "-1.0", "--features", "tracking_error"]
_PPO_COMMON += ["--normalize-observation", "--normalize-reward", "--keep-best"]
PRESETS: dict[str, dict[str, list[str]]] = {
    "sac": {
        "residual": ["--learning-rate", "3e-4", "--gamma", "0.99", "--residual-scale", "0.05"],
        "pure": ["--learning-rate", "3e-4", "--gamma", "0.99"],
    },
    "ppo": {"residual": [*_PPO_COMMON, "--residual-scale", "0.05"], "pure": list(_PPO_COMMON)},
}
MODE_SETTINGS = PRESETS["sac"]  # the first round's settings (kept for reference)
CLASSICAL = {"track": ["pbc", "kanayama"], "stabilize": ["pbc", "polar"]}


@dataclass
class Args:
    """Arguments of the comparison."""

    tasks: tuple[str, ...] = ("track",)
    """tasks to compare on"""
    scenarios: tuple[str, ...] = ("nominal", "combined")
    """mismatch scenarios (pbc_envs.scenarios)"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """training seeds"""
    algo: str = "ppo"
    """SB3 algorithm of both modes: a key of PRESETS (ppo: vector env, features, normalization; sac: first round)"""
    timesteps: int = 300_000
    """env steps per training run"""
    eval_every: int = 20_000
    """training-time evaluation period (learning curves)"""
    runs: Path = Path("runs/comparison")
    """where the training runs are (and go)"""
    out: Path = Path("results/residual")
    """where the tables and figures go"""
    train: bool = True
    """train the runs that have no model.zip yet"""
    jobs: int = 2
    """parallel training processes"""
    eval_episodes: int = 10
    """seeded random starts of the final evaluation (plus the paper start)"""
    eval_seed: int = 2000
    """seed of the final evaluation starts"""
    burn_in: int = 0
    """residual mode: critic burn-in steps (the SAC round used 2000)"""
    residual_penalty: float = 0.0
    """residual mode: training-only penalty weight on |a_RL|²"""
    extra: list[str] = field(default_factory=list)
    """extra pbc-train arguments for both modes"""


def run_dir(args: Args, task: str, scenario: str, mode: str, seed: int) -> Path:
    return args.runs / f"{task}-{scenario}-{mode}-{args.algo}-s{seed}"


def train_missing(args: Args) -> float:
    """Train every missing run in ``args.jobs`` parallel processes; returns the wall time (s)."""
    commands = []
    for task in args.tasks:
        for scenario in args.scenarios:
            for seed in args.seeds:
                for mode in ("residual", "pure"):
                    if (run_dir(args, task, scenario, mode, seed) / "model.zip").exists():
                        continue
                    settings = list(PRESETS[args.algo][mode])
                    if mode == "residual" and (args.burn_in or args.residual_penalty):
                        settings += ["--burn-in", str(args.burn_in), "--residual-penalty", str(args.residual_penalty)]
                    commands.append(
                        [sys.executable, "-m", "agents.train", "--task", task, "--scenario", scenario]
                        + ["--mode", mode, "--algo", args.algo, "--seed", str(seed), "--timesteps", str(args.timesteps)]
                        + ["--eval-every", str(args.eval_every), "--out", str(args.runs)]
                        + ["--no-progress", *settings, *args.extra]
                    )
    start = time.perf_counter()
    running: list[tuple[subprocess.Popen, Any]] = []
    args.runs.mkdir(parents=True, exist_ok=True)
    while commands or running:
        while commands and len(running) < args.jobs:
            command = commands.pop(0)
            name = "-".join(command[command.index("--task") + 1 :: 2][:3]) + f"-{command[command.index('--seed') + 1]}"
            log = (args.runs / f"{name}.log").open("w")
            running.append((subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT), log))
        time.sleep(2)
        for process, log in list(running):
            if process.poll() is not None:
                log.close()
                running.remove((process, log))
                if process.returncode != 0:
                    print(f"training failed ({process.returncode}): {' '.join(process.args)}", file=sys.stderr)
    return time.perf_counter() - start


def read_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return np.array([float(r["step"]) for r in rows]), np.array([float(r["mean_return"]) for r in rows])


def steps_to_target(steps: np.ndarray, returns: np.ndarray, target: float) -> float:
    """First evaluation step whose return is ≥ target (inf if none)."""
    reached = np.flatnonzero(returns >= target)
    return float(steps[reached[0]]) if reached.size else math.inf


def evaluate_policy(policy: Any, task: str, scenario: str, args: Args, name: str) -> dict[str, float]:
    from baselines.evaluation import evaluate
    from pbc_envs.scenarios import scenario_kwargs

    result = evaluate(
        policy,
        task,
        episodes=args.eval_episodes,
        seed=args.eval_seed,
        env_kwargs=scenario_kwargs(task, scenario),
        policy_name=name,
    )
    return {
        "rmse_position": float(np.mean([r.rmse_position for r in result.records])),
        "episode_return": float(np.mean([r.episode_return for r in result.records])),
        "failures": int(sum(r.failure != "" for r in result.records)),
    }


def mean_std(values: list[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=np.float64)
    return {"mean": float(array.mean()), "std": float(array.std()), "n": int(array.size)}


def compare(args: Args) -> dict[str, Any]:
    """Evaluate and summarize (after training what is missing if ``args.train``)."""
    from agents.residual import load_agent

    settings = {"algo": args.algo, "timesteps": args.timesteps, "modes": PRESETS[args.algo], "burn_in": args.burn_in}
    results: dict[str, Any] = {"settings": {**settings, "residual_penalty": args.residual_penalty}}
    if args.train:
        results["training_wall_s"] = round(train_missing(args), 1)
    args.out.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        for scenario in args.scenarios:
            key = f"{task}/{scenario}"
            entry: dict[str, Any] = {"baselines": {}, "agents": {}, "curves": {}}
            for name in CLASSICAL[task]:
                entry["baselines"][name] = evaluate_policy(name, task, scenario, args, name)
            curves, train_seconds = {}, {}
            for mode in ("residual", "pure"):
                scores, curves[mode], train_seconds[mode] = [], [], []
                for seed in args.seeds:
                    directory = run_dir(args, task, scenario, mode, seed)
                    if not (directory / "model.zip").exists():
                        continue
                    scores.append(evaluate_policy(load_agent(directory / "model.zip"), task, scenario, args, mode))
                    curves[mode].append(read_curve(directory / "evaluations.csv"))
                    summary = json.loads((directory / "summary.json").read_text())
                    train_seconds[mode].append(summary["train_seconds"])
                if scores:
                    entry["agents"][mode] = {
                        "rmse_position": mean_std([s["rmse_position"] for s in scores]),
                        "episode_return": mean_std([s["episode_return"] for s in scores]),
                        "failures": int(sum(s["failures"] for s in scores)),
                        "train_seconds": mean_std(train_seconds[mode]),
                    }
            if curves.get("residual") and curves.get("pure"):
                entry["sample_efficiency"] = sample_efficiency(curves)
                plot_curves(
                    curves, entry["sample_efficiency"], args.out / f"learning_curves_{task}_{scenario}.png", key
                )
            pbc = entry["baselines"]["pbc"]["rmse_position"]
            if "residual" in entry["agents"]:
                residual = entry["agents"]["residual"]["rmse_position"]["mean"]
                entry["residual_rmse_change_vs_pbc"] = (residual - pbc) / pbc
            results[key] = entry
    (args.out / "comparison.json").write_text(json.dumps(results, indent=2, default=float))
    (args.out / "comparison.md").write_text(markdown(results, args))
    return results


def sample_efficiency(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> dict[str, Any]:
    """Target = (PBC return + better final mean return of the two modes) / 2; steps to reach it per seed."""
    pbc_return = float(np.mean([returns[0] for _, returns in curves["residual"]]))  # the untrained residual = PBC
    finals = {mode: float(np.mean([returns[-1] for _, returns in runs])) for mode, runs in curves.items()}
    target = 0.5 * (pbc_return + max(finals.values()))
    steps = {mode: [steps_to_target(s, r, target) for s, r in runs] for mode, runs in curves.items()}
    mean_steps = {mode: float(np.mean(values)) for mode, values in steps.items()}
    ratio = mean_steps["pure"] / mean_steps["residual"] if mean_steps["residual"] > 0 else math.inf
    return {
        "pbc_return": pbc_return,
        "final_return": finals,
        "target_return": target,
        "steps_to_target": steps,
        "mean_steps_to_target": mean_steps,
        "pure_over_residual": ratio,
    }


def plot_curves(curves, efficiency, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 4))
    for mode, color in (("residual", "tab:blue"), ("pure", "tab:orange")):
        length = min(len(s) for s, _ in curves[mode])
        steps = curves[mode][0][0][:length]
        returns = np.array([r[:length] for _, r in curves[mode]])
        mean, std = returns.mean(0), returns.std(0)
        axis.plot(steps, mean, color=color, label=f"{mode} RL ({len(returns)} seeds)")
        axis.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2)
    axis.axhline(efficiency["pbc_return"], color="k", linestyle="--", label="PBC")
    axis.axhline(efficiency["target_return"], color="gray", linestyle=":", label="target")
    axis.set_xlabel("env steps")
    axis.set_ylabel("evaluation return")
    axis.set_yscale("symlog")
    axis.set_title(title)
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _fmt(stat: dict[str, float], digits: int = 3) -> str:
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def markdown(results: dict[str, Any], args: Args) -> str:
    lines = [
        f"Final evaluation: paper start + {args.eval_episodes} random starts (seed {args.eval_seed}); "
        f"agents: mean ± std over {len(args.seeds)} training seeds "
        f"({args.algo.upper()}, {args.timesteps} env steps each).",
        "",
        "| task / scenario | policy | position RMSE (m) | return | failures | train time (s) |",
        "|---|---|---|---|---|---|",
    ]
    for key, entry in results.items():
        if "/" not in key:
            continue
        for name, score in entry["baselines"].items():
            lines.append(
                f"| {key} | {name} | {score['rmse_position']:.3f} | {score['episode_return']:.0f} "
                f"| {score['failures']} | – |"
            )
        for mode, score in entry["agents"].items():
            lines.append(
                f"| {key} | {mode} RL | {_fmt(score['rmse_position'])} | {_fmt(score['episode_return'], 0)} "
                f"| {score['failures']} | {score['train_seconds']['mean']:.0f} |"
            )
    lines += [
        "",
        "| task / scenario | target return | residual steps | pure steps | pure / residual |",
        "|---|---|---|---|---|",
    ]
    for key, entry in results.items():
        if "/" not in key or "sample_efficiency" not in entry:
            continue
        eff = entry["sample_efficiency"]
        lines.append(
            f"| {key} | {eff['target_return']:.0f} | {eff['steps_to_target']['residual']} "
            f"| {eff['steps_to_target']['pure']} | {eff['pure_over_residual']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    import tyro

    results = compare(tyro.cli(Args, args=argv))
    print(json.dumps({k: v for k, v in results.items() if k != "settings"}, indent=2, default=float)[:4000])


if __name__ == "__main__":
    main()
