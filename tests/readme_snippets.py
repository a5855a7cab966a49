"""The Python snippets of the README and the user guide, extracted by section, so tests (and the plain-install check)
run them as written.

python tests/readme_snippets.py Quickstart      # run the snippets of one README section (exit 1 on failure)
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The pages whose snippets a reader pastes: the README and the user guide.
PAGES = (README, ROOT / "docs" / "guide.md")


def snippets(section: str | None = None, page: Path = README) -> list[tuple[str, str]]:
    """``(heading, code)`` of every fenced ``python`` block of ``page``, in order; only under the ``## section``
    heading if given (up to the next ``##`` heading)."""
    found, heading = [], ""
    for block in re.split(r"^(## .*)$", page.read_text(), flags=re.M):
        if block.startswith("## "):
            heading = block[3:].strip()
            continue
        if section is not None and heading != section:
            continue
        found += [(heading, code) for code in re.findall(r"^```python\n(.*?)^```", block, flags=re.S | re.M)]
    return found


def run(code: str) -> dict:
    """Execute one snippet in a fresh namespace (what a reader pasting it gets)."""
    namespace: dict = {"__name__": "__readme__"}
    exec(compile(code, "README.md", "exec"), namespace)
    return namespace


if __name__ == "__main__":
    chosen = snippets(sys.argv[1] if len(sys.argv) > 1 else None)
    if not chosen:
        raise SystemExit(f"no python snippet under {sys.argv[1:]!r} in {README}")
    for heading, code in chosen:
        print(f"--- README, {heading}")
        run(code)
