"""``make demo``'s comparison: the PBCs, the classical law and the pretrained agents side by side, both tasks, on the
nominal plant and under every mismatch at once (``combined``).

    python -m pbc_eval.demo --out results/demo          # about 2 min on 2 cores

Each (task, condition) is one ``pbc-eval`` run (the paper's start and ``--episodes`` seeded starts of seed 0, 60 s;
tables and figures in ``<out>/<task>-<condition>/``); ``<out>/summary.md`` is the one table of all of them (the
seeded starts' means). The pretrained agents (``pretrained:<task>/<agent>/<seed>``) need the training extra and the
shipped ``models/``; the full protocol's numbers (5 seeds, 100 test starts, intervals) are the headline table of the
README, this is its quick look.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from pbc_eval.cli import parse_args, run
from pbc_eval.files import atomic_write_text

__all__ = ["POLICIES", "CONDITIONS", "main"]

#: Per task: the paper's and the tuned PBC, the classical law, the flagship residual and the better pure agent.
POLICIES = {
    "track": ["pbc", "pbc-tuned", "kanayama", "pretrained:track/residual-sac-guarded/0", "pretrained:track/pure-ppo/0"],
    "stabilize": [
        "pbc", "pbc-tuned", "polar", "pretrained:stabilize/residual-sac-guarded/0", "pretrained:stabilize/pure-sac/0",
    ],
}  # fmt: skip
CONDITIONS = ("nominal", "combined")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m pbc_eval.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/demo"), help="output folder")
    parser.add_argument("--episodes", type=int, default=10, help="seeded starts per task and condition")
    options = parser.parse_args(argv)
    lines = [
        f"make demo: mean over {options.episodes} seeded starts (seed 0), 60 s; seed 0 of each pretrained agent "
        "(the protocol's 5 seeds and 100 starts: the README's headline table)",
        "",
        "| task | condition | policy | RMSE pos (m) | pos err @T (m) | failures |",
        "|---|---|---|---|---|---|",
    ]
    for task, policies in POLICIES.items():
        for condition in CONDITIONS:
            out = options.out / f"{task}-{condition}"
            argv_ = ["--task", task, "--condition", condition, "--episodes", str(options.episodes), "--out", str(out)]
            run(parse_args([*argv_, "--no-progress", *(f"--policy={policy}" for policy in policies)]))
            with (out / "summary.csv").open() as handle:
                for row in csv.DictReader(handle):
                    if row["scenarios"] == "random":
                        lines.append(
                            f"| {task} | {condition} | {row['policy']} | {float(row['rmse_position']):.3f} "
                            f"| {float(row['final_position_error']):.3f} | {row['failures']} |"
                        )
    table = "\n".join(lines) + "\n"
    atomic_write_text(options.out / "summary.md", table)
    print(table)


if __name__ == "__main__":
    main()
