"""PBC (paper and tuned gains) vs residual RL on each vs pure RL, under nominal and mismatched plants.

    python -m agents.compare --jobs 2                        # train the missing runs of the grid, then evaluate
    python -m agents.compare --no-train --runs models/residual   # re-evaluate the shipped agents (README tables)
    python -m agents.compare --backend ray --num-cpus 8      # the same grid on a local Ray (pbc-envs[sweep])
    python -m agents.compare --backend ray --address auto    # ... on a running Ray cluster (agents.sweep)

The protocol, top to bottom:

1. **Training** (``pbc-train``, ``--jobs`` processes): for every task × agent × seed, one run on the ``randomized``
   scenario (:mod:`pbc_envs.scenarios`: plants from well below to well above every named mismatch, the nominal
   one included, delays 0–2 steps, sensor noise), never on a named test scenario. Agents: ``residual-tuned`` and
   ``residual-paper`` (a correction on the PBC with that gains preset) and ``pure`` (the whole action), all PPO
   with :data:`PPO_SETTINGS`.
2. **Selection**: each run keeps the model of its best periodic evaluation by position RMSE on its own
   evaluation starts (``pbc-train --eval-seed 1000``), disjoint from the test starts below.
3. **Test**: every selected model, the two PBC presets and the classical law (Kanayama / polar) run from the
   ``--test-starts`` seeded starts of ``--test-seed`` (0, the ``pbc-eval`` starts) under every ``--scenarios``
   entry, batched (:func:`pbc_eval.harness.evaluate_batch`). Agents: mean ± std over training seeds of the
   per-agent mean over starts.
4. **Sample efficiency**: on the learning curves (evaluation RMSE vs env steps), the target is halfway between
   the tuned PBC (the untrained ``residual-tuned`` agent, step 0) and the best final RMSE of ``residual-tuned``
   and ``pure``; steps to reach it per seed (``inf`` if never).

Writes ``<out>/comparison.json``, ``<out>/comparison.md`` and ``<out>/learning_curves_<task>.png``.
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
from typing import Any, Literal

import numpy as np

from pbc_eval.readme import BLOCKS, Block, markers, replace_block

__all__ = ["Args", "AGENTS", "PPO_SETTINGS", "EvalJob", "check_args", "compare", "main"]

#: The learner shared by the PPO agents (``pbc-train`` arguments): 64 robots of the native vector env, normalized
#: input and reward, model kept on the evaluation RMSE, and the learner memory ``--history 1`` (the last executed
#: action and velocity and a leaky error integral, :class:`agents.residual.ActionHistory`): trained on randomized
#: plants, a memoryless residual can only apply the average correction, which adds a steady error to the nominal
#: plant (measured: +19 % RMSE at nominal without the memory, +11 % with it, both −30 % under ``combined``).
PPO_SETTINGS = [
    "--algo", "ppo", "--vector-env", "--n-envs", "64", "--n-steps", "64", "--batch-size", "512", "--n-epochs", "10",
    "--learning-rate", "3e-4", "--gamma", "0.99", "--normalize-observation", "--normalize-reward",
    "--keep-best", "--history", "1",
]  # fmt: skip
#: SAC (off-policy, ~20× fewer env steps per second here): 16 vector robots, same input and selection.
SAC_SETTINGS = [
    "--algo", "sac", "--vector-env", "--n-envs", "16", "--learning-rate", "3e-4", "--gamma", "0.99",
    "--normalize-observation", "--keep-best", "--history", "1", "--initial-log-std", "-1.0",
]  # fmt: skip
#: Do no harm: a residual run keeps the model of its best :func:`agents.train.no_harm_score` on the training
#: scenario and the nominal plant (the untrained agent, i.e. its PBC base, is a candidate), so a residual that
#: is worse than its base on either validation suite is never selected.
NO_HARM = ["--select-on", "no-harm", "--validation-scenarios", "nominal"]
#: agent name -> (algorithm, its ``pbc-train`` arguments per task).
AGENTS: dict[str, tuple[str, dict[str, list[str]]]] = {
    "residual-tuned": ("ppo", {
        "track": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.3", "--initial-log-std", "-0.5",
                  *NO_HARM],
        "stabilize": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.05", "--initial-log-std", "-1",
                      *NO_HARM],
    }),
    "residual-paper": ("ppo", {
        "track": ["--mode", "residual", "--base", "paper", "--residual-scale", "0.3", "--initial-log-std", "-0.5",
                  *NO_HARM],
        "stabilize": ["--mode", "residual", "--base", "paper", "--residual-scale", "0.05", "--initial-log-std", "-1",
                      *NO_HARM],
    }),
    "pure": ("ppo", {task: ["--mode", "pure", "--initial-log-std", "-0.5", "--select-on", "rmse"]
                     for task in ("track", "stabilize")}),
    "residual-tuned-sac": ("sac", {
        "track": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.3", *NO_HARM],
        "stabilize": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.05", *NO_HARM],
    }),
}  # fmt: skip
#: Env steps per run (``--timesteps`` scales them), per agent and task: the tracking residuals were still
#: improving at 1 M steps, the stabilizing ones reach their best within 0.25 M.
TIMESTEPS = {
    "residual-tuned": {"track": 1.5, "stabilize": 0.75},
    "residual-paper": {"track": 1.0, "stabilize": 0.75},
    "pure": {"track": 1.5, "stabilize": 1.0},
    "residual-tuned-sac": {"track": 0.2, "stabilize": 0.2},
}
#: The PBC presets and the classical law of each task (built-in names of :func:`pbc_eval.harness.make_policy`).
BASELINES = {"track": ["pbc", "pbc-tuned", "kanayama"], "stabilize": ["pbc", "pbc-tuned", "polar"]}
TRAINING_SCENARIO = "randomized"


@dataclass
class Args:
    """Arguments of the comparison."""

    tasks: tuple[str, ...] = ("track", "stabilize")
    """tasks to compare on"""
    agents: tuple[str, ...] = ("residual-tuned", "pure")
    """agents to train and test (keys of AGENTS)"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds"""
    timesteps: int = 800_000
    """env steps per training run, times the agent's TIMESTEPS factor"""
    eval_every: int = 50_000
    """training-time evaluation period (selection, learning curves)"""
    scenarios: tuple[str, ...] = ("nominal", "combined", "heavy", "damped", "noisy", "delayed")
    """test scenarios (pbc_envs.scenarios)"""
    test_starts: int = 100
    """seeded random test starts"""
    test_seed: int = 0
    """seed of the test starts (the pbc-eval starts; training selects on seed 1000, gain tuning on 2000)"""
    runs: Path = Path("runs/comparison")
    """where the training runs are (and go)"""
    out: Path = Path("results/residual")
    """where the tables and figures go"""
    train: bool = True
    """train the runs that have no model.zip yet"""
    jobs: int = 2
    """parallel training processes"""
    extra: list[str] = field(default_factory=list)
    """extra pbc-train arguments for every run"""
    readme: Path | None = None
    """also write the tables into this file, between the ``comparison:<tasks>`` markers (README.md)"""
    backend: Literal["serial", "ray"] = "serial"
    """serial: ``--jobs`` training processes, then the tests one after the other in this process; ray: every
    training run and every (policy, scenario) test is a Ray task (:mod:`agents.sweep`, ``pbc-envs[sweep]``), same
    numbers"""
    address: str | None = None
    """backend ray: join this cluster (auto, ray://<head>:10001) instead of starting a local Ray"""
    num_cpus: int | None = None
    """backend ray, local Ray: CPUs it may use, one per task (None: all of the machine's)"""


def run_name(task: str, agent: str, seed: int) -> str:
    """The run's folder: ``<task>-<training scenario>-<agent>-s<seed>``."""
    return f"{task}-{TRAINING_SCENARIO}-{agent}-s{seed}"


def log_path(runs: Path, command: list[str]) -> Path:
    """Where the output of a training command goes: ``<runs>/<run name>.log``."""
    return runs / f"{command[command.index('--run-name') + 1]}.log"


def training_command(args: Args, task: str, agent: str, seed: int) -> list[str]:
    """The ``pbc-train`` command of one run."""
    algo, settings = AGENTS[agent]
    timesteps = round(args.timesteps * TIMESTEPS[agent][task])
    return (
        [sys.executable, "-m", "agents.train", "--task", task, "--scenario", TRAINING_SCENARIO, "--seed", str(seed)]
        + ["--timesteps", str(timesteps), "--eval-every", str(args.eval_every), "--out", str(args.runs)]
        + ["--run-name", run_name(task, agent, seed), "--no-progress"]
        + (PPO_SETTINGS if algo == "ppo" else SAC_SETTINGS)
        + settings[task]
        + args.extra
    )


def train_missing(args: Args) -> float:
    """Train every missing run in ``args.jobs`` parallel processes (``--backend ray``: Ray tasks,
    :func:`agents.sweep.ray_train`); returns the wall time (s)."""
    commands = [
        training_command(args, task, agent, seed)
        for task in args.tasks
        for agent in args.agents
        for seed in args.seeds
        if not (args.runs / run_name(task, agent, seed) / "model.zip").exists()
    ]
    start = time.perf_counter()
    running: list[tuple[subprocess.Popen, Any]] = []
    args.runs.mkdir(parents=True, exist_ok=True)
    if args.backend == "ray":
        from agents.sweep import ray_train

        ray_train(commands, args.runs)
        return time.perf_counter() - start
    while commands or running:
        while commands and len(running) < args.jobs:
            command = commands.pop(0)
            log = log_path(args.runs, command).open("w")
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
    """``(steps, mean evaluation RMSE)`` of a run's ``evaluations.csv``."""
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return np.array([float(r["step"]) for r in rows]), np.array([float(r["rmse_position"]) for r in rows])


def steps_to_target(steps: np.ndarray, rmse: np.ndarray, target: float) -> float:
    """First evaluation step whose RMSE is ≤ target (inf if none)."""
    reached = np.flatnonzero(rmse <= target)
    return float(steps[reached[0]]) if reached.size else math.inf


def scenario_scores(policy: Any, task: str, scenario: str, args: Args) -> dict[str, float]:
    """Means over the test starts of one policy under one scenario."""
    from pbc_envs.scenarios import scenario_kwargs
    from pbc_eval.harness import evaluate_batch, scenario_set

    seeds = [s.seed for s in scenario_set(task, args.test_starts, seed=args.test_seed, include_paper=False)]
    metrics = evaluate_batch(policy, task, seeds, scenario_kwargs(task, scenario))
    return {
        "rmse_position": float(metrics["rmse_position"].mean()),
        "final_position_error": float(metrics["final_position_error"].mean()),
        "failures": int(metrics["failed"].sum()),
    }


#: Residual agent -> the baseline row of its PBC base.
BASE_OF = {
    "residual-tuned": "pbc-tuned",
    "residual-tuned+guard": "pbc-tuned",
    "residual-paper": "pbc",
    "residual-tuned-sac": "pbc-tuned",
}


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


def load_policy(path: str | Path, guard: bool = False) -> Any:
    """The saved agent at ``path`` (:func:`agents.residual.load_agent`), :func:`guarded` if ``guard``."""
    from agents.residual import load_agent

    agent = load_agent(path)
    return guarded(agent) if guard else agent


def table_rows(task: str, runs: dict[str, list[Path]]) -> dict[str, list[tuple[str, bool]]]:
    """Table row -> its policies ``(baseline name or model.zip, guard)``: the baselines of ``task``, each agent's
    training seeds in ``runs``, and residual-tuned's again behind the passivity guard."""
    rows = {name: [(name, False)] for name in BASELINES[task]}
    rows.update({agent: [(str(directory / "model.zip"), False) for directory in dirs] for agent, dirs in runs.items()})
    if "residual-tuned" in runs:  # the same learners behind the passivity guard, switched on at test time
        rows["residual-tuned+guard"] = [(path, True) for path, _ in rows["residual-tuned"]]
    return rows


def evaluate_jobs(jobs: list[EvalJob], args: Args) -> list[dict[str, float]]:
    """:func:`scenario_scores` of every job, in order: here, each saved agent loaded once (``--backend ray``: one
    Ray task per job, :func:`agents.sweep.ray_evaluate`)."""
    if args.backend == "ray":
        from agents.sweep import ray_evaluate

        return ray_evaluate(jobs, args)
    loaded: dict[tuple[str, bool], Any] = {}
    scores = []
    for job in jobs:
        policy: Any = job.policy
        if job.saved:
            if (job.policy, job.guard) not in loaded:
                loaded[job.policy, job.guard] = load_policy(job.policy, job.guard)
            policy = loaded[job.policy, job.guard]
        scores.append(scenario_scores(policy, job.task, job.scenario, args))
    return scores


def mean_std(values: list[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=np.float64)
    return {"mean": float(array.mean()), "std": float(array.std()), "n": int(array.size)}


def compare(args: Args) -> dict[str, Any]:
    """Train what is missing (if ``args.train``), test, and write the tables and figures; ``--backend ray``: in a
    Ray session (:func:`agents.sweep.ray_session`, shut down at the end)."""
    if args.backend == "ray":
        from agents.sweep import ray_session

        with ray_session(args.address, args.num_cpus):
            return _compare(args)
    return _compare(args)


def _compare(args: Args) -> dict[str, Any]:
    results: dict[str, Any] = {
        "settings": {
            "ppo": PPO_SETTINGS,
            "sac": SAC_SETTINGS,
            "agents": {name: AGENTS[name] for name in args.agents},
            "timesteps_factor": {name: TIMESTEPS[name] for name in args.agents},
            "training_scenario": TRAINING_SCENARIO,
            "timesteps": args.timesteps,
            "seeds": list(args.seeds),
            "test_starts": args.test_starts,
            "test_seed": args.test_seed,
        }
    }
    if args.train:
        results["training_wall_s"] = round(train_missing(args), 1)
    args.out.mkdir(parents=True, exist_ok=True)
    runs_of = {
        task: {  # an agent enters the tables with the seeds it has (SAC: fewer)
            agent: dirs
            for agent in args.agents
            if (dirs := [d for s in args.seeds if ((d := args.runs / run_name(task, agent, s)) / "model.zip").exists()])
        }
        for task in args.tasks
    }
    rows_of = {task: table_rows(task, runs) for task, runs in runs_of.items()}
    jobs = [
        EvalJob(task, scenario, policy, guard)
        for task in args.tasks
        for scenario in args.scenarios
        for policies in rows_of[task].values()
        for policy, guard in policies
    ]
    scores_of = dict(zip(jobs, evaluate_jobs(jobs, args), strict=True))
    for task in args.tasks:
        runs = runs_of[task]
        entry: dict[str, Any] = {"scenarios": {}, "training": {}}
        for agent, dirs in runs.items():
            summaries = [json.loads((directory / "summary.json").read_text()) for directory in dirs]
            entry["training"][agent] = {
                "train_seconds": mean_std([s["train_seconds"] for s in summaries]),
                "timesteps": [s["timesteps"] for s in summaries],
                "selected_step": [s.get("selected_step") for s in summaries],
            }
        for scenario in args.scenarios:
            rows: dict[str, Any] = {name: scores_of[EvalJob(task, scenario, name)] for name in BASELINES[task]}
            for agent, policies in rows_of[task].items():
                if agent in BASELINES[task]:
                    continue
                scores = [scores_of[EvalJob(task, scenario, policy, guard)] for policy, guard in policies]
                rows[agent] = {
                    "rmse_position": mean_std([s["rmse_position"] for s in scores]),
                    "final_position_error": mean_std([s["final_position_error"] for s in scores]),
                    "failures": int(sum(s["failures"] for s in scores)),
                    "per_seed_rmse": [s["rmse_position"] for s in scores],
                }
            for agent, base in BASE_OF.items():
                if agent in rows:
                    rows[agent]["rmse_change_vs_base"] = (
                        rows[agent]["rmse_position"]["mean"] / rows[base]["rmse_position"] - 1.0
                    )
            entry["scenarios"][scenario] = rows
        curves = {
            agent: [read_curve(directory / "evaluations.csv") for directory in dirs] for agent, dirs in runs.items()
        }
        if "residual-tuned" in curves and "pure" in curves:
            entry["sample_efficiency"] = sample_efficiency(curves)
            plot_curves(curves, entry["sample_efficiency"], args.out / f"learning_curves_{task}.png", task)
        results[task] = entry
    (args.out / "comparison.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    (args.out / "comparison.md").write_text(markdown(results, args))
    return results


def sample_efficiency(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> dict[str, Any]:
    """Target = (tuned PBC RMSE + best final RMSE of residual-tuned and pure) / 2; steps to it per seed."""
    base = float(np.mean([rmse[0] for _, rmse in curves["residual-tuned"]]))  # the untrained residual = its PBC
    finals = {agent: float(np.mean([rmse[-1] for _, rmse in curves[agent]])) for agent in ("residual-tuned", "pure")}
    best = {agent: float(np.mean([rmse.min() for _, rmse in curves[agent]])) for agent in finals}
    target = 0.5 * (base + min(best.values()))
    steps = {agent: [steps_to_target(s, r, target) for s, r in curves[agent]] for agent in finals}
    return {
        "base_rmse": base,
        "final_rmse": finals,
        "best_rmse": best,
        "target_rmse": target,
        "steps_to_target": steps,
        "mean_steps_to_target": {agent: float(np.mean(values)) for agent, values in steps.items()},
    }


def plot_curves(curves, efficiency, path: Path, task: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.5, 4))
    colors = {"residual-tuned": "tab:blue", "residual-paper": "tab:green", "pure": "tab:orange"}
    colors["residual-tuned-sac"] = "tab:purple"
    for agent, runs in curves.items():
        length = min(len(s) for s, _ in runs)
        steps = runs[0][0][:length]
        rmse = np.array([r[:length] for _, r in runs])
        mean, std = rmse.mean(0), rmse.std(0)
        seeds = f"{len(rmse)} seed" + ("s" if len(rmse) > 1 else "")
        axis.plot(steps, mean, color=colors.get(agent), label=f"{agent} ({seeds})")
        axis.fill_between(steps, mean - std, mean + std, color=colors.get(agent), alpha=0.2)
    axis.axhline(efficiency["base_rmse"], color="k", linestyle="--", label="tuned PBC")
    axis.axhline(efficiency["target_rmse"], color="gray", linestyle=":", label="target (halfway)")
    axis.set_xlabel("env steps")
    axis.set_ylabel("evaluation position RMSE (m)")
    axis.set_yscale("log")
    axis.set_title(f"{task}: training on '{TRAINING_SCENARIO}', evaluation starts (seed 1000)")
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _fmt(stat: dict[str, float] | float, digits: int = 3) -> str:
    if isinstance(stat, dict):
        return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"
    return f"{stat:.{digits}f}"


def markdown(results: dict[str, Any], args: Args) -> str:
    """The tables of ``comparison.md`` (what the README includes)."""
    settings = results["settings"]
    lines = [
        f"Test: {settings['test_starts']} seeded starts (seed {settings['test_seed']}), 60 s each. Agents trained "
        f"on `{TRAINING_SCENARIO}` (env steps per run in the training table), mean ± std over seeds "
        f"{settings['seeds']}; Δ = RMSE change vs the agent's own PBC base.",
    ]
    for task in args.tasks:
        if task not in results:
            continue
        entry = results[task]
        lines += ["", f"**{task}**", "", "| scenario | policy | position RMSE (m) | final error (m) | failures | Δ |"]
        lines.append("|---|---|---|---|---|---|")
        for scenario, rows in entry["scenarios"].items():
            for name, row in rows.items():
                change = f"{100 * row['rmse_change_vs_base']:+.1f} %" if "rmse_change_vs_base" in row else ""
                lines.append(
                    f"| {scenario} | {name} | {_fmt(row['rmse_position'])} | {_fmt(row['final_position_error'])} "
                    f"| {row['failures']} | {change} |"
                )
        training = entry["training"]
        if training:
            lines += [
                "",
                "| agent | env steps per run | train time per seed (s, 2 cores shared) | selected step per seed |",
                "|---|---|---|---|",
            ]
            for agent, info in training.items():
                steps = sorted(set(info["timesteps"]))
                lines.append(
                    f"| {agent} | {', '.join(map(str, steps))} | {_fmt(info['train_seconds'], 0)} "
                    f"| {info['selected_step']} |"
                )
        if "sample_efficiency" in entry:
            eff = entry["sample_efficiency"]
            lines += [
                "",
                f"Sample efficiency: target RMSE {eff['target_rmse']:.3f} m (tuned PBC {eff['base_rmse']:.3f} m); "
                f"env steps to reach it per seed: residual-tuned {eff['steps_to_target']['residual-tuned']}, "
                f"pure {eff['steps_to_target']['pure']}.",
            ]
    return "\n".join(lines) + "\n"


def readme_block() -> Block:
    """The README block the comparison tables go into (:mod:`pbc_eval.readme`)."""
    return next(block for block in BLOCKS if block.name == "residual")


def check_args(args: Args) -> None:
    """Reject bad arguments before anything is created or trained: :class:`agents.arguments.UsageError` naming the
    first one and what it must be. ``--extra`` is checked by ``pbc-train``'s own rules, on one command per task and
    agent."""
    from agents.arguments import Rule, UsageError, check
    from pbc_envs.scenarios import scenario_names

    check(
        args,
        {
            "tasks": Rule.one_of(list(BASELINES)),
            "agents": Rule.one_of(list(AGENTS)),
            "seeds": Rule.seed(),
            "timesteps": Rule.above(0),
            "eval_every": Rule.at_least(0),
            "scenarios": Rule.one_of(scenario_names()),
            "test_starts": Rule.at_least(1),
            "test_seed": Rule.seed(),
            "runs": Rule.folder(),
            "out": Rule.folder(),
            "jobs": Rule.at_least(1),
            "num_cpus": Rule(lambda v: v is None or v >= 1, ">= 1"),
        },
    )
    for agent in args.agents:
        factor = min(TIMESTEPS[agent][task] for task in args.tasks)
        if round(args.timesteps * factor) < 1:
            minimum = math.floor(0.5 / factor) + 1  # rounds to >= 1 env step
            raise UsageError(f"--timesteps must be >= {minimum} for {agent} (got {args.timesteps})")
    if args.readme is not None:
        begin, end = markers(readme_block())
        if not args.readme.is_file() or begin not in (text := args.readme.read_text()) or end not in text:
            raise UsageError(f"--readme must be a file with the lines {begin} … {end} (got {str(args.readme)!r})")
    if args.backend == "serial" and (args.address is not None or args.num_cpus is not None):
        raise UsageError("--address and --num-cpus need --backend ray")
    if args.address is not None and args.num_cpus is not None:
        raise UsageError("--num-cpus is for a local Ray; a cluster (--address) has its own CPUs")
    if args.backend == "ray":
        from agents.sweep import import_ray

        try:
            import_ray()
        except ModuleNotFoundError as error:
            raise UsageError(str(error)) from None
    if args.extra:
        from agents.train import parse_args

        for task in args.tasks:
            for agent in args.agents:
                try:
                    parse_args(training_command(args, task, agent, args.seeds[0])[3:])
                except UsageError as error:
                    raise UsageError(f"--extra: {error}") from None


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.compare``; bad arguments exit with status 2 and a one-line reason on stderr."""
    from agents.arguments import UsageError, exit_usage, parse, plain

    prog = "python -m agents.compare"
    try:
        args = parse(Args, argv, prog=prog, description=plain(__doc__.split("\n\n")[0]))
        check_args(args)
    except UsageError as error:
        exit_usage(prog, error)
    compare(args)
    table = (args.out / "comparison.md").read_text()
    if args.readme is not None:
        args.readme.write_text(replace_block(args.readme.read_text(), readme_block(), table))
    print(table)


if __name__ == "__main__":
    main()
