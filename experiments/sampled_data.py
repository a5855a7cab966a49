"""The storage at the env's time step, and coordinated stabilization that converges (one script, two tables).

1. **Sampled-data PBC** (:mod:`baselines.sampled_data`): the continuous-time law and its sampled-data form at
   dt = 0.05 s, 60 s, on the README's starts (``pbc-eval``'s paper scenario + 20 seeded starts) of every task —
   stabilize, track and the formation in track mode (leader tracker, followers on the shifted reference) — under
   the nominal plant (where the guarantee holds) and ``combined`` (model mismatch, delay, noise: reported).
   Counted per step and agent: storage rises above 1e-9 (``storage_function(obs)``), the steps the search flagged
   infeasible (no input in the box keeps the next storage from rising), rises at the other steps.
2. **Coordinated stabilization** (``formation_v0`` mode ``"stabilize"``, dt = 0.01 s, 60 s): the paper's follower
   law (28) beside ``follower_law="leader-tracking"`` (the followers' positions track the leader's shifted
   trajectory, :mod:`baselines.pbc_position_follower`) and ``"leader-pose-tracking"`` (the tracker on the leader's
   shifted pose, the first route tried), worst follower's formation error |p_i − p_L − r_i| at 60 s
   from the paper scenario and over 20 seeded starts.

    python experiments/sampled_data.py --out docs/results/sampled-data      # about 30 min on 1 core
    python experiments/sampled_data.py --out docs/results/sampled-data --parts coordinated   # that table only

``--parts coordinated`` recomputes the second table and keeps the first from the folder's ``summary.json``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

from baselines import PBCFormation, pbc_for_env
from pbc_envs import formation_v0
from pbc_envs.scenarios import make_env, scenario_kwargs
from pbc_eval.files import atomic_write_text
from pbc_eval.harness import TASKS, scenario_set

#: A storage rise counts when Ĥ(o_{k+1}) − Ĥ(o_k) exceeds this (J).
RISE = 1e-9


@dataclass
class Args:
    """Arguments of ``experiments/sampled_data.py``."""

    out: Path = Path("results/sampled-data")
    """folder of summary.json, summary.md and the figures"""
    episodes: int = 20
    """seeded starts per task besides the paper scenario (pbc-eval's, seed 0)"""
    seconds: float = 60.0
    """episode length (s)"""
    formation_dt: float = 0.01
    """control period of the coordinated-stabilization table (s)"""
    figures: bool = True
    """write the figures"""
    parts: tuple[Literal["sampled-data", "coordinated"], ...] = ("sampled-data", "coordinated")
    """tables to compute; a table left out is read from ``<out>/summary.json`` (which must then exist)"""


def _counts(storages: list[float], infeasible: list[bool]) -> dict[str, float]:
    rises = np.diff(np.asarray(storages))
    flagged = np.asarray(infeasible[: len(rises)], dtype=bool)
    return {
        "rises": int(np.sum(rises > RISE)),
        "max_rise": float(max(0.0, rises.max())) if rises.size else 0.0,
        "infeasible": int(flagged.sum()),
        "rises_at_feasible_steps": int(np.sum((rises > RISE) & ~flagged)),
    }


def single_robot_episode(env, policy, task: str, sampled: bool, start, seconds: float) -> dict:
    """One episode of ``policy`` (``sampled``: a sampled-data form) on ``env`` from ``start``; storage and errors."""
    options = None if start.initial_state is None else {"state": list(start.initial_state)}
    obs, _ = env.reset(seed=start.seed, options=options)
    storages, flagged, errors = [policy.storage_function(obs)], [], []
    steps = int(round(seconds / env.unwrapped.dt))
    failed = False
    for _ in range(steps):
        action, _ = policy.predict(obs)
        flagged.append(bool(sampled and policy.last_infeasible[0]))
        obs, _, terminated, truncated, info = env.step(action)
        storages.append(policy.storage_function(obs))
        errors.append(info[TASKS[task].error_key])
        if terminated or truncated:
            failed = bool(terminated)
            break
    return {**_counts(storages, flagged), "rmse": float(np.sqrt(np.mean(np.square(errors)))),
            "final": float(errors[-1]), "failed": failed, "storages": storages}  # fmt: skip


def formation_env(mode: str, scenario: str, law: str, seconds: float, dt: float | None = None):
    """The formation env of a scenario (``law`` picks the follower observation), ``seconds`` long."""
    kwargs = dict(scenario_kwargs("track", scenario)) if scenario != "nominal" else {}
    if dt is not None:
        kwargs["dt"] = dt
    observation = "leader_state" if law.startswith("leader-") else "relative_pose"
    env = formation_v0.parallel_env(mode=mode, follower_observation=observation, **kwargs)
    env.max_cycles = int(round(seconds / env.config.dt))
    return env


def formation_episode(env, policy, seed: int | None) -> dict:
    """One formation episode (``seed`` None: the paper scenario); per-agent storage counts and formation errors."""
    sampled = policy.leader.sampled_data
    options = {"states": formation_v0.PAPER_INITIAL_STATES[env.mode]} if seed is None else None
    obs, _ = env.reset(seed=0 if seed is None else seed, options=options)
    storages = {name: [value] for name, value in policy.storage(obs).items()}
    flagged: dict[str, list[bool]] = {name: [] for name in storages}
    errors, failed = [], False
    while env.agents:
        actions = policy.act(obs)
        if sampled:
            flagged[formation_v0.LEADER].append(bool(policy.leader.last_infeasible[0]))
            for name, value in zip(
                [n for n in obs if n != formation_v0.LEADER], policy.follower.last_infeasible, strict=True
            ):
                flagged[name].append(bool(value))
        else:
            for name in flagged:
                flagged[name].append(False)
        obs, _, terminations, _, _ = env.step(actions)
        for name, value in policy.storage(obs).items():
            storages[name].append(value)
        errors.append(float(env.formation_errors().max()))
        failed = failed or any(terminations.values())
    counts = [_counts(storages[name], flagged[name]) for name in storages]
    merged = {key: sum(c[key] for c in counts) for key in ("rises", "infeasible", "rises_at_feasible_steps")}
    merged["max_rise"] = max(c["max_rise"] for c in counts)
    return {**merged, "rmse": float(np.sqrt(np.mean(np.square(errors)))), "final": errors[-1], "failed": failed,
            "errors": errors}  # fmt: skip


def sampled_data_table(args: Args) -> list[dict]:
    rows = []
    for task in ("stabilize", "track", "formation-track"):
        starts = scenario_set("track" if task == "formation-track" else task, args.episodes, seed=0)
        for scenario in ("nominal", "combined"):
            for gains in ("paper", "tuned"):
                for sampled in (False, True):
                    began = time.perf_counter()
                    if task == "formation-track":
                        env = formation_env("track", scenario, "paper", args.seconds)
                        policy = PBCFormation.for_env(env, gains=gains, sampled_data=sampled)
                        seeds = [None] + [s.seed for s in starts if s.kind == "random"]
                        episodes = [formation_episode(env, policy, seed) for seed in seeds]
                    else:
                        env = make_env(task, scenario)
                        policy = pbc_for_env(env, gains, sampled_data=sampled)
                        episodes = [single_robot_episode(env, policy, task, sampled, s, args.seconds) for s in starts]
                    row = {
                        "task": task, "scenario": scenario, "gains": gains, "sampled_data": sampled,
                        "episodes": len(episodes),
                        **{key: int(sum(e[key] for e in episodes))
                           for key in ("rises", "infeasible", "rises_at_feasible_steps")},
                        "max_rise": max(e["max_rise"] for e in episodes),
                        "rmse": float(np.mean([e["rmse"] for e in episodes])),
                        "final": float(np.mean([e["final"] for e in episodes])),
                        "failures": int(sum(e["failed"] for e in episodes)),
                        "wall_s": round(time.perf_counter() - began, 1),
                    }  # fmt: skip
                    print(json.dumps(row), flush=True)
                    rows.append(row)
    return rows


def coordinated_table(args: Args) -> list[dict]:
    rows = []
    for law in ("paper", "leader-tracking", "leader-pose-tracking"):
        for gains in ("paper", "tuned"):
            began = time.perf_counter()
            env = formation_env("stabilize", "nominal", law, args.seconds, args.formation_dt)
            policy = PBCFormation.for_env(env, gains=gains, follower_law=law)
            paper = formation_episode(env, policy, None)
            seeded = [
                formation_episode(env, policy, int(s)) for s in np.random.SeedSequence(0).generate_state(args.episodes)
            ]
            finals = [e["final"] for e in seeded]
            row = {
                "follower_law": law, "gains": gains, "paper_start": paper["errors"][0] if paper["errors"] else 0.0,
                "paper_final": paper["final"], "seeded_median": float(np.median(finals)),
                "seeded_worst": float(np.max(finals)),
                "failures": int(paper["failed"] + sum(e["failed"] for e in seeded)),
                "storage_rises": int(paper["rises"] + sum(e["rises"] for e in seeded)),
                "wall_s": round(time.perf_counter() - began, 1), "paper_errors": paper["errors"],
            }  # fmt: skip
            print(json.dumps({k: v for k, v in row.items() if k != "paper_errors"}), flush=True)
            rows.append(row)
    return rows


def _metres(value: float) -> str:
    """A distance for the tables: three decimals, or two significant digits below 1 cm."""
    return f"{value:.3f}" if value >= 0.01 else f"{value:.1e}"


def markdown(sampled: list[dict], coordinated: list[dict], args: Args) -> str:
    lines = [
        f"Storage at dt = 0.05 s, {args.seconds:g} s, paper scenario + {args.episodes} seeded starts per task "
        f"(formation: every agent): rises above {RISE:g} J, steps the search flagged infeasible, rises at the other "
        "steps.",
        "",
        "| task | scenario | gains | law | rises | largest rise | infeasible steps | rises at feasible steps "
        "| RMSE (m) | final error (m) | failures |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sampled:
        law = "sampled-data" if r["sampled_data"] else "continuous"
        lines.append(
            f"| {r['task']} | {r['scenario']} | {r['gains']} | {law} | {r['rises']} | {r['max_rise']:.1e} | "
            f"{r['infeasible'] if r['sampled_data'] else '–'} | {r['rises_at_feasible_steps']} | {r['rmse']:.4f} | "
            f"{r['final']:.4f} | {r['failures']} |"
        )
    lines += [
        "",
        f"Coordinated stabilization (formation_v0, mode stabilize, dt = {args.formation_dt:g} s, {args.seconds:g} s): "
        f"worst follower's |p_i − p_L − r_i| at the end, from the paper scenario and over {args.episodes} seeded "
        "starts.",
        "",
        "| follower law | gains | paper scenario after one step (m) | paper scenario at end (m) | seeded median (m) "
        "| seeded worst (m) | failures | storage rises (leader and followers) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in coordinated:
        lines.append(
            f"| {r['follower_law']} | {r['gains']} | {_metres(r['paper_start'])} | {_metres(r['paper_final'])} | "
            f"{_metres(r['seeded_median'])} | {_metres(r['seeded_worst'])} | {r['failures']} | {r['storage_rises']} |"
        )
    return "\n".join(lines) + "\n"


def figures(args: Args, coordinated: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    start = scenario_set("track", 0, seed=0)[0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    env = make_env("track", "nominal")
    for sampled, style in ((False, "-"), (True, "--")):
        episode = single_robot_episode(env, pbc_for_env(env, "paper", sampled), "track", sampled, start, args.seconds)
        times = np.arange(len(episode["storages"])) * 0.05
        label = f"{'sampled-data' if sampled else 'continuous-time'} law ({episode['rises']} rises)"
        axes[0].semilogy(times, episode["storages"], style, label=label)
    axes[0].set(xlabel="t (s)", ylabel="Ĥ (J)", title="Paper tracker at dt = 0.05 s, paper scenario")
    axes[0].legend()
    for row in coordinated:
        if row["gains"] == "tuned" and "paper_errors" in row:
            times = np.arange(1, len(row["paper_errors"]) + 1) * args.formation_dt
            axes[1].semilogy(times, row["paper_errors"], label=f"follower law {row['follower_law']}")
    axes[1].set(xlabel="t (s)", ylabel="worst |p_i − p_L − r_i| (m)", title="Coordinated stabilization (Fig. 3), tuned")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(args.out / "sampled_data.png", dpi=110)
    plt.close(fig)


def fig3_figures(args: Args) -> list[Path]:
    """Fig. 3 (poses against their targets, 60 s from the paper scenario, dt = formation_dt) for the paper's follower
    law and for ``"leader-tracking"``, side by side in ``<out>/fig3_<law>.png``."""
    import matplotlib

    matplotlib.use("Agg")
    from pbc_eval.formation import run_formation_scenario
    from pbc_eval.formation_figures import plot_formation_poses

    return [
        plot_formation_poses(
            run_formation_scenario("stabilize", args.seconds, args.formation_dt, follower_law=law),
            args.out / f"fig3_{law}.png",
        )
        for law in ("paper", "leader-tracking")
    ]


def main(args: Args) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    previous = {}
    if set(args.parts) != {"sampled-data", "coordinated"}:
        summary = args.out / "summary.json"
        if not summary.is_file():
            raise SystemExit(f"--parts {' '.join(args.parts)} keeps the other table from {summary}, which is missing")
        previous = json.loads(summary.read_text())
    sampled = sampled_data_table(args) if "sampled-data" in args.parts else previous["sampled_data"]
    coordinated = coordinated_table(args) if "coordinated" in args.parts else previous["coordinated"]
    results = {"settings": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()},
               "sampled_data": sampled,
               "coordinated": [{k: v for k, v in r.items() if k != "paper_errors"} for r in coordinated]}  # fmt: skip
    atomic_write_text(args.out / "summary.json", json.dumps(results, indent=2))
    atomic_write_text(args.out / "summary.md", markdown(sampled, coordinated, args))
    if args.figures:
        figures(args, coordinated)
        fig3_figures(args)
    print(markdown(sampled, coordinated, args))


if __name__ == "__main__":
    main(tyro.cli(Args))
