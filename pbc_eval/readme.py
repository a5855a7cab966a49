"""The generated tables: every results table of the README and the docs' results pages (:data:`PAGES`) is the
markdown file one command writes, pasted between markers.

A block reads, in its page::

    <!-- generated:NAME begin: COMMAND -->
    ...the contents of the block's output file...
    <!-- generated:NAME end -->

:data:`BLOCKS` says which command writes which file. ``make results`` runs them all and pastes the files in;
``tests/test_readme.py`` checks that every block stands in exactly one page and equals its file (a number changed by
hand fails) and re-runs the cheap part of one command to check the files against the code.

    python -m pbc_eval.readme --write                           # paste the current files into every page
    python -m pbc_eval.readme --run --write                     # re-run every command first (make results)
    python -m pbc_eval.readme --run --only mismatch-delayed     # one block
    python -m pbc_eval.readme --run --only eval --only pbc-300s --into results   # make demo: the same, elsewhere
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from pbc_envs.scenarios import TRACTION_TEST_SCENARIOS
from pbc_eval.files import atomic_write_text

__all__ = ["Block", "BLOCKS", "PAGES", "markers", "page_of", "replace_block", "render", "main"]

ROOT = Path(__file__).resolve().parents[1]
#: The pages that hold generated blocks (relative to the repository root): the README's one headline table, the
#: docs' results pages all the others.
PAGES = ("README.md", "docs/results.md", "docs/learner_results.md")


@dataclass(frozen=True)
class Block:
    """One generated README block: ``command`` (run from the repository root) writes ``output`` (markdown)."""

    name: str
    command: tuple[str, ...]
    output: str


_SINGLE = ("--task", "stabilize", "--task", "track")
_CONDITIONS = ("heavy", "damped", "noisy", "delayed", "combined")


def _traction_compare(name: str, selection: tuple[str, ...]) -> Block:
    """A block of the traction world's learners: the comparison of the shipped agents trained on
    ``randomized-traction`` that ``selection`` (tasks, agents, last models) names, on Ray with 2 CPUs."""
    command = (
        "python", "-m", "agents.protocol.compare", "--no-train", "--training-scenario", "randomized-traction",
        *selection, "--runs", "models", "--scenarios", *TRACTION_TEST_SCENARIOS,
        "--backend", "ray", "--num-cpus", "2", "--out", f"docs/results/{name}",
    )  # fmt: skip
    return Block(name, command, f"docs/results/{name}/comparison.md")


#: The README's generated blocks, in the order ``make results`` runs them.
BLOCKS: tuple[Block, ...] = (
    Block("eval", ("pbc-eval", "--no-progress", "--out", "docs/results/eval"), "docs/results/eval/summary.md"),
    Block(
        "pbc-300s",
        (
            "pbc-eval", *_SINGLE, "--task", "formation-stabilize", "--task", "formation-track", "--policy", "pbc",
            "--episodes", "1", "--dt", "0.01", "--seconds", "300", "--no-progress", "--out", "docs/results/pbc-300s",
        ),
        "docs/results/pbc-300s/summary.md",
    ),
    *(
        Block(
            f"mismatch-{condition}",
            (
                "pbc-eval", *_SINGLE, "--condition", condition, "--no-figures", "--no-progress",
                "--out", f"docs/results/mismatch-{condition}",
            ),
            f"docs/results/mismatch-{condition}/summary.md",
        )
        for condition in _CONDITIONS
    ),
    Block(
        "sampled-data",
        ("python", "experiments/sampled_data.py", "--out", "docs/results/sampled-data"),
        "docs/results/sampled-data/summary.md",
    ),
    Block(
        "residual",
        (
            "python", "-m", "agents.protocol.compare", "--no-train", "--runs", "models",
            "--out", "docs/results/residual",
        ),
        "docs/results/residual/comparison.md",
    ),
    Block(
        "pure-sac",
        (
            "python", "-m", "agents.protocol.compare", "--no-train", "--agents", "pure-sac",
            "--runs", "models", "--out", "docs/results/pure-sac",
        ),
        "docs/results/pure-sac/comparison.md",
    ),
    Block(
        "residual-sac",
        (
            "python", "-m", "agents.protocol.compare", "--no-train", "--agents", "residual-tuned-sac", "--runs",
            "models", "--out", "docs/results/residual-sac",
        ),
        "docs/results/residual-sac/comparison.md",
    ),
    Block(
        "residual-sac-guarded",
        (
            "python", "-m", "agents.protocol.compare", "--no-train", "--agents", "residual-tuned-sac-guarded", "--runs",
            "models", "--out", "docs/results/residual-sac-guarded",
        ),
        "docs/results/residual-sac-guarded/comparison.md",
    ),
    Block(
        "residual-sac-guarded-wide",
        (
            "python", "-m", "agents.protocol.compare", "--no-train", "--agents", "residual-tuned-sac-guarded", "--runs",
            "models", "--out", "docs/results/residual-sac-guarded-wide", "--test-seed", "7", "--test-starts", "200",
        ),
        "docs/results/residual-sac-guarded-wide/comparison.md",
    ),
    Block(
        "stress-plants",
        ("python", "experiments/stress_plants.py", "--models", "models", "--out", "docs/results/stress-plants"),
        "docs/results/stress-plants/stress_plants.md",
    ),
    Block(
        "damping",
        (
            "python", "-m", "agents.protocol.compare", "--no-train", "--agents", "damping-tuned",
            "--runs", "models", "--out", "docs/results/damping",
        ),
        "docs/results/damping/comparison.md",
    ),
    Block(
        "potential",
        ("python", "experiments/learned_potential.py", "--agents", "models", "--out", "docs/results/potential"),
        "docs/results/potential/summary.md",
    ),
    Block(
        "formation-residual",
        ("python", "experiments/formation_residual.py", "--runs", "models", "--out", "docs/results/formation-residual"),
        "docs/results/formation-residual/formation_residual.md",
    ),
    Block(
        "formation-damping",
        (
            "python", "experiments/formation_residual.py", "--learner", "damping", "--initial-log-std", "-1",
            "--runs", "models", "--out", "docs/results/formation-damping",
        ),
        "docs/results/formation-damping/formation_residual.md",
    ),
    Block(
        "formation-shaping",
        (
            "python", "experiments/formation_residual.py", "--learner", "shaping", "--eval-starts", "32",
            "--runs", "models", "--out", "docs/results/formation-shaping",
        ),
        "docs/results/formation-shaping/formation_residual.md",
    ),
    Block(
        "residual-bounds",
        ("python", "experiments/residual_bounds.py", "--out", "docs/results/residual-bounds"),
        "docs/results/residual-bounds/residual_bounds.md",
    ),
    Block(
        "formation-bounds",
        ("python", "experiments/formation_bounds.py", "--out", "docs/results/formation-bounds"),
        "docs/results/formation-bounds/formation_bounds.md",
    ),
    _traction_compare(
        "traction-learners",
        ("--agents", "residual-tuned-sac-guarded", "pure-sac", "damping-tuned", "--last", "residual-tuned-sac-guarded"),
    ),
    _traction_compare(
        "traction-gated",
        ("--tasks", "track", "stabilize", "--agents", "residual-tuned-sac-guarded-gated",
         "--last", "residual-tuned-sac-guarded-gated"),
    ),
    Block(
        "traction-beside-nmpc",
        ("python", "-m", "agents.protocol.beside_nmpc", "--out", "docs/results/traction-beside-nmpc"),
        "docs/results/traction-beside-nmpc/beside_nmpc.md",
    ),
    Block(
        "stress-plants-traction",
        (
            "python", "experiments/stress_plants.py", "--agents", "residual-sac-guarded-traction", "--plants",
            "delay-4", "delay-6", "--models", "models", "--out", "docs/results/stress-plants-traction",
        ),
        "docs/results/stress-plants-traction/stress_plants.md",
    ),
    # last: it reads the comparison tables above
    Block(
        "headline",
        ("python", "-m", "agents.protocol.headline", "--out", "docs/results/headline"),
        "docs/results/headline/headline.md",
    ),
)  # fmt: skip


def markers(block: Block) -> tuple[str, str]:
    """The comment lines around ``block`` in the README (the begin line names the command)."""
    return f"<!-- generated:{block.name} begin: {shlex.join(block.command)} -->", f"<!-- generated:{block.name} end -->"


def replace_block(text: str, block: Block, content: str) -> str:
    """``text`` with the lines between ``block``'s markers replaced by ``content``."""
    begin, end = markers(block)
    start = text.find(f"<!-- generated:{block.name} begin")
    stop = text.find(end)
    if start < 0 or stop < start:
        raise ValueError(f"the README has no block {begin} … {end}")
    return f"{text[:start]}{begin}\n{content.strip()}\n{text[stop:]}"


def block_content(text: str, block: Block) -> str:
    """What stands between ``block``'s markers in ``text``."""
    begin, end = markers(block)
    if begin not in text or end not in text:
        raise ValueError(f"the README has no block {begin} … {end}")
    return text.split(begin, 1)[1].split(end, 1)[0].strip()


def page_of(block: Block, root: Path = ROOT) -> Path:
    """The one page of :data:`PAGES` whose text holds ``block``'s markers."""
    begin, _ = markers(block)
    found = [root / page for page in PAGES if begin in (root / page).read_text()]
    if len(found) != 1:
        raise ValueError(f"block {block.name!r} must stand in exactly one of {PAGES}, found in {found}")
    return found[0]


def render(text: str, root: Path = ROOT) -> str:
    """``text`` with every block present in it replaced by its output file."""
    for block in BLOCKS:
        if f"<!-- generated:{block.name} begin" in text:
            text = replace_block(text, block, (root / block.output).read_text())
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m pbc_eval.readme", description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="store_true", help="run the blocks' commands first")
    parser.add_argument("--only", action="append", default=None, help="block name (repeatable; default: all)")
    parser.add_argument(
        "--write",
        type=Path,
        nargs="*",
        default=None,
        help=f"the pages to paste the files into (no value: all of {', '.join(PAGES)})",
    )
    parser.add_argument(
        "--into", default=None, help="run the commands with their docs/results/ outputs in this folder instead"
    )
    args = parser.parse_args(argv)
    names = {block.name for block in BLOCKS}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        parser.error(f"--only must be among {sorted(names)}, got {unknown}")
    chosen = [block for block in BLOCKS if args.only is None or block.name in args.only]
    for block in chosen if args.run else ():
        print(f"[{block.name}] {shlex.join(block.command)}", flush=True)
        command = list(block.command)
        if args.into is not None:
            command = [part.replace("docs/results", args.into, 1) for part in command]
        if command[0] == "python":
            command[0] = sys.executable
        elif command[0] == "pbc-eval":
            command = [sys.executable, "-m", "pbc_eval.cli", *command[1:]]
        subprocess.run(command, cwd=ROOT, check=True)
    for page in [ROOT / p for p in PAGES] if args.write == [] else args.write or []:
        atomic_write_text(page, render(page.read_text()))
        print(f"wrote the generated blocks of {page}")


if __name__ == "__main__":
    main()
