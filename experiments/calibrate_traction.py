"""Calibrate the traction world's named floors (``wet``, ``ice``) against the tuned PBC, and check the bound.

For each task and each grip μ of the grid (tyres ``pbc_envs.scenarios.traction_for(μ)``: c = μ N / s*), the tuned
PBC runs ``starts`` calibration starts (seed 2026: disjoint from the test starts of seeds 0 and 7, the selection
starts of seed 1000, the tuning starts of seeds 2000/3000 and the stress starts of seed 99), 60 s at dt = 0.05; its
mean position RMSE is divided by the same starts' on the no-slip plant. The rules, fixed before the run:

* ``wet``: the grid μ whose ratio is closest to 1.4 among those in [1.2, 1.6] (the issue's 20–60 % band);
* ``ice``: the largest grid μ whose ratio is ≥ 3 (the mildest floor that triples the error: ≥ 2× with margin).

Then the bound: the NMPC that knows the true plant (``nmpc-oracle``, tuned weights) on ``oracle_starts`` of the
same starts of both floors, as a ratio to the no-slip tuned PBC on those starts (the issue's ≤ 1.3×). The motor and
OOD rows are measured beside them. ``pbc_envs/scenarios.py`` holds the picked values; a test checks them against
the shipped JSON.

    python experiments/calibrate_traction.py                      # PBC grid 2 min; oracle about 25 min
    python experiments/calibrate_traction.py --oracle-starts 0    # the grid only

Writes ``<out>/traction_calibration.json`` and ``<out>/traction_calibration.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from pbc_envs.scenarios import scenario_kwargs, traction_for
from pbc_eval.files import atomic_write_text
from pbc_eval.harness import evaluate_batch, scenario_set

CALIBRATION_SEED = 2026
WET_BAND, WET_TARGET, ICE_RATIO = (1.2, 1.6), 1.4, 3.0


@dataclass
class Args:
    """Arguments of ``experiments/calibrate_traction.py``."""

    tasks: tuple[str, ...] = ("track", "stabilize")
    """tasks to calibrate"""
    starts: int = 24
    """calibration starts per grip (seed 2026)"""
    grid: tuple[float, ...] = (3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 8.0, 10.0, 12.0, 16.0)
    """grips μ to try"""
    oracle_starts: int = 2
    """starts of the nmpc-oracle check on each picked floor (0: skip)"""
    out: Path = Path("docs/results")
    """where the JSON and the table go"""


def pick_wet(ratios: dict[float, float]) -> float | None:
    inside = [mu for mu, ratio in ratios.items() if WET_BAND[0] <= ratio <= WET_BAND[1]]
    return min(inside, key=lambda mu: abs(ratios[mu] - WET_TARGET)) if inside else None


def pick_ice(ratios: dict[float, float]) -> float | None:
    icy = [mu for mu, ratio in ratios.items() if ratio >= ICE_RATIO]
    return max(icy) if icy else None


def mean_rmse(policy: str, task: str, seeds: list[int], kwargs: dict) -> tuple[float, int]:
    metrics = evaluate_batch(policy, task, seeds, kwargs)
    return float(np.mean(metrics["rmse_position"])), int(np.sum(metrics["failed"]))


def calibrate(task: str, args: Args) -> dict:
    start = time.perf_counter()
    seeds = [s.seed for s in scenario_set(task, args.starts, seed=CALIBRATION_SEED, include_paper=False)]
    base, _ = mean_rmse("pbc-tuned", task, seeds, {})
    grid = {}
    for mu in args.grid:
        rmse, failures = mean_rmse("pbc-tuned", task, seeds, {"traction": traction_for(mu)})
        grid[mu] = {"rmse": rmse, "ratio": rmse / base, "failures": failures}
        print(f"{task} μ = {mu:g}: ratio {rmse / base:.2f}, {failures} failures", flush=True)
    ratios = {mu: entry["ratio"] for mu, entry in grid.items()}
    picks = {"wet": pick_wet(ratios), "ice": pick_ice(ratios)}
    rows = {}
    for name in ("lagging-motors", "ood-black-ice", "ood-worn-motors"):
        rmse, failures = mean_rmse("pbc-tuned", task, seeds, scenario_kwargs(task, name))
        rows[name] = {"rmse": rmse, "ratio": rmse / base, "failures": failures}
    oracle = {}
    if args.oracle_starts:
        few = seeds[: args.oracle_starts]
        few_base, _ = mean_rmse("pbc-tuned", task, few, {})
        for name, mu in picks.items():
            if mu is None:
                continue
            began = time.perf_counter()
            rmse, failures = mean_rmse("nmpc-oracle", task, few, {"traction": traction_for(mu)})
            oracle[name] = {"mu": mu, "rmse": rmse, "ratio_to_no_slip_pbc": rmse / few_base, "failures": failures,
                            "starts": len(few), "wall_time_s": round(time.perf_counter() - began, 1)}  # fmt: skip
            print(f"{task} nmpc-oracle on {name}: ratio {rmse / few_base:.2f}", flush=True)
    return {
        "calibration_seed": CALIBRATION_SEED,
        "starts": len(seeds),
        "no_slip_rmse": base,
        "grid": {f"{mu:g}": entry for mu, entry in grid.items()},
        "picked": picks,
        "other_rows": rows,
        "oracle": oracle,
        "wall_time_s": round(time.perf_counter() - start, 1),
    }


def table(results: dict) -> str:
    lines = ["| task | μ | tuned PBC RMSE / no slip | failures |", "|---|---|---|---|"]
    for task, entry in results.items():
        for mu, row in entry["grid"].items():
            marks = [name for name, picked in entry["picked"].items() if picked is not None and f"{picked:g}" == mu]
            label = f"{mu} (**{', '.join(marks)}**)" if marks else mu
            lines.append(f"| {task} | {label} | {row['ratio']:.2f} | {row['failures']} |")
        for name, row in entry["other_rows"].items():
            lines.append(f"| {task} | `{name}` | {row['ratio']:.2f} | {row['failures']} |")
    lines += ["", "| task | floor | μ | nmpc-oracle RMSE / no-slip tuned PBC | starts | failures | wall (s) |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    for task, entry in results.items():
        for name, row in entry["oracle"].items():
            lines.append(f"| {task} | `{name}` | {row['mu']:g} | {row['ratio_to_no_slip_pbc']:.2f} | {row['starts']} | "
                         f"{row['failures']} | {row['wall_time_s']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(args: Args) -> None:
    results = {task: calibrate(task, args) for task in args.tasks}
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "traction_calibration.json", json.dumps(results, indent=1) + "\n")
    atomic_write_text(args.out / "traction_calibration.md", table(results))
    print(table(results))


if __name__ == "__main__":
    main(tyro.cli(Args))
