"""The NMPC baseline: its model is the env's integrator, it respects the input box, warm-starts, falls back without
raising, and its oracle knows the plant; the traction scenarios are calibrated as their JSON says."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import pbc_envs  # noqa: F401 - registers the envs
from baselines.nmpc import NMPC, NMPCWeights, preset_weights
from pbc_envs import Actuator, Traction, traction
from pbc_envs.scenarios import ICE_MU, WET_MU, make_env, scenario_kwargs
from pbc_eval.harness import evaluate_batch

casadi = pytest.importorskip("casadi")
ROOT = Path(__file__).resolve().parents[1]
TRACK, STABILIZE = "pbc_envs/DiffDriveTrack-v2", "pbc_envs/DiffDriveStabilize-v2"


def _episode(env, controller, steps: int, seed: int = 0) -> tuple[list, list]:
    observation, info = env.reset(seed=seed)
    actions, infos, start = [], [info], True
    for _ in range(steps):
        action, _ = controller.predict(observation, episode_start=[start])
        start = False
        actions.append(action)
        observation, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            break
    return actions, infos


def test_model_step_is_the_env_integrator():
    """Φ(z, a) of the NMPC equals one env step, with and without traction and motors (the oracle's model)."""
    for kwargs in ({}, {"traction": Traction(mu=0.5, stiffness=60.0), "actuator": Actuator(0.1, 50.0)}):
        env = gym.make(TRACK, **kwargs)
        controller = NMPC.for_env(env, model="plant", horizon=3, weights=NMPCWeights())
        _, info = env.reset(seed=4)
        state = info["state"].copy()
        action = np.array([0.7, -0.4], dtype=np.float32)
        *_, info = env.step(action)
        terms = controller._terms()  # noqa: SLF001 - the model's parameter vector, checked against the env
        named = env.unwrapped.config.plant_terms(env.unwrapped.plant_coefficients)
        step = controller._step_function(casadi)  # noqa: SLF001
        applied = action.astype(np.float64)
        if kwargs:  # the model's input is the motors' output
            retention = named["retention"]
            applied = retention * state[-2:] + (1.0 - retention) * applied
        predicted = np.asarray(step(state, applied, [named[name] for name in terms])).ravel()
        np.testing.assert_allclose(predicted, info["state"], rtol=1e-10, atol=1e-12)


def test_tracks_with_bounded_actions_and_counts_its_solves():
    env = gym.make(TRACK, episode_seconds=4.0)
    controller = NMPC.for_env(env, model="nominal", horizon=10)
    actions, infos = _episode(env, controller, 80)
    actions = np.asarray(actions)
    assert actions.dtype == np.float32 and np.all(np.abs(actions) <= 1.0)
    assert infos[-1]["tracking_error"] < infos[0]["tracking_error"]
    summary = controller.statistics.summary(env.unwrapped.dt)
    assert summary["solves"] == len(actions) and summary["failed_solves"] == 0
    assert summary["solve_ms_median"] > 0 and summary["real_time_factor"] > 0


def test_a_failed_solve_falls_back_and_never_raises():
    """With one iteration per solve every solve fails: the first action is the tuned PBC's, later ones too
    (no plan to shift), counted; an episode runs to its end."""
    env = gym.make(STABILIZE, episode_seconds=1.0)
    controller = NMPC.for_env(env, model="nominal", horizon=8, max_iter=1)
    actions, _ = _episode(env, controller, 30)
    stats = controller.statistics
    assert stats.failed_solves == len(actions) and stats.pbc_fallbacks == len(actions)
    observation, _ = env.reset(seed=0)
    expected, _ = controller.fallback.predict(observation, deterministic=True)
    fresh = NMPC.for_env(env, model="nominal", horizon=8, max_iter=1)
    action, _ = fresh.predict(observation, episode_start=[True])
    np.testing.assert_array_equal(action, expected)


def test_shifted_plan_bridges_a_failed_solve():
    env = gym.make(TRACK, episode_seconds=2.0)
    controller = NMPC.for_env(env, model="nominal", horizon=8)
    observation, _ = env.reset(seed=1)
    action, _ = controller.predict(observation, episode_start=[True])
    plan = controller._rows[0].plan.copy()  # noqa: SLF001 - the plan the fallback must shift
    observation, *_ = env.step(action)
    controller.max_iter = 1
    controller._build(casadi)  # noqa: SLF001 - a solver that cannot converge
    action, _ = controller.predict(observation, episode_start=[False])
    assert controller.statistics.shifted_fallbacks == 1
    np.testing.assert_allclose(action, np.clip(plan[1], -1, 1).astype(np.float32))


@pytest.mark.long
def test_oracle_beats_the_blind_controllers_on_black_ice():
    """Where the tuned PBC spins its wheels, the NMPC that knows the plant keeps tracking (a short episode)."""
    env = make_env("track", "ood-black-ice", episode_seconds=12.0)
    oracle = NMPC.for_env(env, model="plant", horizon=12)
    _, oracle_infos = _episode(env, oracle, 240, seed=3)
    from baselines import pbc_for_env

    _, pbc_infos = _episode(env, pbc_for_env(env, "tuned"), 240, seed=3)
    oracle_rmse = np.sqrt(np.mean([info["tracking_error"] ** 2 for info in oracle_infos]))
    pbc_rmse = np.sqrt(np.mean([info["tracking_error"] ** 2 for info in pbc_infos]))
    assert oracle_rmse < 0.7 * pbc_rmse, (oracle_rmse, pbc_rmse)
    assert np.max(np.abs([info["state"][6:8] for info in oracle_infos])) > 0.0


@pytest.mark.long
def test_vector_env_oracle_reads_each_row():
    seeds, kwargs = [5, 6], {"traction": Traction(mu=4.0, stiffness=60.0), "episode_seconds": 0.5}
    single = [evaluate_batch("nmpc-oracle", "stabilize", [seed], kwargs) for seed in seeds]
    batch = evaluate_batch("nmpc-oracle", "stabilize", seeds, kwargs)
    np.testing.assert_allclose(batch["rmse_position"], [row["rmse_position"][0] for row in single], rtol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"model": "oracle"}, ValueError, "model must be one of"),
        ({"horizon": 0}, ValueError, "horizon must be an integer in"),
        ({"horizon": 2.5}, ValueError, "horizon must be an integer in"),
        ({"weights": {"heading": -1.0}}, ValueError, "NMPCWeights.heading must be >= 0"),
        ({"weights": {"headng": 1.0}}, TypeError, "headng"),
        ({"weights": "best"}, ValueError, "weights must be"),
        ({"max_iter": 0}, ValueError, "max_iter"),
        ({"solver": "Fatrop"}, ValueError, "solver must be one of"),
        ({"solver": "hpipm"}, ValueError, "solver must be one of"),
    ],
)
def test_refuses_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        NMPC.for_env(gym.make(TRACK), **kwargs)


@pytest.mark.parametrize(
    ("task", "scenario", "model", "slip", "motors"),
    [
        ("stabilize", "nominal", "nominal", False, False),
        ("track", "nominal", "nominal", False, False),
        ("stabilize", "ice", "plant", True, False),  # the slipping model (the tracking cost: the nominal rows)
        ("stabilize", "lagging-motors", "plant", False, True),
        ("track", "lagging-motors", "plant", False, True),
    ],
)
def test_fatrop_solves_the_same_problem_as_ipopt(task, scenario, model, slip, motors):
    """solver="fatrop" (the stage-wise problem: the previous action carried as state, the motors' box and rate per
    stage) has IPOPT's optimum: with both solved tight the first action of a fresh start agrees to 1e-6; at the
    shipped tolerances and horizons to 1e-4 (the slipping model, whose symbolic RK4 of many substeps takes seconds
    to build, on 6 periods and solved tight only)."""
    env = make_env(task, scenario)
    observation, _ = env.reset(seed=0)
    actions = {}
    for solver in ("ipopt", "fatrop"):
        controller = NMPC.for_env(env, model=model, weights="tuned", solver=solver, horizon=6 if slip else None)
        controller.bind_plants(env)
        assert (controller.slip, controller.motors) == (slip, motors)
        if not slip:
            actions[solver], _ = controller.predict(observation, episode_start=[True])
        controller._tolerances = (1e-10, 1e-10)  # noqa: SLF001 - both solved to the optimum
        controller.max_iter = 500
        controller._build(casadi)  # noqa: SLF001
        actions[solver, "tight"], _ = controller.predict(observation, episode_start=[True])
        assert controller.statistics.failed_solves == 0
    np.testing.assert_allclose(actions["fatrop", "tight"], actions["ipopt", "tight"], atol=1e-6)
    if not slip:
        np.testing.assert_allclose(actions["fatrop"], actions["ipopt"], atol=1e-4)


def test_fatrop_closed_loop_follows_ipopt_and_falls_back_like_it():
    """A short warm-started episode: FATROP's actions stay within 5e-3 of IPOPT's (each solver stops within its
    tolerance of the optimum, ~1e-3 apart at horizon 12), its solves succeed; with one iteration a solve fails and
    the fallback is the tuned PBC's, as for IPOPT."""
    env = gym.make(STABILIZE, episode_seconds=1.0)
    runs = {}
    for solver in ("ipopt", "fatrop"):
        controller = NMPC.for_env(env, model="nominal", weights="tuned", horizon=12, solver=solver)
        runs[solver], _ = _episode(env, controller, 20)
        assert controller.statistics.failed_solves == 0 and controller.statistics.solves == len(runs[solver])
    np.testing.assert_allclose(np.asarray(runs["fatrop"]), np.asarray(runs["ipopt"]), atol=5e-3)
    observation, _ = env.reset(seed=0)
    fresh = NMPC.for_env(env, model="nominal", horizon=8, max_iter=1, solver="fatrop")
    action, _ = fresh.predict(observation, episode_start=[True])
    expected, _ = fresh.fallback.predict(observation, deterministic=True)
    assert fresh.statistics.failed_solves == 1 and fresh.statistics.pbc_fallbacks == 1
    np.testing.assert_array_equal(action, expected)


def test_refuses_wrong_observations():
    controller = NMPC.for_env(gym.make(TRACK), horizon=4)
    with pytest.raises(ValueError, match=r"observations of shape \(20,\)"):
        controller.predict(np.zeros(8))


def test_presets_and_scenarios_match_their_files():
    """The tuned presets load; wet/ice are the calibration's picks (docs/results/traction_calibration.json)."""
    for task in ("track", "stabilize"):
        preset = preset_weights(task)
        assert isinstance(preset["weights"], NMPCWeights) and 1 <= preset["horizon"] <= 200
    calibration = json.loads((ROOT / "docs/results/traction_calibration.json").read_text())
    for task, entry in calibration.items():
        assert entry["picked"] == {"wet": WET_MU[task], "ice": ICE_MU[task]}
        assert 1.2 <= entry["grid"][f"{WET_MU[task]:g}"]["ratio"] <= 1.6
        assert entry["grid"][f"{ICE_MU[task]:g}"]["ratio"] >= 3.0
        grip = scenario_kwargs(task, "wet")["traction"]
        assert grip.mu == WET_MU[task] and traction.SLIP_STATE_DIM == 8


@pytest.mark.long
def test_the_traction_world_tables_reproduce_their_pbc_rows():
    """The tuned PBC's rows of the shipped controller tables come back from the same starts and scenarios."""
    from pbc_eval.harness import scenario_set

    for task in ("track", "stabilize"):
        rows = json.loads((ROOT / f"docs/results/traction-world-{task}/traction_world.json").read_text())
        checked = 0
        for row in rows:
            if row["policy"] != "pbc-tuned":
                continue
            seeds = [s.seed for s in scenario_set(task, row["starts"], seed=0, include_paper=False)]
            metrics = evaluate_batch("pbc-tuned", task, seeds, scenario_kwargs(task, row["scenario"]))
            assert float(np.mean(metrics["rmse_position"])) == pytest.approx(row["rmse"], rel=1e-7)
            assert int(np.sum(metrics["failed"])) == row["failures"]
            checked += 1
        assert checked == 7


@pytest.mark.long
def test_the_traction_world_script_runs_the_policies_it_is_given_and_times_the_nmpc(tmp_path):
    """``experiments/traction_world.py --policies``: only those rows, the NMPC's with its solve times; an unknown
    policy is refused by name."""
    from experiments import traction_world as script

    with pytest.raises(SystemExit, match="unknown \\['nmpc-orcale'\\]"):
        script.main(script.Args(policies=("nmpc-orcale",), out=tmp_path))
    with pytest.raises(SystemExit, match="--solvers: each must be one of"):
        script.main(script.Args(solvers=("hpipm",), out=tmp_path))
    args = script.Args(
        tasks=("stabilize",), scenarios=("nominal",), starts=1, oracle_starts=0, policies=("pbc-tuned", "nmpc"),
        out=tmp_path,
    )  # fmt: skip
    script.main(args)
    rows = json.loads((tmp_path / "traction_world.json").read_text())
    assert [row["policy"] for row in rows] == ["pbc-tuned", "nmpc"]
    nmpc = rows[1]
    assert nmpc["solves"] == 1200 and 0 < nmpc["solve_ms_median"] <= nmpc["solve_ms_p99"]
    assert nmpc["real_time_factor"] == pytest.approx(50.0 / nmpc["solve_ms_p99"])
    assert "| stabilize | `nominal` | nmpc | 1 |" in (tmp_path / "traction_world.md").read_text()
