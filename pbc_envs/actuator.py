r"""Motors that lag: a first-order torque lag and a slew-rate limit between the action and the wheels (opt-in).

With :class:`Actuator` the input the plant receives during control period k is the motors' output
:math:`a_k` (in action units, the normalized action that the env scales by ``action_limits``), not the commanded
action :math:`c_k`:

.. math::

    \hat a_k = c_k + (a_{k-1} - c_k)\,e^{-\Delta t/T}, \qquad
    a_k = a_{k-1} + \operatorname{clip}\bigl(\hat a_k - a_{k-1},\, -\rho\,\Delta t,\, \rho\,\Delta t\bigr),

the exact sampling of :math:`T\dot a = c - a` over one period (the motors' current loop settles at the control
rate), then a slew-rate limit ρ (action units per second: ρ = 4 turns the full torque around in 0.5 s). The
command that enters is the one the control delay releases (the delay acts first), clipped to [−1, 1]; a_0 = 0 at
every reset. T = 0 and ρ = ∞ are today's envs bit for bit (tested). The output a_k is part of the plant's state
(the last two entries of ``info["state"]``); a controller never observes it.

Parameters: T is the electrical/mechanical time constant of the drive (small DC gear motors: 10–100 ms; a
velocity-controlled hobby servo or a heavily filtered torque loop: 0.1–0.3 s), ρ the current-slew limit of the
motor driver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pbc_envs import validation

__all__ = ["Actuator", "ACTUATOR_RANGES", "actuator_output"]

#: Accepted range and unit of each :class:`Actuator` field.
ACTUATOR_RANGES = {
    "time_constant": ((0.0, 1e3), "s"),
    "rate_limit": ((1e-6, math.inf), "action units per second"),
}


@dataclass(frozen=True)
class Actuator:
    """The wheel motors between the action and the plant (see the module docstring).

    Attributes:
        time_constant: T (s, ≥ 0) of the first-order torque lag; 0 applies the command at once.
        rate_limit: ρ (action units per second, > 0, ``inf`` for none): the largest change of the output per second.

    Raises:
        ValueError: A field out of its range (the message names ``Actuator.<field>``).
        TypeError: A field that is not a real number.
    """

    time_constant: float = 0.1
    rate_limit: float = math.inf

    def __post_init__(self) -> None:
        for name, ((low, high), unit) in ACTUATOR_RANGES.items():
            value = validation.real_number(getattr(self, name), f"Actuator.{name}", unit)
            if math.isnan(value) or not low <= value <= high or (math.isinf(value) and name != "rate_limit"):
                raise ValueError(f"Actuator.{name} must lie in [{low:g}, {high:g}] ({unit}), got {value!r}")
            object.__setattr__(self, name, value)

    def retention(self, dt: float) -> float:
        """e^{−dt/T}: the share of the previous output kept over one period (0 for T = 0)."""
        return math.exp(-dt / self.time_constant) if self.time_constant > 0.0 else 0.0


def actuator_output(previous: Any, command: Any, retention: Any, max_change: Any) -> Any:
    """a_k from a_{k−1} = ``previous`` and the command, element-wise; ``retention`` = e^{−Δt/T},
    ``max_change`` = ρ Δt. Exact at retention 0 and max_change ∞: the output is the command itself."""
    lagged = command + (previous - command) * retention
    change = lagged - previous
    # lagged minus the part of the change beyond the limit: exactly ``lagged`` whenever the limit does not bind
    return lagged - (change - np.minimum(np.maximum(change, -max_change), max_change))
