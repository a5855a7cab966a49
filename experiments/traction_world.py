"""The traction world's controller table: PBCs, classical laws and both NMPCs on slipping floors and lagging motors.

Every policy runs the same seeded test starts (seed 0, the comparison's test seed) of every scenario, 60 s at
dt = 0.05: ``nominal``, ``combined``, the traction world's ``wet``, ``ice``, ``lagging-motors`` and its two OOD rows
``ood-black-ice``, ``ood-worn-motors`` (``pbc_envs.scenarios``). Per row: mean position RMSE (m), mean final
position error (m), failed episodes, and for the NMPCs the solve time (median and p99, ms), the real-time factor
dt / p99 and the solves that failed or fell back. ``nmpc-oracle`` knows the true plant (traction and motors
included, and its state, slip too): it is the bound of what a controller can reach, not a deployable controller;
it is slow (a stiff 8-state model under the env's RK4), so it runs ``oracle_starts`` of the starts only.

    python experiments/traction_world.py                                    # about 1.5 h on one core
    python experiments/traction_world.py --starts 2 --oracle-starts 1 --scenarios wet --tasks track --out /tmp/tw
    python experiments/traction_world.py --policies pbc-tuned nmpc --starts 2 --oracle-starts 0 \
        --out docs/results/nmpc-timing                                      # the solve-time benchmark, quiet machine

Writes ``<out>/traction_world.json`` and ``<out>/traction_world.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from baselines.nmpc import DEFAULT_SOLVER, NMPC, SOLVERS
from pbc_envs.scenarios import TRACTION_TEST_SCENARIOS, scenario_kwargs
from pbc_eval.files import atomic_write_text
from pbc_eval.harness import NMPC_MODELS, evaluate_batch, make_policy, nmpc_policy, scenario_set

TEST_SEED = 0
SCENARIOS = TRACTION_TEST_SCENARIOS
POLICIES = {"track": ("pbc", "pbc-tuned", "kanayama", "nmpc", "nmpc-oracle"),
            "stabilize": ("pbc", "pbc-tuned", "polar", "nmpc", "nmpc-oracle")}  # fmt: skip


@dataclass
class Args:
    """Arguments of ``experiments/traction_world.py``."""

    tasks: tuple[str, ...] = ("track", "stabilize")
    """tasks"""
    scenarios: tuple[str, ...] = SCENARIOS
    """scenarios (names of pbc_envs.scenarios)"""
    starts: int = 20
    """test starts per scenario (seed 0)"""
    oracle_starts: int = 3
    """of those, the starts nmpc-oracle runs (the first ones)"""
    oracle_scenarios: tuple[str, ...] = ("wet", "ice", "lagging-motors")
    """scenarios nmpc-oracle runs"""
    policies: tuple[str, ...] = ()
    """the policies to run, among each task's (:data:`POLICIES`); empty: all of them. The NMPC's solve-time
    benchmark is ``--policies pbc-tuned nmpc --starts 2 --oracle-starts 0`` on a machine doing nothing else (the
    tuned PBC's wall time beside the NMPC's is the peer)"""
    solvers: tuple[str, ...] = (DEFAULT_SOLVER,)
    """the NLP solvers the NMPC rows run (``baselines.nmpc.SOLVERS``), each on the same starts: one row per solver,
    the policy named e.g. ``nmpc[ipopt]`` for a solver other than the default (FATROP, the shipped rows)"""
    out: Path = Path("docs/results")
    """where the JSON and the table go"""


def run(policy: str, task: str, scenario: str, seeds: list[int], solver: str = DEFAULT_SOLVER) -> dict:
    made: list = []

    def factory(env):
        made.append(nmpc_policy(policy, env, solver) if policy in NMPC_MODELS else make_policy(policy, env, task))
        return made[-1]

    began = time.perf_counter()
    metrics = evaluate_batch(factory, task, seeds, scenario_kwargs(task, scenario))
    row = {
        "policy": policy if solver == DEFAULT_SOLVER else f"{policy}[{solver}]",
        "task": task,
        "scenario": scenario,
        "starts": len(seeds),
        "rmse": float(np.mean(metrics["rmse_position"])),
        "final_error": float(np.mean(metrics["final_position_error"])),
        "failures": int(np.sum(metrics["failed"])),
        "wall_time_s": round(time.perf_counter() - began, 1),
    }
    if isinstance(made[0], NMPC):
        row.update(made[0].statistics.summary(made[0].dt))
    if policy == "nmpc-oracle":  # the bound against the no-slip tuned PBC on the same starts (the 1.3×)
        no_slip = float(np.mean(evaluate_batch("pbc-tuned", task, seeds, {})["rmse_position"]))
        row["ratio_to_no_slip_pbc"] = row["rmse"] / no_slip
    print(json.dumps(row), flush=True)
    return row


def table(rows: list[dict]) -> str:
    lines = [
        "| task | scenario | policy | starts | RMSE (m) | final error (m) | failures | solve ms median / p99 | "
        "real-time factor | failed solves / fallbacks | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        timing, falls = "–", "–"
        if "solves" in row:
            timing = f"{row['solve_ms_median']:.1f} / {row['solve_ms_p99']:.1f}"
            falls = f"{row['failed_solves']} / {row['shifted_fallbacks'] + row['pbc_fallbacks']}"
        factor = f"{row['real_time_factor']:.2f}" if "solves" in row else "–"
        name = row["policy"]
        if "ratio_to_no_slip_pbc" in row:
            name = f"{name} (bound; {row['ratio_to_no_slip_pbc']:.2f}× the no-slip tuned PBC on its starts)"
        lines.append(f"| {row['task']} | `{row['scenario']}` | {name} | {row['starts']} | {row['rmse']:.3f} | "
                     f"{row['final_error']:.3f} | {row['failures']} | {timing} | {factor} | {falls} | "
                     f"{row['wall_time_s']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(args: Args) -> None:
    unknown = set(args.policies) - {name for names in POLICIES.values() for name in names}
    if unknown:
        raise SystemExit(f"--policies: unknown {sorted(unknown)}; each task's policies are {POLICIES}")
    if set(args.solvers) - set(SOLVERS) or not args.solvers:
        raise SystemExit(f"--solvers: each must be one of {list(SOLVERS)}, got {list(args.solvers)}")
    rows = []
    out_json = args.out / "traction_world.json"
    for task in args.tasks:
        seeds = [s.seed for s in scenario_set(task, args.starts, seed=TEST_SEED, include_paper=False)]
        for scenario in args.scenarios:
            for policy in POLICIES[task]:
                if args.policies and policy not in args.policies:
                    continue
                if policy == "nmpc-oracle" and (scenario not in args.oracle_scenarios or not args.oracle_starts):
                    continue
                chosen = seeds[: args.oracle_starts] if policy == "nmpc-oracle" else seeds
                for solver in args.solvers if policy in NMPC_MODELS else (DEFAULT_SOLVER,):
                    rows.append(run(policy, task, scenario, chosen, solver))
                args.out.mkdir(parents=True, exist_ok=True)
                atomic_write_text(out_json, json.dumps(rows, indent=1) + "\n")
    atomic_write_text(args.out / "traction_world.md", table(rows))
    print(table(rows))


if __name__ == "__main__":
    main(tyro.cli(Args))
