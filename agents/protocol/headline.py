"""The headline table: the flagship residual, pure RL, the PBCs and the classical law, both tasks, one table.

    python -m agents.protocol.headline --out docs/results/headline

Nothing is re-run: every cell is read from the ``comparison.json`` of a generated comparison table
(:data:`SOURCES`, each the output of a :mod:`pbc_eval.readme` block), and the command refuses to put side by side
tables whose test starts differ. Cells: the interquartile mean of the position RMSE over seeds × test starts with
its 95 % stratified-bootstrap interval (rliable); for a learner also its IQM change against the tuned PBC and the
change of its worst training seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.training.arguments import UsageError, exit_usage, parse, plain
from pbc_eval.files import atomic_write_text
from pbc_eval.readme import BLOCKS, ROOT

__all__ = ["Args", "Source", "SOURCES", "SCENARIOS", "headline", "main"]


@dataclass(frozen=True)
class Source:
    """One row of the headline table: row ``row`` of the comparison table that block ``block`` writes."""

    label: str
    block: str
    row: str


#: The rows, top to bottom; ``{classical}`` is the task's classical law (Kanayama or polar).
SOURCES = (
    Source("PBC, paper gains", "residual-sac-guarded", "pbc"),
    Source("PBC, tuned gains", "residual-sac-guarded", "pbc-tuned"),
    Source("{classical}", "residual-sac-guarded", "{classical}"),
    Source(
        "**residual SAC behind the passivity guard** (flagship)", "residual-sac-guarded", "residual-tuned-sac-guarded"
    ),
    Source("pure PPO (Optuna-tuned)", "residual", "pure"),
    Source("pure SAC (Optuna-tuned)", "pure-sac", "pure-sac"),
)
#: The columns: the nominal plant, every mismatch at once, and the two out-of-distribution plants.
SCENARIOS = ("nominal", "combined", "ood-light", "ood-sluggish")
CLASSICAL = {"track": "kanayama", "stabilize": "polar"}


@dataclass
class Args:
    """Arguments of the headline table."""

    out: Path = Path("docs/results/headline")
    """where headline.md goes"""


def comparison_of(block: str) -> dict[str, Any]:
    """The ``comparison.json`` beside the markdown file the README block ``block`` writes."""
    output = next(b.output for b in BLOCKS if b.name == block)
    return json.loads((ROOT / output).with_name("comparison.json").read_text())


def _cell(row: dict[str, Any], learner: bool) -> str:
    iqm = row["iqm_rmse"]
    cell = f"{iqm['iqm']:.3f} [{iqm['low']:.3f}, {iqm['high']:.3f}]"
    if learner:
        cell += f" · Δ {100 * row['change_vs_base']['change']:+.1f} % · worst {100 * row['worst_seed_change']:+.1f} %"
    return cell + (f" · {row['failures']} failed" if row["failures"] else "")


def headline() -> str:
    """The headline table as markdown (one table per task)."""
    tables = {source.block: comparison_of(source.block) for source in SOURCES}
    starts = {(t["settings"]["test_starts"], t["settings"]["test_seed"]) for t in tables.values()}
    if len(starts) != 1:
        raise UsageError(f"the headline's tables were tested on different starts (count, seed): {sorted(starts)}")
    ((count, seed),) = starts
    lines = [
        f"IQM position RMSE (m) over training seeds × {count} test starts (seed {seed}, disjoint from selection and "
        "tuning) [95 % stratified-bootstrap interval]; for a learner Δ is its IQM change against the tuned PBC and "
        "worst the change of its worst seed. OOD: outside every training range. Each row is a row of the table "
        "named in its last column (the learners' pages), read from that table's JSON.",
    ]
    for task in ("track", "stabilize"):
        lines += ["", f"**{task}**", ""]
        header = ["policy", *(f"{s} (OOD)" if s.startswith("ood") else s for s in SCENARIOS), "table"]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for source in SOURCES:
            row_name = source.row.format(classical=CLASSICAL[task])
            scenarios = tables[source.block][task]["scenarios"]
            learner = "change_vs_base" in scenarios["nominal"][row_name]
            cells = [_cell(scenarios[scenario][row_name], learner) for scenario in SCENARIOS]
            label = source.label.format(classical=CLASSICAL[task].capitalize())
            lines.append("| " + " | ".join([label, *cells, f"`{source.block}`"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.protocol.headline``."""
    prog = "python -m agents.protocol.headline"
    try:
        args = parse(Args, argv, prog=prog, description=plain(__doc__.split("\n\n")[0]))
        table = headline()
    except UsageError as error:
        exit_usage(prog, error)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "headline.md", table)
    print(table)


if __name__ == "__main__":
    main()
