"""Certified energy shaping: learn the extra potential w_φ of the tuned PBC by CMA-ES (one readable script).

The learner is :mod:`agents.certified.shaping` (also ``pbc-train --mode shaping`` for one run): every parameter vector φ
gives a valid Theorem 1 law, so the search cannot break the energy balance; it only ranks laws (why CMA-ES and
not SB3: there).

Protocol (the residual agents', :mod:`agents.protocol.compare`): training on ``randomized`` plants (starts of seed
4000 + training seed), selection among {the preset (φ with B = 0), the search's best} by
:func:`agents.scoring.no_harm_score` on the selection starts (seed 1000) of ``randomized`` and ``nominal``, test on
the 100 starts of seed 0 under ``nominal``, ``combined`` and the out-of-distribution scenarios; rliable statistics
(:mod:`agents.protocol.statistics`) against the tuned PBC.

    python experiments/learned_potential.py --agents models --out docs/results/potential   # about 15 min on 2 cores

The selected shapes go to ``--agents`` (``models``: the shipped agents, ``models/<task>/potential-cmaes/s<seed>/
shape.json``, :mod:`agents.pretrained`; another folder: ``<agents>/<task>-s<seed>.json``), the tables and the figure to
``--out``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import tyro

from agents import pretrained
from agents.certified.shaping import LAWS, search, select, shaped_law
from agents.protocol.statistics import change_interval, improvement_probability, iqm_interval, worst_seed_change
from agents.scoring import scenario_scores
from pbc_envs.scenarios import make_env
from pbc_eval.files import atomic_write_text

#: The name of the learned potentials among the shipped agents (``models/<task>/potential-cmaes/``).
PRETRAINED = "potential-cmaes"


@dataclass
class Args:
    """Arguments of ``experiments/learned_potential.py``."""

    agents: Path = Path("results/potential")
    """where the selected shapes go: a folder, or ``models`` (the shipped agents, their index)"""
    out: Path = Path("results/potential")
    """folder of results.json, summary.md and the figure"""
    tasks: tuple[str, ...] = ("track", "stabilize")
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """training seeds (CMA-ES seed and training starts)"""
    trials: int = 80
    """CMA-ES candidates per seed"""
    training_starts: int = 16
    """randomized training episodes per candidate"""
    selection_starts: int = 32
    test_starts: int = 100
    test_scenarios: tuple[str, ...] = ("nominal", "combined", "ood-light", "ood-sluggish")
    hidden: int = 8
    """hidden units of h_φ"""
    bound: float = 3.0
    """|φ_i| ≤ bound (the search box)"""
    figures: bool = True


def shape_file(args: Args, task: str, seed: int) -> Path:
    """Where the selected shape of one task and seed goes (the ``agents`` argument)."""
    if (args.agents / pretrained.INDEX_NAME).is_file():
        return pretrained.folder(args.agents, task, PRETRAINED, seed) / "shape.json"
    return args.agents / f"{task}-s{seed}.json"


def train(task: str, seed: int, args: Args) -> dict:
    """CMA-ES over φ on randomized plants (:func:`agents.certified.shaping.search`)."""
    return search(task, seed, args.trials, "randomized", args.training_starts, args.hidden, args.bound)


def main(args: Args) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict = {"settings": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()}}
    lines = [
        f"CMA-ES over the learned potential of the tuned PBC: {args.trials} candidates × {args.training_starts} "
        f"randomized episodes per seed, seeds {list(args.seeds)}; test: {args.test_starts} starts of seed 0, 60 s. "
        "IQM of the position RMSE [95 % CI], Δ against the tuned PBC [95 % CI], P(better), worst seed (rliable).",
        "",
        "| task | scenario | policy | IQM RMSE (m) [95 % CI] | failures | Δ vs tuned PBC [95 % CI] | P(better) "
        "| worst seed Δ |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task in args.tasks:
        runs = []
        for seed in args.seeds:
            record = train(task, seed, args)
            theta, learned, score = select(task, np.array(record["theta"]), args.selection_starts, hidden=args.hidden)
            record.update(selected="learned" if learned else "preset", no_harm_score=score)
            shape = {**record, "searched_theta": record["theta"], "theta": theta.tolist(), "hidden": args.hidden}
            shape_file(args, task, seed).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(shape_file(args, task, seed), json.dumps(shape, indent=2))
            print(json.dumps({"task": task, "seed": seed, **{k: v for k, v in record.items() if k != "theta"}}),
                  flush=True)  # fmt: skip
            runs.append((record, theta))
        base = LAWS[task].for_env(make_env(task, "nominal"), gains="tuned")
        results[task] = {"training": [{k: v for k, v in r.items() if k != "theta"} for r, _ in runs], "scenarios": {}}
        for scenario in args.test_scenarios:
            base_scores = scenario_scores(base, task, scenario, args.test_starts, 0)
            agent = [scenario_scores(shaped_law(task, theta, args.hidden), task, scenario, args.test_starts, 0)
                     for _, theta in runs]  # fmt: skip
            agent_matrix = np.array([a["per_start_rmse"] for a in agent])
            base_matrix = np.array([base_scores["per_start_rmse"]])
            row = {
                "base_iqm": iqm_interval(base_matrix), "iqm": iqm_interval(agent_matrix),
                "change": change_interval(agent_matrix, base_matrix),
                "p_better": improvement_probability(agent_matrix, base_matrix),
                "worst_seed": worst_seed_change(agent_matrix, base_matrix),
                "failures": int(sum(a["failures"] for a in agent)), "base_failures": base_scores["failures"],
                "per_seed_rmse": [a["rmse_position"] for a in agent],
            }  # fmt: skip
            results[task]["scenarios"][scenario] = row
            b, i, c, p = row["base_iqm"], row["iqm"], row["change"], row["p_better"]
            lines.append(f"| {task} | {scenario} | pbc-tuned | {b['iqm']:.3f} [{b['low']:.3f}, {b['high']:.3f}] | "
                         f"{row['base_failures']} |  |  |  |")  # fmt: skip
            lines.append(
                f"| {task} | {scenario} | shaping-tuned | {i['iqm']:.3f} [{i['low']:.3f}, {i['high']:.3f}] | "
                f"{row['failures']} | {100 * c['change']:+.1f} % [{100 * c['low']:+.1f}, {100 * c['high']:+.1f}] | "
                f"{p['p']:.2f} | {100 * row['worst_seed']:+.1f} % |"
            )
        selected = sum(r["selected"] == "learned" for r, _ in runs)
        seconds = [r["train_seconds"] for r, _ in runs]
        lines.append(f"| {task} | training | {selected} of {len(runs)} seeds kept the learned shape | "
                     f"{np.mean(seconds):.0f} ± {np.std(seconds):.0f} s per seed |  |  |  |  |")  # fmt: skip
    atomic_write_text(args.out / "results.json", json.dumps(results, indent=2, default=float))
    atomic_write_text(args.out / "summary.md", "\n".join(lines) + "\n")
    if args.figures:
        figure(args)
    print("\n".join(lines))


def figure(args: Args) -> None:
    """The learned W_φ beside the preset's on the slice (q̄₁, q̄₂) at zero heading error, for the first seed whose
    learned shape passed the selection (else the preset, said in the title), and the learned term w_φ alone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(-1.5, 1.5, 121)
    ex, ey = np.meshgrid(grid, grid)
    z = np.stack([ex.ravel(), ey.ravel(), np.zeros(ex.size), np.zeros(ex.size)], axis=-1)
    fig, axes = plt.subplots(len(args.tasks), 3, figsize=(14, 4 * len(args.tasks)), squeeze=False)
    for row, task in enumerate(args.tasks):
        shapes = [json.loads(shape_file(args, task, seed).read_text()) for seed in args.seeds]
        kept = [(seed, shape) for seed, shape in zip(args.seeds, shapes, strict=True) if shape["selected"] == "learned"]
        seed, shape = kept[0] if kept else (args.seeds[0], shapes[0])
        law = shaped_law(task, np.array(shape["theta"]), shape["hidden"])
        weights = getattr(law.base.gains, "component_weights", None)
        weights = law.base.gains.potential_weights if weights is None else weights
        preset = 0.5 * np.sum(weights * z**2, axis=-1)
        learned = law.shape.value(z)
        panels = (("preset W = ½ q̄ᵀKq̄", preset), (f"W_φ, seed {seed} ({shape['selected']})", preset + learned),
                  ("learned term w_φ", learned))  # fmt: skip
        for column, (title, values) in enumerate(panels):
            axis = axes[row, column]
            image = axis.contourf(ex, ey, values.reshape(ex.shape), levels=30)
            fig.colorbar(image, ax=axis)
            axis.set(title=f"{task}: {title}", xlabel="q̄₁ (m)", ylabel="q̄₂ (m)")
    fig.tight_layout()
    fig.savefig(args.out / "learned_potential.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main(tyro.cli(Args))
