"""The envs' trajectories are bit-identical to the saved rollouts (see ``tests/golden.py``)."""

from __future__ import annotations

import numpy as np
import pytest
from golden import GOLDEN_FILE, record


@pytest.fixture(scope="module")
def fresh() -> dict[str, np.ndarray]:
    return record()


def test_saved_rollouts_cover_every_case(fresh: dict[str, np.ndarray]) -> None:
    saved = np.load(GOLDEN_FILE)
    assert sorted(saved.files) == sorted(fresh)


@pytest.mark.parametrize("key", sorted(np.load(GOLDEN_FILE).files))
def test_rollout_is_bit_identical(fresh: dict[str, np.ndarray], key: str) -> None:
    saved = np.load(GOLDEN_FILE)[key]
    assert saved.dtype == fresh[key].dtype and saved.shape == fresh[key].shape
    np.testing.assert_array_equal(fresh[key], saved)
