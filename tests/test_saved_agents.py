"""Saved agents: the registry of learner kinds (``agents.registry``), every kind of shipped agent loading through it
and through ``pbc-eval``'s entry point, and training states written under the flat ``agents/`` layout's module
paths loading through ``agents.legacy``."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
import types
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import legacy, registry  # noqa: E402
from agents.certified.damping import LearnedDampingAgent, LearnedDampingWrapper, VecLearnedDamping  # noqa: E402
from agents.certified.shaping import KIND as SHAPE_KIND  # noqa: E402
from agents.formation.followers import FollowerDampingVecEnv, FollowerResidualVecEnv  # noqa: E402
from agents.residual.agent import ResidualAgent  # noqa: E402
from agents.residual.envs import ResidualVecEnv, ResidualWrapper, ZeroPolicy  # noqa: E402
from agents.residual.features import ObservationNormalizer  # noqa: E402
from agents.residual.guard import SampledDataTerms  # noqa: E402
from agents.residual.memory import ActionHistory  # noqa: E402
from agents.saved import METADATA_NAME, read_metadata  # noqa: E402
from agents.scoring import no_harm_score  # noqa: E402
from agents.training import checkpoint  # noqa: E402
from agents.training.mixture import ConcatVecEnv  # noqa: E402
from agents.training.pbc_train import Args, build_model, make_training_env, make_vector_training_env  # noqa: E402
from agents.training.rewards import ResidualPenalty, VecResidualPenalty, VecRewardScale  # noqa: E402
from baselines import PBCStabilizer, PBCTracker  # noqa: E402
from baselines.learned_potential import ShapedPBC  # noqa: E402
from pbc_envs.scenarios import TASK_IDS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"

#: One shipped agent of each learner kind and algorithm: (its run folder under models/, its kind, the class it loads
#: as).
SHIPPED = [
    ("track/residual-ppo/s0", "residual", ResidualAgent),
    ("stabilize/pure-ppo/s0", "pure", ResidualAgent),
    ("track/pure-sac/s0", "pure", ResidualAgent),
    ("track/residual-sac/s0", "residual", ResidualAgent),
    ("stabilize/residual-sac-guarded/s0", "residual", ResidualAgent),
    ("track/damping-ppo/s0", "damping", LearnedDampingAgent),
]


def observations(task: str, count: int = 4) -> np.ndarray:
    env = gym.make(TASK_IDS[task])
    return np.stack([env.reset(seed=seed)[0] for seed in range(count)])


def test_the_package_registers_its_kinds_by_module():
    assert set(registry.kinds()) >= {"residual", "pure", "damping", SHAPE_KIND}


def test_every_shipped_kind_is_in_the_table():
    """Every kind of the agents with metadata under models/ has a row in :data:`SHIPPED` (the formation zips carry
    no metadata: the experiment that trained them loads them)."""
    kinds = {registry.kind_of(path) for path in MODELS.rglob("model.zip")}
    assert kinds - {None} == {kind for _, kind, _ in SHIPPED}
    for path in (MODELS / "formation-track").rglob("model.zip"):
        assert registry.kind_of(path) is None and read_metadata(path) == {}


@pytest.mark.parametrize(("run", "kind", "cls"), SHIPPED, ids=[run.split("/")[1] + ":" + k for run, k, _ in SHIPPED])
def test_a_shipped_agent_of_each_kind_loads(run, kind, cls):
    from pbc_eval.models import load_saved_policy, policy_observation_dim

    path = MODELS / run / "model.zip"
    metadata = read_metadata(path)
    assert registry.kind_of(path) == kind == metadata["mode"]
    agent = registry.load_agent(path)
    assert type(agent) is cls and agent.metadata["task"] == metadata["task"]
    law = {"PBCTracker": PBCTracker, "PBCStabilizer": PBCStabilizer, "ZeroPolicy": ZeroPolicy}[metadata["base_policy"]]
    assert type(agent.base_policy) is law
    if law is not ZeroPolicy:
        assert agent.base_policy.gains == law.preset("tuned")
    batch = observations(metadata["task"])
    actions = agent.predict(batch, deterministic=True)[0]
    assert actions.shape == (len(batch), 2) and np.all(np.abs(actions) <= 1.0)
    # pbc-eval --policy PATH: the same agent through the pbc_eval.policy_loaders entry point
    again = load_saved_policy(path)
    assert type(again) is cls and policy_observation_dim(again) == batch.shape[1]
    np.testing.assert_array_equal(again.predict(batch, deterministic=True)[0], actions)


def test_loading_a_kind_imports_only_its_module():
    path = MODELS / SHIPPED[0][0] / "model.zip"
    code = (
        "import sys; from agents.registry import load_agent; "
        f"load_agent({str(path)!r}); "
        "print(sorted(m for m in sys.modules if m.startswith(('agents.certified', 'agents.formation', "
        "'agents.training', 'agents.protocol', 'agents.zoo'))))"
    )
    printed = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert printed.stdout.strip() == "[]", printed.stdout


def _zip_with(path: Path, metadata: dict) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr(METADATA_NAME, json.dumps(metadata))
    return path


def test_a_registered_kind_loads_its_files(tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "_KINDS", dict(registry._KINDS))
    loaded = []

    def loader(path, metadata, env=None, device="cpu"):
        loaded.append((Path(path).name, metadata["mode"], env, device))
        return "an agent"

    registry.register_kind("custom", loader)
    path = _zip_with(tmp_path / "custom.zip", {"mode": "custom"})
    assert registry.kind_of(path) == "custom" and registry.kind_of(tmp_path / "custom") == "custom"
    assert registry.load_agent(tmp_path / "custom", device="cuda") == "an agent"  # .zip appended
    assert registry.load_if_agent(path) == "an agent"
    assert loaded == [("custom.zip", "custom", None, "cuda"), ("custom.zip", "custom", None, "cpu")]
    registry.register_kind("lazy", "tests_helpers_that_do_not_exist:load")
    with pytest.raises(ModuleNotFoundError):  # a string loader is imported when its kind is first loaded
        registry.load_agent(_zip_with(tmp_path / "lazy.zip", {"mode": "lazy"}))
    with pytest.raises(ValueError, match="module:function"):
        registry.register_kind("bad", "no_colon")
    with pytest.raises(TypeError):
        registry.register_kind("bad", 3)


def test_unknown_kinds_and_plain_files_are_not_agents(tmp_path):
    unknown = _zip_with(tmp_path / "unknown.zip", {"mode": "nobody"})
    with pytest.raises(ValueError, match=r"unknown kind 'nobody' \(registered: residual, pure, damping"):
        registry.load_agent(unknown)
    assert registry.load_if_agent(unknown) is None
    plain = tmp_path / "plain.zip"
    with zipfile.ZipFile(plain, "w") as archive:
        archive.writestr("data", "{}")
    assert registry.kind_of(plain) is None and registry.load_if_agent(plain) is None
    with pytest.raises(ValueError, match="algo must be one of"):  # as before: not a pbc-train agent
        registry.load_agent(plain)
    (tmp_path / "notes.json").write_text('["not", "a", "record"]')
    (tmp_path / "broken.zip").write_bytes(b"not a zip")
    assert registry.load_if_agent(tmp_path / "notes.json") is None
    assert registry.load_if_agent(tmp_path / "broken.zip") is None


def test_a_shape_file_loads_as_its_law(tmp_path):
    path = tmp_path / "shape.json"
    path.write_text(
        json.dumps({"kind": SHAPE_KIND, "task": "track", "base": "tuned", "hidden": 8, "theta": [0.0] * 56})
    )
    assert registry.kind_of(path) == SHAPE_KIND
    law = registry.load_if_agent(path)
    assert isinstance(law, ShapedPBC) and isinstance(registry.load_agent(path), ShapedPBC)


#: Module of the flat layout -> the classes and functions of a training state that it held.
FLAT = {
    "agents.residual_envs": [ResidualWrapper, ResidualVecEnv, ZeroPolicy],
    "agents.residual_memory": [ActionHistory],
    "agents.residual_features": [ObservationNormalizer],
    "agents.residual_guard": [SampledDataTerms],
    "agents.residual_agent": [ResidualAgent],
    "agents.residual": [ResidualWrapper, ResidualVecEnv, ZeroPolicy, ActionHistory, ObservationNormalizer],
    "agents.certified": [LearnedDampingWrapper, VecLearnedDamping, LearnedDampingAgent],
    "agents.mixture": [ConcatVecEnv],
    "agents.multi_agent": [FollowerResidualVecEnv, FollowerDampingVecEnv],
    "agents.train": [Args, make_training_env, ResidualPenalty, VecRewardScale, VecResidualPenalty, no_harm_score],
}


@pytest.mark.parametrize("module", sorted(FLAT))
def test_the_flat_layouts_names_map_to_their_modules_now(module):
    for obj in FLAT[module]:
        assert legacy.find_class(module, obj.__qualname__) is obj
    assert legacy.find_class("agents.residual.envs", "ResidualWrapper") is None  # a module of now: pickle's own
    for (old, name), (new, now) in legacy.RENAMED.items():
        assert legacy.find_class(old, name) is getattr(importlib.import_module(new), now)
    with pytest.raises(AttributeError, match="agents.train.nothing"):
        legacy.find_class("agents.train", "nothing")


def test_a_training_state_of_the_flat_layout_resumes(tmp_path, monkeypatch):
    """A training state pickled while its classes lived in the flat layout's modules (agents.residual_envs,
    agents.train, agents.mixture, agents.checkpoint, …) loads with the same env stack, now from the new modules."""
    args = Args(task="stabilize", algo="ppo", vector_env=True, n_envs=4, nominal_share=0.25, history=1,
                normalize_observation=True, n_steps=64, batch_size=64, residual_penalty=0.1, timesteps=256)  # fmt: skip
    env = make_vector_training_env(args)
    model = build_model(args, env)
    model.learn(64)  # one rollout and update: a state between two updates, as pbc-train writes it
    old_paths = {
        ResidualVecEnv: "agents.residual_envs",
        ActionHistory: "agents.residual_memory",
        ZeroPolicy: "agents.residual_envs",
        VecRewardScale: "agents.train",
        VecResidualPenalty: "agents.train",
        ConcatVecEnv: "agents.mixture",
        checkpoint._rebuild_wrapper: "agents.checkpoint",
    }
    with monkeypatch.context() as old:  # the flat layout: the classes in its modules, those modules importable
        for obj, module in old_paths.items():
            old.setattr(obj, "__module__", module)
            fake = sys.modules.get(module) or types.ModuleType(module)
            old.setitem(sys.modules, module, fake)
            setattr(fake, obj.__name__, obj)
        path = checkpoint.save_state(tmp_path, model, {"best": {"score": 1.0}})
    data = path.read_bytes()
    assert all(module.encode() in data for module in set(old_paths.values()))
    assert not any(module in sys.modules for module in set(old_paths.values()))
    loaded, progress = checkpoint.load_state(path)
    assert progress == {"best": {"score": 1.0}}
    stack, wrapper = [], loaded.get_env()
    while wrapper is not None:
        stack.append(type(wrapper))
        wrapper = getattr(wrapper, "venv", None)
    assert stack[2:6] == [VecResidualPenalty, ResidualVecEnv, VecRewardScale, ConcatVecEnv]
    residual = loaded.get_env().venv.venv.venv
    assert type(residual._memory) is ActionHistory and residual.__class__.__module__ == "agents.residual.envs"
    loaded.learn(64)  # it trains on
