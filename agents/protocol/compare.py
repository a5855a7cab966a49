"""PBC (paper and tuned gains) vs residual RL on each vs pure RL, under nominal and mismatched plants.

    python -m agents.protocol.compare --jobs 2                          # train the missing runs, then evaluate
    python -m agents.protocol.compare --no-train --runs models --out docs/results/residual  # the shipped agents
    python -m agents.protocol.compare --backend ray --num-cpus 8        # the same grid on a local Ray (pbc-envs[sweep])
    python -m agents.protocol.compare --backend ray --address auto      # ... on a running Ray cluster (sweep.py)

The protocol, top to bottom:

1. **Training** (``pbc-train``, ``--jobs`` processes; a killed run is resumed, a run is done when its
   ``summary.json`` exists): for every task × agent × seed (5 seeds), one run on the ``randomized`` scenario
   (:mod:`pbc_envs.scenarios`; ``--training-scenario randomized-traction`` for the traction world), never on a test
   scenario. Agents: ``residual-tuned`` (a correction on the tuned PBC,
   trained on the v2 reward minus its alive unit) and ``pure`` (the whole action, the Optuna search's settings),
   PPO on :data:`PPO_SETTINGS`; ``--agents pure-sac`` is SAC on the whole action (its own search's settings, on
   :data:`SAC_SETTINGS`, shipped in ``models/<task>/pure-sac``).
2. **Selection**: a pure run keeps its best periodic evaluation by position RMSE on its own evaluation starts (seed
   1000; 128 of them on the stabilizing task, :data:`PURE_WIDE_SELECTION`, else 32); a residual run keeps its
   best no-harm score (:data:`NO_HARM`: the training scenario and the nominal plant, relative to its untrained
   agent, i.e. its PBC).
3. **Test**: every selected model, the two PBC presets and the classical law (Kanayama / polar) from the
   ``--test-starts`` (100) seeded starts of ``--test-seed`` (0) under every ``--scenarios`` entry, the two
   out-of-distribution ones included, batched (:func:`agents.scoring.scenario_scores`); rows aggregated with rliable
   (:func:`row_statistics`, :mod:`agents.protocol.statistics`).
4. **Sample efficiency**: on the learning curves (evaluation RMSE vs env steps), the target is halfway between
   the tuned PBC (the untrained ``residual-tuned`` agent, step 0) and the best RMSE of ``residual-tuned``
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

from agents.pretrained import INDEX_NAME
from agents.protocol.grid import (
    BASELINES,
    TRAINABLE_SCENARIOS,
    TRAINING_SCENARIO,
    EvalJob,
    load_policy,
    log_path,
    run_dir,
    run_name,
)
from agents.scoring import scenario_scores
from pbc_envs.robot_tasks import EPISODE_SECONDS
from pbc_eval.files import atomic_write_text
from pbc_eval.readme import BLOCKS, Block, markers, replace_block

__all__ = ["Args", "AGENTS", "PPO_SETTINGS", "EvalJob", "check_args", "compare", "main"]

#: The learner shared by the PPO agents (``pbc-train`` arguments): 64 robots of the native vector env, normalized
#: input and reward, model kept on the evaluation RMSE, and the learner memory ``--history 1`` (the last executed
#: action and velocity and a leaky error integral, :class:`agents.residual.memory.ActionHistory`): trained on randomized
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
#: Do no harm: a residual run keeps the model of its best :func:`agents.scoring.no_harm_score` on the training
#: scenario and the nominal plant (the untrained agent, i.e. its PBC base, is a candidate), so a residual that
#: is worse than its base on either validation suite is never selected.
NO_HARM = ["--select-on", "no-harm", "--validation-scenarios", "nominal"]
#: The residuals train on the v2 reward minus its alive unit (``--reward-offset -1``: the cost alone, as the
#: v1 reward without its failure charge): measured on the tracking residual (seed 1, 1.05 M steps), the
#: selection RMSE on ``randomized`` fell 16 % with it and 6 % without (the unit dominates VecNormalize's
#: return scale and drowns the cost signal). Their PBC base does not fail, so the offset cannot make failing pay.
RESIDUAL = [*NO_HARM, "--reward-offset", "-1"]
#: The pure agents' additions to their Optuna trial (two-seed pilots on the tracking task, selection RMSE on
#: ``randomized``): a sharper training reward (``--cost-bound 1``: the reward's slope near the goal 10× the
#: env's, which is what lets a pure learner be precise: 1 M steps, seeds 0/1, 0.45/0.55 m against 0.54/1.71 m at
#: the env's b = 10) and a linearly decaying step size (at a constant one, seed 1 of a 3 M-step pilot collapsed
#: from 0.40 m at 1.6 M steps to 2.2 m; with the decay over 3 M steps seeds 0/1 reached 0.26/0.22 m by 0.6 M and
#: then drifted up or collapsed; with the KL bound below they train for 3 M, see TIMESTEPS). Tracking only: on
#: the stabilizing task (starts up to 2 m and π off) b = 1 saturates the reward to 0 far from the goal, the
#: value of a failure, so surviving stops paying: two seeds with it drifted into failures (10 and 7 of 32
#: selection episodes at 1.5 M steps; best 1.10 / 0.83 m at 0.25 M against 0.61 m without), so the stabilizing
#: pure agent keeps the searched settings.
PURE_PRECISION = ["--cost-bound", "1", "--learning-rate-decay", "linear"]
#: Both pure agents: PPO stops a rollout's epochs once the approximate KL to the rollout's policy passes 1.5 × 0.02
#: (SB3's ``target_kl``): the searched step sizes (~1e-3) let single updates throw away a good policy — the
#: stabilizing seed 3 fell from 0.96 m to 1.79 m (2 → 6 failing selection episodes) after its 250 k-step best, the
#: tracking seed 3 from 0.78 m at 0.9 M steps to 2.1 m at 1.2 M. With the bound (five stabilizing seeds, two
#: tracking pilots, selection RMSE on ``randomized``): stabilizing seeds 0.65 / 0.59 / 0.56 / 0.64 / 0.81 m against
#: 0.61 / 0.53 / 0.55 / 0.96 / 0.70 m (worst seed 0.81 against 0.96 m, no failing selection episode in the kept
#: models), tracking seed 3 0.41 m against 0.78 m.
PURE_STABLE = ["--target-kl", "0.02"]
#: The stabilizing pure agent selects on 128 starts (pbc-train's default is 32): both nominal test failures of the
#: 2 M-step agents (2 of 500 episodes) were seed 3's, driving 10.8 m off from starts 34 and 90, whose kept model had
#: no failing selection episode of 32. A failure rate of 2 % shows in 32 starts with probability 1 − 0.98³² ≈ 0.48,
#: in 128 with 0.92. The same runs (bit-identical policies) selected on 128 starts: 1 nominal test failure of 500,
#: 18 over all scenarios (were 2 and 45); the SAC agent selects the same way.
PURE_WIDE_SELECTION = ["--eval-episodes", "128"]
#: The tracking SAC residual trains a quarter of its robots on the nominal plant (:mod:`agents.training.mixture`) and
#: selects on 128 starts: seed 0 at 0.8 M steps, selection RMSE at nominal 0.130 m against its base's 0.134 m (128
#: starts), on the 100 test starts mean RMSE 0.122 m at nominal (base 0.123 m) and 0.138 m under ``combined`` (base
#: 0.217 m); without the share, selected on 32 starts, 0.128 and 0.142 m (5 seeds: +3.1 % IQM at nominal, the
#: do-no-harm bar is +2 %). The nominal plant is at the edge of ``randomized`` (its damping factor 0.01–1.5 never
#: reaches 0).
SAC_NOMINAL_SHARE = ["--nominal-share", "0.25"]
#: The SAC residual's ``pbc-train`` arguments per task (agents ``residual-tuned-sac`` and, with the guard in training,
#: ``residual-tuned-sac-guarded``).
SAC_RESIDUAL = {
    "track": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.3", *RESIDUAL, *SAC_NOMINAL_SHARE,
              *PURE_WIDE_SELECTION],
    "stabilize": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.05", *RESIDUAL],
}  # fmt: skip
#: The traction world (``--training-scenario randomized-traction``, where every plant slips and every motor lags): its
#: residuals train half of their robots on the nominal plant. With a quarter (:data:`SAC_NOMINAL_SHARE`) the guarded
#: tracking residual traded the nominal plant for the slipping ones: seeds 0 and 1 at 0.5 M steps, selection RMSE
#: 0.90 / 0.86 m on ``randomized-traction`` against the base's 1.36 m, but 0.186 / 0.170 m at nominal against its
#: 0.134 m, so the no-harm selection would keep the base (runs stopped there).
TRACTION_NOMINAL_SHARE = ["--nominal-share", "0.5"]
#: The traction world's stabilizing residuals act with residual scale 0.2 (the no-slip world's 0.05 is a quarter of
#: it): the guarded SAC residual at 0.05 (five seeds, 0.25 M steps) took 4–8 % off its base on ``wet`` and
#: ``lagging-motors`` and kept improving to its last step in three seeds. A pilot at 0.2 (seed 0, 0.5 M steps, 269 s)
#: reached selection RMSE 0.686 m on ``randomized-traction`` (base 1.558 m) and 0.559 m at nominal (base 0.849 m),
#: still falling at its last step. Five seeds at 0.2 and 0.75 M steps (``--tasks stabilize --timesteps 1500000``,
#: 901 ± 219 s a run, two at a time): IQM against the base nominal −11.9 %, ``wet`` −16.0 %, ``lagging-motors``
#: −19.1 %, ``ice`` −60.9 % (at 0.05: −4.3 %, −7.0 %, −8.1 %, −29.8 %), no seed worse than its base by more than 0.2 %.
TRACTION_STABILIZE_SCALE = "0.2"
#: agent name -> (algorithm, its ``pbc-train`` arguments per task).
AGENTS: dict[str, tuple[str, dict[str, list[str]]]] = {
    "residual-tuned": ("ppo", {
        "track": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.3", "--initial-log-std", "-0.5",
                  *RESIDUAL],
        "stabilize": ["--mode", "residual", "--base", "tuned", "--residual-scale", "0.05", "--initial-log-std", "-1",
                      *RESIDUAL],
    }),
    "residual-paper": ("ppo", {
        "track": ["--mode", "residual", "--base", "paper", "--residual-scale", "0.3", "--initial-log-std", "-0.5",
                  *RESIDUAL],
        "stabilize": ["--mode", "residual", "--base", "paper", "--residual-scale", "0.05", "--initial-log-std", "-1",
                      *RESIDUAL],
    }),
    # Optuna's best trial per task (experiments/tune_pure_rl.py; models/tuning/<task>/pure-ppo/best.json, tested), plus
    # for tracking two settings added by hand after the search (PURE_PRECISION), for both the KL bound (PURE_STABLE)
    "pure": ("ppo", {
        "track": ["--mode", "pure", "--select-on", "rmse", "--learning-rate", "0.000984246411440149",
                  "--gamma", "0.99", "--n-steps", "64", "--batch-size", "2048", "--n-epochs", "20",
                  "--clip-range", "0.3", "--initial-log-std", "-0.06318108147944895", "--net-arch", "128", "128",
                  "--history", "0", *PURE_PRECISION, *PURE_STABLE],
        "stabilize": ["--mode", "pure", "--select-on", "rmse", "--learning-rate", "0.0009478968677765566",
                      "--gamma", "0.99", "--n-steps", "128", "--batch-size", "1024", "--n-epochs", "5",
                      "--clip-range", "0.3", "--initial-log-std", "-0.10605570363567884", "--net-arch", "128", "128",
                      "--history", "1", *PURE_STABLE, *PURE_WIDE_SELECTION],
    }),
    # SAC on the whole action (its own Optuna search: experiments/tune_pure_rl.py --algo sac, 8 trials of 150 k steps,
    # models/tuning/<task>/pure-sac/best.json, tested; both picked the env's reward, cost_bound 0); selected like the
    # PPO agent
    "pure-sac": ("sac", {
        "track": ["--mode", "pure", "--select-on", "rmse", "--learning-rate", "0.00044148169636492354",
                  "--gamma", "0.995", "--ent-coef", "auto_0.01", "--net-arch", "64", "64", "--history", "0"],
        "stabilize": ["--mode", "pure", "--select-on", "rmse", "--learning-rate", "0.00018035092028643762",
                      "--gamma", "0.995", "--ent-coef", "auto_0.001", "--net-arch", "256", "256", "--history", "0",
                      *PURE_WIDE_SELECTION],
    }),
    "residual-tuned-sac": ("sac", SAC_RESIDUAL),
    # the same SAC residual trained behind the passivity guard (the guard is stored in the agent, so it also acts at
    # test time): the critic learns the value of the guarded action, where ``residual-tuned-sac+guard`` is a learner
    # trained without the guard and guarded only at test time. Tracking, 5 seeds, 100 test starts: under
    # ``combined`` -33.0 % (guarded at test time only: -25.8 %), every seed within +3.9 % of its base everywhere
    # (unguarded: +5.7 % on ``ood-light``)
    "residual-tuned-sac-guarded": ("sac", {task: [*flags, "--passivity-guard"]
                                           for task, flags in SAC_RESIDUAL.items()}),
    # the guarded SAC residual reading the robot's wheel encoders and IMU as well (``--features sensors``,
    # pbc_envs.sensors; the PBC base still reads the paper's columns only): on ``randomized-traction`` the blind one
    # traded the nominal plant for the slipping ones (its selection kept the base on every tracking seed), and slip
    # is what the encoders measure (encoder − ground speed: 1e-8 m/s at nominal, ~1 m/s on ice)
    "residual-tuned-sac-guarded-sensed": ("sac", {task: [*flags, "--passivity-guard", "--features", "sensors"]
                                                  for task, flags in SAC_RESIDUAL.items()}),
    # ... and behind the slip gate (agents.residual.gate, width 0.3 m/s): the residual acts only while the encoders
    # see the wheels slip, so on a plant that grips it is its PBC bit for bit (the sensed one above still traded the
    # nominal plant for the slipping ones: seeds 0 and 1 at 0.5 M steps, 0.171 / 0.148 m at nominal against the
    # base's 0.134 m on the selection starts, both kept their base); it trains on the slipping world alone
    "residual-tuned-sac-guarded-gated": ("sac", {
        task: [*flags, "--passivity-guard", "--features", "sensors", "--slip-gate", "0.3"]
        for task, flags in SAC_RESIDUAL.items()
    }),
    # certified (agents.certified.damping): the learner picks the tuned law's damping matrix C(o) ≻ 0; no memory (its
    # input is the env observation), the same selection and training reward as the residuals
    "damping-tuned": ("ppo", {
        "track": ["--mode", "damping", "--base", "tuned", "--history", "0", "--initial-log-std", "-1", *RESIDUAL],
        "stabilize": ["--mode", "damping", "--base", "tuned", "--history", "0", "--initial-log-std", "-1",
                      *RESIDUAL],
    }),
}  # fmt: skip
#: Env steps per run (``--timesteps`` scales them), per agent and task: the tracking residuals were still
#: improving at 1 M steps, the stabilizing ones reach their best within 0.25 M. The pure agents were still
#: improving at the end of 1.2 M (track) and 0.6 M (stabilize) steps (the KL bound, PURE_STABLE, keeps longer runs from
#: collapsing), so they get 3 M and 2 M: selection RMSE per seed, track 0.215 / 0.195 / 0.191 / 0.191 / 0.522 m
#: against 0.194 / 0.226 / 0.453 / 0.406 / 0.193 m at 1.2 M, stabilize 0.62 / 0.53 / 0.48 / 0.55 / 0.75 m against
#: 0.65 / 0.59 / 0.56 / 0.64 / 0.81 m at 0.6 M (40 min for all ten on 2 cores beside a test run). The stabilizing
#: pure SAC agent's selection RMSE was still falling at 0.4 M steps (seeds 1 and 2 kept their last model, 0.72 and
#: 0.63 m), so it gets 0.8 M; the tracking one stays at 0.4 M (it trails pure PPO there by 3x). The stabilizing
#: residual SAC agent's selection RMSE (seed 0) still fell at 0.2 M steps (0.768 m untrained, 0.515 m): 0.4 M. The
#: tracking one (seed 0) at 0.4 M was still worse than its base at nominal (0.144 against 0.141 m; randomized 0.156
#: against 0.191 m), so selection kept its base; at 0.8 M steps (with SAC_NOMINAL_SHARE) seed 3 had not got back to
#: its base at nominal (0.144 against 0.134 m on 128 starts, still falling) and kept it: 1.2 M.
TIMESTEPS = {
    "residual-tuned": {"track": 1.875, "stabilize": 0.75},
    "residual-paper": {"track": 1.0, "stabilize": 0.75},
    "pure": {"track": 3.75, "stabilize": 2.5},
    "pure-sac": {"track": 0.5, "stabilize": 1.0},
    "residual-tuned-sac": {"track": 1.5, "stabilize": 0.5},
    "residual-tuned-sac-guarded": {"track": 1.5, "stabilize": 0.5},
    "residual-tuned-sac-guarded-sensed": {"track": 1.0, "stabilize": 0.5},
    "residual-tuned-sac-guarded-gated": {"track": 1.0, "stabilize": 0.5},
    "damping-tuned": {"track": 0.5, "stabilize": 0.25},
}


@dataclass
class Args:
    """Arguments of the comparison."""

    tasks: tuple[str, ...] = ("track", "stabilize")
    """tasks to compare on"""
    agents: tuple[str, ...] = ("residual-tuned", "pure")
    """agents to train and test (keys of AGENTS)"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds"""
    training_scenario: str = TRAINING_SCENARIO
    """the scenario every run trains on (``randomized-traction``: the traction world's agents); never a test scenario"""
    timesteps: int = 800_000
    """env steps per training run, times the agent's TIMESTEPS factor"""
    eval_every: int = 50_000
    """training-time evaluation period (selection, learning curves)"""
    scenarios: tuple[str, ...] = (
        "nominal", "combined", "heavy", "damped", "noisy", "delayed", "ood-light", "ood-sluggish",
    )  # fmt: skip
    """test scenarios (pbc_envs.scenarios)"""
    test_starts: int = 100
    """seeded random test starts"""
    episode_seconds: float = EPISODE_SECONDS
    """length of a test episode (s); the tables use the envs' 60 s, the tests of the grid itself a shorter one"""
    test_seed: int = 0
    """seed of the test starts (the pbc-eval starts; training selects on seed 1000, gain tuning on 2000)"""
    runs: Path = Path("runs/comparison")
    """where the training runs are (and go); ``models``: the shipped agents (:func:`agents.protocol.grid.run_dir`)"""
    out: Path = Path("results/residual")
    """where the tables and figures go"""
    train: bool = True
    """train the runs that have no model.zip yet"""
    jobs: int = 2
    """parallel training processes"""
    extra: list[str] = field(default_factory=list)
    """extra pbc-train arguments for every run"""
    last: tuple[str, ...] = ()
    """agents whose runs' last models (``final.zip``, row ``<agent> (last, unselected)``) are tested too: what the
    learner does when the selection does not hold it back"""
    readme: Path | None = None
    """also write the tables into this file, between the ``comparison:<tasks>`` markers (README.md)"""
    backend: Literal["serial", "ray"] = "serial"
    """serial: ``--jobs`` training processes, then the tests one after the other in this process; ray: every
    training run and every (policy, scenario) test is a Ray task (:mod:`agents.protocol.sweep`, ``pbc-envs[sweep]``),
    same numbers"""
    address: str | None = None
    """backend ray: join this cluster (auto, ray://<head>:10001) instead of starting a local Ray"""
    num_cpus: int | None = None
    """backend ray, local Ray: CPUs it may use, one per task (None: all of the machine's)"""


def agent_flags(agent: str, task: str, training_scenario: str) -> list[str]:
    """The agent's ``pbc-train`` arguments for ``task`` (:data:`AGENTS`); a residual trained on
    ``randomized-traction`` takes :data:`TRACTION_NOMINAL_SHARE` instead of its own nominal share, but a slip-gated
    one none (on the nominal plant it executes its base whatever it learns); the ungated stabilizing ones act with
    the residual scale :data:`TRACTION_STABILIZE_SCALE`."""
    flags = list(AGENTS[agent][1][task])
    if training_scenario == "randomized-traction" and agent.startswith("residual"):
        if "--nominal-share" in flags:
            at = flags.index("--nominal-share")
            del flags[at : at + 2]
        if "--slip-gate" not in flags:
            flags += TRACTION_NOMINAL_SHARE
            if task == "stabilize":
                flags[flags.index("--residual-scale") + 1] = TRACTION_STABILIZE_SCALE
    return flags


def training_command(args: Args, task: str, agent: str, seed: int) -> list[str]:
    """The ``pbc-train`` command of one run."""
    algo = AGENTS[agent][0]
    timesteps = round(args.timesteps * TIMESTEPS[agent][task])
    return (
        [sys.executable, "-m", "agents.training", "--task", task, "--scenario", args.training_scenario]
        + ["--seed", str(seed), "--timesteps", str(timesteps), "--eval-every", str(args.eval_every)]
        + ["--out", str(args.runs), "--run-name", run_name(task, agent, seed, args.training_scenario), "--no-progress"]
        + (PPO_SETTINGS if algo == "ppo" else SAC_SETTINGS)
        + agent_flags(agent, task, args.training_scenario)
        + args.extra
    )


def resumable(command: list[str], folder: Path) -> list[str]:
    """The run's command, or ``pbc-train --resume RUN`` where a killed run left its folder (its ``args.json``
    holds the same arguments)."""
    if (folder / "args.json").is_file():
        return [*command[:3], "--resume", str(folder), "--run-name", folder.name, "--no-progress"]
    return command


def train_missing(args: Args) -> float:
    """Train every missing run in ``args.jobs`` parallel processes (``--backend ray``: Ray tasks,
    :func:`agents.protocol.sweep.ray_train`); returns the wall time (s)."""
    folders = {
        (task, agent, seed): run_dir(args.runs, task, agent, seed, args.training_scenario)
        for task in args.tasks
        for agent in args.agents
        for seed in args.seeds
    }
    commands = [
        resumable(training_command(args, task, agent, seed), folder)
        for (task, agent, seed), folder in folders.items()
        if not (folder / "summary.json").exists()  # done = has its summary
    ]
    start = time.perf_counter()
    running: list[tuple[subprocess.Popen, Any]] = []
    args.runs.mkdir(parents=True, exist_ok=True)
    if args.backend == "ray":
        from agents.protocol.sweep import ray_train

        ray_train(commands, args.runs)
        return time.perf_counter() - start
    while commands or running:
        while commands and len(running) < args.jobs:
            command = commands.pop(0)
            log = log_path(args.runs, command).open("a")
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


#: Residual agents whose tables also test them behind the passivity guard (row ``<agent>+guard``).
GUARDED = ("residual-tuned", "residual-tuned-sac")
#: A residual's ``--base`` preset -> the baseline row of that PBC.
BASE_ROWS = {"tuned": "pbc-tuned", "paper": "pbc"}


#: Suffix of the rows of the runs' last models (``--last``), which the selection did not pick.
LAST = " (last, unselected)"


def base_of(row: str) -> str | None:
    """The baseline row an agent's row is compared with, read from its :data:`AGENTS` flags: a residual's (or a
    learned damping's) own PBC (``--base``, :data:`BASE_ROWS`), pure RL against the tuned PBC; a last model's and a
    ``+guard`` row's as their agent's; None for a row that is no agent of the grid (a baseline)."""
    agent = row.removesuffix(LAST).removesuffix("+guard")
    if agent not in AGENTS:
        return None
    flags = AGENTS[agent][1]["track"]  # one base for both tasks
    return BASE_ROWS[flags[flags.index("--base") + 1]] if "--base" in flags else "pbc-tuned"


def table_rows(task: str, runs: dict[str, list[Path]], last: tuple[str, ...] = ()) -> dict[str, list[tuple[str, bool]]]:
    """Table row -> its policies ``(baseline name or model.zip, guard)``: the baselines of ``task``, each agent's
    training seeds in ``runs``, the :data:`GUARDED` agents' again behind the passivity guard, and for the agents in
    ``last`` their last models (``final.zip``) beside the selected ones."""
    rows = {name: [(name, False)] for name in BASELINES[task]}
    rows.update({agent: [(str(directory / "model.zip"), False) for directory in dirs] for agent, dirs in runs.items()})
    rows.update({agent + LAST: [(str(d / "final.zip"), False) for d in runs[agent]] for agent in last if agent in runs})
    for agent in GUARDED:  # the same learners behind the passivity guard, switched on at test time
        if agent in runs:
            rows[f"{agent}+guard"] = [(path, True) for path, _ in rows[agent]]
    return rows


def evaluate_jobs(jobs: list[EvalJob], args: Args) -> list[dict[str, float]]:
    """:func:`scenario_scores` of every job, in order: here, each saved agent loaded once (``--backend ray``: one
    Ray task per job, :func:`agents.protocol.sweep.ray_evaluate`)."""
    if args.backend == "ray":
        from agents.protocol.sweep import ray_evaluate

        return ray_evaluate(jobs, args)
    loaded: dict[tuple[str, bool], Any] = {}
    scores = []
    for job in jobs:
        policy: Any = job.policy
        if job.saved:
            if (job.policy, job.guard) not in loaded:
                loaded[job.policy, job.guard] = load_policy(job.policy, job.guard)
            policy = loaded[job.policy, job.guard]
        scores.append(
            scenario_scores(policy, job.task, job.scenario, args.test_starts, args.test_seed, args.episode_seconds)
        )
    return scores


def row_statistics(scores: list[dict[str, Any]], base: dict[str, Any] | None = None) -> dict[str, Any]:
    """One table row from its policies' :func:`agents.scoring.scenario_scores` (one per training seed; a baseline
    has one): the rliable IQM of the (seeds, starts) RMSE matrix with its interval, means, failures, and against
    ``base`` (the base row's scores) the IQM change, the probability of improvement and the worst seed
    (:mod:`agents.protocol.statistics`)."""
    from agents.protocol import statistics

    matrix = np.array([s["per_start_rmse"] for s in scores])
    row: dict[str, Any] = {
        "iqm_rmse": statistics.iqm_interval(matrix),
        "rmse_position": mean_std([s["rmse_position"] for s in scores]),
        "final_position_error": mean_std([s["final_position_error"] for s in scores]),
        "failures": int(sum(s["failures"] for s in scores)),
        "per_seed_rmse": [s["rmse_position"] for s in scores],
        "per_start_rmse": [[round(v, 6) for v in s["per_start_rmse"]] for s in scores],
    }
    if base is not None:
        base_matrix = np.array([base["per_start_rmse"]])
        row["change_vs_base"] = statistics.change_interval(matrix, base_matrix)
        row["improvement_probability"] = statistics.improvement_probability(matrix, base_matrix)
        row["worst_seed_change"] = statistics.worst_seed_change(matrix, base_matrix)
    return row


def mean_std(values: list[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=np.float64)
    return {"mean": float(array.mean()), "std": float(array.std()), "n": int(array.size)}


def compare(args: Args) -> dict[str, Any]:
    """Train what is missing (if ``args.train``), test, and write the tables and figures; ``--backend ray``: in a
    Ray session (:func:`agents.protocol.sweep.ray_session`, shut down at the end)."""
    if args.backend == "ray":
        from agents.protocol.sweep import ray_session

        with ray_session(args.address, args.num_cpus):
            return _compare(args)
    return _compare(args)


def _compare(args: Args) -> dict[str, Any]:
    results: dict[str, Any] = {
        "settings": {
            "ppo": PPO_SETTINGS,
            "sac": SAC_SETTINGS,
            # the flags the runs train with (a traction residual's nominal share replaced: agent_flags)
            "agents": {
                name: (
                    AGENTS[name][0],
                    {task: agent_flags(name, task, args.training_scenario) for task in AGENTS[name][1]},
                )
                for name in args.agents
            },
            "timesteps_factor": {name: TIMESTEPS[name] for name in args.agents},
            "training_scenario": args.training_scenario,
            "timesteps": args.timesteps,
            "seeds": list(args.seeds),
            "test_starts": args.test_starts,
            "test_seed": args.test_seed,
            # only where it is not the envs' 60 s (the grid's own tests): the shipped tables' settings stay as written
            **({"episode_seconds": args.episode_seconds} if args.episode_seconds != EPISODE_SECONDS else {}),
        }
    }
    if args.train:
        results["training_wall_s"] = round(train_missing(args), 1)
    args.out.mkdir(parents=True, exist_ok=True)
    trained_on = args.training_scenario
    runs_of = {
        task: {  # an agent enters the tables with the seeds it has (SAC: fewer)
            agent: dirs
            for agent in args.agents
            if (
                dirs := [
                    d
                    for s in args.seeds
                    if ((d := run_dir(args.runs, task, agent, s, trained_on)) / "model.zip").is_file()
                ]
            )
        }
        for task in args.tasks
    }
    rows_of = {task: table_rows(task, runs, args.last) for task, runs in runs_of.items()}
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
            scores = {
                row: [scores_of[EvalJob(task, scenario, policy, guard)] for policy, guard in policies]
                for row, policies in rows_of[task].items()
            }
            rows = {
                row: row_statistics(seeds, scores[base][0] if (base := base_of(row)) is not None else None)
                for row, seeds in scores.items()
            }
            entry["scenarios"][scenario] = rows
        curves = {
            agent: [read_curve(directory / "evaluations.csv") for directory in dirs] for agent, dirs in runs.items()
        }
        if "residual-tuned" in curves and "pure" in curves:
            entry["sample_efficiency"] = sample_efficiency(curves)
            figure = args.out / f"learning_curves_{task}.png"
            plot_curves(curves, entry["sample_efficiency"], figure, task, trained_on)
        results[task] = entry
    atomic_write_text(args.out / "comparison.json", json.dumps(results, indent=2, default=float) + "\n")
    atomic_write_text(args.out / "comparison.md", markdown(results, args))
    return results


def sample_efficiency(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> dict[str, Any]:
    """Target = (tuned PBC RMSE + best final RMSE of residual-tuned and pure) / 2; steps to it per seed, and per
    agent whose seeds all reach it the IQM over seeds with its 95 % stratified-bootstrap interval (rliable; a seed
    that never reaches it has no step count, so an agent with one has no interval: the table says how many did)."""
    from agents.protocol import statistics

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
        "iqm_steps_to_target": {
            agent: statistics.iqm_interval(np.array(values)[:, None]) if np.isfinite(values).all() else None
            for agent, values in steps.items()
        },
    }


def plot_curves(curves, efficiency, path: Path, task: str, scenario: str = TRAINING_SCENARIO) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.5, 4))
    colors = {"residual-tuned": "tab:blue", "residual-paper": "tab:green", "pure": "tab:orange"}
    colors.update({"residual-tuned-sac": "tab:purple", "pure-sac": "tab:red"})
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
    axis.set_title(f"{task}: training on '{scenario}', evaluation starts (seed 1000)")
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _fmt(stat: dict[str, float] | float, digits: int = 3) -> str:
    if isinstance(stat, dict):
        return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"
    return f"{stat:.{digits}f}"


def _interval(stat: dict[str, float], key: str, percent: bool = False) -> str:
    if percent:
        return f"{100 * stat[key]:+.1f} % [{100 * stat['low']:+.1f}, {100 * stat['high']:+.1f}]"
    return f"{stat[key]:.3f} [{stat['low']:.3f}, {stat['high']:.3f}]"


def _steps_summary(agent: str, efficiency: dict[str, Any]) -> str:
    steps = efficiency["steps_to_target"][agent]
    interval = efficiency["iqm_steps_to_target"][agent]
    if interval is None:
        return f"{agent}: {int(np.isfinite(steps).sum())} of {len(steps)} seeds reach it"
    return f"{agent}: IQM {interval['iqm']:.0f} [{interval['low']:.0f}, {interval['high']:.0f}] steps"


def markdown(results: dict[str, Any], args: Args) -> str:
    """The tables of ``comparison.md`` (what the README includes)."""
    from pbc_envs.scenarios import OUT_OF_DISTRIBUTION

    settings = results["settings"]
    lines = [
        f"Test: {settings['test_starts']} seeded starts (seed {settings['test_seed']}, disjoint from the selection "
        f"starts, seed 1000, and the tuning starts, seeds 2000 and 3000), {settings.get('episode_seconds', 60):g} s "
        "each; agents trained on "
        f"`{settings['training_scenario']}` with seeds {settings['seeds']} (env steps and wall time in the training "
        "table). "
        "IQM: interquartile mean of the position RMSE over seeds × starts, 95 % stratified-bootstrap interval "
        "(rliable); Δ: IQM change against the row's base (a residual's own PBC; pure RL against the tuned PBC) "
        "with its interval; P: probability that the agent's RMSE on a start is below the base's; worst seed: the "
        "largest per-seed change of the mean RMSE. Scenarios marked OOD lie outside the training distribution.",
    ]
    for task in args.tasks:
        if task not in results:
            continue
        entry = results[task]
        lines += ["", f"**{task}**", ""]
        lines.append(
            "| scenario | policy | IQM RMSE (m) [95 % CI] | final error (m) | failures | Δ vs base [95 % CI] "
            "| P(better) | worst seed Δ |"
        )
        lines.append("|---|---|---|---|---|---|---|---|")
        for scenario, rows in entry["scenarios"].items():
            shown = f"{scenario} (OOD)" if scenario in OUT_OF_DISTRIBUTION else scenario
            for name, row in rows.items():
                change = _interval(row["change_vs_base"], "change", percent=True) if "change_vs_base" in row else ""
                prob = f"{row['improvement_probability']['p']:.2f}" if "improvement_probability" in row else ""
                worst = f"{100 * row['worst_seed_change']:+.1f} %" if "worst_seed_change" in row else ""
                lines.append(
                    f"| {shown} | {name} | {_interval(row['iqm_rmse'], 'iqm')} "
                    f"| {row['final_position_error']['mean']:.3f} | {row['failures']} | {change} "
                    f"| {prob} | {worst} |"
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
                f"pure {eff['steps_to_target']['pure']}; "
                + "; ".join(_steps_summary(agent, eff) for agent in ("residual-tuned", "pure"))
                + ".",
            ]
    return "\n".join(lines) + "\n"


def readme_block() -> Block:
    """The README block the comparison tables go into (:mod:`pbc_eval.readme`)."""
    return next(block for block in BLOCKS if block.name == "residual")


def check_args(args: Args) -> None:
    """Reject bad arguments before anything is created or trained: :class:`agents.training.arguments.UsageError`
    naming the first one and what it must be. ``--extra`` is checked by ``pbc-train``'s own rules, on one command per
    task and agent."""
    from agents.training.arguments import Rule, UsageError, check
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
            "training_scenario": Rule.one_of(TRAINABLE_SCENARIOS),
            "last": Rule(lambda v: v in AGENTS, "one of " + ", ".join(AGENTS), empty_ok=True),
            "test_starts": Rule.at_least(1),
            "episode_seconds": Rule.above(0),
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
    if args.train and (args.runs / INDEX_NAME).is_file():
        raise UsageError(f"--runs {args.runs} holds the shipped agents (its {INDEX_NAME}): pass --no-train, or train "
                         "into another folder")  # fmt: skip
    if args.backend == "serial" and (args.address is not None or args.num_cpus is not None):
        raise UsageError("--address and --num-cpus need --backend ray")
    if args.address is not None and args.num_cpus is not None:
        raise UsageError("--num-cpus is for a local Ray; a cluster (--address) has its own CPUs")
    if args.backend == "ray":
        from agents.protocol.sweep import import_ray

        try:
            import_ray()
        except ModuleNotFoundError as error:
            raise UsageError(str(error)) from None
    if args.extra:
        from agents.training.pbc_train import parse_args

        for task in args.tasks:
            for agent in args.agents:
                try:
                    parse_args(training_command(args, task, agent, args.seeds[0])[3:])
                except UsageError as error:
                    raise UsageError(f"--extra: {error}") from None


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.protocol.compare``; bad arguments exit with status 2 and a one-line reason on stderr."""
    from agents.training.arguments import UsageError, exit_usage, parse, plain

    prog = "python -m agents.protocol.compare"
    try:
        args = parse(Args, argv, prog=prog, description=plain(__doc__.split("\n\n")[0]))
        check_args(args)
    except UsageError as error:
        exit_usage(prog, error)
    compare(args)
    table = (args.out / "comparison.md").read_text()
    if args.readme is not None:
        atomic_write_text(args.readme, replace_block(args.readme.read_text(), readme_block(), table))
    print(table)


if __name__ == "__main__":
    main()
