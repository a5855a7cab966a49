"""The residual learner's memory: :class:`ActionHistory`, the last executed actions and body velocities and a leaky
integral of the errors that vanish at the target (:data:`ERROR_COLUMNS`, time constant :data:`INTEGRAL_STEPS`), so
a learner trained on randomized plants can act like integral action; one class serves the training envs and the
agent (as its SB3 ``state``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pbc_envs import tasks

__all__ = ["ERROR_COLUMNS", "INTEGRAL_STEPS", "ActionHistory", "check_history"]


#: Observation columns that vanish at the target, per task (by observation width): stabilize x, y, sin θ; track
#: e_x, e_y, sin e_θ (the reference-frame errors).
ERROR_COLUMNS = {
    tasks.STABILIZE_OBS_DIM: (0, 1, 3),
    tasks.TRACK_OBS_DIM: (14, 15, 16),
    # formation followers (pbc_envs.formation_v0): a tracking follower's own block is the track observation
    # against its slot reference; a stabilizing follower integrates the leader's relative pose (Δx, Δy, sin Δθ)
    tasks.TRACK_OBS_DIM + 8: (14, 15, 16),
    tasks.STABILIZE_OBS_DIM + 8: (8, 9, 11),
    # the same with follower_observation="leader_state" (the leader's acceleration, 2 entries, before the block)
    tasks.TRACK_OBS_DIM + 10: (14, 15, 16),
    tasks.STABILIZE_OBS_DIM + 10: (10, 11, 13),
}
#: Time constant of the learner memory's leaky error integral, in control steps (10 s at dt = 0.05 s).
INTEGRAL_STEPS = 200.0


class ActionHistory:
    r"""The learner's memory, per row: the last ``length`` executed actions and the body velocities they were chosen
    at, and a leaky integral of the error columns :data:`ERROR_COLUMNS`,

    .. math::

        h_t = [a_{t-1}, \dots, a_{t-k},\ \nu_{t-1}, \dots, \nu_{t-k},\ z_t], \qquad
        z_{t+1} = (1 - 1/T)\, z_t + e_t \quad (T = \text{INTEGRAL\_STEPS}),

    4k + 3 columns. A memoryless residual trained on randomized plants can only apply the *average* correction:
    it removes the steady error of a heavy plant and adds one to the nominal plant. With z the learner can act
    like integral action (high gain at low frequency, the steady error of any plant driven out) and with the past
    actions and velocities see how the plant answers its inputs. At an episode start the actions and z are 0 and
    the velocities the current ones. One class serves the wrapper, the vec-env and the agent (as its SB3 ``state``).

    Args:
        length: k ≥ 1. batch: number of rows.
    """

    def __init__(self, length: int, batch: int) -> None:
        self.length = int(length)
        self.actions = np.zeros((batch, self.length, 2), np.float32)
        self.velocities = np.zeros((batch, self.length, 2), np.float32)
        self.integral = np.zeros((batch, 3), np.float32)

    def reset(self, observations: NDArray, rows: NDArray[np.bool_] | None = None) -> None:
        """Start the episodes of ``rows`` (default: all) at the velocities of ``observations`` (N, obs_dim)."""
        rows = np.ones(len(self.actions), dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        self.actions[rows] = 0.0
        self.velocities[rows] = np.asarray(observations, dtype=np.float32)[rows, None, 4:6]
        self.integral[rows] = 0.0

    def push(self, executed: NDArray, observations: NDArray) -> None:
        """Record the actions executed at ``observations`` (the ones they were chosen from)."""
        observations = np.asarray(observations, dtype=np.float32)
        self.actions = np.concatenate([np.asarray(executed, np.float32)[:, None], self.actions[:, :-1]], axis=1)
        self.velocities = np.concatenate([observations[:, None, 4:6], self.velocities[:, :-1]], axis=1)
        errors = observations[:, list(ERROR_COLUMNS[observations.shape[-1]])]
        self.integral = np.float32(1.0 - 1.0 / INTEGRAL_STEPS) * self.integral + errors

    def features(self) -> NDArray[np.float32]:
        """h_t, shape (N, 4k + 3)."""
        n = len(self.actions)
        return np.concatenate([self.actions.reshape(n, -1), self.velocities.reshape(n, -1), self.integral], axis=1)

    def copy(self) -> ActionHistory:
        clone = ActionHistory(self.length, len(self.actions))
        clone.actions, clone.velocities = self.actions.copy(), self.velocities.copy()
        clone.integral = self.integral.copy()
        return clone


def check_history(history: int) -> int:
    """``history`` (the memory length k) as an int if it is an integer in [0, 64], else a ``ValueError``."""
    if isinstance(history, bool) or int(history) != history or not 0 <= history <= 64:
        raise ValueError(f"history must be an integer in [0, 64] (steps of executed actions), got {history!r}")
    return int(history)
