"""Evaluation harness, classical baselines and the ``pbc-eval`` command."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import pbc_envs  # noqa: F401
from baselines import PBCStabilizer
from baselines.kanayama import KanayamaGains, KanayamaTracker, kanayama_command
from baselines.polar import PolarGains, PolarStabilizer, polar_command
from baselines.velocity_loop import axle_pose
from pbc_envs.dynamics import RobotParams, kinematic_matrix, vector_field
from pbc_eval.cli import main
from pbc_eval.harness import (
    EpisodeRecord,
    aggregate,
    control_effort,
    evaluate,
    rmse,
    saturation_fraction,
    scenario_set,
    settling_time,
    storage_rises,
)
from pbc_eval.models import detect_sb3_algorithm

# ---------------------------------------------------------------------------------------------------------------
# Metric functions on synthetic signals with known answers
# ---------------------------------------------------------------------------------------------------------------


def test_rmse_known_values():
    assert rmse(np.full(10, 2.0)) == pytest.approx(2.0)
    assert rmse([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    # sin over whole periods: RMS = 1/√2
    t = np.linspace(0.0, 2 * np.pi, 10_001)[:-1]
    assert rmse(np.sin(t)) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert math.isnan(rmse([]))


def test_settling_time_exponential_decay():
    times = np.arange(0.0, 10.0 + 1e-9, 0.01)
    errors = np.exp(-times)
    # e ≤ 0.05 from t* = ln 20 = 2.9957 on: the first sample at or after it is 3.00
    assert settling_time(times, errors, 0.05) == pytest.approx(3.0)


def test_settling_time_band_reentry_never_and_always():
    times = np.arange(6.0)
    assert settling_time(times, [1.0, 0.0, 1.0, 0.0, 0.0, 0.0], 0.5) == 3.0  # leaves the band once more at t = 2
    assert math.isnan(settling_time(times, [0.0, 0.0, 0.0, 0.0, 0.0, 1.0], 0.5))  # outside at the end
    assert settling_time(times, np.zeros(6), 0.5) == 0.0  # inside from the start
    assert settling_time(times, [0.0, np.nan, 0.0, 0.0, 0.0, 0.0], 0.5) == 2.0  # NaN counts as outside
    # several columns: all must be inside
    both = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    assert settling_time(times, both, 0.5) == 3.0
    with pytest.raises(ValueError, match="same non-empty length"):
        settling_time(times, np.zeros(5), 0.5)


def test_control_effort_is_the_zoh_integral():
    # u = (3, 4) N held for 100 steps of 0.05 s: ∫|u|² dt = 25 · 5 = 125
    assert control_effort(np.tile([3.0, 4.0], (100, 1)), 0.05) == pytest.approx(125.0)
    # a ramp u_k = k: Σ k² dt
    ramp = np.arange(10.0)[:, None] * np.array([[1.0, 0.0]])
    assert control_effort(ramp, 0.1) == pytest.approx(0.1 * 285.0)


def test_saturation_fraction_counts_steps_with_any_component_at_the_limit():
    actions = np.array([[0.2, 0.3], [1.0, 0.0], [0.0, -1.0], [0.999, 0.5]])
    assert saturation_fraction(actions) == pytest.approx(0.5)
    assert math.isnan(saturation_fraction(np.zeros((0, 2))))


def test_storage_rises_max_and_count():
    values = np.array([5.0, 4.0, 4.5, 3.0, 3.0000001, 2.0])
    max_rise, count = storage_rises(values, tolerance=1e-6)
    assert max_rise == pytest.approx(0.5)
    assert count == 1  # the 1e-7 rise is below 1e-6·(1 + 3)
    assert storage_rises(np.linspace(3, 0, 10)) == (0.0, 0)


def _record(policy: str, settling: float, rmse_position: float, failure: str = "") -> EpisodeRecord:
    return EpisodeRecord(
        "track", policy, "random-0", "random", 0, [0.0] * 5, 10, 0.5, failure, rmse_position, 0.0, 0.0, 0.0,
        settling, 1.0, 0.0, -1.0, math.nan, math.nan, 0.1,
    )  # fmt: skip


def test_aggregate_settled_fraction_median_and_failures():
    rows = aggregate([_record("a", 2.0, 1.0), _record("a", math.nan, 3.0, "speed_limit"), _record("a", 4.0, 2.0)])
    (row,) = rows
    assert row["episodes"] == 3
    assert row["settled"] == pytest.approx(2 / 3)
    assert row["settling_time"] == pytest.approx(3.0)
    assert row["rmse_position"] == pytest.approx(2.0)
    assert row["failures"] == 1
    assert math.isnan(row["storage_max_rise"])


def test_scenario_set_is_deterministic_and_seed_dependent():
    first, again, other = scenario_set("track", 3, seed=7), scenario_set("track", 3, seed=7), scenario_set("track", 3)
    assert first == again
    assert [s.seed for s in first[1:]] != [s.seed for s in other[1:]]
    assert first[0].kind == "paper" and first[0].initial_state == (0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="episodes"):
        scenario_set("track", -1)
    with pytest.raises(ValueError, match="task must be one of"):
        scenario_set("fly", 1)


# ---------------------------------------------------------------------------------------------------------------
# Classical baselines: the math, then convergence
# ---------------------------------------------------------------------------------------------------------------


def test_axle_point_is_an_exact_unicycle():
    params = RobotParams()
    rng = np.random.default_rng(0)
    state = rng.normal(size=(6, 5))
    rate = vector_field(state, np.zeros((6, 2)), params)
    h = 1e-6
    forward = axle_pose(state[:, :3] + h * rate[:, :3], params.d)
    backward = axle_pose(state[:, :3] - h * rate[:, :3], params.d)
    axle_rate = (forward - backward) / (2 * h)
    theta, v = state[:, 2], state[:, 3]
    np.testing.assert_allclose(axle_rate[:, 0], v * np.cos(theta), atol=1e-7)
    np.testing.assert_allclose(axle_rate[:, 1], v * np.sin(theta), atol=1e-7)


def _flow(q, nu, d):
    return np.einsum("nij,nj->ni", kinematic_matrix(q[:, 2], d), nu)


def test_kanayama_command_rate_matches_finite_difference():
    d, gains = 1.2, KanayamaGains(k_x=1.3, k_y=2.1, k_theta=0.7)
    rng = np.random.default_rng(1)
    q, nu = rng.normal(size=(8, 3)), rng.normal(size=(8, 2))
    q_d, nu_d, nu_dot_d = rng.normal(size=(8, 3)), rng.normal(size=(8, 2)), rng.normal(size=(8, 2))
    _, rate = kanayama_command(q, nu, q_d, nu_d, nu_dot_d, gains, d)
    h = 1e-6

    def command(sign):
        return kanayama_command(
            q + sign * h * _flow(q, nu, d), nu, q_d + sign * h * _flow(q_d, nu_d, d),
            nu_d + sign * h * nu_dot_d, nu_dot_d, gains, d,
        )[0]  # fmt: skip

    np.testing.assert_allclose(rate, (command(1) - command(-1)) / (2 * h), rtol=1e-6, atol=1e-6)
    speed_scaled = KanayamaGains(speed_scaled_heading=True)
    _, rate = kanayama_command(q, nu, q_d, nu_d, nu_dot_d, speed_scaled, d)
    numerical = (
        kanayama_command(
            q + h * _flow(q, nu, d), nu, q_d + h * _flow(q_d, nu_d, d), nu_d + h * nu_dot_d, nu_dot_d, speed_scaled, d
        )[0]  # noqa: E501
        - kanayama_command(
            q - h * _flow(q, nu, d), nu, q_d - h * _flow(q_d, nu_d, d), nu_d - h * nu_dot_d, nu_dot_d, speed_scaled, d
        )[0]  # noqa: E501
    ) / (2 * h)
    np.testing.assert_allclose(rate, numerical, rtol=1e-6, atol=1e-6)


def test_polar_command_rate_matches_finite_difference_outside_the_goal_region():
    d, gains = 1.2, PolarGains(gamma=0.7, k=1.1, h=2.0)
    rng = np.random.default_rng(2)
    q, nu = rng.uniform(-2, 2, size=(8, 3)), rng.normal(size=(8, 2))
    q[:, 2] = rng.uniform(-2.5, 2.5, size=8)  # away from the α, ϑ wrap
    _, rate = polar_command(q, nu, gains, d)
    h = 1e-7
    numerical = (
        polar_command(q + h * _flow(q, nu, d), nu, gains, d)[0]
        - polar_command(q - h * _flow(q, nu, d), nu, gains, d)[0]
    ) / (2 * h)  # noqa: E501
    np.testing.assert_allclose(rate, numerical, rtol=1e-5, atol=1e-5)


def test_classical_gains_are_validated():
    with pytest.raises(ValueError, match="k_y"):
        KanayamaGains(k_y=0.0)
    with pytest.raises(ValueError, match="velocity_gain"):
        PolarGains(velocity_gain=(1.0, -1.0))
    with pytest.raises(ValueError, match="goal_radius"):
        PolarGains(goal_radius=float("nan"))


def test_kanayama_converges_on_the_tracking_task():
    # Measured on the paper scenario + 20 random starts (seed 0): final errors ≤ 1.9e-4 m and 2.1e-4 rad (a
    # sampled-data residual of the dt = 0.05 s zero-order hold), settling into 5 cm / 0.05 rad by 6.5 s, no failure.
    # Thresholds: 5x the residual and 1.5x the slowest settling.
    result = evaluate(KanayamaTracker.for_env, "track", episodes=4, seed=0)
    for record in result.records:
        assert record.failure == ""
        assert record.final_position_error < 1e-3
        assert record.final_heading_error < 1e-3
        assert record.settling_time < 10.0


def test_polar_converges_on_the_stabilization_task():
    # Measured (paper scenario + 20 random starts, seed 0): final position error ≤ 0.91 mm (the 1 mm goal
    # region of the law), heading error ≤ 1.1e-14 rad, settling into 5 cm / 0.05 rad by 22.6 s.
    result = evaluate(PolarStabilizer.for_env, "stabilize", episodes=4, seed=0)
    for record in result.records:
        assert record.failure == ""
        assert record.final_position_error < 2e-3
        assert record.final_heading_error < 1e-6
        assert record.settling_time < 30.0


# ---------------------------------------------------------------------------------------------------------------
# evaluate(): policy forms, storage, determinism
# ---------------------------------------------------------------------------------------------------------------


def test_evaluate_accepts_names_factories_and_objects_and_records_storage():
    env = gym.make("pbc_envs/DiffDriveStabilize-v2")
    by_name = evaluate("pbc", "stabilize", episodes=1, max_steps=40)
    by_factory = evaluate(PBCStabilizer.for_env, "stabilize", episodes=1, max_steps=40)
    by_object = evaluate(PBCStabilizer.for_env(env), "stabilize", episodes=1, max_steps=40, policy_name="mine")
    for result in (by_name, by_factory, by_object):
        assert [r.steps for r in result.records] == [40, 40]
        assert all(t.storage is not None and t.storage.shape == (41,) for t in result.trajectories)
        assert {row["scenarios"] for row in result.summary} == {"paper", "random"}
    assert by_object.records[0].policy == "mine" and by_name.records[0].policy == "pbc"
    assert by_name.records[0].rmse_position == by_object.records[0].rmse_position
    # classical laws have no storage function
    polar = evaluate("polar", "stabilize", episodes=1, max_steps=10)
    assert all(t.storage is None for t in polar.trajectories)
    assert math.isnan(polar.records[0].storage_max_rise)


def test_evaluate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="applies to tasks"):
        evaluate("polar", "track", episodes=1, max_steps=5)
    with pytest.raises(ValueError, match="policy name must be one of"):
        evaluate("lqr", "track", episodes=1, max_steps=5)
    with pytest.raises(ValueError, match="position_tolerance"):
        evaluate("pbc", "track", episodes=1, max_steps=5, position_tolerance=0.0)
    with pytest.raises(TypeError, match="predict"):
        evaluate(3, "track", episodes=1, max_steps=5)


# ---------------------------------------------------------------------------------------------------------------
# pbc-eval
# ---------------------------------------------------------------------------------------------------------------

TINY = ["--episodes", "1", "--seconds", "2", "--no-progress"]


def _numbers(path, skip=("wall_time_s",)):
    with open(path, newline="", encoding="utf-8") as handle:
        return [{k: v for k, v in row.items() if k not in skip} for row in csv.DictReader(handle)]


@pytest.mark.long
def test_pbc_eval_smoke_writes_every_file_and_is_reproducible(tmp_path, capsys):
    first, second = tmp_path / "a", tmp_path / "b"
    assert main(["--task", "all", "--out", str(first), *TINY]) == 0
    printed = capsys.readouterr().out
    assert "| task | policy |" in printed and "kanayama" in printed and "polar" in printed and "pbc-tuned" in printed
    for name in ("summary.csv", "summary.md", "episodes.csv", "episodes.json"):
        assert (first / name).stat().st_size > 0
    figures = {p.name for p in (first / "figures").glob("*.png")}
    assert {"fig2_stabilize_pbc.png", "fig5_track_pbc.png", "fig6_track_path.png", "storage.png"} <= figures
    assert {"compare_stabilize.png", "compare_track.png"} <= figures
    episodes = json.loads((first / "episodes.json").read_text())
    single = [e for e in episodes if e["task"] in ("stabilize", "track")]
    assert len(single) == 2 * 3 * 2  # 2 tasks x 3 policies (both PBC presets, the classical law) x (paper + 1 random)
    formation = {e["task"] for e in episodes} - {"stabilize", "track"}
    assert formation <= {"formation-stabilize", "formation-track"}
    if formation:  # the formation env and its figures are present: paper Figs. 3, 7, 8 and the error at T
        assert {"fig3_formation_stabilize.png", "fig7_formation_track.png", "fig8_formation_paths.png"} <= figures
        assert all(math.isfinite(e["formation_error_at_T"]) for e in episodes if e["task"] in formation)
    assert main(["--task", "all", "--out", str(second), *TINY]) == 0
    assert _numbers(first / "summary.csv") == _numbers(second / "summary.csv")
    assert _numbers(first / "episodes.csv") == _numbers(second / "episodes.csv")
    third = tmp_path / "c"
    assert main(["--task", "track", "--policy", "pbc", "--seed", "1", "--out", str(third), *TINY]) == 0
    random_track = [r for r in _numbers(first / "summary.csv") if r["task"] == "track" and r["scenarios"] == "random"]
    assert _numbers(third / "summary.csv")[1] != random_track[0]


def test_pbc_eval_video_writes_gif_and_mp4(tmp_path, capsys):
    import imageio.v3 as iio

    out = tmp_path / "v"
    assert main(["--task", "stabilize", "--policy", "polar", "--video", "--no-figures", "--out", str(out), *TINY]) == 0
    gif = out / "videos" / "stabilize_polar.gif"
    assert gif.stat().st_size > 1000
    mp4 = gif.with_suffix(".mp4")
    try:
        import imageio_ffmpeg  # noqa: F401 - in the video extra; without it the MP4 is skipped with a warning
    except ImportError:
        assert not mp4.exists() and "stabilize_polar.mp4 skipped" in capsys.readouterr().err
        return
    frames = iio.imread(mp4, plugin="FFMPEG", index=None)
    assert frames.shape == iio.imread(gif, index=None).shape  # same frames, same 500 x 500 size


def test_pbc_eval_video_without_an_mp4_writer_warns_in_one_line(tmp_path, capsys, monkeypatch):
    import imageio.v3 as iio

    imwrite = iio.imwrite

    def no_ffmpeg(uri, image, *, plugin=None, **kwargs):
        if plugin == "FFMPEG":
            raise ImportError("The `FFMPEG` plugin is not installed. Use `pip install imageio[ffmpeg]` to install it.")
        return imwrite(uri, image, plugin=plugin, **kwargs)

    monkeypatch.setattr(iio, "imwrite", no_ffmpeg)
    out = tmp_path / "v"
    assert main(["--task", "stabilize", "--policy", "polar", "--video", "--no-figures", "--out", str(out), *TINY]) == 0
    assert (out / "videos" / "stabilize_polar.gif").stat().st_size > 1000
    assert not (out / "videos" / "stabilize_polar.mp4").exists()
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warnings == [
        "pbc-eval: warning: stabilize_polar.mp4 skipped, no MP4 writer (The `FFMPEG` plugin is not installed. Use "
        "`pip install imageio[ffmpeg]` to install it.); pip install imageio-ffmpeg"
    ]


def test_pbc_eval_loads_a_saved_sb3_model(tmp_path, capsys):
    from stable_baselines3 import PPO

    env = gym.make("pbc_envs/DiffDriveTrack-v2")
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    path = tmp_path / "tiny_ppo.zip"
    model.save(path)
    assert detect_sb3_algorithm(path) == "ppo"
    out = tmp_path / "m"
    assert main(["--task", "all", "--policy", str(path), "--policy", "pbc", "--out", str(out), *TINY]) == 0
    captured = capsys.readouterr()
    assert "does not match stabilize" in captured.err  # the 14-d model skips the 8-d task
    rows = [r for r in _numbers(out / "summary.csv") if not r["task"].startswith("formation")]
    assert {(r["task"], r["policy"]) for r in rows} == {("stabilize", "pbc"), ("track", "tiny_ppo"), ("track", "pbc")}


@pytest.mark.parametrize(
    ("argv", "reason"),
    [
        (["--task", "fly"], "unknown task 'fly'"),
        (["--policy", "lqr"], "unknown policy 'lqr'"),
        (["--policy", "missing/model.zip"], "model file not found"),
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--episodes", "-3"], "--episodes must be >= 1"),
        (["--episodes", "many"], "invalid int value"),
        (["--condition", "windy"], "unknown --condition"),
        (["--task", "track", "--policy", "polar"], "no policy applies"),
    ],
)
def test_pbc_eval_bad_input_exits_nonzero_with_one_line(argv, reason, tmp_path, capsys):
    assert main([*TINY, "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert reason in err
    assert len(err.splitlines()) == 1 and err.startswith("pbc-eval: error:")


def test_pbc_eval_module_entry_point_exit_status(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pbc_eval.cli", "--episodes", "0", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert done.stderr.strip() == "pbc-eval: error: --episodes must be >= 1, got 0"


def test_pbc_eval_loads_a_saved_residual_agent(tmp_path):
    envs = pytest.importorskip("agents.residual.envs")  # the training extra
    from stable_baselines3 import SAC

    from agents.residual.agent import ResidualAgent
    from pbc_envs.scenarios import make_env

    wrapper = envs.ResidualWrapper(make_env("stabilize"))
    model = SAC("MlpPolicy", wrapper, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    agent = ResidualAgent.from_wrapper(model, wrapper, metadata={"algo": "sac", "task": "stabilize"})
    path = agent.save(tmp_path / "residual_sac")
    out = tmp_path / "r"
    assert main([*TINY, "--task", "all", "--policy", str(path), "--no-figures", "--out", str(out)]) == 0
    rows = _numbers(out / "summary.csv")
    assert {(r["task"], r["policy"]) for r in rows} == {("stabilize", "residual_sac")}


@pytest.mark.long
def test_pbc_eval_runs_the_formation_policies_beside_each_other(tmp_path, capsys):
    """``--policy pbc-leader-tracking`` / ``pbc-sd`` on the formation tasks: one row each beside the paper law,
    their figures in their own folder; on a single-robot task they are skipped with a note."""
    from pbc_eval.cli import main

    out = tmp_path / "eval"
    code = main(["--task", "formation-stabilize", "--task", "track", "--policy", "pbc", "--policy",
                 "pbc-leader-tracking", "--policy", "pbc-sd", "--episodes", "1", "--seconds", "2", "--no-progress",
                 "--out", str(out)])  # fmt: skip
    assert code == 0
    with (out / "summary.csv").open() as handle:
        rows = {(row["task"], row["policy"]) for row in csv.DictReader(handle)}
    assert {("formation-stabilize", name) for name in ("pbc", "pbc-leader-tracking", "pbc-sd")} <= rows
    assert ("track", "pbc-leader-tracking") not in rows and ("track", "pbc-sd") in rows
    assert (out / "figures" / "pbc-leader-tracking" / "fig3_formation_stabilize.png").exists()
    assert "pbc-leader-tracking applies to the formation tasks only; skipped for track" in capsys.readouterr().err
