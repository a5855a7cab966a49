"""The solved reference headings are shared between equal built-in references, in the process and on disk, and
give the same values bit for bit as a fresh solve; an unreadable cache file is solved again."""

from __future__ import annotations

import numpy as np
import pytest

from pbc_envs import references
from pbc_envs.references import CircleReference, LineReference, Reference

TIMES = np.linspace(0.0, 399.0, 4001)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PBC_ENVS_CACHE", str(tmp_path))
    monkeypatch.setattr(references, "_SOLVED", {})
    return tmp_path


def _solved(reference: Reference) -> np.ndarray:
    sample = reference(TIMES)
    return np.concatenate([sample.pose, sample.velocity, sample.acceleration], axis=-1)


@pytest.mark.parametrize("build", [CircleReference, lambda: LineReference(theta0=0.4)])
def test_cached_headings_equal_a_fresh_solve(cache, monkeypatch, build):
    first = _solved(build())
    assert len(list(cache.glob("reference-*.pkl"))) == 1
    monkeypatch.setattr(references, "_SOLVED", {})  # a new process: read from disk
    from_disk = _solved(build())
    monkeypatch.setenv("PBC_ENVS_CACHE", "0")
    monkeypatch.setattr(references, "_SOLVED", {})
    fresh = _solved(build())
    np.testing.assert_array_equal(first, fresh)
    np.testing.assert_array_equal(from_disk, fresh)


def test_different_parameters_are_different_entries(cache):
    a, b = CircleReference(radius=1.0), CircleReference(radius=2.0)
    assert not np.array_equal(_solved(a), _solved(b))
    assert len(list(cache.glob("reference-*.pkl"))) == 2


def test_an_unreadable_cache_file_is_solved_again(cache, monkeypatch):
    expected = _solved(CircleReference())
    (path,) = cache.glob("reference-*.pkl")
    path.write_bytes(b"not a pickle")
    monkeypatch.setattr(references, "_SOLVED", {})
    np.testing.assert_array_equal(_solved(CircleReference()), expected)


def test_a_custom_reference_is_never_shared(cache):
    class Wiggle(CircleReference):  # spec() does not describe what it changes; it does not opt in
        def path(self, t):
            position, velocity, acceleration = super().path(t)
            return position, 1.1 * velocity, 1.1 * acceleration

    assert not np.array_equal(_solved(Wiggle()), _solved(CircleReference()))
    assert len(list(cache.glob("reference-*.pkl"))) == 1
