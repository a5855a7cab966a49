"""Does the avoidance follower (``PBCFormation.for_env(env, avoidance=True)``, :mod:`baselines.pbc_avoidance`) avoid
collisions on formation_v1's layouts, and what does it cost in formation error?

For each mode and layout (:data:`pbc_envs.formation_v1.LAYOUTS`; ``narrow-passage`` in track mode only), each
scenario (``nominal`` and ``combined``: :func:`pbc_envs.scenarios.scenario_kwargs` on top of the layout), each
control period ``dt`` and each follower law (``avoidance`` and, for comparison, ``leader-tracking``, the law it
is built on; both with ``follower_observation="leader_state"``, the leader on its paper law), ``starts`` seeded
starts (``reset(seed=k)``, k < starts: random, collision-free starts as the env draws them) run ``seconds``.

Counted per episode, from the robots' states after every step: collision steps (steps in which any two bodies
overlap) split into those of a follower (with a robot or an obstacle) and those of the leader with an obstacle
(the leader runs its own law and avoids nothing; a follower cannot prevent those), and the smallest follower
clearance (m). Per configuration: the share of episodes with a follower collision, the mean follower collision
steps per episode, the share with a leader–obstacle collision and the median smallest follower clearance.

Free space (``paper`` layout, nominal, no obstacles): the followers' formation error |p_i − p_L − r_i| (mean
over followers), its mean over the episode and its value at the end, avoidance against leader-tracking (the
issue's goal: the ratio within 1.1).

    python experiments/avoidance.py                                   # the full run (100 starts): hours on 1 core
    python experiments/avoidance.py --starts 20 --out /tmp/avoidance

Writes ``<out>/avoidance.json`` and ``<out>/avoidance.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from baselines import PBCFormation
from baselines.pbc_avoidance import AvoidanceGains
from pbc_envs import formation_v1
from pbc_envs.scenarios import scenario_kwargs
from pbc_eval.files import atomic_write_text

LAWS = ("avoidance", "leader-tracking")


@dataclass
class Args:
    """Arguments of ``experiments/avoidance.py``."""

    starts: int = 100
    """seeded starts per configuration (``reset(seed=k)``, k < starts)"""
    seconds: float = 60.0
    """episode length (s)"""
    dts: tuple[float, ...] = (0.05, 0.01)
    """control periods (s)"""
    scenarios: tuple[str, ...] = ("nominal", "combined")
    """scenarios of :mod:`pbc_envs.scenarios` on top of each layout"""
    laws: tuple[str, ...] = LAWS
    """follower laws: ``avoidance`` and/or ``leader-tracking``"""
    layouts: tuple[str, ...] = formation_v1.LAYOUTS
    """layouts of :mod:`pbc_envs.formation_v1`"""
    keep_slots: bool = False
    """the avoidance follower's ``AvoidanceGains.keep_slots`` (the leader pair's δ capped at the slot's gap)"""
    barrier_weight: float = AvoidanceGains.barrier_weight
    """κ of the barrier (m²)"""
    detection_distance: float = AvoidanceGains.detection_distance
    """δ of the barrier (m)"""
    approach_radius: float = AvoidanceGains.approach_radius
    """ρ of the avoidance follower's σ (m): its speed relative to the formation is at most k_e ρ"""
    out: Path = Path("docs/results/avoidance")
    """folder of avoidance.json and avoidance.md"""


def make_env(mode: str, layout: str, scenario: str, dt: float, seconds: float) -> formation_v1.FormationV1ParallelEnv:
    kwargs = scenario_kwargs(mode, scenario)
    kwargs.update(mode=mode, layout=layout, dt=dt, follower_observation="leader_state")
    kwargs["max_cycles"] = int(round(seconds / dt))
    return formation_v1.parallel_env(**kwargs)


def episode(
    env: formation_v1.FormationV1ParallelEnv, law: str, seed: int, gains: AvoidanceGains | None = None
) -> dict[str, Any]:
    """One episode: collision steps (follower, leader–obstacle), smallest follower clearance, formation errors."""
    if law == "avoidance":
        policy = PBCFormation.for_env(env, avoidance=True, avoidance_gains=gains)
    else:
        policy = PBCFormation.for_env(env, gains="paper", follower_law=law)
    observations, infos = env.reset(seed=seed)
    radii = env.robot_radii
    follower_steps = leader_steps = 0
    clearance, errors = np.inf, []
    start_clearance = float(np.min(env.clearances()[0]))
    while env.agents:
        seen = observations if law == "avoidance" else env.v0_observations(observations)
        observations, _, _, _, infos = env.step(policy.act(seen))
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
    }


def summarize(results: list[dict[str, Any]]) -> dict[str, Any]:
    steps = np.array([r["follower_steps"] for r in results])
    return {
        "episodes": len(results),
        "follower_collision_share": float(np.mean(steps > 0)),
        "follower_collision_steps_per_episode": float(np.mean(steps)),
        "leader_obstacle_share": float(np.mean([r["leader_obstacle_steps"] > 0 for r in results])),
        "median_min_follower_clearance": float(np.median([r["min_follower_clearance"] for r in results])),
        "min_min_follower_clearance": float(np.min([r["min_follower_clearance"] for r in results])),
        "min_start_clearance": float(np.min([r["start_clearance"] for r in results])),
        "mean_formation_error": float(np.mean([r["mean_formation_error"] for r in results])),
        "final_formation_error": float(np.mean([r["final_formation_error"] for r in results])),
        "truncated_early": int(sum(r["steps"] < max(x["steps"] for x in results) for r in results)),
    }


def markdown(rows: list[dict[str, Any]], free: list[dict[str, Any]], args: Args) -> str:
    lines = [
        "# Collisions of the avoidance follower on formation_v1",
        "",
        f"`python experiments/avoidance.py --starts {args.starts}` (dt {list(args.dts)}, keep_slots "
        f"{args.keep_slots}, κ = {args.barrier_weight:g} m², δ = {args.detection_distance:g} m, ρ = "
        f"{args.approach_radius:g} m): {args.starts} seeded collision-free starts per "
        f"row, {args.seconds:g} s episodes, the leader on its paper law (it avoids nothing). Follower collision: a "
        "step in which a follower's body overlaps another robot or an obstacle.",
        "",
        "| mode | layout | scenario | dt (s) | follower law | episodes with a follower collision | follower "
        "collision steps / episode | episodes with a leader–obstacle collision | median min follower clearance (m) "
        "| min (m) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        s = row["summary"]
        lines.append(
            f"| {row['mode']} | {row['layout']} | {row['scenario']} | {row['dt']:g} | {row['law']} | "
            f"{s['follower_collision_share']:.0%} | {s['follower_collision_steps_per_episode']:.1f} | "
            f"{s['leader_obstacle_share']:.0%} | {s['median_min_follower_clearance']:.3f} | "
            f"{s['min_min_follower_clearance']:.3f} |"
        )
    lines += [
        "",
        "Free space (paper layout, nominal): formation error |p_i − p_L − r_i| (m, mean over followers and starts).",
        "",
        "| mode | dt (s) | avoidance: episode mean | leader-tracking: episode mean | ratio | avoidance: at the end "
        "| leader-tracking: at the end |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in free:
        lines.append(
            f"| {row['mode']} | {row['dt']:g} | {row['avoidance_mean']:.3f} | {row['tracking_mean']:.3f} | "
            f"{row['ratio']:.2f} | {row['avoidance_final']:.3f} | {row['tracking_final']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def free_space(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The free-space rows: avoidance against leader-tracking on the paper layout, nominal, per mode and dt."""
    free = []
    for row in rows:
        if row["layout"] != "paper" or row["scenario"] != "nominal" or row["law"] != "avoidance":
            continue
        for other in rows:
            same = (other["layout"], other["scenario"], other["mode"], other["dt"]) == (
                "paper",
                "nominal",
                row["mode"],
                row["dt"],
            )
            if same and other["law"] == "leader-tracking":
                a, b = row["summary"], other["summary"]
                free.append(
                    {
                        "mode": row["mode"],
                        "dt": row["dt"],
                        "avoidance_mean": a["mean_formation_error"],
                        "tracking_mean": b["mean_formation_error"],
                        "ratio": a["mean_formation_error"] / b["mean_formation_error"],
                        "avoidance_final": a["final_formation_error"],
                        "tracking_final": b["final_formation_error"],
                    }
                )
    return free


def write(args: Args, rows: list[dict[str, Any]], began: float) -> str:
    """Write ``<out>/avoidance.json`` and ``<out>/avoidance.md``; returns the markdown."""
    free = free_space(rows)
    payload = {"args": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()}}
    payload |= {"rows": rows, "free_space": free, "seconds_taken": time.time() - began}
    atomic_write_text(args.out / "avoidance.json", json.dumps(payload, indent=1))
    text = markdown(rows, free, args)
    atomic_write_text(args.out / "avoidance.md", text)
    return text


def main() -> None:
    args = tyro.cli(Args)
    if not set(args.laws) <= set(LAWS) or not set(args.layouts) <= set(formation_v1.LAYOUTS):
        raise SystemExit(f"--laws must be among {LAWS} and --layouts among {formation_v1.LAYOUTS}")
    if args.starts < 1 or args.seconds <= 0 or any(dt <= 0 for dt in args.dts):
        raise SystemExit("--starts must be >= 1, --seconds and every --dts > 0")
    # seeding: every start is reset(seed=k), k < starts; the laws are deterministic
    args.out.mkdir(parents=True, exist_ok=True)
    gains = AvoidanceGains(
        keep_slots=args.keep_slots,
        barrier_weight=args.barrier_weight,
        detection_distance=args.detection_distance,
        approach_radius=args.approach_radius,
    )
    rows = []
    began = time.time()
    for mode in ("stabilize", "track"):
        for layout in args.layouts:
            if layout == "narrow-passage" and mode != "track":
                continue
            for scenario in args.scenarios:
                for dt in args.dts:
                    for law in args.laws:
                        env = make_env(mode, layout, scenario, dt, args.seconds)
                        results = [episode(env, law, seed, gains) for seed in range(args.starts)]
                        summary = summarize(results)
                        rows.append(
                            {"mode": mode, "layout": layout, "scenario": scenario, "dt": dt, "law": law}
                            | {"summary": summary, "episodes": results}
                        )
                        write(args, rows, began)  # after every row: a cut-short run keeps what it measured
                        print(
                            f"{mode} {layout} {scenario} dt={dt} {law}: follower collisions in "
                            f"{summary['follower_collision_share']:.0%} of episodes, "
                            f"{summary['follower_collision_steps_per_episode']:.1f} steps/episode, min clearance "
                            f"{summary['min_min_follower_clearance']:.3f} m ({time.time() - began:.0f} s)",
                            flush=True,
                        )
    print(write(args, rows, began))


if __name__ == "__main__":
    main()
