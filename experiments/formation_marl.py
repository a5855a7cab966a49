"""Multi-agent RL on formation_v1: the followers' shared residual on the avoidance PBC, and pure IPPO beside it.

Both learners share one PPO policy between every follower (parameter sharing,
:class:`agents.formation.followers.FollowerResidualVecEnv` on :mod:`pbc_envs.formation_v1`, ``version="v1"``); the
leader is scripted with its PBC on the *tuned* gains (``--gains``, default ``tuned``) and avoids nothing: on the paper
gains the leader's tracker wanders metres off its line on ``narrow-passage`` and hits the obstacles in most episodes,
so the formation rarely goes through the gap; the tuned leader keeps within about 1 m of it (the avoidance followers
run :class:`~baselines.pbc_avoidance.AvoidanceGains`' defaults under either preset). Episodes are the layouts' own
(``narrow-passage``: 22 s, :data:`pbc_envs.formation_v1.PASSAGE_SECONDS`, truncated before a target nears the arena's
edge; the others 60 s).

* ``residual``: follower i executes ``clip(a_av(o_i) + s π([o_i, a_av(o_i)]), −1, 1)``, with ``a_av`` the avoidance
  PBC (:class:`baselines.pbc_avoidance.AvoidanceFollower`, ``PBCFormation.for_env(env, avoidance=True)``) on the
  whole v1 observation (own block, sensing block, leader acceleration and block); the last actor layer starts at
  zero, so the untrained agent *is* the avoidance PBC.
* ``pure``: IPPO with parameter sharing: ``a_i = clip(π(o_i), −1, 1)`` on the same observation, no base
  (``pure=True``: a :class:`agents.residual.envs.ZeroPolicy` base, scale 1, no base action in the input).

Protocol (the followers' one of ``experiments/formation_residual.py``, per layout):

1. **Training** on the ``train_scenario`` plants (default ``randomized``). Reward per follower and step: formation_v1's
   ``1 − tanh(c/b) − collision_cost · 1[collision]`` (its ``collision_cost`` argument, on ``info["collision"]``),
   minus the clearance-margin term
   ``clearance_weight · clip(1 − c_min/clearance_margin, 0, 1)`` of the follower's smallest clearance c_min
   (:class:`agents.formation.followers.FollowerClearanceCost`).
2. **Selection** every ``eval_every`` follower steps on ``eval_starts`` starts of seed 1000 under the training
   scenario and the nominal plant (:func:`agents.formation.followers.formation_episodes`). ``residual``: do no harm,
   the lowest :func:`agents.scoring.no_harm_score` of the formation RMSE plus 10 × the share of selection episodes
   with a follower collision beyond the base's (the untrained agent, i.e. the avoidance PBC, is the first
   candidate); ``pure``: the lowest mean selection RMSE plus 10 × the share of selection episodes with a follower
   collision. Both also pay 10 × the share of *short* selection episodes, ended by a failure more than 5 % earlier
   than the avoidance PBC's episode from the same start (an RMSE over a shorter episode is not comparable: a policy
   that leaves the arena at once has a small one).
3. **Test** on ``test_starts`` starts of seed 0 under each ``scenarios`` entry, every start a formation of one
   :class:`~pbc_envs.formation_vector.FormationVectorEnv`: the formation-error RMSE per start (mean over followers of
   the RMSE of |p_i − p_L − r_i| over the episode), IQM over seeds × starts with rliable intervals
   (:mod:`agents.protocol.statistics`), Δ against the avoidance PBC, the worst seed; per episode the steps with a
   follower collision (a follower's body overlapping another robot or an obstacle) and the share of episodes with
   one. ``--filtered`` adds every policy behind the CBF-QP safety filter (:class:`baselines.safety_filter.SafetyFilter`,
   test time only).

    python experiments/formation_marl.py --layouts narrow-passage --timesteps 300000       # 5 seeds, both learners
    python experiments/formation_marl.py --layouts narrow-passage obstacle-field crossing --filtered
    python experiments/formation_marl.py --seeds 0 --timesteps 2000 --eval-every 1000 --test-starts 2 \\
        --runs /tmp/marl --out /tmp/marl

Defaults of the residual (scale 0.1, log-std −1, step size 1e-4) and 16 selection starts were chosen on the
selection starts only (seed 1000; one 300 k-step seed-0 run each): scale 0.3 / log-std −0.5 / 3e-4 made every
checkpoint worse than the base there, and a single narrow-passage start can swing by 40 % with a 1 % change of the
action (which side of an obstacle a follower takes), so 8 selection starts were too noisy to select on.

Trains the runs without ``summary.json`` into ``<runs>/<layout>-<learner>-s<seed>`` (``model.zip``,
``normalizer.npz``, ``summary.json``: resumable); writes ``<out>/formation_marl.json``, ``<out>/formation_marl.md``
and ``<out>/learning_curves.png``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import tyro
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from agents.formation.followers import (
    FollowerClearanceCost,
    FollowerResidualVecEnv,
    env_kwargs,
    formation_episodes,
    formation_residual_agent,
)
from agents.protocol import statistics
from agents.residual.features import ObservationNormalizer
from agents.residual.training import zero_init_residual
from agents.scoring import no_harm_score
from pbc_eval.files import atomic_write_text

#: Seeds of the selection starts (training-time evaluations) and of the test starts.
SELECTION_SEED, TEST_SEED = 1000, 0
#: Selection cost of the share of selection episodes with a follower collision (beyond the base's, for the residual)
#: and of the share of short ones.
COLLISION_SELECTION_WEIGHT = 10.0
#: A selection episode is short if it ends before this fraction of the avoidance PBC's from the same start.
SHORT_EPISODE = 0.95
#: What each learner is, in the table.
DESCRIPTIONS = {"residual": "residual on the avoidance PBC", "pure": "pure IPPO (shared policy, whole action)"}
Learner = Literal["residual", "pure"]


@dataclass
class Args:
    """Arguments of ``experiments/formation_marl.py``."""

    layouts: tuple[str, ...] = ("narrow-passage",)
    """formation_v1 layouts (track mode): narrow-passage, obstacle-field, crossing, paper, heterogeneous"""
    learners: tuple[Learner, ...] = ("residual", "pure")
    """residual: a correction on the avoidance PBC; pure: IPPO with parameter sharing (whole action, no base)"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds"""
    timesteps: int = 300_000
    """follower transitions per training run (all followers of all copies count)"""
    n_copies: int = 16
    """formation envs stepped together (each with 2 followers)"""
    scale: float = 0.1
    """residual share of the normalized action range (pure: 1)"""
    gains: Literal["paper", "tuned"] = "tuned"
    """gains preset of the scripted leader's PBC (the avoidance followers run AvoidanceGains' defaults)"""
    collision_cost: float = 1.0
    """training: formation_v1's per-step cost of a colliding follower (the env's ``collision_cost``)"""
    clearance_margin: float = 0.3
    """training: clearance (m) below which the clearance-margin cost starts"""
    clearance_weight: float = 0.5
    """training: the clearance-margin cost at contact (per step)"""
    eval_every: int = 50_000
    """training-time evaluation period in follower steps (selection, learning curves)"""
    eval_starts: int = 16
    """selection starts (seed 1000; training scenario and nominal plant)"""
    test_starts: int = 100
    """test starts (seed 0)"""
    eval_seconds: float | None = None
    """length (s) of the selection and test episodes (default: the layout's, 22 s for narrow-passage); the tests'
    seconds-long runs evaluate on short ones"""
    initial_log_std: float = -1.0
    """residual: initial exploration log-std of the PPO policy"""
    learning_rate: float = 1e-4
    """residual: PPO step size"""
    pure_initial_log_std: float = -0.5
    """pure: initial exploration log-std of the PPO policy"""
    pure_learning_rate: float = 3e-4
    """pure: PPO step size"""
    n_steps: int = 64
    """PPO rollout length per row (a rollout is n_steps × 2 n_copies follower steps)"""
    train_scenario: str = "randomized"
    """scenario of the training plants (pbc_envs.scenarios)"""
    scenarios: tuple[str, ...] = ("nominal",)
    """test scenarios"""
    filtered: bool = False
    """also test every policy behind the CBF-QP safety filter"""
    torch_threads: int = 1
    """torch threads of the PPO updates"""
    runs: Path = Path("runs/formation-marl")
    """where the training runs are (and go)"""
    out: Path = Path("results/formation-marl")
    """where the tables and figure go"""
    no_train: bool = False
    """only rewrite the tables and figure from ``<out>/formation_marl.json``"""


def layout_kwargs(layout: str, scenario: str, collision_cost: float | None = None) -> dict[str, Any]:
    """The formation_v1 arguments of a layout under a scenario: track mode, the leader's acceleration in the
    follower observations (the avoidance PBC needs it; pure IPPO sees the same observation)."""
    kwargs = {**env_kwargs("track", scenario), "layout": layout, "follower_observation": "leader_state"}
    if collision_cost is not None:
        kwargs["collision_cost"] = collision_cost
    return kwargs


def learner_env(args: Args, layout: str, learner: str, seed: int) -> FollowerResidualVecEnv:
    """The followers' training env of ``learner`` on ``layout`` (copies seeded 100·seed + k)."""
    kwargs = layout_kwargs(layout, args.train_scenario, args.collision_cost)
    return FollowerResidualVecEnv(
        args.n_copies, args.scale, seed=100 * seed, gains=args.gains, version="v1", avoidance=True,
        pure=learner == "pure", **kwargs,
    )  # fmt: skip


def scores(args: Args, policy: Any, layout: str, scenario: str, seeds: list[int], filtered: bool = False):
    """:func:`formation_episodes` of ``policy`` (None: the avoidance PBC) on ``layout`` under ``scenario``."""
    kwargs = layout_kwargs(layout, scenario)
    if args.eval_seconds is not None:
        kwargs["episode_seconds"] = args.eval_seconds
    return formation_episodes(policy, kwargs, seeds, args.gains, version="v1", avoidance=True, filtered=filtered)


class Selection(BaseCallback):
    """Evaluate the shared policy every ``eval_every`` steps on the selection starts (module docstring, 2.) and keep
    the model of the lowest selection cost; step 0 (before any update) is a candidate."""

    def __init__(
        self, vec: FollowerResidualVecEnv, normalize: VecNormalize, args: Args, layout: str, learner: str, run: Path
    ) -> None:
        super().__init__()
        self.vec, self.normalize, self.args, self.layout, self.learner, self.run = (
            vec, normalize, args, layout, learner, run,
        )  # fmt: skip
        self.seeds = list(range(SELECTION_SEED, SELECTION_SEED + args.eval_starts))
        self.suites = list(dict.fromkeys([args.train_scenario, "nominal"]))
        self.curve: list[tuple[int, float, float, float, float]] = []
        # the avoidance PBC on the selection starts: its RMSE, collision share and episode lengths
        base = {name: scores(args, None, layout, name, self.seeds) for name in self.suites}
        self.base = {name: result["rmse"] for name, result in base.items()}
        self.base_collisions = float(np.mean([c for r in base.values() for c in r["collided"]]))
        self.base_steps = {name: np.array(result["steps"]) for name, result in base.items()}
        self.best = np.inf
        self.selected_step = 0
        self.next = 0

    def evaluate(self) -> None:
        normalizer = ObservationNormalizer.from_vec_normalize(self.normalize)
        agent = formation_residual_agent(self.model, self.vec, normalizer)
        results = {name: scores(self.args, agent, self.layout, name, self.seeds) for name in self.suites}
        rmse = {name: result["rmse"] for name, result in results.items()}
        collisions = float(np.mean([c for result in results.values() for c in result["collided"]]))
        lengths = [
            np.array(result["steps"]) < SHORT_EPISODE * self.base_steps[name] for name, result in results.items()
        ]
        short = float(np.mean(lengths))
        if self.learner == "residual":
            extra = max(0.0, collisions - self.base_collisions)
            cost = no_harm_score(rmse, self.base) + COLLISION_SELECTION_WEIGHT * extra
        else:
            cost = float(np.mean(list(rmse.values()))) + COLLISION_SELECTION_WEIGHT * collisions
        cost += COLLISION_SELECTION_WEIGHT * short
        self.curve.append((self.num_timesteps, rmse[self.args.train_scenario], rmse["nominal"], collisions, short))
        if cost < self.best:
            self.best, self.selected_step = cost, self.num_timesteps
            self.model.save(self.run / "model.zip")
            np.savez(self.run / "normalizer.npz", mean=self.normalize.obs_rms.mean, var=self.normalize.obs_rms.var)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.evaluate()
            self.next += self.args.eval_every
        return True


def run_folder(args: Args, layout: str, learner: str, seed: int) -> Path:
    return args.runs / f"{layout}-{learner}-s{seed}"


def train(args: Args, layout: str, learner: str, seed: int) -> dict[str, Any]:
    """One training run (or the finished one's summary); returns its curve, wall time, selected step and agent."""
    # Seeding: Python, NumPy's global generator and torch (SB3's set_random_seed) and PPO's own seed; the formation
    # copies are seeded 100·seed + k by the vec env, the selection and test starts by their own seeds.
    set_random_seed(seed)
    torch.set_num_threads(args.torch_threads)
    run = run_folder(args, layout, learner, seed)
    vec = learner_env(args, layout, learner, seed)
    if (run / "summary.json").exists():  # a finished run (a killed one, without its summary, is trained again)
        return {**json.loads((run / "summary.json").read_text()), "agent": load_run(run, vec)}
    run.mkdir(parents=True, exist_ok=True)
    # The env's reward (in [−collision_cost, 1]) minus the clearance-margin cost; no alive-unit offset: with the
    # cost alone (reward − 1 ≤ 0) ending an episode early pays, and pure IPPO learned to leave the arena at once.
    shaped = FollowerClearanceCost(vec, args.clearance_margin, args.clearance_weight)
    normalize = VecNormalize(VecMonitor(shaped), gamma=0.99)
    log_std = args.pure_initial_log_std if learner == "pure" else args.initial_log_std
    model = PPO(
        "MlpPolicy",
        normalize,
        n_steps=args.n_steps,
        batch_size=min(512, args.n_steps * vec.num_envs),
        n_epochs=10,
        learning_rate=args.pure_learning_rate if learner == "pure" else args.learning_rate,
        gamma=0.99,
        policy_kwargs={"log_std_init": log_std, "net_arch": [64, 64]},
        seed=seed,
        device="cpu",
    )
    if learner == "residual":
        zero_init_residual(model, log_std)  # the untrained residual is the avoidance PBC, exactly
    selection = Selection(vec, normalize, args, layout, learner, run)
    started = time.perf_counter()
    model.learn(args.timesteps, callback=selection)
    selection.evaluate()
    wall = time.perf_counter() - started
    summary = {
        "curve": selection.curve,
        "wall_time_s": wall,
        "selected_step": selection.selected_step,
        "timesteps": int(model.num_timesteps),
    }
    atomic_write_text(run / "summary.json", json.dumps(summary) + "\n")
    return {**summary, "agent": load_run(run, vec)}


def load_run(run: Path, vec: FollowerResidualVecEnv) -> Any:
    """The selected agent of a finished run folder, on raw follower observations."""
    model = PPO.load(run / "model.zip", device="cpu")
    stats = np.load(run / "normalizer.npz")
    return formation_residual_agent(model, vec, ObservationNormalizer(stats["mean"], stats["var"]))


def test_row(agents: list[dict[str, Any]], base: dict[str, Any]) -> dict[str, Any]:
    """The statistics of one learner's seeds against the base on one layout and scenario."""
    matrix, base_matrix = np.array([a["per_start_rmse"] for a in agents]), np.array([base["per_start_rmse"]])
    return {
        "iqm": statistics.iqm_interval(matrix),
        "per_seed_rmse": [a["rmse"] for a in agents],
        "per_start_rmse": [a["per_start_rmse"] for a in agents],
        "change": statistics.change_interval(matrix, base_matrix),
        "improvement_probability": statistics.improvement_probability(matrix, base_matrix),
        "worst_seed_change": statistics.worst_seed_change(matrix, base_matrix),
        **collision_summary(agents),
    }


def collision_summary(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Follower collisions and failures over all episodes of ``results`` (one entry per seed, or the base)."""
    steps = np.concatenate([r["collision_steps"] for r in results])
    return {
        "colliding_episodes": int(np.sum(steps > 0)),
        "episodes": int(steps.size),
        "collision_share": float(np.mean(steps > 0)),
        "collision_steps_per_episode": float(np.mean(steps)),
        "min_clearance": float(np.min(np.concatenate([r["min_clearance"] for r in results]))),
        "failures": int(sum(r["failures"] for r in results)),
        "mean_steps": float(np.mean(np.concatenate([r["steps"] for r in results]))),
        "filter_interventions": int(sum(r["filter_interventions"] for r in results)),
    }


def main() -> None:
    args = tyro.cli(Args)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.no_train:
        write_tables(json.loads((args.out / "formation_marl.json").read_text()), args.out)
        return
    test_seeds = list(range(TEST_SEED, TEST_SEED + args.test_starts))
    table: dict[str, Any] = {}
    curves: dict[str, Any] = {}
    walls: dict[str, Any] = {}
    selected: dict[str, Any] = {}
    for layout in args.layouts:
        runs = {learner: {seed: train(args, layout, learner, seed) for seed in args.seeds} for learner in args.learners}
        for learner, by_seed in runs.items():
            key = f"{layout}/{learner}"
            curves[key] = {seed: run["curve"] for seed, run in by_seed.items()}
            walls[key] = {seed: round(run["wall_time_s"], 1) for seed, run in by_seed.items()}
            selected[key] = {seed: run["selected_step"] for seed, run in by_seed.items()}
        for scenario in args.scenarios:
            for filtered in (False, True) if args.filtered else (False,):
                base = scores(args, None, layout, scenario, test_seeds, filtered)
                row: dict[str, Any] = {"pbc": {**base, "iqm": statistics.iqm_interval([base["per_start_rmse"]])}}
                row["pbc"].update(collision_summary([base]))
                for learner, by_seed in runs.items():
                    # A residual that kept its untrained agent is the avoidance PBC bit for bit (zero last layer,
                    # tests/test_formation_marl.py): its scores are the base's.
                    agents = [
                        base
                        if learner == "residual" and run["selected_step"] == run["curve"][0][0]
                        else scores(args, run["agent"], layout, scenario, test_seeds, filtered)
                        for run in by_seed.values()
                    ]
                    row[learner] = test_row(agents, base)
                name = f"{layout}/{scenario}" + ("/filtered" if filtered else "")
                table[name] = row
                print(name, {k: (v["iqm"]["iqm"], v["collision_share"]) for k, v in row.items()}, flush=True)
    results = {
        "args": {key: str(value) if isinstance(value, Path) else value for key, value in asdict(args).items()},
        "table": table,
        "curves": curves,
        "selected_step": selected,
        "wall_time_s": walls,
    }
    atomic_write_text(args.out / "formation_marl.json", json.dumps(results, indent=1) + "\n")
    write_tables(results, args.out)


def write_tables(results: dict[str, Any], out: Path) -> None:
    """``formation_marl.md`` and ``learning_curves.png`` from the results."""
    args, table = results["args"], results["table"]
    lines = [
        f"Formation followers on formation_v1 (track mode), shared PPO policies ({args['timesteps']} follower steps "
        f"per seed, seeds {list(args['seeds'])}; the leader scripted with its {args['gains']} PBC; each layout's own "
        f"episode, narrow-passage 22 s): formation-error RMSE (m) from {args['test_starts']} test starts "
        "(seed 0), IQM over seeds × starts with its 95 % stratified-bootstrap interval (rliable); Δ: IQM change "
        "against the avoidance PBC; P: probability that the learner's RMSE on a start is below the PBC's; collisions: "
        "episodes with a follower collision / episodes, and follower collision steps per episode; failures: episodes "
        "ended by a failure (a robot diverging, leaving the arena or exceeding a speed bound), with the "
        "mean episode length in control steps (dt = 0.05 s; RMSEs are over each episode as it ran). "
        "Filtered rows: every policy behind the CBF-QP safety filter at test time.",
        "",
        "| layout / scenario | policy | IQM [95 % CI] | Δ [95 % CI] | P(better) | worst seed Δ | colliding episodes "
        "| collision steps / episode | min clearance (m) | failures | mean episode steps |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in table.items():
        for policy, entry in row.items():
            iqm = entry["iqm"]
            cells = [name, "avoidance PBC" if policy == "pbc" else DESCRIPTIONS.get(policy, policy)]
            cells.append(f"{iqm['iqm']:.3f} [{iqm['low']:.3f}, {iqm['high']:.3f}]")
            if policy == "pbc":
                cells += ["", "", ""]
            else:
                change = entry["change"]
                cells += [
                    f"{100 * change['change']:+.1f} % [{100 * change['low']:+.1f}, {100 * change['high']:+.1f}]",
                    f"{entry['improvement_probability']['p']:.2f}",
                    f"{100 * entry['worst_seed_change']:+.1f} %",
                ]
            cells += [
                f"{entry['colliding_episodes']}/{entry['episodes']}",
                f"{entry['collision_steps_per_episode']:.2f}",
                f"{entry['min_clearance']:.3f}",
                str(entry["failures"]),
                f"{entry['mean_steps']:.0f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Selected step per seed and training wall time per seed (s; 2 cores shared with other jobs):", ""]
    for key, steps in results["selected_step"].items():
        walls = ", ".join(f"{seconds:.0f}" for seconds in results["wall_time_s"][key].values())
        lines.append(f"* {key}: selected {list(steps.values())}; wall {walls}")
    atomic_write_text(out / "formation_marl.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6.5, 3.8))
    for key, by_seed in results["curves"].items():
        for index, curve in enumerate(by_seed.values()):
            steps, training = [point[0] for point in curve], [point[1] for point in curve]
            axes.plot(steps, training, marker=".", label=key if index == 0 else None,
                      color="C0" if key.endswith("residual") else "C1", alpha=0.7)  # fmt: skip
    axes.set(xlabel="follower env steps", ylabel="selection RMSE (m)", title="Selection starts (seed 1000)")
    axes.set_yscale("log")
    axes.legend()
    figure.tight_layout()
    figure.savefig(out / "learning_curves.png", dpi=120)
    plt.close(figure)


if __name__ == "__main__":
    main()
