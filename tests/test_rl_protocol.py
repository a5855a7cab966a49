"""The RL comparison's protocol pieces: rliable statistics, out-of-distribution scenarios, the nominal share of
training robots, no-harm selection, the tuned pure-RL settings and the formation followers' memory."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

pytest.importorskip("stable_baselines3")
pytest.importorskip("rliable")

from rliable import metrics  # noqa: E402

from agents.protocol import statistics  # noqa: E402
from agents.scoring import NO_HARM_WEIGHT, no_harm_score  # noqa: E402
from pbc_envs import scenarios  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def test_iqm_is_the_interquartile_mean_and_its_interval_contains_it():
    rng = np.random.default_rng(0)
    scores = rng.lognormal(-1.5, 0.4, size=(5, 100))
    result = statistics.iqm_interval(scores)
    assert result["iqm"] == pytest.approx(stats.trim_mean(scores.ravel(), 0.25))
    assert result["low"] < result["iqm"] < result["high"]
    assert statistics.iqm_interval(scores) == result  # seeded: reproducible tables


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6), st.integers(1, 40), st.integers(0, 2**32 - 1), st.booleans())
def test_the_interquartile_mean_is_rliables_bit_for_bit(runs, starts, seed, ties):
    """The tables' IQM is rliable's aggregate_iqm exactly (same float), on any shape, with or without ties."""
    rng = np.random.default_rng(seed)
    scores = rng.lognormal(-1.5, 0.8, size=(runs, starts))
    if ties:
        scores = np.round(scores, 1)
    assert statistics.interquartile_mean(scores) == float(metrics.aggregate_iqm(scores))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.integers(1, 30), st.integers(0, 2**32 - 1), st.booleans())
def test_the_probability_of_improvement_is_rliables_bit_for_bit(runs_x, runs_y, starts, seed, ties):
    rng = np.random.default_rng(seed)
    x, y = rng.lognormal(size=(runs_x, starts)), rng.lognormal(size=(runs_y, starts))
    if ties:
        x, y = np.round(x, 0), np.round(y, 0)
        y[:, ::3] = x[: min(runs_x, runs_y), ::3][0]  # some identical columns
    assert statistics.probability_of_improvement(x, y) == float(metrics.probability_of_improvement(x, y))


def test_change_probability_and_worst_seed_against_a_known_improvement():
    rng = np.random.default_rng(1)
    base = rng.uniform(0.1, 0.3, size=(1, 100))
    agent = base * np.linspace(0.6, 0.8, 5)[:, None]  # every seed better on every start, worst seed −20 %
    change = statistics.change_interval(agent, base)
    assert change["high"] < 0 and change["low"] < change["change"] < change["high"]
    assert change["change"] == pytest.approx(
        stats.trim_mean(agent.ravel(), 0.25) / stats.trim_mean(base.ravel(), 0.25) - 1
    )
    assert statistics.improvement_probability(agent, base)["p"] == pytest.approx(1.0)
    assert statistics.improvement_probability(base, base)["p"] == pytest.approx(0.5)
    assert statistics.worst_seed_change(agent, base) == pytest.approx(-0.2)
    with pytest.raises(ValueError, match="finite"):
        statistics.iqm_interval(np.array([[np.nan, 1.0]]))


def test_no_harm_score_keeps_the_base_unless_no_validation_suite_gets_worse():
    base = {"randomized": 0.2, "nominal": 0.1}
    assert no_harm_score(base, base) == pytest.approx(1.0)
    better_everywhere = {"randomized": 0.16, "nominal": 0.099}
    assert no_harm_score(better_everywhere, base) < 1.0
    worse_at_nominal = {"randomized": 0.12, "nominal": 0.105}  # −40 % and +5 %: the base wins
    assert no_harm_score(worse_at_nominal, base) == pytest.approx((0.6 + 1.05) / 2 + NO_HARM_WEIGHT * 0.05)
    assert no_harm_score(worse_at_nominal, base) > 1.0


@pytest.mark.parametrize("name", scenarios.OUT_OF_DISTRIBUTION)
def test_out_of_distribution_scenarios_lie_outside_the_training_ranges(name):
    training = scenarios.TRAINING_RANDOMIZATION
    for task in ("track", "stabilize"):
        kwargs = scenarios.scenario_kwargs(task, name)
        params, nominal = kwargs["params"], kwargs["nominal_params"]
        factors = {field: getattr(params, field) / getattr(nominal, field) for field in ("m", "I", "J", "d")}
        outside = [f for f in ("m", "I", "J") if not training[f][0] <= factors[f] <= training[f][1]]
        outside += ["d"] if factors["d"] != 1.0 else []  # d is never randomized
        damping = np.asarray(kwargs.get("damping", 0.0)) / np.asarray(scenarios.DAMPING)
        outside += ["damping"] if np.any(damping > training["damping"][1]) else []
        outside += ["delay"] if kwargs.get("control_delay", 0) > scenarios.TRAINING_DELAY[1] else []
        assert outside, (name, factors)
        scenarios.make_env(task, name).reset(seed=0)


def test_nominal_share_puts_nominal_robots_beside_the_training_scenarios():
    from agents.training.pbc_train import Args, make_vector_training_env

    args = Args(task="track", mode="pure", scenario="randomized", vector_env=True, n_envs=8, nominal_share=0.25)
    env = make_vector_training_env(args)
    concat = env
    while not hasattr(concat, "parts"):
        concat = concat.venv
    first, second = concat.parts
    assert (first.num_envs, second.num_envs) == (6, 2)
    assert first.env.unwrapped.task.config.randomization and not second.env.unwrapped.task.config.randomization
    observations = env.reset()
    assert observations.shape == (8, 20)
    observations, rewards, dones, infos = env.step(np.zeros((8, 2), np.float32))
    assert observations.shape == (8, 20) and rewards.shape == (8,) and len(infos) == 8


@pytest.mark.parametrize(("agent", "shipped"), [("pure", "pure-ppo"), ("pure-sac", "pure-sac")])
def test_the_pure_agents_settings_are_the_optuna_searchs_best_trial(agent, shipped):
    """The comparison's pbc-train command of each pure agent has the fixed settings and the best trial's values
    of its search (``models/tuning/<task>/<pure-ppo or pure-sac>/best.json``)."""
    from agents.protocol.compare import Args, training_command
    from agents.training.pbc_train import parse_args

    for task in ("track", "stabilize"):
        best = json.loads((ROOT / "models" / "tuning" / task / shipped / "best.json").read_text())
        args = parse_args(training_command(Args(runs=Path("/nonexistent-folder")), task, agent, 0)[3:])
        for name, value in {**best["fixed"], **best["pbc_train"]}.items():
            assert getattr(args, name) == (tuple(value) if isinstance(value, list) else value), (task, name)


def test_formation_followers_get_the_learner_memory():
    from agents.formation.followers import FollowerResidualVecEnv

    env = FollowerResidualVecEnv(n_copies=2, scale=0.3, seed=0, gains="tuned", history=1, mode="track")
    observations = env.reset()
    assert observations.shape == (4, 28 + 2 + 7)
    np.testing.assert_array_equal(observations[:, 30:32], 0.0)  # no action executed yet
    env.step_async(np.ones((4, 2), np.float32))
    observations, _, _, _ = env.step_wait()
    assert np.all(observations[:, 30:32] != 0.0)  # the executed actions are remembered


@pytest.mark.slow
def test_the_pure_rl_search_resumes_and_writes_its_best_trial(tmp_path):
    """``experiments/tune_pure_rl.py --algo sac``, tiny: a study of two trials resumed to three keeps the finished
    ones (a row each in trials.csv), and best.json holds the best trial's ``pbc-train`` arguments (which build a
    pbc-train run), its score and the search budget."""
    import csv
    import sys

    import forked

    from agents.training.pbc_train import Args as TrainArgs

    command = [sys.executable, "experiments/tune_pure_rl.py", "--algo", "sac", "--task", "stabilize"]
    command += ["--timesteps", "256", "--eval-every", "128", "--eval-episodes", "2", "--eval-seconds", "5"]
    command += ["--out", str(tmp_path)]
    for trials in ("2", "3"):
        done = forked.run([*command, "--trials", trials], cwd=ROOT)
        assert done.returncode == 0, done.stderr[-3000:]  # the search's traceback, not only its exit status
    folder = tmp_path / "stabilize-sac"
    with (folder / "trials.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(row["trial"]) for row in rows] == [0, 1, 2]
    best = json.loads((folder / "best.json").read_text())
    assert best["score"] == min(float(row["score"]) for row in rows)
    assert best["budget"]["trials"] == 3 and best["budget"]["timesteps_per_trial"] == 256
    assert best["budget"]["eval_seconds"] == 5.0  # recorded where it is not the envs' 60 s
    assert best["fixed"]["algo"] == "sac" and "initial_log_std" not in best["pbc_train"]
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in best["pbc_train"].items()}
    run = TrainArgs(task="stabilize", **best["fixed"], **values)
    assert run.algo == "sac" and run.net_arch == values["net_arch"]


def test_sample_efficiency_counts_steps_to_the_halfway_target_with_an_interval_when_every_seed_gets_there():
    """The target is halfway between the tuned PBC (residual-tuned at step 0) and the best mean curve minimum;
    steps per seed are the first evaluation at or below it; the IQM interval exists only if every seed reaches it."""
    from agents.protocol.compare import sample_efficiency

    steps = np.array([0, 100, 200, 300])
    residual = [(steps, np.array([1.0, 0.7, 0.5, 0.5])), (steps, np.array([1.0, 0.9, 0.7, 0.6]))]
    pure = [(steps, np.array([3.0, 2.0, 0.6, 0.4])), (steps, np.array([3.0, 2.0, 1.5, 1.2]))]
    result = sample_efficiency({"residual-tuned": residual, "pure": pure})
    assert result["base_rmse"] == 1.0 and result["target_rmse"] == pytest.approx(0.5 * (1.0 + 0.55))
    assert result["steps_to_target"] == {"residual-tuned": [100.0, 200.0], "pure": [200.0, float("inf")]}
    interval = result["iqm_steps_to_target"]["residual-tuned"]
    assert interval["low"] <= interval["iqm"] == 150.0 <= interval["high"]
    assert result["iqm_steps_to_target"]["pure"] is None
