"""The README and the docs' pages: every Python snippet of the README and the user guide runs as written (the
plain-install check runs the Quickstart's too), every generated table is its command's file, and the prose states no
results."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import forked
import pytest
from readme_snippets import PAGES as SNIPPET_PAGES
from readme_snippets import run, snippets

from pbc_eval.readme import BLOCKS, PAGES, ROOT, block_content, page_of

SNIPPETS = [(page.stem, heading, code) for page in SNIPPET_PAGES for heading, code in snippets(page=page)]


def test_the_readme_has_snippets():
    assert {heading for page, heading, _ in SNIPPETS if page == "README"} >= {"Quickstart", "Pretrained agents"}


@pytest.mark.parametrize("index", range(len(SNIPPETS)), ids=[f"{p}-{h}-{i}" for i, (p, h, _) in enumerate(SNIPPETS)])
def test_snippet_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a snippet that writes files writes them here
    os.environ.setdefault("MPLBACKEND", "Agg")
    run(SNIPPETS[index][2])


def test_the_readme_is_a_front_page():
    """One screen of what it is, how to install, snippets and links: the tables live in the docs' pages."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert [block.name for block in BLOCKS if page_of(block) == ROOT / "README.md"] == ["headline"]


# --- the generated tables -----------------------------------------------------------------------------------
#: Decimal numbers and percentages the prose of the README and the docs' pages may state: inputs (env defaults,
#: scenario definitions, the discount of the reward test, the Python version), never results; results live in the
#: generated blocks.
PROSE_INPUTS = {
    "0.01",
    "0.02",
    "0.05",
    "0.7",
    "0.99",
    "1.5",
    "1.8",
    "3.10",
    "10 %",
    "20 %",
    "50 %",
    "95 %",
}  # 95 %: the intervals


@pytest.mark.parametrize("block", BLOCKS, ids=[block.name for block in BLOCKS])
def test_every_generated_block_is_its_file(block):
    assert block_content(page_of(block).read_text(), block) == (ROOT / block.output).read_text().strip()


@pytest.mark.parametrize("page", [*PAGES, "docs/guide.md"])
def test_the_prose_states_no_results(page):
    text = (ROOT / page).read_text()
    prose = re.sub(r"<!-- generated:(\S+) begin.*?<!-- generated:\1 end -->", "", text, flags=re.S)
    prose = re.sub(r"```.*?```", "", prose, flags=re.S)
    prose = re.sub(r"`[^`]*`|<[^>]*>", "", prose)
    numbers = set(re.findall(r"(?<![\w.])\d+\.\d+(?![\w.])|(?<![\w.])\d+ ?%", prose))
    assert numbers <= PROSE_INPUTS, sorted(numbers - PROSE_INPUTS)


def _rows(path: Path, scenario: str) -> dict[tuple[str, str], dict[str, str]]:
    with path.open() as handle:
        return {(row["task"], row["policy"]): row for row in csv.DictReader(handle) if row["scenarios"] == scenario}


@pytest.mark.slow
def test_the_eval_table_reproduces_from_its_command(tmp_path):
    # The paper-scenario rows do not depend on the number of random starts: re-run them cheaply.
    command = [sys.executable, "-m", "pbc_eval.cli", "--task", "stabilize", "--task", "track", "--episodes", "1"]
    forked.run([*command, "--no-figures", "--no-progress", "--out", str(tmp_path)], cwd=ROOT, check=True)
    fresh, saved = _rows(tmp_path / "summary.csv", "paper"), _rows(ROOT / "docs/results/eval/summary.csv", "paper")
    saved = {key: row for key, row in saved.items() if key[0] in ("stabilize", "track")}
    assert fresh.keys() == saved.keys() and len(fresh) == 6
    for key, row in fresh.items():
        for column, value in row.items():
            if column not in ("wall_time_s", "episodes"):
                assert _same(value, saved[key][column]), (key, column, value, saved[key][column])


def _same(fresh: str, saved: str) -> bool:
    """Equal text, or numbers equal to 1e-7 relative: the last digits of a float differ between CPUs (SIMD paths
    of NumPy's reductions and of its sin/cos, which the tracking reference's heading integrates), seen on the
    storage's maximum rise of one row (a 6e-14 relative change) and on a tracking RMSE (7e-9, an AMD EPYC with
    AVX-512 against the machine that wrote the table)."""
    try:
        return fresh == saved or float(fresh) == pytest.approx(float(saved), rel=1e-7, abs=1e-15)
    except ValueError:
        return False


def _shipped_files() -> set[str] | None:
    """The files git tracks in this checkout (None outside a git checkout): what a fresh clone has."""
    listed = subprocess.run(["git", "ls-files", "models"], cwd=ROOT, capture_output=True, text=True)
    return set(listed.stdout.split()) if listed.returncode == 0 and listed.stdout else None


@pytest.mark.parametrize(
    "block",
    [b for b in BLOCKS if b.command[2:4] == ("agents.protocol.compare", "--no-train") and "models" in b.command],
    ids=lambda b: b.name,
)
def test_a_comparison_of_shipped_agents_reads_only_shipped_files(block):
    """A block of the shipped agents (``--runs models``) re-runs from a fresh clone: every model its rows load, the
    last models of its ``--last`` rows included, is tracked (a file that is only on the machine that made the table
    would pass every other test and fail the reader)."""
    from agents.protocol.compare import Args, table_rows
    from agents.protocol.grid import run_dir
    from agents.training.arguments import parse

    shipped = _shipped_files()
    if shipped is None:
        pytest.skip("not a git checkout")
    args = parse(Args, list(block.command[3:]), prog="compare", description="")
    for task in args.tasks:
        runs = {agent: [run_dir(args.runs, task, agent, s, args.training_scenario) for s in args.seeds]
                for agent in args.agents}  # fmt: skip
        for agent, dirs in runs.items():
            assert all(str(d / "model.zip") in shipped for d in dirs), (task, agent)
        for row, policies in table_rows(task, runs, args.last).items():
            files = [path for path, _ in policies if path.endswith(".zip")]
            assert all(path in shipped for path in files), (block.name, task, row)
