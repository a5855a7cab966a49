"""The formation through ``narrow-passage`` as a GIF: bodies and obstacles drawn to scale, one seeded start.

The followers run the leader-tracking law (``follower_observation="leader_state"``, ``--gains``, default tuned)
behind the CBF-QP safety filter (:class:`baselines.SafetyFilter`), the leader its own PBC along the reference
between the two obstacles; :mod:`pbc_envs.formation_v1`'s ``layout="narrow-passage"``, track mode, dt = 0.05 s,
until the layout's episode ends (22 s, :data:`pbc_envs.formation_v1.PASSAGE_SECONDS`). The start is
``--seed`` (default 0, the first test start: not picked), and the caption line the script prints says whether any
robot touched another or an obstacle on the way (``infos[agent]["collision"]``) and the smallest clearance.

    python experiments/narrow_passage_video.py --out docs/results/narrow-passage     # ~1 min, narrow_passage.gif
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from baselines import PBCFormation, SafetyFilter
from pbc_envs import formation_v1


@dataclass
class Args:
    """Arguments of the video."""

    seed: int = 0
    """the seeded start (seed 0: the first test start)"""
    gains: str = "tuned"
    """the PBC gains preset of leader and followers (tuned: the leader keeps to its path through the gap)"""
    mode: str = "track"
    """formation mode (track: the leader follows its reference through the passage)"""
    every: int = 3
    """keep every ``every``-th env step as a frame (dt = 0.05 s: 0.15 s a frame)"""
    fps: int = 20
    """frames per second of the GIF"""
    out: Path = Path("results/narrow-passage")
    """folder of ``narrow_passage.gif`` and ``narrow_passage.md`` (the caption)"""


def main(args: Args) -> str:
    import imageio.v2 as imageio

    # seeding: the env's own generator from --seed (starts, plants); nothing else draws
    env = formation_v1.parallel_env(
        mode=args.mode, layout="narrow-passage", dt=0.05, follower_observation="leader_state", render_mode="rgb_array"
    )
    policy = SafetyFilter.for_env(env, PBCFormation.for_env(env, gains=args.gains, follower_law="leader-tracking"))
    observations, infos = env.reset(seed=args.seed)
    frames, collided, clearance, step = [], False, np.inf, 0
    while env.agents:
        if step % args.every == 0:
            frames.append(env.render()[::2, ::2])  # half size: a README-sized GIF
        observations, _, _, _, infos = env.step(policy.act(env.v0_observations(observations)))
        collided |= any(info["collision"] for info in infos.values())
        clearance = min(clearance, min(info["min_clearance"] for info in infos.values()))
        step += 1
    env.close()
    args.out.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(args.out / "narrow_passage.gif", frames, duration=1000 / args.fps, loop=0)
    contact = "a robot touched another or an obstacle" if collided else "no contact"
    caption = (
        f"`narrow-passage`, {args.mode} mode, seed {args.seed}, {step * 0.05:.0f} s at dt = 0.05 s: the "
        f"leader-tracking followers behind the CBF-QP filter; {contact}"
        f", smallest clearance {clearance:.2f} m "
        f"(`python experiments/narrow_passage_video.py --out {args.out}`)."
    )
    (args.out / "narrow_passage.md").write_text(caption + "\n")
    print(caption)
    return caption


if __name__ == "__main__":
    main(tyro.cli(Args))
