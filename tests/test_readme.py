"""Every Python snippet of the README runs as written (the plain-install check runs the Quickstart's too)."""

from __future__ import annotations

import os

import pytest
from readme_snippets import run, snippets

SNIPPETS = snippets()


def test_the_readme_has_snippets():
    assert {heading for heading, _ in SNIPPETS} >= {"Quickstart"}


@pytest.mark.parametrize("index", range(len(SNIPPETS)), ids=[f"{h}-{i}" for i, (h, _) in enumerate(SNIPPETS)])
def test_snippet_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a snippet that writes files writes them here
    os.environ.setdefault("MPLBACKEND", "Agg")
    run(SNIPPETS[index][1])
