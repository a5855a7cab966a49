"""Small-array helpers of the per-step paths (the envs' and the controllers').

The controllers and envs run one robot, or a handful, per call, thousands of times an episode: there NumPy's
per-call overhead, not the arithmetic, is the cost, and ``np.stack`` (dispatch, ``asanyarray`` and
``expand_dims`` per array, then ``concatenate``) is the largest share of it. :func:`stack_last` fills a
preallocated array instead: the same values, shape and dtype for the arrays it is given, about three times faster
on shape-(1,) columns.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["stack_last"]


def stack_last(columns: Sequence[Any]) -> NDArray[Any]:
    """``np.stack(columns, axis=-1)`` for NumPy arrays (or NumPy scalars) of one shape: the same values and dtype.

    Python numbers are not columns here (NumPy promotes them weakly, ``np.stack`` strongly): pass arrays.
    """
    out = np.empty(np.shape(columns[0]) + (len(columns),), dtype=np.result_type(*columns))
    for index, column in enumerate(columns):
        out[..., index] = column
    return out
