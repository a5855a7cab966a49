"""How often the formation PBC collides on formation_v1's layouts: the baseline in which nothing avoids anything.

For each mode and layout (:data:`pbc_envs.formation_v1.LAYOUTS`) and each follower law (the paper's, and
``"leader-tracking"`` with ``follower_observation="leader_state"``, and each behind the CBF-QP safety filter,
``<law>+cbf``, :class:`baselines.SafetyFilter`), ``starts`` seeded starts (seeds 0, 1, …) run the layout's
episode (60 s; ``narrow-passage`` 22 s, :data:`pbc_envs.formation_v1.PASSAGE_SECONDS`) at dt = 0.05 with the
*tuned* gains of ``baselines.PBCFormation.for_env`` (:data:`GAINS`) acting on the v0 part of the observations
(:meth:`~pbc_envs.formation_v1.FormationV1ParallelEnv.v0_observations`): the leader on its tuned PBC (on the paper
gains its tracker wanders metres off its line on ``narrow-passage`` and hits the obstacles in most episodes), the
paper follower law on the tuned preset too (the tracker's in track mode, ``formation_stabilizer``'s in stabilize
mode), the leader-tracking law on its defaults (the same under both presets). Counted: the episodes in which
any robot collides at least once, the median over episodes of the smallest clearance (m) and of the smallest
centre distance between two robots (m). The bodies are the default discs (1.342 m for the paper's robot).

    python experiments/formation_v1_collisions.py --starts 10 --out docs/results/formation-v1-collisions  # ~16 min
    python experiments/formation_v1_collisions.py --starts 5 --laws paper paper+cbf
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from baselines import PBCFormation, SafetyFilter
from pbc_envs import formation_v1

LAWS = {"paper": "relative_pose", "leader-tracking": "leader_state"}
#: The gains preset of ``PBCFormation.for_env`` (leader and paper follower law; see the module docstring).
GAINS = "tuned"
#: ``<law>+cbf``: the law behind the CBF-QP safety filter (:class:`baselines.SafetyFilter`).
FILTERED = "+cbf"


def run(mode: str, layout: str, law: str, seed: int) -> tuple[bool, float, float]:
    """One episode: ``(collided, smallest clearance (m), smallest robot centre distance (m))``."""
    base = law.removesuffix(FILTERED)
    env = formation_v1.parallel_env(mode=mode, layout=layout, dt=0.05, follower_observation=LAWS[base])
    policy = PBCFormation.for_env(env, gains=GAINS, follower_law=base)
    if law.endswith(FILTERED):
        policy = SafetyFilter.for_env(env, policy)
    observations, infos = env.reset(seed=seed)
    collided, clearance, distance = False, np.inf, np.inf
    while True:
        collided |= any(info["collision"] for info in infos.values())
        clearance = min(clearance, min(info["min_clearance"] for info in infos.values()))
        gaps = np.hypot(*(env.states[:, None, :2] - env.states[None, :, :2]).transpose(2, 0, 1))
        distance = min(distance, float(gaps[~np.eye(len(gaps), dtype=bool)].min()))
        if not env.agents:
            return collided, clearance, distance
        observations, _, _, _, infos = env.step(policy.act(env.v0_observations(observations)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=20)
    parser.add_argument("--laws", nargs="+", default=[*LAWS, *(law + FILTERED for law in LAWS)])
    parser.add_argument("--layouts", nargs="+", default=list(formation_v1.LAYOUTS))
    parser.add_argument("--out", type=Path, default=None, help="also write the table to OUT/collisions.md")
    options = parser.parse_args()
    starts = options.starts
    lines = [
        "| mode | layout | follower law | episodes colliding | median min clearance (m) | median min distance (m) |",
        "|---|---|---|---|---|---|",
    ]
    print("\n".join(lines))
    for mode in ("stabilize", "track"):
        for layout in options.layouts:
            if layout == "narrow-passage" and mode != "track":
                continue
            for law in options.laws:
                results = [run(mode, layout, law, seed) for seed in range(starts)]
                hits = sum(result[0] for result in results)
                clearance = float(np.median([result[1] for result in results]))
                distance = float(np.median([result[2] for result in results]))
                lines.append(f"| {mode} | {layout} | {law} | {hits}/{starts} | {clearance:.2f} | {distance:.2f} |")
                print(lines[-1], flush=True)
    if options.out is not None:
        options.out.mkdir(parents=True, exist_ok=True)
        (options.out / "collisions.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
