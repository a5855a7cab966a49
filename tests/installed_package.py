"""Run by ``make plain-install`` with the venv the wheel went into, from a folder outside the repository: the
installed package (not the checkout) builds all three PBCs from the tuned presets its wheel ships, and reports
the version of its metadata.

    cd /tmp && /path/to/venv/bin/python /path/to/repo/tests/installed_package.py
"""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
from pathlib import Path

import gymnasium as gym

import baselines
import pbc_envs
from baselines import PBCFormation, PBCStabilizer, PBCTracker
from baselines.policy import PRESETS_FILE, load_presets
from pbc_envs import formation_v0

for module in (pbc_envs, baselines):
    location = Path(module.__file__).resolve()
    assert "site-packages" in location.parts, f"{module.__name__} not imported from the installed wheel: {location}"
assert PRESETS_FILE.is_file() and "site-packages" in str(PRESETS_FILE), PRESETS_FILE
assert set(load_presets()) >= {"tracker", "stabilizer", "formation_stabilizer"}

for env_id, law in (("pbc_envs/DiffDriveStabilize-v2", PBCStabilizer), ("pbc_envs/DiffDriveTrack-v2", PBCTracker)):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    policy = law.for_env(env, gains="tuned")
    assert policy.gains == law.preset("tuned") != law.preset("paper")
    env.step(policy.predict(obs)[0])
formation = formation_v0.parallel_env(mode="stabilize")
observations, _ = formation.reset(seed=0)
formation.step(PBCFormation.for_env(formation, gains="tuned").act(observations))

version = importlib.metadata.version("pbc-envs")
assert pbc_envs.__version__ == version, (pbc_envs.__version__, version)
for command in ("pbc-eval",):  # pbc-train needs the train extra (checked by the Makefile)
    printed = subprocess.run([Path(sys.executable).with_name(command), "--version"], capture_output=True, text=True)
    assert printed.stdout.strip().endswith(f"(pbc-envs {version})"), (command, printed.stdout, printed.stderr)
print(
    f"installed pbc-envs {version} from {Path(pbc_envs.__file__).parent}: presets, three PBCs, pbc-eval --version: ok"
)
