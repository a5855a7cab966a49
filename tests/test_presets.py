"""Gain presets ("paper", "tuned"), the Optuna search that writes them, and the batched evaluation they use."""

import json
import sys
from pathlib import Path

import forked
import gymnasium as gym
import numpy as np
import pytest

import pbc_envs  # noqa: F401 - registers the envs
from baselines import PBCFormation, PBCStabilizer, PBCTracker, StabilizerGains, TrackerGains
from baselines.policy import PRESETS_FILE, load_presets
from pbc_envs import formation_v0
from pbc_envs.scenarios import scenario_kwargs
from pbc_eval.harness import evaluate, evaluate_batch, scenario_set

ROOT = Path(__file__).resolve().parents[1]

TEST_SEEDS = [s.seed for s in scenario_set("track", 8, seed=0, include_paper=False)]


def test_paper_preset_is_the_default_and_tuned_reads_the_presets_file():
    env = gym.make("pbc_envs/DiffDriveTrack-v2")
    assert PBCTracker.for_env(env).gains == PBCTracker.for_env(env, "paper").gains == TrackerGains()
    stored = load_presets()["tracker"]["gains"]
    tuned = PBCTracker.for_env(env, "tuned").gains
    assert tuned.position_weight == stored["position_weight"] and tuned.damping_gain == tuple(stored["damping_gain"])
    stabilize = gym.make("pbc_envs/DiffDriveStabilize-v2")
    assert PBCStabilizer.for_env(stabilize, "tuned").gains == StabilizerGains(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in load_presets()["stabilizer"]["gains"].items()}
    )
    with pytest.raises(ValueError, match="gains must be a gains instance or one of"):
        PBCTracker.for_env(env, "tunned")


def test_presets_record_how_they_were_found():
    for law in ("tracker", "stabilizer", "formation_stabilizer"):
        entry = load_presets()[law]
        assert entry["search"]["library"].startswith("optuna")
        assert entry["search"]["selection_seed"] == 2000
        assert entry["objective"] <= entry["paper_objective"]  # the paper's gains are the study's first trial


@pytest.mark.parametrize("task,law", [("track", PBCTracker), ("stabilize", PBCStabilizer)])
def test_tuned_beats_paper_on_the_test_starts(task, law):
    seeds = [s.seed for s in scenario_set(task, 8, seed=0, include_paper=False)]
    paper = evaluate_batch(lambda env: law.for_env(env, "paper"), task, seeds)
    tuned = evaluate_batch(lambda env: law.for_env(env, "tuned"), task, seeds)
    assert not tuned["failed"].any()
    # measured on these 8 starts (paper → tuned): track RMSE 1.08 → 0.146 m, final 0.256 → 0.0003 m;
    # stabilize RMSE 1.21 → 0.76 m, final 0.83 → 0.44 m, final heading 0.77 → 0.55 rad
    ratios = {"track": (0.2, 0.01, 0.1), "stabilize": (0.7, 0.6, 0.8)}[task]
    for key, ratio in zip(("rmse_position", "final_position_error", "final_heading_error"), ratios, strict=True):
        assert tuned[key].mean() < ratio * paper[key].mean(), key
    assert tuned["saturation_fraction"].mean() < 0.005


@pytest.mark.long
def test_tuned_formation_followers_stop_the_error_growth():
    env = formation_v0.parallel_env(mode="stabilize")
    finals = {}
    for preset in ("paper", "tuned"):
        policy = PBCFormation.for_env(env, gains=preset)
        errors = []
        for seed in range(4):
            observations, _ = env.reset(seed=seed)
            while env.agents:
                observations, *_ = env.step(policy.act(observations))
            errors.append(env.formation_errors().mean())
        finals[preset] = np.mean(errors)
    assert finals["tuned"] < 0.5 * finals["paper"], finals


def test_batched_evaluation_equals_the_harness():
    scenarios = scenario_set("track", 3, seed=0, include_paper=False)
    kwargs = scenario_kwargs("track", "combined")  # noise, delay and randomization: every draw must line up
    records = evaluate("pbc", "track", scenarios=scenarios, env_kwargs=kwargs).records
    batch = evaluate_batch("pbc", "track", [s.seed for s in scenarios], kwargs)
    for name in ("rmse_position", "rmse_heading", "final_position_error", "episode_return", "saturation_fraction"):
        np.testing.assert_allclose(batch[name], [getattr(r, name) for r in records], rtol=1e-12, atol=1e-12)


@pytest.mark.long
def test_the_search_script_runs_and_reproduces(tmp_path):
    """The search, then the same command again (a resume: the study database keeps its two trials) gives the same
    gains. The database is in tmp_path: the default, results/tune_gains/optuna.db, is shared by every run in the
    checkout, so a second session (or an earlier code version's study) would be resumed instead."""
    out = tmp_path / "presets.json"
    command = [sys.executable, "experiments/tune_gains.py", "--laws", "tracker", "--trials", "2", "--starts", "2"]
    command += ["--out", str(out), "--storage", str(tmp_path / "optuna.db")]
    forked.run(command, cwd=ROOT, check=True, timeout=300)
    first = json.loads(out.read_text())["tracker"]
    forked.run(command, cwd=ROOT, check=True, timeout=300)
    assert json.loads(out.read_text())["tracker"]["gains"] == first["gains"]
    assert first["paper_objective"] == pytest.approx(
        evaluate_batch("pbc", "track", [s.seed for s in scenario_set("track", 2, seed=2000, include_paper=False)])[
            "rmse_position"
        ].mean(),
        abs=1e-5,
    )
    assert PRESETS_FILE.exists()
