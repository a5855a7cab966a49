"""Sphinx configuration of the pbc-envs documentation site (``make docs``: warnings are errors).

The env pages take their manual from the env classes' docstrings (the Gymnasium convention: spaces with units,
reward, episode end, arguments, version history), the controllers' pages their math from the law modules, and the
results pages include the tables the README's commands write (``docs/results/*/summary.md``) — nothing is copied.
Before the build, :func:`write_frames` renders one frame of each env into ``_generated/``.
"""

from __future__ import annotations

import inspect
import os
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")

import pbc_envs  # noqa: E402

project = "pbc-envs"
author = "pbc-envs maintainers"
release = version = pbc_envs.__version__
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax", "sphinx.ext.viewcode"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
exclude_patterns = ["_build", "results/**", "_generated/*.md"]
html_theme = "furo"
html_title = f"pbc-envs {release}"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True  # "Attributes:" as fields (dataclass fields are documented once, by autodoc)
suppress_warnings = ["myst.header", "myst.xref_missing", "docutils"]
nitpicky = False


def write_frames(app) -> None:
    """One rendered frame per env (``render_mode="rgb_array"``, a seeded start, 40 PBC steps) and each env's
    class docstring as Markdown (its manual), into ``_generated/``."""
    import gymnasium as gym
    import matplotlib.pyplot as plt

    from baselines import PBCFormation, pbc_for_env
    from pbc_envs import formation_v0, formation_v1, formation_vector
    from pbc_envs.envs.stabilize import DiffDriveStabilizeEnv
    from pbc_envs.envs.track import DiffDriveTrackEnv

    out = HERE / "_generated"
    out.mkdir(exist_ok=True)
    for name, env_id in (("stabilize", "pbc_envs/DiffDriveStabilize-v2"), ("track", "pbc_envs/DiffDriveTrack-v2")):
        env = gym.make(env_id, render_mode="rgb_array")
        obs, _ = env.reset(seed=0)
        policy = pbc_for_env(env, "tuned")
        for _ in range(40):
            obs, *_ = env.step(policy.predict(obs)[0])
        plt.imsave(out / f"{name}.png", env.render())
        env.close()
    formation = formation_v0.parallel_env(mode="track", render_mode="rgb_array")
    observations, _ = formation.reset(seed=0)
    policy = PBCFormation.for_env(formation, gains="tuned")
    for _ in range(40):
        observations, *_ = formation.step(policy.act(observations))
    plt.imsave(out / "formation.png", formation.render())
    bodies = formation_v1.parallel_env(mode="track", layout="narrow-passage", render_mode="rgb_array")
    observations, _ = bodies.reset(seed=0)
    policy = PBCFormation.for_env(bodies, gains="tuned")
    for _ in range(200):
        observations, *_ = bodies.step(policy.act(bodies.v0_observations(observations)))
    plt.imsave(out / "formation_v1.png", bodies.render())
    manuals = {
        "stabilize": DiffDriveStabilizeEnv,
        "track": DiffDriveTrackEnv,
        "formation": formation_v0,
        "formation_v1": formation_v1,
        "formation_vector": formation_vector,
    }
    for name, source in manuals.items():
        (out / f"{name}_manual.md").write_text(as_myst(inspect.getdoc(source)) + "\n")


def as_myst(docstring: str) -> str:
    """A docstring written for the terminal and RST (``:class:`x```) as MyST Markdown (``{py:class}`x```)."""
    return re.sub(r":(mod|class|func|meth|attr|data|math):`([^`]+)`", r"{\1}`\2`", docstring)


def setup(app) -> None:
    app.connect("builder-inited", write_frames)
