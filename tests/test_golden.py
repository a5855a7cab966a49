"""The envs' trajectories reproduce the saved rollouts (see ``tests/golden.py``).

Bit for bit on the stabilizing task; the tracking rollouts to the last bits a CPU may change: NumPy picks its
sin/cos/exp kernels by the processor's SIMD extensions (AVX2, AVX-512), and the reference heading integrated from
them differs by ~1e-16 between processors, which the 1200-step rollouts carry to ≤ 1e-11 relative in a reward and
≤ 2 float32 ulp in an observation (seen on an AMD EPYC with AVX512_ICL against the machine that saved them).
"""

from __future__ import annotations

import numpy as np
import pytest
from golden import GOLDEN_FILE, record

# One xdist worker runs this file (xdist_group): the rollouts are recorded once.
pytestmark = pytest.mark.xdist_group("golden")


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
    if "track" not in key.split("/"):
        np.testing.assert_array_equal(fresh[key], saved)
    elif saved.dtype == np.float32:
        np.testing.assert_allclose(fresh[key], saved, rtol=2.5e-7, atol=1e-9)
    elif saved.dtype == np.float64:
        np.testing.assert_allclose(fresh[key], saved, rtol=1e-9, atol=1e-12)
    else:
        np.testing.assert_array_equal(fresh[key], saved)
