"""``experiments/avoidance.py``: the batched rows equal the single-env loop the script ran before, and a tiny run
writes every row and refuses bad arguments by name."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("tyro")
pytest.importorskip("stable_baselines3")  # agents.formation.followers

from baselines import PBCFormation  # noqa: E402
from baselines.pbc_avoidance import AvoidanceGains  # noqa: E402
from pbc_envs import formation_v1  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _script():
    """The script as a module."""
    from experiments import avoidance

    return avoidance


def single_env_episode(kwargs: dict, law: str, seed: int, gains: AvoidanceGains) -> dict:
    """The script's former per-episode loop on one single env (the leader an agent on its tuned law), counting
    as it did; the follower clearance also takes the start, as the batched rows do."""
    env = formation_v1.parallel_env(**kwargs)
    if law == "avoidance":
        policy = PBCFormation.for_env(env, gains="tuned", avoidance=True, avoidance_gains=gains)
    else:
        policy = PBCFormation.for_env(env, gains="tuned", follower_law=law)
    observations, infos = env.reset(seed=seed)
    radii = env.robot_radii
    follower_steps = leader_steps = 0
    smallest = env.clearances()[0]
    clearance, errors = float(smallest[1:].min()), []
    start_clearance = float(np.min(smallest))
    while env.agents:
        seen = observations if law == "avoidance" else env.v0_observations(observations)
        observations, _, terminations, _, infos = env.step(policy.act(seen))
        _, robot, _, obstacle = formation_v1.clearances(env.states[:, :2], radii, env.obstacle_array)
        follower = np.minimum(robot[1:].min(axis=1), obstacle[1:].min(axis=1, initial=np.inf))
        clearance = min(clearance, float(follower.min()))
        follower_steps += bool(follower.min() < 0.0)
        leader_steps += bool(obstacle[0].min(initial=np.inf) < 0.0)
        errors.append(np.mean([infos[name]["formation_error"] for name in env.followers if name in infos]))
    return {
        "follower_steps": follower_steps,
        "leader_obstacle_steps": leader_steps,
        "min_follower_clearance": clearance,
        "start_clearance": start_clearance,
        "mean_formation_error": float(np.mean(errors)),
        "final_formation_error": float(errors[-1]),
        "steps": len(errors),
        "failed": any(terminations.values()),
    }


@pytest.mark.parametrize(
    ("mode", "layout", "scenario", "law"),
    [
        ("track", "crossing", "combined", "avoidance"),
        ("track", "narrow-passage", "combined", "avoidance"),
        ("track", "narrow-passage", "nominal", "leader-tracking"),
        ("stabilize", "obstacle-field", "combined", "leader-tracking"),
    ],
)
def test_a_batched_row_equals_the_single_env_loop(mode, layout, scenario, law):
    """3 starts of 6 s at dt = 0.05: every per-episode number of the batched row is the single env's (bit for bit
    on the machine that wrote this; 1e-12 allows for other CPUs' reductions)."""
    script = _script()
    gains = AvoidanceGains()
    if layout == "crossing":  # the law before the braking governor, which collides here: counts, not zeros
        gains = AvoidanceGains(
            braking_deceleration=None,
            damping_gain=(20.0, 20.0),
            safety_margin=0.0,
            prediction_horizon=0.0,
            barrier_weight=0.1,
            slot_fade_radius=None,
        )
    kwargs = script.env_kwargs(mode, layout, scenario, 0.05, 6.0)
    batched = script.configuration(kwargs, law, 3, gains)
    for seed in range(3):
        reference = single_env_episode(kwargs, law, seed, gains)
        for key, value in reference.items():
            assert batched[key][seed] == pytest.approx(value, rel=1e-12, abs=1e-12), (seed, key)
    if layout != "narrow-passage" or law != "avoidance":  # rows that collide: the counts are compared, not zeros
        assert any(batched["follower_steps"])


def test_a_tiny_run_writes_every_row_and_refuses_bad_arguments(tmp_path):
    script = _script()
    argv = ["--starts", "2", "--seconds", "2", "--dts", "0.05", "--layouts", "paper", "narrow-passage"]
    argv += ["--scenarios", "nominal", "--out", str(tmp_path)]
    script.main(argv)
    results = json.loads((tmp_path / "avoidance.json").read_text())
    rows = {(r["mode"], r["layout"], r["scenario"], r["dt"], r["law"]) for r in results["rows"]}
    configurations = [("stabilize", "paper"), ("track", "paper"), ("track", "narrow-passage")]  # no stabilize passage
    expected = {(mode, layout, "nominal", 0.05, law) for mode, layout in configurations for law in script.LAWS}
    assert rows == expected and len(results["rows"]) == 6
    for row in results["rows"]:
        episodes = row["episodes"]
        assert row["summary"]["episodes"] == 2 and all(len(column) == 2 for column in episodes.values())
        lengths = zip(episodes["steps"], episodes["failed"], strict=True)
        assert all(steps == 40 for steps, failed in lengths if not failed)  # 2 s at dt = 0.05
        assert row["summary"] == script.summarize(episodes)
    assert {(r["mode"], r["dt"]) for r in results["free_space"]} == {("stabilize", 0.05), ("track", 0.05)}
    table = (tmp_path / "avoidance.md").read_text()
    assert table.count("| nominal | 0.05 |") == 6 and table.count("| 0.05 |") == 8
    for argument, bad in (
        ("--laws", ["--laws", "nope"]),
        ("--layouts", ["--layouts", "maze"]),
        ("--scenarios", ["--scenarios", "stormy"]),
        ("--starts", ["--starts", "0"]),
        ("--dts", ["--dts", "0"]),
    ):
        with pytest.raises(SystemExit, match=argument):
            script.main([*bad, "--out", str(tmp_path / "refused")])
    assert not (tmp_path / "refused").exists()
