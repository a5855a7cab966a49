"""The formation followers' shared learner on the formation PBC — a residual or one of the certified learners
(damping, energy shaping) — against that PBC, nominal and under mismatch.

One PPO policy is shared by every follower (parameter sharing,
:class:`agents.formation.followers.FollowerResidualVecEnv`): follower i executes
``clip(a_PBC(o_i) + s π([o_i, a_PBC(o_i), h_i]), −1, 1)`` with the formation PBC of the chosen gains preset as the
base, the leader scripted with its PBC and ``h_i`` the follower's learner memory
(:class:`agents.residual.memory.ActionHistory`). ``--learner damping`` trains the certified learner instead
(:class:`agents.formation.followers.FollowerDampingVecEnv`): the shared action picks each follower's damping matrix
C(a) ≻ 0 of the follower law, so every follower's storage keeps dĤ_i/dt = −ȳᵀC(a)ȳ ≤ 0 for any policy (no base
action, no memory in its input); ``--learner shaping`` searches a learned potential w_φ ≥ 0 added to the follower
law's W by CMA-ES (:func:`agents.certified.shaping.search_shape`; any φ keeps the follower's energy balance). The
protocol is the single-robot one of ``agents/protocol/compare.py``:

1. **Training** on the ``randomized`` scenario (every robot gets its own plant per episode, delays 0–2 steps),
   never on a test scenario; the last actor layer starts at zero (the untrained agent is the PBC), the reward is
   the env's v2 reward minus its alive unit (the cost alone; the base does not fail).
2. **Selection** (do no harm): every ``eval_every`` steps the shared policy runs from ``eval_starts`` seeded
   starts of seed 1000 under the training scenario and the nominal plant; the model with the lowest
   :func:`agents.scoring.no_harm_score` is kept (the untrained agent, i.e. the PBC, is a candidate).
3. **Test**: the kept model and the base PBC from ``test_starts`` starts of seed 0 under each ``scenarios``
   entry (:mod:`pbc_envs.scenarios`: the single-robot scenario kwargs apply to every robot), all starts of a
   policy in one batch (:func:`agents.formation.followers.formation_scores`). Metric: per start, the mean over
   followers of the formation-error RMSE |p_i − p_L − r_i| over the episode; IQM over seeds × starts with rliable
   intervals (:mod:`agents.protocol.statistics`).

    python experiments/formation_residual.py                      # 5 seeds, track mode
    python experiments/formation_residual.py --learner damping --runs models --out docs/results/formation-damping
    python experiments/formation_residual.py --seeds 0 --timesteps 20000 --test-starts 4 --runs /tmp/formation \
        --out /tmp/formation

Trains the seeds' runs that have no ``summary.json`` into ``--runs`` (``models``: the shipped agents,
``models/formation-<mode>/<agent>/s<seed>``, :data:`PRETRAINED`); writes ``<out>/formation_residual.json``,
``<out>/formation_residual.md`` and ``<out>/learning_curves.png``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tyro
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from agents import pretrained
from agents.certified.shaping import HIDDEN, search_shape, select_shape
from agents.formation.followers import (
    FollowerDampingVecEnv,
    FollowerResidualVecEnv,
    env_kwargs,
    formation_damping_agent,
    formation_residual_agent,
    formation_scores,
    scripted_formation_env,
)
from agents.protocol import statistics
from agents.residual.features import ObservationNormalizer
from agents.residual.training import ActorBurnIn, zero_init_residual
from agents.scoring import no_harm_score
from agents.training.rewards import VecRewardScale
from baselines.learned_potential import PotentialShape, ShapedPBC
from pbc_envs.scenarios import OUT_OF_DISTRIBUTION
from pbc_eval.files import atomic_write_text

#: What each ``--learner`` is, in the table's caption.
DESCRIPTIONS = {
    "residual": "residual on top",
    "damping": "certified learner of the damping matrix C(o) ≻ 0",
    "shaping": "certified learned potential w_φ ≥ 0 (CMA-ES)",
}
#: ``--learner`` -> the name of its shipped agents (``models/formation-<mode>/<name>/``, :mod:`agents.pretrained`).
PRETRAINED = {"residual": "residual-ppo", "damping": "damping-ppo", "shaping": "potential-cmaes"}
#: Seeds of the selection starts (training-time evaluations) and of the test starts.
SELECTION_SEED, TEST_SEED = 1000, 0


@dataclass
class Args:
    """Arguments of ``experiments/formation_residual.py``."""

    mode: Literal["track", "stabilize"] = "track"
    """formation mode (coordinated tracking or coordinated stabilization)"""
    learner: Literal["residual", "damping", "shaping"] = "residual"
    """residual: a correction on top of the follower law; damping: the certified learner of the follower law's
    damping matrix C(o) ≻ 0 (``scale`` and ``history`` do not apply); shaping: the certified learned potential
    w_φ ≥ 0 of the follower law, searched by CMA-ES (``trials`` × ``training_starts``; no PPO)"""
    base: Literal["paper", "tuned"] = "tuned"
    """gains preset of the formation PBC the residual corrects"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds"""
    timesteps: int = 100_000
    """follower transitions per training run (all followers of all copies count)"""
    n_copies: int = 16
    """formation envs stepped together (each with 2 followers)"""
    scale: float = 0.3
    """residual share of the normalized action range"""
    eval_every: int = 50_000
    """training-time evaluation period (selection, learning curves)"""
    eval_starts: int = 8
    """selection starts (seed 1000; training scenario and nominal plant)"""
    test_starts: int = 100
    """test starts (seed 0)"""
    trials: int = 30
    """shaping: CMA-ES candidates per seed"""
    training_starts: int = 8
    """shaping: training episodes per candidate (starts of seeds 4000 + 100·seed + k, training scenario)"""
    initial_log_std: float = -0.5
    """initial exploration log-std of the PPO policy"""
    learning_rate: float = 3e-4
    """PPO step size"""
    training_effort_weight: float | None = None
    """training only (PPO learners): the training envs' effort weight w_u of the follower cost (None: the env's
    0.01); selection and tests use the formation RMSE, which has no effort term"""
    training_heading_weight: float | None = None
    """training only (PPO learners): the training envs' heading weight w_θ of the follower cost (None: the env's
    1.0)"""
    burn_in: int = 0
    """critic burn-in: follower steps with the actor frozen (:class:`agents.residual.training.ActorBurnIn`), so the
    first policy updates use a critic that has seen the base's returns"""
    history: int = 1
    """learner memory: the last k executed actions and velocities and a leaky formation-error integral"""
    train_scenario: str = "randomized"
    """scenario of the training plants"""
    scenarios: tuple[str, ...] = ("nominal", "combined")
    """test scenarios"""
    runs: Path = Path("runs/formation-residual")
    """where the training runs are (and go): a training folder, or ``models`` (the shipped agents, their index)"""
    out: Path = Path("results/formation-residual")
    """where the tables and figure go"""
    no_train: bool = False
    """only rewrite the tables and figure from ``<out>/formation_residual.json``"""
    train_only: bool = False
    """train the seeds' runs (those without ``summary.json``) and stop; a later run without it tests them"""


class Selection(BaseCallback):
    """Evaluate the shared policy every ``every`` steps on the selection starts under the training scenario and
    the nominal plant; keep the model of the lowest :func:`agents.scoring.no_harm_score` (step 0: the PBC)."""

    def __init__(self, vec: FollowerResidualVecEnv, normalize: VecNormalize, args: Args, run: Path) -> None:
        super().__init__()
        self.vec, self.normalize, self.args, self.run = vec, normalize, args, run
        self.seeds = list(range(SELECTION_SEED, SELECTION_SEED + args.eval_starts))
        self.suites = {name: env_kwargs(args.mode, name) for name in dict.fromkeys([args.train_scenario, "nominal"])}
        self.curve: list[tuple[int, float, float]] = []
        self.base: dict[str, float] = {}
        self.best = np.inf
        self.selected_step = 0
        self.next = 0

    def evaluate(self) -> None:
        agent = as_agent(self.args, self.model, self.vec, ObservationNormalizer.from_vec_normalize(self.normalize))
        rmse = {
            name: formation_scores(agent, kw, self.seeds, self.args.base)["rmse"] for name, kw in self.suites.items()
        }
        if not self.base:
            self.base.update(rmse)
        score = no_harm_score(rmse, self.base)
        self.curve.append((self.num_timesteps, rmse[self.args.train_scenario], rmse["nominal"]))
        if score < self.best:
            self.best, self.selected_step = score, self.num_timesteps
            self.model.save(self.run / "model.zip")
            np.savez(self.run / "normalizer.npz", mean=self.normalize.obs_rms.mean, var=self.normalize.obs_rms.var)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.evaluate()
            self.next += self.args.eval_every
        return True


def learner_env(args: Args, seed: int) -> FollowerResidualVecEnv:
    """The followers' training env of ``args.learner`` on the training scenario (copies seeded 100·seed + k)."""
    kwargs = env_kwargs(args.mode, args.train_scenario)
    if args.training_effort_weight is not None:
        kwargs["effort_weight"] = args.training_effort_weight
    if args.training_heading_weight is not None:
        kwargs["heading_weight"] = args.training_heading_weight
    if args.learner == "damping":
        return FollowerDampingVecEnv(args.n_copies, seed=100 * seed, gains=args.base, **kwargs)
    return FollowerResidualVecEnv(
        args.n_copies, args.scale, seed=100 * seed, gains=args.base, history=args.history, **kwargs
    )


def as_agent(args: Args, model: Any, vec: FollowerResidualVecEnv, normalizer: ObservationNormalizer):
    """The shared policy as an agent on raw follower observations (a residual or a certified damping agent)."""
    if isinstance(vec, FollowerDampingVecEnv):
        return formation_damping_agent(model, vec, normalizer, mode=args.mode)
    return formation_residual_agent(model, vec, normalizer, mode=args.mode)


def run_folder(args: Args, seed: int) -> Path:
    """The run folder of one seed: ``<runs>/<mode>-<scenario>-<learner>-<base>-s<seed>`` in a training folder, the
    shipped agent's (:data:`PRETRAINED`) where ``runs`` holds the shipped agents' index."""
    if (args.runs / pretrained.INDEX_NAME).is_file():
        return pretrained.folder(args.runs, f"formation-{args.mode}", PRETRAINED[args.learner], seed)
    return args.runs / f"{args.mode}-{args.train_scenario}-{args.learner}-{args.base}-s{seed}"


def follower_law(args: Args) -> Any:
    """The follower law of the ``args.base`` formation PBC (what the learners are built on)."""
    return scripted_formation_env(args.base, **env_kwargs(args.mode, "nominal"))[1].follower


def follower_steps_per_episode(args: Args) -> int:
    """Follower env steps of one full episode (followers × ``max_cycles``)."""
    env, _ = scripted_formation_env(args.base, **env_kwargs(args.mode, args.train_scenario))
    return len(env.possible_agents) * env.max_cycles


def train_shaping(args: Args, seed: int) -> dict[str, Any]:
    """One CMA-ES run of the followers' learned potential (:func:`agents.certified.shaping.search_shape`, its Optuna
    study in ``study.db``, so a killed run resumes): each candidate costs the formation RMSE on ``training_starts``
    training episodes + 10 per failed one; the preset or the best candidate is kept by the no-harm score on the
    selection starts. Its curve has two points: the preset (step 0) and the search's best."""
    run = run_folder(args, seed)
    if (run / "summary.json").exists():
        return {**json.loads((run / "summary.json").read_text()), "agent": load_run(run, None, args)}
    run.mkdir(parents=True, exist_ok=True)
    law = follower_law(args)
    training = env_kwargs(args.mode, args.train_scenario)
    starts = list(range(4000 + 100 * seed, 4000 + 100 * seed + args.training_starts))
    started = time.perf_counter()

    def cost(theta: np.ndarray) -> float:
        scores = formation_scores(shaped(law, theta), training, starts, args.base)
        return scores["rmse"] + 10.0 * scores["failures"]

    # A resumed search appends to its log, its wall time counted on from the log's last row.
    log_file = run / "evaluations.csv"
    rows = log_file.read_text().splitlines()[1:] if log_file.exists() else []
    earlier = float(rows[-1].split(",")[1]) if rows else 0.0
    started -= earlier
    with log_file.open("a") as log:
        if not log_file.stat().st_size:
            log.write("candidate,wall_s,training_cost\n")

        def on_trial(number: int, value: float, seconds: float) -> None:
            log.write(f"{number},{earlier + seconds:.1f},{value}\n")
            log.flush()

        record = search_shape(cost, seed, args.trials, storage=f"sqlite:///{run / 'study.db'}", on_trial=on_trial)
    selection = list(range(SELECTION_SEED, SELECTION_SEED + args.eval_starts))
    suites = {name: env_kwargs(args.mode, name) for name in dict.fromkeys([args.train_scenario, "nominal"])}
    rmse_of: dict[bool, dict[str, float]] = {}

    def rmse(theta: np.ndarray) -> dict[str, float]:
        rmse_of[bool(np.any(theta))] = {
            name: formation_scores(shaped(law, theta), kw, selection, args.base)["rmse"] for name, kw in suites.items()
        }
        return rmse_of[bool(np.any(theta))]

    theta, learned, score = select_shape(np.array(record["theta"]), rmse)
    wall = time.perf_counter() - started
    steps = args.trials * args.training_starts * follower_steps_per_episode(args)
    curve = [(0, *rmse_of[False].values()), (steps, *rmse_of[True].values())]
    shape = {"theta": theta.tolist(), "searched_theta": record["theta"], "hidden": HIDDEN, "base": args.base,
             "selected": "learned" if learned else "preset", "no_harm_score": score}  # fmt: skip
    atomic_write_text(run / "shape.json", json.dumps(shape, indent=1) + "\n")
    summary = {"curve": curve, "wall_time_s": wall, "selected_step": steps if learned else 0}
    atomic_write_text(run / "summary.json", json.dumps(summary) + "\n")
    return {**summary, "agent": load_run(run, None, args)}


def shaped(law: Any, theta: np.ndarray) -> ShapedPBC:
    """The follower law with w_φ of the flat vector ``theta`` added to its potential."""
    return ShapedPBC(law, PotentialShape.from_vector(theta, hidden=HIDDEN))


def train(args: Args, seed: int) -> dict[str, Any]:
    """One training run; returns its learning curve, wall time and the selected agent."""
    # Seeding: Python, NumPy's global generator and torch (SB3's set_random_seed); the formation copies are seeded
    # 100·seed + k by the vec env, the evaluation starts by their own seeds; CMA-ES (shaping) by the seed.
    set_random_seed(seed)
    if args.learner == "shaping":
        return train_shaping(args, seed)
    run = run_folder(args, seed)
    vec = learner_env(args, seed)
    if (run / "summary.json").exists():  # a finished run (a killed one, without its summary, is trained again)
        return {**json.loads((run / "summary.json").read_text()), "agent": load_run(run, vec, args)}
    run.mkdir(parents=True, exist_ok=True)
    normalize = VecNormalize(VecMonitor(VecRewardScale(vec, 1.0, -1.0)), gamma=0.99)
    model = PPO(
        "MlpPolicy",
        normalize,
        n_steps=64,
        batch_size=512,
        n_epochs=10,
        learning_rate=args.learning_rate,
        gamma=0.99,
        policy_kwargs={"log_std_init": args.initial_log_std, "net_arch": [64, 64]},
        seed=seed,
        device="cpu",
    )
    zero_init_residual(model, args.initial_log_std)
    selection = Selection(vec, normalize, args, run)
    started = time.perf_counter()
    model.learn(args.timesteps, callback=[selection, ActorBurnIn(args.burn_in)], progress_bar=True)
    selection.evaluate()
    wall = time.perf_counter() - started
    summary = {"curve": selection.curve, "wall_time_s": wall, "selected_step": selection.selected_step}
    atomic_write_text(run / "summary.json", json.dumps(summary) + "\n")
    return {**summary, "agent": load_run(run, vec, args)}


def untrained(run: dict[str, Any]) -> bool:
    """Whether a run kept the agent of its first evaluation (at the first env step, before any PPO update)."""
    return run["selected_step"] == run["curve"][0][0]


def load_run(run: Path, vec: FollowerResidualVecEnv | None, args: Args):
    """The selected agent of a finished run folder (its ``model.zip`` and input statistics, or its
    ``shape.json``)."""
    if args.learner == "shaping":
        shape = json.loads((run / "shape.json").read_text())
        return shaped(follower_law(args), np.asarray(shape["theta"]))
    best = PPO.load(run / "model.zip", device="cpu")
    normalizer = np.load(run / "normalizer.npz")
    return as_agent(args, best, vec, ObservationNormalizer(normalizer["mean"], normalizer["var"]))


def main() -> None:
    args = tyro.cli(Args)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.no_train:  # the tables and figure again, from the saved results
        write_tables(json.loads((args.out / "formation_residual.json").read_text()), args.out)
        return
    test_seeds = list(range(TEST_SEED, TEST_SEED + args.test_starts))
    runs = {seed: train(args, seed) for seed in args.seeds}
    if args.train_only:
        return
    table: dict[str, Any] = {}
    for scenario in args.scenarios:
        kwargs = env_kwargs(args.mode, scenario)
        base = formation_scores(None, kwargs, test_seeds, args.base)
        # A residual seed that kept its untrained agent (the first evaluation, before any update) is its PBC bit for
        # bit (zero-initialized last layer, tests/test_residual.py): its scores are the base's, not simulated again.
        # So is a kept preset shape (B = 0 adds exactly 0). An untrained damping learner executes C(0) = C₀ up to
        # the rounding of its Cholesky factor: simulated.
        agents = [
            base
            if untrained(run) and args.learner in ("residual", "shaping")
            else formation_scores(run["agent"], kwargs, test_seeds, args.base)
            for run in runs.values()
        ]
        matrix, base_matrix = np.array([a["per_start_rmse"] for a in agents]), np.array([base["per_start_rmse"]])
        table[scenario] = {
            "pbc": {**base, "iqm": statistics.iqm_interval(base_matrix)},
            "learner": {
                "iqm": statistics.iqm_interval(matrix),
                "per_seed_rmse": [a["rmse"] for a in agents],
                "per_start_rmse": [a["per_start_rmse"] for a in agents],
                "failures": sum(a["failures"] for a in agents),
                "change": statistics.change_interval(matrix, base_matrix),
                "improvement_probability": statistics.improvement_probability(matrix, base_matrix),
                "worst_seed_change": statistics.worst_seed_change(matrix, base_matrix),
            },
        }
        print(scenario, table[scenario]["pbc"]["iqm"], table[scenario]["learner"]["change"])
    results = {
        "args": {key: str(value) if isinstance(value, Path) else value for key, value in asdict(args).items()},
        "table": table,
        "curves": {seed: run["curve"] for seed, run in runs.items()},
        "selected_step": {seed: run["selected_step"] for seed, run in runs.items()},
        "wall_time_s": {seed: round(run["wall_time_s"], 1) for seed, run in runs.items()},
    }
    atomic_write_text(args.out / "formation_residual.json", json.dumps(results, indent=1) + "\n")
    write_tables(results, args.out)


def budget(args: dict[str, Any]) -> str:
    """The training budget per seed, in the table's words."""
    if args["learner"] == "shaping":
        return f"{args['trials']} CMA-ES candidates × {args['training_starts']} training episodes"
    return f"{args['timesteps']} follower steps"


def write_tables(results: dict[str, Any], out: Path) -> None:
    """``formation_residual.md`` (what the README includes) and ``learning_curves.png`` from the results."""
    args, table, curves = results["args"], results["table"], results["curves"]
    learner = args["learner"]
    seeds = list(curves)
    selected = list(results["selected_step"].values())
    lines = [
        f"Formation followers ({args['mode']}), shared {DESCRIPTIONS[learner]} of the {args['base']} PBC: "
        "formation-error RMSE (m) "
        f"from {args['test_starts']} test starts (seed 0), IQM over {len(seeds)} training seeds × starts with its "
        f"95 % stratified-bootstrap interval (rliable); Δ: IQM change against the PBC; P: probability that the "
        f"learner's RMSE on a start is below the PBC's ({budget(args)} per seed).",
        "",
        f"| scenario | PBC IQM [95 % CI] | {learner} IQM [95 % CI] | Δ [95 % CI] | P(better) | worst seed Δ "
        f"| failures (PBC / {learner}) |",
        "|---|---|---|---|---|---|---|",
    ]
    for scenario, row in table.items():
        base, residual = row["pbc"], row["learner"]
        change = residual["change"]
        shown = f"{scenario} (OOD)" if scenario in OUT_OF_DISTRIBUTION else scenario
        lines.append(
            f"| {shown} | {base['iqm']['iqm']:.3f} [{base['iqm']['low']:.3f}, {base['iqm']['high']:.3f}] "
            f"| {residual['iqm']['iqm']:.3f} [{residual['iqm']['low']:.3f}, {residual['iqm']['high']:.3f}] "
            f"| {100 * change['change']:+.1f} % [{100 * change['low']:+.1f}, {100 * change['high']:+.1f}] "
            f"| {residual['improvement_probability']['p']:.2f} | {100 * residual['worst_seed_change']:+.1f} % "
            f"| {base['failures']} / {residual['failures']} |"
        )
    walls = ", ".join(f"{seconds:.0f}" for seconds in results["wall_time_s"].values())
    lines += [
        "",
        f"Selected step per seed (no-harm score on the selection starts; the first one, {curves[seeds[0]][0][0]}, is "
        "the untrained agent or the preset shape, i.e. the PBC): "
        f"{selected}; training wall time per seed (s, 2 cores shared): {walls}.",
    ]
    atomic_write_text(out / "formation_residual.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 3.5))
    for seed, curve in curves.items():
        steps, training, nominal = zip(*curve, strict=True)
        (line,) = axes.plot(steps, training, marker="o", label=f"seed {seed} ({args['train_scenario']})")
        axes.plot(steps, nominal, marker=".", linestyle="--", color=line.get_color(), label=f"seed {seed} (nominal)")
    axes.set(xlabel="follower env steps", ylabel="formation-error RMSE (m)", title="Selection starts (seed 1000)")
    axes.legend()
    figure.tight_layout()
    figure.savefig(out / "learning_curves.png", dpi=120)


if __name__ == "__main__":
    main()
