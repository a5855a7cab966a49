"""Old pickles keep loading: where the modules of the flat ``agents/`` layout went.

A pickle names every class and function it holds by its module; the training states of ``pbc-train``
(:mod:`agents.training.checkpoint`) hold a whole SB3 model with its env stack (``ResidualVecEnv``,
``VecRewardScale``, ``ConcatVecEnv``, …, and the run's ``Args``), so a state written before the subpackages names
``agents.residual_envs.ResidualVecEnv``, ``agents.train.VecRewardScale``, and so on. :class:`Unpickler` reads such a
file: a name of a module in :data:`MOVED` is looked up in the modules that hold that module's names now, in order.
(The shipped agents are SB3 zips, whose pickled entries name only SB3 and PyTorch classes: they need no mapping.)
"""

from __future__ import annotations

import importlib
import pickle
from typing import IO, Any

__all__ = ["MOVED", "RENAMED", "find_class", "Unpickler", "load"]

#: A module of the flat layout -> the modules that hold its names now (the first that has the name is used).
MOVED: dict[str, tuple[str, ...]] = {
    # agents/residual.py held all of the residual learner before it was split into the residual_* modules
    "agents.residual": (
        "agents.residual.envs",
        "agents.residual.agent",
        "agents.residual.features",
        "agents.residual.guard",
        "agents.residual.memory",
        "agents.residual.training",
        "agents.saved",
        "agents.registry",
    ),
    "agents.residual_agent": ("agents.residual.agent", "agents.saved", "agents.registry"),
    "agents.residual_envs": ("agents.residual.envs",),
    "agents.residual_features": ("agents.residual.features",),
    "agents.residual_guard": ("agents.residual.guard",),
    "agents.residual_memory": ("agents.residual.memory",),
    "agents.residual_training": ("agents.residual.training", "agents.saved"),
    "agents.certified": ("agents.certified.damping",),
    "agents.shaping": ("agents.certified.shaping",),
    "agents.multi_agent": ("agents.formation.followers",),
    "agents.train": ("agents.training.pbc_train", "agents.training.rewards", "agents.scoring"),
    "agents.checkpoint": ("agents.training.checkpoint",),
    "agents.mixture": ("agents.training.mixture",),
    "agents.arguments": ("agents.training.arguments",),
    "agents.compare": ("agents.protocol.compare",),
    "agents.grid": ("agents.protocol.grid", "agents.scoring"),
    "agents.statistics": ("agents.protocol.statistics",),
    "agents.sweep": ("agents.protocol.sweep",),
}
#: Functions that also changed their name (the private helpers other modules used, now public), and the one that
#: the registry replaced: (module of the flat layout, name) -> (module now, name now).
RENAMED: dict[tuple[str, str], tuple[str, str]] = {
    ("agents.residual_agent", "_gains_dict"): ("agents.saved", "gains_record"),
    ("agents.residual_agent", "_params_dict"): ("agents.saved", "params_record"),
    ("agents.residual_agent", "_base_from_metadata"): ("agents.saved", "base_from_metadata"),
    ("agents.residual_features", "_check_features"): ("agents.residual.features", "check_features"),
    ("agents.residual_features", "_unbounded_extra"): ("agents.residual.features", "unbounded_extra"),
    ("agents.residual_features", "_learner_space"): ("agents.residual.features", "learner_space"),
    ("agents.residual_guard", "_check_scale"): ("agents.residual.guard", "check_scale"),
    ("agents.residual_guard", "_check_guard"): ("agents.residual.guard", "check_guard"),
    ("agents.residual_memory", "_check_history"): ("agents.residual.memory", "check_history"),
    ("agents.residual_training", "_algorithms"): ("agents.saved", "algorithms"),
    ("agents.shaping", "load_if_shape"): ("agents.registry", "load_if_agent"),
}


def find_class(module: str, name: str) -> Any:
    """The object a pickle names ``module.name``, for a module of :data:`MOVED` from the module that holds it now;
    ``None`` for any other module (then pickle's own lookup applies)."""
    if module not in MOVED:
        return None
    if (module, name) in RENAMED:
        successor, name = RENAMED[module, name]
        return getattr(importlib.import_module(successor), name)
    head = name.split(".")[0]
    for successor in MOVED[module]:
        found = importlib.import_module(successor)
        if hasattr(found, head):
            for part in name.split("."):
                found = getattr(found, part)
            return found
    raise AttributeError(f"{module}.{name} (a pickle of the flat agents/ layout) is in none of {MOVED[module]}")


class Unpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that maps the flat layout's modules (:func:`find_class`)."""

    def find_class(self, module: str, name: str) -> Any:
        moved = find_class(module, name)
        return super().find_class(module, name) if moved is None else moved


def load(file: IO[bytes]) -> Any:
    """``pickle.load`` for a file that may name the flat layout's modules."""
    return Unpickler(file).load()
