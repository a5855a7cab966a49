"""Training that loses nothing: atomic files, resumable training states and the logs cut back to them.

A *training state* (``<run>/checkpoints/state_<step>.pkl``) is everything a ``pbc-train`` run needs to go on
as if it had not stopped: the whole SB3 model (policy, optimizer, the step counter, the off-policy replay
buffer, the last observation) with its training env stack (the native vector env's robots mid-episode and
their generators, the learner memory, VecNormalize's statistics, VecMonitor's episode sums), the global random
generators (torch, NumPy, Python), and the run's own progress (best-so-far selection, the base's validation
RMSE, wall time so far). It is written at rollout boundaries (the learner between two updates), through a
temporary file and a rename, so a kill leaves either the previous state or the new one, never half of one.

:func:`resume_point` finds the newest state that loads (a corrupt one is reported and the previous one used);
:func:`truncate_csv` and :func:`truncate_tensorboard` cut the run's logs back to that state's step, so the
resumed run appends to them without duplicated or missing steps. A state written before the subpackages of
``agents/`` names its classes by their old modules; it loads through :mod:`agents.legacy`.
"""

from __future__ import annotations

import csv
import inspect
import io
import os
import random
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from agents.legacy import load as load_pickle
from pbc_eval.files import atomic_write_bytes, atomic_write_text

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "STATE_PATTERN",
    "state_path",
    "save_state",
    "load_state",
    "resume_point",
    "truncate_csv",
    "truncate_tensorboard",
    "CorruptCheckpoint",
]

#: File name of a training state: ``state_<env step>.pkl``.
STATE_PATTERN = re.compile(r"^state_(\d+)\.pkl$")
#: Training states kept per run (the newest ones): a corrupt newest state falls back to the one before.
KEEP_STATES = 2
_FORMAT = 1


class CorruptCheckpoint(RuntimeError):
    """A training state that cannot be read back."""


def state_path(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"state_{int(step)}.pkl"


def _states(run_dir: Path) -> list[tuple[int, Path]]:
    folder = Path(run_dir) / "checkpoints"
    found = [(int(m.group(1)), p) for p in folder.glob("state_*.pkl") if (m := STATE_PATTERN.match(p.name))]
    return sorted(found, reverse=True)


def _rebuild_wrapper(cls: type, state: dict[str, Any]) -> Any:
    wrapper = cls.__new__(cls)
    wrapper.__dict__.update(state)
    wrapper.class_attributes = dict(inspect.getmembers(cls))
    return wrapper


def _state_pickler():
    import cloudpickle
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    class StatePickler(cloudpickle.Pickler):
        """cloudpickle, with SB3's env wrappers rebuilt from their state: their cached class members
        (``class_attributes``: ABC internals) do not pickle, and their ``__getattr__`` recurses on an instance
        that pickle has created but not filled yet."""

        def reducer_override(self, obj: Any) -> Any:
            if isinstance(obj, VecEnvWrapper) and not isinstance(obj, VecNormalize):
                return _rebuild_wrapper, (type(obj), {k: v for k, v in vars(obj).items() if k != "class_attributes"})
            return super().reducer_override(obj)

    return StatePickler


def save_state(run_dir: Path, model: Any, progress: dict[str, Any]) -> Path:
    """Write the training state of ``model`` at its current step (atomically) and drop all but the newest
    :data:`KEEP_STATES` states. The model's logger (open files) is left out; SB3 makes a new one on resume."""
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    # VecNormalize pickles without the env it wraps (and resets its return accumulator in set_venv): keep both
    normalizers, wrapper = [], model.get_env()
    while wrapper is not None:
        if isinstance(wrapper, VecNormalize):
            normalizers.append((wrapper.venv, wrapper.returns.copy()))
        wrapper = getattr(wrapper, "venv", None)
    logger, model._logger = model._logger, None
    try:
        payload = {
            "format": _FORMAT,
            "model": model,
            "normalizers": normalizers,
            "progress": progress,
            "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},  # noqa: NPY002
        }
        buffer = io.BytesIO()
        _state_pickler()(buffer).dump(payload)
        data = buffer.getvalue()
    finally:
        model._logger = logger
    path = atomic_write_bytes(state_path(run_dir, model.num_timesteps), data)
    for _, old in _states(run_dir)[KEEP_STATES:]:
        old.unlink(missing_ok=True)
    return path


def load_state(path: Path, device: str = "cpu") -> tuple[Any, dict[str, Any]]:
    """Read a training state: restores the global generators, returns ``(model, progress)``; raises
    :class:`CorruptCheckpoint` naming the file if it cannot be read."""
    import torch

    try:
        with open(path, "rb") as f:
            payload = load_pickle(f)
        if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
            raise ValueError("not a pbc-train training state")
        model, progress, rng = payload["model"], payload["progress"], payload["rng"]
        wrapper, normalizers = model.get_env(), list(payload["normalizers"])
        while wrapper is not None:
            if vars(wrapper).get("venv") is None and normalizers:  # a VecNormalize, unpickled without its env
                venv, returns = normalizers.pop(0)
                wrapper.set_venv(venv)
                wrapper.returns = returns
            wrapper = vars(wrapper).get("venv")
    except Exception as error:  # any unpickling failure means the file is unusable
        raise CorruptCheckpoint(f"{path}: unreadable training state ({type(error).__name__}: {error})") from None
    torch.set_rng_state(rng["torch"])
    np.random.set_state(rng["numpy"])  # noqa: NPY002 - SB3 shuffles minibatches with np.random
    random.setstate(rng["python"])
    return model, progress


def resume_point(run_dir: Path) -> tuple[Any, dict[str, Any], Path]:
    """The newest training state of ``run_dir`` that loads: ``(model, progress, path)``. A corrupt state is
    reported on stderr and the previous one tried; raises ``FileNotFoundError`` if none is usable."""
    states = _states(run_dir)
    for _, path in states:
        try:
            model, progress = load_state(path)
        except CorruptCheckpoint as error:
            print(f"pbc-train: {error}; trying the previous checkpoint", file=sys.stderr)
            continue
        return model, progress, path
    what = "no usable training state" if states else "no training state"
    raise FileNotFoundError(f"{run_dir}: {what} in checkpoints/ (train with --checkpoint-every to resume)")


def truncate_csv(path: Path, step: int) -> int:
    """Keep the header and the rows of ``path`` whose ``step`` column is ≤ ``step`` (a torn last line is
    dropped); returns the rows kept."""
    path = Path(path)
    if not path.exists():
        return 0
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header, kept = rows[0], []
    for row in rows[1:]:
        if len(row) != len(header):
            continue
        try:
            if int(float(row[0])) <= step:
                kept.append(row)
        except ValueError:
            continue
    buffer = io.StringIO()
    csv.writer(buffer).writerows([header, *kept])
    atomic_write_text(path, buffer.getvalue())
    return len(kept)


def truncate_tensorboard(folder: Path, step: int) -> int:
    """Rewrite every TensorBoard event file under ``folder`` without the events after ``step``; returns the
    events dropped. SB3 then appends to the same run folder (``reset_num_timesteps=False``)."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.summary.writer.event_file_writer import EventFileWriter

    dropped = 0
    for events in sorted(Path(folder).rglob("events.out.tfevents.*")):
        kept, total = [], 0
        try:
            for event in EventFileLoader(str(events)).Load():
                total += 1
                if event.step <= step and not event.HasField("file_version"):
                    kept.append(event)
        except Exception:  # a torn last record (the run was killed while writing): keep what read
            pass
        dropped += total - len(kept)
        with tempfile.TemporaryDirectory(dir=events.parent) as scratch:
            writer = EventFileWriter(scratch)
            for event in kept:
                writer.add_event(event)
            writer.close()
            (written,) = Path(scratch).glob("events.out.tfevents.*")
            os.replace(written, events)
    return dropped
