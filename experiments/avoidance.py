"""Does the avoidance follower (``PBCFormation.for_env(env, avoidance=True)``, :mod:`baselines.pbc_avoidance`) avoid
collisions on formation_v1's layouts, and what does it cost in formation error?

For each mode and layout (:data:`pbc_envs.formation_v1.LAYOUTS`; ``narrow-passage`` in track mode only), each
scenario (``nominal`` and ``combined``: :func:`pbc_envs.scenarios.scenario_kwargs` on top of the layout), each
control period ``dt`` and each follower law (``avoidance`` and, for comparison, ``leader-tracking``, the law it
is built on; both with ``follower_observation="leader_state"``), ``starts`` seeded starts (``reset(seed=k)``,
k < starts: random, collision-free starts inside the arena as the env draws them) run ``seconds``
(``max_cycles = seconds / dt``; on ``narrow-passage`` at most the layout's episode,
:data:`pbc_envs.formation_v1.PASSAGE_SECONDS` = 22 s, which ends before a target nears the arena's edge: a longer
one ends by a follower leaving the arena at t ≈ 26 s). Both laws run beside the same leader, its PBC on the
*tuned* gains (:data:`LEADER_GAINS`, ``PBCFormation.for_env(env, gains="tuned", ...)``): on the paper gains the
leader's tracker wanders metres off its line on ``narrow-passage`` and hits the obstacles in most episodes, so the
formation rarely goes through the gap; the tuned leader keeps within about 1 m of it. The followers' laws are the
same under both presets (the avoidance law its :class:`~baselines.pbc_avoidance.AvoidanceGains`, leader-tracking
its defaults). One row runs all its starts at once: they are the formations of one
:class:`pbc_envs.formation_vector.FormationVectorEnv` (formation k is exactly the single env reset with seed k),
stepped by :func:`agents.formation.followers.formation_episodes` (the avoidance law on the whole v1 observation,
the leader-tracking law on its v0 part, ``v0_observations``; tests/test_avoidance_experiment.py checks the numbers
against the single-env loop).

Counted per episode, from the robots' states after every step: collision steps (steps in which any two bodies
overlap) split into those of a follower (with a robot or an obstacle) and those of the leader with an obstacle
(the leader runs its own law and avoids nothing; a follower cannot prevent those), the smallest follower
clearance (m, over the episode, its start included) and the smallest clearance of any robot at the start. Per
configuration: the share of episodes with a follower collision, the mean follower collision steps per episode,
the share with a leader–obstacle collision, the median and the smallest of the episodes' smallest follower
clearances, the smallest start clearance and the episodes ended early by a failure (the env's divergence,
speed-limit or arena checks: a shorter episode has fewer steps in which to collide).

Formation error |p_i − p_L − r_i| (m, mean over followers): its mean over the episode's steps and its value after
the last step, averaged over the starts (the RMSE over the episode, start included, is in the JSON as
``rmse``). Free space (``paper`` layout, nominal, no obstacles): avoidance against leader-tracking (the issue's
goal: the ratio of the episode means within 1.1).

    python experiments/avoidance.py                                   # the full run (100 starts)
    python experiments/avoidance.py --starts 20 --dts 0.05 --out /tmp/avoidance
    python experiments/avoidance.py --modes track --layouts crossing --scenarios combined --dts 0.05 \
        --laws avoidance --out /tmp/avoidance-rows                   # one row

Writes ``<out>/avoidance.json`` and ``<out>/avoidance.md`` after every row (a cut-short run keeps what it measured).

``--leader-avoidance`` (default off: the table above, unchanged): every configuration of the avoidance law runs
twice, beside the leader on its tuned PBC (``leader: pbc``, which avoids nothing) and beside the leader running the
avoidance law itself (``leader: avoidance``, ``PBCFormation.for_env(env, avoidance=True, leader_avoidance=True)``,
:class:`baselines.pbc_avoidance.AvoidanceLeader`: its reference point as target, the env's static obstacles as
bodies), and the table gains a ``leader`` column and the leader's mean distance to its reference point
(``leader_error``: |p_L − p_d| over the episode's steps, m; stabilize: to the origin); only ``--laws avoidance``::

    python experiments/avoidance.py --leader-avoidance --layouts obstacle-field narrow-passage --laws avoidance \
        --starts 100 --out docs/results/avoidance-leader
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from agents.formation.followers import formation_episodes
from baselines.pbc_avoidance import AvoidanceGains
from pbc_envs import formation_v1
from pbc_envs.scenarios import scenario_kwargs, scenario_names
from pbc_eval.files import atomic_write_text

LAWS = ("avoidance", "leader-tracking")
#: The leader's PBC gains preset (both follower laws run beside it; see the module docstring).
LEADER_GAINS = "tuned"
MODES = ("stabilize", "track")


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
    modes: tuple[str, ...] = MODES
    """modes of the formation env (``stabilize`` and/or ``track``; ``narrow-passage`` runs in track mode only)"""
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
    braking_deceleration: float | None = AvoidanceGains.braking_deceleration
    """a of the avoidance follower's braking governor (m/s²; None: no governor, the law before it)"""
    safety_margin: float = AvoidanceGains.safety_margin
    """μ of the avoidance follower's margin map (m; 0: no margin)"""
    prediction_horizon: float = AvoidanceGains.prediction_horizon
    """τ of the avoidance follower's delay prediction (s; 0: the law on the observation as it comes)"""
    slot_fade_radius: float | None = AvoidanceGains.slot_fade_radius
    """E of the avoidance follower's slot fade (m; None: the leader pair's barrier does not fade at the slot)"""
    out: Path = Path("docs/results/avoidance")
    """folder of avoidance.json and avoidance.md"""
    leader_avoidance: bool = False
    """also run every configuration with the leader on the avoidance law (``AvoidanceLeader``), beside its PBC;
    adds the ``leader`` and leader-error columns (needs ``--laws avoidance``)"""


def env_kwargs(mode: str, layout: str, scenario: str, dt: float, seconds: float) -> dict[str, Any]:
    """The formation_v1 arguments of one configuration: the scenario's, the layout, dt, the leader-state follower
    observation and ``max_cycles = seconds / dt`` (``narrow-passage``: at most the layout's 22 s)."""
    kwargs = scenario_kwargs(mode, scenario)
    kwargs.update(mode=mode, layout=layout, dt=dt, follower_observation="leader_state")
    if layout == "narrow-passage":
        seconds = min(seconds, formation_v1.PASSAGE_SECONDS)
    kwargs["max_cycles"] = int(round(seconds / dt))
    return kwargs


def configuration(
    kwargs: dict[str, Any], law: str, starts: int, gains: AvoidanceGains, leader: str | None = None
) -> dict[str, list[Any]]:
    """One episode per start (seeds 0 … starts − 1) of ``law``, all starts in one batched vector env: per start
    (one list entry each) follower collision steps, leader–obstacle steps, smallest follower clearance, start
    clearance, formation errors (episode mean, final, RMSE), steps and whether a failure ended the episode.

    ``leader``: None (the shipped table: the leader on its PBC), or ``"pbc"`` / ``"avoidance"`` (``--leader-avoidance``:
    the leader on its PBC or on :class:`~baselines.pbc_avoidance.AvoidanceLeader`; ``law`` must be ``"avoidance"``),
    which also records the leader's error to its reference point (``leader_error``)."""
    seeds = list(range(starts))
    if law == "avoidance":
        run = formation_episodes(
            None,
            kwargs,
            seeds,
            LEADER_GAINS,
            version="v1",
            avoidance=True,
            avoidance_gains=gains,
            leader_avoidance=leader == "avoidance",
        )
    else:
        run = formation_episodes(None, kwargs, seeds, LEADER_GAINS, version="v1", follower_law=law)
    episodes = {
        "follower_steps": run["collision_steps"],
        "leader_obstacle_steps": run["leader_obstacle_steps"],
        "min_follower_clearance": run["min_clearance"],
        "start_clearance": run["start_clearance"],
        "mean_formation_error": run["mean_formation_error"],
        "final_formation_error": run["final_formation_error"],
        "rmse": run["per_start_rmse"],
        "steps": run["steps"],
        "failed": run["failed"],
    }
    if leader is not None:
        episodes["leader_error"] = run["leader_error"]
    return episodes


def summarize(episodes: dict[str, list[Any]]) -> dict[str, Any]:
    """A row's numbers from its per-start columns (:func:`configuration`)."""
    column = {key: np.asarray(values) for key, values in episodes.items()}
    steps = column["follower_steps"]
    return {
        "episodes": len(steps),
        "follower_collision_share": float(np.mean(steps > 0)),
        "follower_collision_steps_per_episode": float(np.mean(steps)),
        "leader_obstacle_share": float(np.mean(column["leader_obstacle_steps"] > 0)),
        "median_min_follower_clearance": float(np.median(column["min_follower_clearance"])),
        "min_min_follower_clearance": float(np.min(column["min_follower_clearance"])),
        "min_start_clearance": float(np.min(column["start_clearance"])),
        "mean_formation_error": float(np.mean(column["mean_formation_error"])),
        "final_formation_error": float(np.mean(column["final_formation_error"])),
        "rmse": float(np.mean(column["rmse"])),
        "failures": int(np.sum(column["failed"])),
        "truncated_early": int(np.sum(column["steps"] < column["steps"].max())),
    } | ({"leader_error": float(np.mean(column["leader_error"]))} if "leader_error" in column else {})


def gains_text(args: Args) -> str:
    """The avoidance gains of a run, as both tables' headers state them."""
    braking = "none" if args.braking_deceleration is None else f"{args.braking_deceleration:g} m/s²"
    return (
        f"keep_slots {args.keep_slots}, κ = {args.barrier_weight:g} m², δ = {args.detection_distance:g} m, "
        f"ρ = {args.approach_radius:g} m, braking deceleration {braking}, safety margin {args.safety_margin:g} m, "
        f"prediction horizon {args.prediction_horizon:g} s, slot fade radius "
        f"{'none' if args.slot_fade_radius is None else f'{args.slot_fade_radius:g} m'}"
    )


def markdown(rows: list[dict[str, Any]], free: list[dict[str, Any]], args: Args) -> str:
    lines = [
        f"`python experiments/avoidance.py --starts {args.starts}` (dt {list(args.dts)}, {gains_text(args)}): "
        f"{args.starts} seeded collision-free starts per "
        f"row, {args.seconds:g} s episodes (narrow-passage: at most the layout's "
        f"{formation_v1.PASSAGE_SECONDS:g} s), the leader on its {LEADER_GAINS} PBC (it avoids nothing). "
        "Follower collision: a "
        "step in which a follower's body overlaps another robot or an obstacle. Clearances: each episode's smallest "
        "follower clearance (start included), their median and minimum over the episodes; start: the smallest "
        "clearance of any robot at any start. Ended early: episodes ended by a failure.",
        "",
        "| mode | layout | scenario | dt (s) | follower law | episodes with a follower collision | follower "
        "collision steps / episode | episodes with a leader–obstacle collision | median min follower clearance (m) "
        "| min (m) | start (m) | ended early |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        s = row["summary"]
        lines.append(
            f"| {row['mode']} | {row['layout']} | {row['scenario']} | {row['dt']:g} | {row['law']} | "
            f"{s['follower_collision_share']:.0%} | {s['follower_collision_steps_per_episode']:.1f} | "
            f"{s['leader_obstacle_share']:.0%} | {s['median_min_follower_clearance']:.3f} | "
            f"{s['min_min_follower_clearance']:.3f} | {s['min_start_clearance']:.3f} | "
            f"{s['failures']}/{s['episodes']} |"
        )
    lines += [
        "",
        "Free space (paper layout, nominal): formation error |p_i − p_L − r_i| (m, mean over followers and starts; "
        "episode mean: over the episode's steps, the start excluded).",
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


def leader_markdown(rows: list[dict[str, Any]], args: Args) -> str:
    """The ``--leader-avoidance`` table: each configuration beside the leader on its PBC and on the avoidance law."""
    lines = [
        f"`python experiments/avoidance.py --leader-avoidance --starts {args.starts} --layouts "
        f"{' '.join(args.layouts)} --laws avoidance --dts {' '.join(format(dt, 'g') for dt in args.dts)}` "
        f"(scenarios {list(args.scenarios)}, {gains_text(args)}): "
        f"{args.starts} seeded collision-free starts per row, {args.seconds:g} s episodes (narrow-passage: at most "
        f"the layout's {formation_v1.PASSAGE_SECONDS:g} s), the followers on the avoidance PBC. Leader `pbc`: its "
        f"{LEADER_GAINS} PBC (it avoids nothing); `avoidance`: the avoidance law on its reference point and the "
        "static obstacles (`leader_avoidance=True`). Leader error: its distance |p_L − p_d| to the reference point "
        "(stabilize: to the origin), mean over the episode's steps and the starts; formation error: the followers' "
        "|p_i − p_L − r_i|, likewise. Clearances as in the avoidance table.",
        "",
        "| mode | layout | scenario | dt (s) | leader | episodes with a leader–obstacle collision | episodes with a "
        "follower collision | follower collision steps / episode | median min follower clearance (m) | min (m) "
        "| start (m) | leader error (m) | formation error (m) | ended early |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        s = row["summary"]
        lines.append(
            f"| {row['mode']} | {row['layout']} | {row['scenario']} | {row['dt']:g} | {row['leader']} | "
            f"{s['leader_obstacle_share']:.0%} | {s['follower_collision_share']:.0%} | "
            f"{s['follower_collision_steps_per_episode']:.1f} | {s['median_min_follower_clearance']:.3f} | "
            f"{s['min_min_follower_clearance']:.3f} | {s['min_start_clearance']:.3f} | {s['leader_error']:.3f} | "
            f"{s['mean_formation_error']:.3f} | {s['failures']}/{s['episodes']} |"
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
    text = leader_markdown(rows, args) if args.leader_avoidance else markdown(rows, free, args)
    atomic_write_text(args.out / "avoidance.md", text)
    return text


def check(args: Args) -> None:
    """Refuse bad arguments, naming them (SystemExit), before any row runs."""
    for name, values, allowed in (
        ("--laws", args.laws, LAWS),
        ("--modes", args.modes, MODES),
        ("--layouts", args.layouts, formation_v1.LAYOUTS),
        ("--scenarios", args.scenarios, tuple(scenario_names())),
    ):
        if not values or not set(values) <= set(allowed):
            raise SystemExit(f"{name} must be among {list(allowed)}, got {list(values)}")
    if args.leader_avoidance and tuple(args.laws) != ("avoidance",):
        raise SystemExit(
            f"--leader-avoidance runs the avoidance followers beside both leaders: it needs --laws avoidance, "
            f"got {list(args.laws)}"
        )
    if args.starts < 1:
        raise SystemExit(f"--starts must be >= 1, got {args.starts}")
    if not args.seconds > 0 or not args.dts or not all(dt > 0 for dt in args.dts):
        raise SystemExit(f"--seconds and every --dts must be > 0, got {args.seconds} and {list(args.dts)}")
    if any(int(round(args.seconds / dt)) < 1 for dt in args.dts):
        raise SystemExit(f"--seconds {args.seconds} must hold at least one step of every --dts {list(args.dts)}")


def main(argv: list[str] | None = None) -> None:
    args = tyro.cli(Args, args=argv)
    check(args)
    try:
        gains = AvoidanceGains(
            keep_slots=args.keep_slots,
            barrier_weight=args.barrier_weight,
            detection_distance=args.detection_distance,
            approach_radius=args.approach_radius,
            braking_deceleration=args.braking_deceleration,
            safety_margin=args.safety_margin,
            prediction_horizon=args.prediction_horizon,
            slot_fade_radius=args.slot_fade_radius,
        )
    except ValueError as error:
        raise SystemExit(
            f"--barrier-weight, --detection-distance, --approach-radius, --braking-deceleration, --safety-margin, "
            f"--prediction-horizon, --slot-fade-radius: {error}"
        ) from None

    # seeding: start k of every row is reset(seed=k), k < starts (formation k of the row's vector env); the laws
    # and the leader's law are deterministic, so a row's numbers depend on nothing else
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    leaders: tuple[str | None, ...] = ("pbc", "avoidance") if args.leader_avoidance else (None,)
    began = time.time()
    for mode in [mode for mode in MODES if mode in args.modes]:
        for layout in args.layouts:
            if layout == "narrow-passage" and mode != "track":
                continue
            for scenario in args.scenarios:
                for dt in args.dts:
                    for law, leader in [(law, leader) for law in args.laws for leader in leaders]:
                        started = time.time()
                        kwargs = env_kwargs(mode, layout, scenario, dt, args.seconds)
                        episodes = configuration(kwargs, law, args.starts, gains, leader)
                        summary = summarize(episodes)
                        rows.append(
                            {"mode": mode, "layout": layout, "scenario": scenario, "dt": dt, "law": law}
                            | ({} if leader is None else {"leader": leader})
                            | {"summary": summary, "seconds_taken": time.time() - started, "episodes": episodes}
                        )
                        write(args, rows, began)  # after every row: a cut-short run keeps what it measured
                        print(
                            f"{mode} {layout} {scenario} dt={dt} {law}"
                            f"{'' if leader is None else ' leader=' + leader}: follower collisions in "
                            f"{summary['follower_collision_share']:.0%} of episodes, "
                            f"{summary['follower_collision_steps_per_episode']:.1f} steps/episode, min clearance "
                            f"{summary['min_min_follower_clearance']:.3f} m ({time.time() - started:.0f} s, "
                            f"{time.time() - began:.0f} s in all)",
                            flush=True,
                        )
    print(write(args, rows, began))


if __name__ == "__main__":
    main()
