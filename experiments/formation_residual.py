"""The formation followers' shared residual on the formation PBC, against that PBC, nominal and under mismatch.

One PPO policy is shared by every follower (parameter sharing, :class:`agents.multi_agent.FollowerResidualVecEnv`):
follower i executes ``clip(a_PBC(o_i) + s π([o_i, a_PBC(o_i)]), −1, 1)`` with the formation PBC of the chosen
gains preset as the base and the leader scripted with its PBC. The protocol is the single-robot one of
``agents/compare.py``:

1. **Training** on the ``randomized`` scenario (every robot gets its own plant per episode, delays 0–2 steps,
   sensor noise on each robot's own block), never on a test scenario.
2. **Selection**: every ``eval_every`` steps the shared policy runs from ``eval_starts`` seeded starts of seed
   1000 (the training distribution); the model with the lowest followers' formation-error RMSE is kept.
3. **Test**: the kept model and the base PBC from ``test_starts`` starts of seed 0 under each ``scenarios``
   entry (:mod:`pbc_envs.scenarios`: the single-robot scenario kwargs apply to every robot). Metric: the mean over
   followers and starts of the formation-error RMSE |p_i − p_L − r_i| over the episode; mean ± std over seeds.

    python experiments/formation_residual.py                      # 3 seeds, track mode (about 25 min, 2 cores)
    python experiments/formation_residual.py --seeds 0 --timesteps 20000 --out /tmp/formation   # smoke

Writes ``<out>/formation_residual.json``, ``<out>/formation_residual.md`` and ``<out>/learning_curves.png``.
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

from agents.multi_agent import FollowerResidualVecEnv, act_formation, formation_residual_agent, scripted_formation_env
from agents.residual import ObservationNormalizer
from pbc_envs.scenarios import scenario_kwargs

#: Seeds of the selection starts (training-time evaluations) and of the test starts.
SELECTION_SEED, TEST_SEED = 1000, 0


@dataclass
class Args:
    """Arguments of ``experiments/formation_residual.py``."""

    mode: Literal["track", "stabilize"] = "track"
    """formation mode (coordinated tracking or coordinated stabilization)"""
    base: Literal["paper", "tuned"] = "tuned"
    """gains preset of the formation PBC the residual corrects"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """training seeds"""
    timesteps: int = 400_000
    """follower transitions per training run (all followers of all copies count)"""
    n_copies: int = 16
    """formation envs stepped together (each with 2 followers)"""
    scale: float = 0.3
    """residual share of the normalized action range"""
    eval_every: int = 50_000
    """training-time evaluation period (selection, learning curves)"""
    eval_starts: int = 6
    """selection starts (seed 1000, training scenario)"""
    test_starts: int = 20
    """test starts (seed 0)"""
    train_scenario: str = "randomized"
    """scenario of the training plants"""
    scenarios: tuple[str, ...] = ("nominal", "combined")
    """test scenarios"""
    out: Path = Path("results/formation-residual")
    """where the models, tables and figure go"""
    no_train: bool = False
    """only rewrite the tables and figure from ``<out>/formation_residual.json``"""


def env_kwargs(mode: str, scenario: str) -> dict[str, Any]:
    """The formation env arguments of a scenario: the single-robot track/stabilize kwargs, for every robot."""
    return {"mode": mode, **scenario_kwargs(mode, scenario)}


def formation_rmse(policy: Any, kwargs: dict[str, Any], seeds: list[int], gains: str) -> dict[str, float]:
    """Mean followers' formation-error RMSE (m) and failures from each seeded start; ``policy`` None runs the base
    PBC, else a residual agent acting for the followers (the leader is its PBC either way)."""
    env, pbc = scripted_formation_env(gains, **kwargs)
    rmses, failures = [], 0
    for seed in seeds:
        observations, _ = env.reset(seed=seed)
        errors, failed = [env.formation_errors()], False
        while env.agents:
            actions = pbc.act(observations) if policy is None else act_formation(policy, observations)
            observations, _, terminations, _, _ = env.step(actions)
            errors.append(env.formation_errors())
            failed = failed or any(terminations.values())
        rmses.append(float(np.sqrt(np.mean(np.square(errors), axis=0)).mean()))
        failures += failed
    return {"rmse": float(np.mean(rmses)), "failures": failures}


class Selection(BaseCallback):
    """Evaluate the shared policy every ``every`` steps on the selection starts; keep the best model by RMSE."""

    def __init__(self, vec: FollowerResidualVecEnv, normalize: VecNormalize, args: Args, run: Path) -> None:
        super().__init__()
        self.vec, self.normalize, self.args, self.run = vec, normalize, args, run
        self.seeds = list(range(SELECTION_SEED, SELECTION_SEED + args.eval_starts))
        self.kwargs = env_kwargs(args.mode, args.train_scenario)
        self.curve: list[tuple[int, float]] = []
        self.best = np.inf
        self.next = 0

    def evaluate(self) -> None:
        agent = formation_residual_agent(
            self.model, self.vec, ObservationNormalizer.from_vec_normalize(self.normalize), mode=self.args.mode
        )
        score = formation_rmse(agent, self.kwargs, self.seeds, self.args.base)["rmse"]
        self.curve.append((self.num_timesteps, score))
        if score < self.best:
            self.best = score
            self.model.save(self.run / "model.zip")
            np.savez(self.run / "normalizer.npz", mean=self.normalize.obs_rms.mean, var=self.normalize.obs_rms.var)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.evaluate()
            self.next += self.args.eval_every
        return True


def train(args: Args, seed: int) -> dict[str, Any]:
    """One training run; returns its learning curve, wall time and the selected agent."""
    # Seeding: Python, NumPy's global generator and torch (SB3's set_random_seed); the formation copies are seeded
    # 100·seed + k by the vec env, the evaluation starts by their own seeds.
    set_random_seed(seed)
    run = args.out / f"{args.mode}-{args.train_scenario}-residual-{args.base}-s{seed}"
    run.mkdir(parents=True, exist_ok=True)
    kwargs = env_kwargs(args.mode, args.train_scenario)
    vec = FollowerResidualVecEnv(args.n_copies, args.scale, seed=100 * seed, gains=args.base, **kwargs)
    normalize = VecNormalize(VecMonitor(vec), gamma=0.99)
    model = PPO(
        "MlpPolicy",
        normalize,
        n_steps=64,
        batch_size=512,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        policy_kwargs={"log_std_init": -0.5, "net_arch": [64, 64]},
        seed=seed,
        device="cpu",
    )
    selection = Selection(vec, normalize, args, run)
    started = time.perf_counter()
    model.learn(args.timesteps, callback=selection, progress_bar=True)
    selection.evaluate()
    wall = time.perf_counter() - started
    best = PPO.load(run / "model.zip", device="cpu")
    statistics = np.load(run / "normalizer.npz")
    agent = formation_residual_agent(
        best, vec, ObservationNormalizer(statistics["mean"], statistics["var"]), mode=args.mode
    )
    return {"curve": selection.curve, "wall_time_s": wall, "agent": agent}


def mean_std(values: list[float]) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def main() -> None:
    args = tyro.cli(Args)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.no_train:  # the tables and figure again, from the saved results
        write_tables(json.loads((args.out / "formation_residual.json").read_text()), args.out)
        return
    test_seeds = list(range(TEST_SEED, TEST_SEED + args.test_starts))
    runs = {seed: train(args, seed) for seed in args.seeds}
    table: dict[str, Any] = {}
    for scenario in args.scenarios:
        kwargs = env_kwargs(args.mode, scenario)
        base = formation_rmse(None, kwargs, test_seeds, args.base)
        agents = [formation_rmse(run["agent"], kwargs, test_seeds, args.base) for run in runs.values()]
        residual = mean_std([a["rmse"] for a in agents])
        table[scenario] = {
            "pbc": base,
            "residual": residual,
            "residual_failures": sum(a["failures"] for a in agents),
            "change_percent": 100.0 * (residual["mean"] / base["rmse"] - 1.0),
        }
        print(scenario, json.dumps(table[scenario]))
    results = {
        "args": {key: str(value) if isinstance(value, Path) else value for key, value in asdict(args).items()},
        "table": table,
        "curves": {seed: run["curve"] for seed, run in runs.items()},
        "wall_time_s": {seed: round(run["wall_time_s"], 1) for seed, run in runs.items()},
    }
    (args.out / "formation_residual.json").write_text(json.dumps(results, indent=1) + "\n")
    write_tables(results, args.out)


def write_tables(results: dict[str, Any], out: Path) -> None:
    """``formation_residual.md`` (what the README includes) and ``learning_curves.png`` from the results."""
    args, table, curves = results["args"], results["table"], results["curves"]
    seeds = list(curves)
    selected = [min(curve, key=lambda point: point[1])[0] for curve in curves.values()]
    lines = [
        f"Formation followers ({args['mode']}), shared residual on the {args['base']} PBC: formation-error RMSE (m), "
        f"{args['test_starts']} test starts, mean ± std over {len(seeds)} training seed"
        f"{'s' if len(seeds) != 1 else ''} ({args['timesteps']} follower steps each).",
        "",
        "| scenario | PBC | residual | change | failures (PBC / residual) |",
        "|---|---|---|---|---|",
    ]
    for scenario, row in table.items():
        lines.append(
            f"| {scenario} | {row['pbc']['rmse']:.3f} | {row['residual']['mean']:.3f} ± {row['residual']['std']:.3f} "
            f"| {row['change_percent']:+.1f} % | {row['pbc']['failures']} / {row['residual_failures']} |"
        )
    walls = ", ".join(f"{seconds:.0f}" for seconds in results["wall_time_s"].values())
    lines += [
        "",
        f"Selected step per seed (lowest selection RMSE; 32 = the untrained agent): {selected}; "
        f"training wall time per seed (s, 2 cores shared): {walls}.",
    ]
    (out / "formation_residual.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 3.5))
    for seed, curve in curves.items():
        steps, scores = zip(*curve, strict=True)
        axes.plot(steps, scores, marker="o", label=f"seed {seed}")
    axes.set(xlabel="follower env steps", ylabel="formation-error RMSE (m)", title="Selection starts (seed 1000)")
    axes.legend()
    figure.tight_layout()
    figure.savefig(out / "learning_curves.png", dpi=120)


if __name__ == "__main__":
    main()
