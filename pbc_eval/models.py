"""Loading saved agents for evaluation: plain stable-baselines3 zips, and richer agents through loaders that the
packages defining them register (the evaluation package does not import them).

A loader is a callable ``path -> policy or None`` (None: not its kind of file). ``agents`` registers the one of
its saved agents (every learner kind of its registry) through the ``pbc_eval.policy_loaders`` entry point
(``pyproject.toml``), so :func:`load_saved_policy` finds it whenever that package is installed, and
:func:`register_loader` adds one at run time.

A policy may also be a name ``SCHEME:NAME`` that a package resolves (:func:`load_named_policy`): the
``pbc_eval.policy_names`` entry point named ``SCHEME`` is a callable ``NAME -> NamedPolicy`` (``agents`` registers
``pretrained``: ``pretrained:<task>/<agent>/<seed>``, the shipped agents of :mod:`agents.pretrained`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

__all__ = [
    "NamedPolicy",
    "register_loader",
    "register_name_resolver",
    "load_named_policy",
    "load_saved_policy",
    "load_sb3_model",
    "detect_sb3_algorithm",
    "policy_observation_dim",
]

#: Entry-point group of the saved-agent loaders.
LOADER_GROUP = "pbc_eval.policy_loaders"
#: Entry-point group of the policy-name resolvers (entry point name = the scheme before the colon).
NAME_GROUP = "pbc_eval.policy_names"
#: The zip entry that marks a ``pbc-train`` agent (its base controller, scale, input features, normalizer).
AGENT_METADATA = "pbc_agent.json"
_LOADERS: list[Callable[[Path], Any]] = []
_RESOLVERS: dict[str, Callable[[str], Any]] = {}


def register_loader(loader: Callable[[Path], Any]) -> None:
    """Add a loader ``path -> policy or None``, tried before the plain SB3 one (once per callable)."""
    if loader not in _LOADERS:
        _LOADERS.append(loader)


def _loaders() -> list[Callable[[Path], Any]]:
    for entry in entry_points(group=LOADER_GROUP):
        try:
            register_loader(entry.load())
        except ImportError:  # the providing package's own dependencies are missing: not a loader here
            continue
    return _LOADERS


@dataclass(frozen=True)
class NamedPolicy:
    """A policy a name resolves to: the loaded ``policy``, the ``task`` it was trained for and a display ``name``."""

    policy: Any
    task: str
    name: str


def register_name_resolver(scheme: str, resolver: Callable[[str], NamedPolicy]) -> None:
    """Resolve the policy names ``<scheme>:NAME`` by ``resolver(NAME)`` (what a ``pbc_eval.policy_names`` entry point
    called ``scheme`` does; replaces an earlier one of that scheme)."""
    _RESOLVERS[scheme] = resolver


def load_named_policy(spec: str) -> NamedPolicy | None:
    """The policy of ``SCHEME:NAME`` by the ``pbc_eval.policy_names`` entry point called ``SCHEME`` (None: no such
    scheme, or an existing file's path).

    Raises:
        ValueError: The resolver's (an unknown name; its message names the allowed ones).
    """
    scheme, colon, name = str(spec).partition(":")
    if not colon or Path(str(spec)).exists():
        return None
    if scheme not in _RESOLVERS:
        for entry in entry_points(group=NAME_GROUP):
            if entry.name == scheme:
                try:
                    register_name_resolver(scheme, entry.load())
                except ImportError:  # the providing package's own dependencies are missing
                    return None
    resolver = _RESOLVERS.get(scheme)
    return None if resolver is None else resolver(name)


def load_saved_policy(spec: str | Path):
    """Load a saved agent: whatever a registered loader recognizes (``pbc-train`` agents), else a plain SB3 model
    (:func:`load_sb3_model`). ``spec`` is ``PATH`` or ``ALGO:PATH``.

    Raises:
        ValueError: Missing file, not a model, or an unknown algorithm.
    """
    path = Path(str(spec))
    if path.is_file():
        for loader in _loaders():
            policy = loader(path)
            if policy is not None:
                return policy
    return load_sb3_model(spec)


def policy_observation_dim(policy: Any) -> int | None:
    """Length of the env observation a loaded policy expects: its ``env_observation_dim`` if it states one (a
    residual agent's learner also sees the base action and its extra features), else its observation space's."""
    stated = getattr(policy, "env_observation_dim", None)
    if stated is not None:
        return int(stated)
    space = getattr(policy, "observation_space", None)
    if space is not None and space.shape:
        return int(space.shape[0])
    return None


def detect_sb3_algorithm(path: str | Path) -> str:
    """Name of the SB3 (or sb3-contrib) algorithm class that saved the model zip at ``path``, e.g. ``"SAC"``.

    Read from the zip's ``data`` entry: the policy class module (``stable_baselines3.<algo>.policies``) names
    the algorithm; the shared on-policy ``ActorCriticPolicy`` is PPO if ``clip_range`` is saved, else A2C.

    Raises:
        ValueError: The file is not an SB3 model zip or its algorithm cannot be told.
    """
    import json
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise ValueError(f"{path} is not a stable-baselines3 model zip ({error})") from error
    module = str(data.get("policy_class", {}).get("__module__", ""))
    parts = module.split(".")
    if len(parts) >= 3 and parts[0] in ("stable_baselines3", "sb3_contrib") and parts[1] != "common":
        return parts[1]
    if module.startswith("stable_baselines3.common") or module.startswith("sb3_contrib.common"):
        return "ppo" if "clip_range" in data else "a2c"
    raise ValueError(f"cannot tell the algorithm of {path} (policy module {module!r}); pass it as ALGO:PATH")


def load_sb3_model(spec: str | Path):
    """Load a saved SB3 model from ``PATH`` or ``ALGO:PATH`` (e.g. ``sac:runs/model.zip``) on the CPU.

    Raises:
        ValueError: Missing file, not a model, or an unknown algorithm (the message says which).
    """
    text = str(spec)
    algorithm = None
    if ":" in text and not Path(text).exists():
        algorithm, text = text.split(":", 1)
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"model file not found: {path}")
    algorithm = (algorithm or detect_sb3_algorithm(path)).lower()
    import zipfile

    with zipfile.ZipFile(path) as archive:
        if AGENT_METADATA in archive.namelist():  # loaded bare, it would lose its base controller and input
            raise ValueError(
                f"{path} is a pbc-train agent, but no loader for it is installed: pip install 'pbc-envs[train]'"
            )
    try:
        import stable_baselines3
    except ImportError:
        raise ValueError(f"loading {path} needs stable-baselines3: pip install 'pbc-envs[train]'") from None

    modules = [stable_baselines3]
    try:
        import sb3_contrib

        modules.append(sb3_contrib)
    except ImportError:
        pass
    for module in modules:
        for name in getattr(module, "__all__", dir(module)):
            if name.lower() == algorithm:
                return getattr(module, name).load(path, device="cpu")
    raise ValueError(f"unknown stable-baselines3 algorithm {algorithm!r} for {path}")
