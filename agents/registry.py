"""The saved-agent registry: each learner kind registers the loader of its files, and one front door loads any
saved agent by the kind the file names, importing only that kind's module.

A saved file names its kind: a zip (:mod:`agents.saved`) by its metadata's ``mode`` (``residual``, ``pure``,
``damping``; a zip without one is ``pure``: a plain SB3 model saved with its metadata), a JSON record by its
``kind`` (``pbc-envs learned potential``, the shape file of ``pbc-train --mode shaping``). A loader is
``loader(path, metadata, env=None, device="cpu") -> agent`` (``metadata``: the zip's metadata or the JSON record),
or the ``"module:function"`` string of one, imported when a file of that kind is first loaded, as
``gymnasium.register`` does for envs. This package registers its own kinds in ``agents/__init__.py``; another
package registers its kinds with :func:`register_kind` the same way.

:func:`load_agent` is the front door (what ``pbc-train`` and the comparison save, ``pbc-eval --policy PATH``
loads); :func:`load_if_agent` is the ``pbc_eval.policy_loaders`` entry point (``pyproject.toml``).
"""

from __future__ import annotations

import importlib
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.saved import check_env_version, read_metadata

__all__ = ["Loader", "register_kind", "kinds", "kind_of", "load_agent", "load_if_agent"]

#: ``loader(path, metadata, env=None, device="cpu") -> agent``, or its ``"module:function"``.
Loader = Callable[..., Any] | str
#: The kind a zip without a ``mode`` in its metadata is (a plain SB3 model saved with metadata).
DEFAULT_ZIP_KIND = "pure"
_KINDS: dict[str, Loader] = {}


def register_kind(name: str, loader: Loader) -> None:
    """Register the loader of the saved files of kind ``name`` (replacing an earlier one of that name)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a kind needs a non-empty name, got {name!r}")
    if isinstance(loader, str) and ":" not in loader:
        raise ValueError(f"a loader string is 'module:function', got {loader!r}")
    if not isinstance(loader, str) and not callable(loader):
        raise TypeError(f"a loader is a callable or a 'module:function' string, got {type(loader).__name__}")
    _KINDS[name] = loader


def kinds() -> tuple[str, ...]:
    """The registered kinds, in registration order."""
    return tuple(_KINDS)


def _resolve(name: str) -> Callable[..., Any]:
    loader = _KINDS[name]
    if isinstance(loader, str):
        module, function = loader.split(":", 1)
        loader = getattr(importlib.import_module(module), function)
        _KINDS[name] = loader
    return loader


def _zip_path(path: str | Path) -> Path:
    path = Path(path)
    if not path.exists() and path.with_suffix(path.suffix + ".zip").exists():
        return path.with_suffix(path.suffix + ".zip")
    return path


def _json_record(path: Path) -> dict[str, Any]:
    record = json.loads(path.read_text())
    if not isinstance(record, dict):
        raise ValueError(f"{path} is not a saved agent (a JSON record with a 'kind')")
    return record


def kind_of(path: str | Path) -> str | None:
    """The kind a saved file names (None: no agent metadata, or not a readable zip or JSON record)."""
    path = _zip_path(path)
    try:
        if path.suffix == ".json":
            kind = _json_record(path).get("kind")
            return kind if isinstance(kind, str) else None
        metadata = read_metadata(path)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None
    return str(metadata.get("mode", DEFAULT_ZIP_KIND)) if metadata else None


def load_agent(path: str | Path, env: Any = None, device: str = "cpu") -> Any:
    """Load a saved agent with the loader of its kind: an object with SB3's ``predict`` on raw env observations.

    Zips (``.zip`` appended if missing) first have their env record checked (:func:`agents.saved.check_env_version`);
    ``env`` lets a kind rebuild its base law for that env (``for_env``), ``device`` is the torch device.

    Raises:
        ValueError: Not a saved agent (a zip without ``algo`` in its metadata: not one of the SB3 algorithms), or a
            kind nobody registered.
    """
    path = _zip_path(path)
    if path.suffix == ".json":
        metadata = _json_record(path)
        kind = metadata.get("kind")
    else:
        metadata = read_metadata(path)
        check_env_version(metadata, path)
        kind = metadata.get("mode", DEFAULT_ZIP_KIND)
    if kind not in _KINDS:
        raise ValueError(f"{path}: saved agent of unknown kind {kind!r} (registered: {', '.join(_KINDS)})")
    return _resolve(kind)(path, metadata, env=env, device=device)


def load_if_agent(path: Path) -> Any:
    """The ``pbc_eval.policy_loaders`` entry point: :func:`load_agent` for a file of a registered kind, else None
    (a plain SB3 zip is left to the evaluation package's own loader)."""
    kind = kind_of(path)
    return load_agent(path) if kind in _KINDS else None
