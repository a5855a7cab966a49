"""The traction world's learners beside both NMPCs, on the NMPCs' own starts.

    python -m agents.protocol.beside_nmpc --out docs/results/traction-beside-nmpc

The NMPCs are too slow for the comparison's 100 test starts (``experiments/traction_world.py`` runs ``nmpc`` on the
first 12 test starts of seed 0 and the privileged ``nmpc-oracle`` on the first 2, and its table says how long that
took). The comparison's test starts are the same seeded sequence (seed 0), so its per-start RMSEs of the first 12
(and 2) starts are the NMPCs' starts exactly: each cell here is a mean over those starts, and for a learner over its
training seeds too, with its worst seed. Nothing is re-run: both tables' JSON files are read.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.protocol.grid import BASELINES
from agents.training.arguments import UsageError, exit_usage, parse, plain
from pbc_eval.files import atomic_write_text
from pbc_eval.readme import ROOT

__all__ = ["Args", "merged", "beside_nmpc", "main"]

#: Rows of the comparison tables shown beside the NMPCs (those present in them).
LEARNERS = ("residual-tuned-sac-guarded", "residual-tuned-sac-guarded-gated", "pure-sac", "damping-tuned")


@dataclass
class Args:
    """Arguments of the table."""

    comparisons: tuple[Path, ...] = (
        Path("docs/results/traction-learners/comparison.json"),
        Path("docs/results/traction-gated/comparison.json"),
    )
    """the learners' comparisons (python -m agents.protocol.compare --training-scenario randomized-traction), read
    as one (:func:`merged`)"""
    controllers: tuple[Path, ...] = (
        Path("docs/results/traction-world-track/traction_world.json"),
        Path("docs/results/traction-world-stabilize/traction_world.json"),
    )
    """the controller tables with the NMPC rows (experiments/traction_world.py), one per task"""
    out: Path = Path("docs/results/traction-beside-nmpc")
    """where beside_nmpc.md goes"""


def _mean_over(row: dict[str, Any], starts: int) -> tuple[float, float]:
    """Mean RMSE over the first ``starts`` test starts and training seeds, and the worst seed's mean."""
    per_seed = np.array(row["per_start_rmse"])[:, :starts].mean(axis=1)
    return float(per_seed.mean()), float(per_seed.max())


def merged(comparisons: list[dict[str, Any]]) -> dict[str, Any]:
    """One comparison of several on the same test starts: each task's scenario rows of all of them (a row named in
    two is refused). The settings are the first one's; every one must share its test seed and starts."""
    first = comparisons[0]["settings"]
    out: dict[str, Any] = {"settings": first}
    for comparison in comparisons:
        settings = comparison["settings"]
        if (settings["test_seed"], settings.get("test_starts")) != (first["test_seed"], first.get("test_starts")):
            raise UsageError("--comparisons must share their test seed and starts")
        for task in ("track", "stabilize"):
            for scenario, rows in comparison.get(task, {}).get("scenarios", {}).items():
                into = out.setdefault(task, {"scenarios": {}})["scenarios"].setdefault(scenario, {})
                if twice := set(into) & set(rows) - set(BASELINES[task]):
                    raise UsageError(f"--comparisons: rows {sorted(twice)} are in more than one of them")
                into.update(rows)
    return out


def beside_nmpc(comparison: dict[str, Any], controllers: list[dict[str, Any]]) -> str:
    """The markdown table (one per task)."""
    if comparison["settings"]["test_seed"] != 0:
        raise UsageError("--comparison must be tested on the starts of seed 0, the NMPC table's")
    nmpc_rows = {(row["task"], row["scenario"], row["policy"]): row for table in controllers for row in table}
    lines = [
        "Mean position RMSE (m) on the NMPC table's starts (the first test starts of seed 0: `nmpc` on its 12, "
        "`nmpc-oracle` on its 2); a learner's cell is its mean over those starts and its training seeds, then its "
        "worst seed's mean. Ratio: the learner's mean over the NMPC's.",
    ]
    for task in ("track", "stabilize"):
        if task not in comparison:
            continue
        learners = [name for name in LEARNERS if name in comparison[task]["scenarios"]["nominal"]]
        lines += ["", f"**{task}**", ""]
        header = ["scenario", "NMPC (12)", *(f"{name} (12)" for name in learners), "NMPC oracle (2)"]
        header += [f"{name} (2)" for name in learners]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for scenario, rows in comparison[task]["scenarios"].items():
            nmpc = nmpc_rows.get((task, scenario, "nmpc"))
            oracle = nmpc_rows.get((task, scenario, "nmpc-oracle"))
            if nmpc is None:
                continue
            cells = [f"`{scenario}`", f"{nmpc['rmse']:.3f}"]
            for name in learners:
                mean, worst = _mean_over(rows[name], nmpc["starts"])
                cells.append(f"{mean:.3f} (worst seed {worst:.3f}; {mean / nmpc['rmse']:.2f}×)")
            cells.append(f"{oracle['rmse']:.3f}" if oracle else "–")
            for name in learners:
                if oracle is None:
                    cells.append("–")
                    continue
                mean, worst = _mean_over(rows[name], oracle["starts"])
                cells.append(f"{mean:.3f} (worst seed {worst:.3f}; {mean / oracle['rmse']:.2f}×)")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.protocol.beside_nmpc``."""
    prog = "python -m agents.protocol.beside_nmpc"
    try:
        args = parse(Args, argv, prog=prog, description=plain(__doc__.split("\n\n")[0]))
        comparison = merged([json.loads((ROOT / path).read_text()) for path in args.comparisons])
        controllers = [json.loads((ROOT / path).read_text()) for path in args.controllers]
        table = beside_nmpc(comparison, controllers)
    except (UsageError, FileNotFoundError) as error:
        exit_usage(prog, UsageError(str(error)))
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "beside_nmpc.md", table)
    print(table)


if __name__ == "__main__":
    main()
