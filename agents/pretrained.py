"""The shipped (pretrained) agents by name: ``models/<task>/<agent>/s<seed>/`` and the index ``models/index.json``.

Every shipped agent is a task (``track``, ``stabilize``, ``formation-track``), a short name (:data:`SPECS`: what
it is, the protocol agent it was trained as, the table entries it reproduces) and its training seeds; the run
folder holds what training wrote (``model.zip`` with its metadata, ``args.json``, ``summary.json``,
``evaluations.csv``; a learned potential's ``shape.json``). The index lists them with what their files record (the
env id and version, the algorithm, the training scenario); :func:`write_index` writes it
(``python -m agents.pretrained --write-index``) and ``tests/test_pretrained.py`` checks that the shipped file is
what it writes. Adding an agent: put its run folders under ``models/<task>/<name>/s<seed>/``, give the name a
:data:`SPECS` entry and rerun the command.

    from agents import pretrained

    agent = pretrained.load("track", "residual-sac-guarded", seed=0)   # through agents.registry.load_agent
    action, state = agent.predict(observation)
    [entry.agent for entry in pretrained.available()]                  # the index entries (:class:`Entry`)
    pretrained.path("track", "residual-sac-guarded", 0)                # models/track/residual-sac-guarded/s0

``pbc-eval --task track --policy pretrained:track/residual-sac-guarded/0`` loads the same agent (the
``pbc_eval.policy_names`` entry point, :func:`named_policy`).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.certified.shaping import shaped_law
from agents.registry import load_agent
from agents.saved import METADATA_NAME, read_metadata
from pbc_envs.scenarios import TASK_IDS
from pbc_eval.files import atomic_write_text
from pbc_eval.models import NamedPolicy

__all__ = [
    "MODELS",
    "INDEX_NAME",
    "TableEntry",
    "Spec",
    "SPECS",
    "Entry",
    "folder",
    "build_index",
    "index_text",
    "write_index",
    "available",
    "entry",
    "path",
    "load",
    "shipped_name",
    "named_policy",
    "main",
]

#: The shipped agents' folder (a source checkout's ``models/``; not in the wheel).
MODELS = Path(__file__).resolve().parents[1] / "models"
#: The index file in :data:`MODELS` (its presence marks a folder of this layout, :func:`agents.protocol.grid.run_dir`).
INDEX_NAME = "index.json"
#: Folders of :data:`MODELS` that hold no agents (the Optuna searches of the pure agents' settings).
NOT_AGENTS = ("tuning",)
_SEED = re.compile(r"s(\d+)")


@dataclass(frozen=True)
class TableEntry:
    """A generated table a shipped agent reproduces: the block (:data:`pbc_eval.readme.BLOCKS`, its files in
    ``docs/results/<block>/``) and the row (or column) that names the agent in it."""

    block: str
    row: str


@dataclass(frozen=True)
class Spec:
    """What a pretrained agent name is (declared; the rest of an index entry is read from its files)."""

    description: str
    algorithm: str
    """the learner's algorithm (SB3's ``algo`` in the metadata, or ``cma-es``)"""
    tables: tuple[TableEntry, ...]
    protocol_agent: str | None = None
    """the key of :data:`agents.protocol.compare.AGENTS` it was trained as (None: trained by an experiment script)"""
    loader: str = "saved"
    """``saved``: :func:`agents.registry.load_agent` of its ``model.zip``; ``potential``: the learned potential of
    ``shape.json`` on the tuned PBC (``experiments/learned_potential.py``); ``residual``, ``damping``, ``shaping``: a
    formation followers' learner (:func:`agents.formation.followers.load_follower_run`)"""
    file: str = "model.zip"
    """the file the agent loads from"""
    training_scenario: str = "randomized"
    """where the files do not record it"""


def _single(task: str) -> dict[tuple[str, str], Spec]:
    stress = "stress-plants"
    return {
        (task, "residual-ppo"): Spec("PPO residual on the tuned PBC", "ppo",
                                     (TableEntry("residual", "residual-tuned"),), "residual-tuned"),
        (task, "pure-ppo"): Spec("PPO on the whole action (no PBC)", "ppo", (TableEntry("residual", "pure"),), "pure"),
        (task, "pure-sac"): Spec("SAC on the whole action (no PBC)", "sac", (TableEntry("pure-sac", "pure-sac"),),
                                 "pure-sac"),
        (task, "residual-sac"): Spec("SAC residual on the tuned PBC", "sac",
                                     (TableEntry("residual-sac", "residual-tuned-sac"),
                                      TableEntry(stress, "residual SAC")), "residual-tuned-sac"),
        (task, "residual-sac-guarded"): Spec(
            "SAC residual on the tuned PBC, trained behind the passivity guard (the flagship)", "sac",
            (TableEntry("residual-sac-guarded", "residual-tuned-sac-guarded"),
             TableEntry("residual-sac-guarded-wide", "residual-tuned-sac-guarded"),
             TableEntry(stress, "residual SAC trained guarded")), "residual-tuned-sac-guarded"),
        (task, "damping-ppo"): Spec("certified: PPO picks the tuned law's damping matrix C(o)", "ppo",
                                    (TableEntry("damping", "damping-tuned"),), "damping-tuned"),
        (task, "potential-cmaes"): Spec("certified: learned potential w_φ of the tuned PBC, searched by CMA-ES",
                                        "cma-es", (TableEntry("potential", "shaping-tuned"),), None, "potential",
                                        "shape.json"),
        # the traction world's learners (trained on randomized-traction: wheels that slip, motors that lag)
        (task, "residual-sac-guarded-traction"): Spec(
            "the flagship retrained where wheels slip and motors lag (randomized-traction)", "sac",
            (TableEntry("traction-learners", "residual-tuned-sac-guarded"),
             TableEntry("traction-beside-nmpc", "residual-tuned-sac-guarded")), "residual-tuned-sac-guarded",
            training_scenario="randomized-traction"),
        (task, "pure-sac-traction"): Spec(
            "SAC on the whole action, trained where wheels slip and motors lag", "sac",
            (TableEntry("traction-learners", "pure-sac"), TableEntry("traction-beside-nmpc", "pure-sac")), "pure-sac",
            training_scenario="randomized-traction"),
        (task, "damping-ppo-traction"): Spec(
            "certified: the learned damping, trained where wheels slip and motors lag", "ppo",
            (TableEntry("traction-learners", "damping-tuned"), TableEntry("traction-beside-nmpc", "damping-tuned")),
            "damping-tuned", training_scenario="randomized-traction"),
        (task, "residual-sac-guarded-gated-traction"): Spec(
            "the traction world's flagship behind the slip gate: it acts only while the wheel encoders see slip",
            "sac", (TableEntry("traction-gated", "residual-tuned-sac-guarded-gated"),
                    TableEntry("traction-beside-nmpc", "residual-tuned-sac-guarded-gated")),
            "residual-tuned-sac-guarded-gated", training_scenario="randomized-traction"),
    }  # fmt: skip


#: (task, name) -> what the shipped agent is.
SPECS: dict[tuple[str, str], Spec] = {
    **_single("track"),
    **_single("stabilize"),
    ("formation-track", "residual-ppo"): Spec(
        "the followers' shared PPO residual on the tuned formation PBC", "ppo",
        (TableEntry("formation-residual", "residual"),), None, "residual"),
    ("formation-track", "damping-ppo"): Spec(
        "certified: the followers' shared PPO learner of the damping matrix C(o)", "ppo",
        (TableEntry("formation-damping", "damping"),), None, "damping"),
    ("formation-track", "potential-cmaes"): Spec(
        "certified: the followers' learned potential w_φ, searched by CMA-ES", "cma-es",
        (TableEntry("formation-shaping", "shaping"),), None, "shaping", "shape.json"),
}  # fmt: skip
#: The formation env (a PettingZoo parallel env, no gymnasium id) and its version.
FORMATION_ENV = ("pbc_envs.formation_v0", 0)


@dataclass(frozen=True)
class Entry:
    """One shipped agent of the index: its :class:`Spec` and what its files record."""

    task: str
    agent: str
    seeds: tuple[int, ...]
    description: str
    algorithm: str
    protocol_agent: str | None
    training_scenario: str
    env_id: str
    env_version: int | None
    """None: its files do not record it (the learned potentials)"""
    file: str
    tables: tuple[TableEntry, ...]

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> Entry:
        return cls(**{**record, "seeds": tuple(record["seeds"]),
                      "tables": tuple(TableEntry(**table) for table in record["tables"])})  # fmt: skip


def folder(root: str | Path, task: str, agent: str, seed: int) -> Path:
    """The run folder ``<root>/<task>/<agent>/s<seed>`` (whether it exists or not)."""
    return Path(root) / task / agent / f"s{seed}"


def _recorded(task: str, spec: Spec, run: Path) -> tuple[str, int | None, str, str]:
    """``(env id, env version, training scenario, algorithm)`` as the run's files record them."""
    if task.startswith("formation-"):
        return (*FORMATION_ENV, spec.training_scenario, spec.algorithm)
    if spec.file != "model.zip":
        return TASK_IDS[task], None, spec.training_scenario, spec.algorithm
    metadata = read_metadata(run / spec.file)
    if not metadata:
        raise ValueError(f"{run / spec.file} has no {METADATA_NAME}")
    return metadata["env_id"], int(metadata["env_version"]), metadata["scenario"], metadata["algo"]


def build_index(root: str | Path = MODELS) -> list[Entry]:
    """The entries of every ``<root>/<task>/<agent>/s<seed>/`` folder, sorted by task and agent.

    Raises:
        ValueError: A folder without a :data:`SPECS` entry or without its file, seeds whose files record different
            envs, or an ``args.json`` whose run is not the spec's protocol agent.
    """
    root = Path(root)
    entries = []
    for task_dir in sorted(p for p in root.iterdir() if p.is_dir() and p.name not in NOT_AGENTS):
        for agent_dir in sorted(p for p in task_dir.iterdir() if p.is_dir()):
            task, agent = task_dir.name, agent_dir.name
            spec = SPECS.get((task, agent))
            if spec is None:
                raise ValueError(f"{agent_dir}: no SPECS entry for ({task!r}, {agent!r}) in agents/pretrained.py")
            seeds = sorted(int(m[1]) for p in agent_dir.iterdir() if (m := _SEED.fullmatch(p.name)))
            records = set()
            for seed in seeds:
                run = folder(root, task, agent, seed)
                if not (run / spec.file).is_file():
                    raise ValueError(f"{run} has no {spec.file}")
                recorded = _recorded(task, spec, run)
                records.add(recorded)
                if (run / "args.json").is_file() and spec.protocol_agent is not None:
                    trained = json.loads((run / "args.json").read_text())["run_name"]  # the grid's run name
                    if trained != f"{task}-{recorded[2]}-{spec.protocol_agent}-s{seed}":
                        raise ValueError(f"{run}: trained as {trained}, its spec says {spec.protocol_agent}")
            if len(records) != 1:
                raise ValueError(f"{agent_dir}: its seeds record different envs or algorithms: {sorted(records)}")
            env_id, env_version, scenario, algorithm = records.pop()
            entries.append(Entry(task, agent, tuple(seeds), spec.description, algorithm, spec.protocol_agent,
                                 scenario, env_id, env_version, spec.file, spec.tables))  # fmt: skip
    return entries


def index_text(root: str | Path = MODELS) -> str:
    """The text of ``<root>/index.json`` (:func:`build_index`), one agent a line."""
    lines = [json.dumps(asdict(e), ensure_ascii=False) for e in build_index(root)]
    return '{"agents": [\n  ' + ",\n  ".join(lines) + "\n]}\n"  # one agent a line


def write_index(root: str | Path = MODELS) -> Path:
    """Write ``<root>/index.json``; returns its path."""
    target = Path(root) / INDEX_NAME
    atomic_write_text(target, index_text(root))
    return target


def available(root: str | Path = MODELS) -> list[Entry]:
    """The shipped agents, as the index lists them."""
    index = Path(root) / INDEX_NAME
    if not index.is_file():
        raise FileNotFoundError(f"no {index}: the shipped agents come with a source checkout (models/)")
    return [Entry.from_record(record) for record in json.loads(index.read_text())["agents"]]


def entry(task: str, agent: str, seed: int | None = None, root: str | Path = MODELS) -> Entry:
    """The index entry of ``task``/``agent`` (and, given, a check that it has ``seed``).

    Raises:
        ValueError: An unknown task, agent or seed; the message names the allowed ones.
    """
    entries = available(root)
    tasks = sorted({e.task for e in entries})
    if task not in tasks:
        raise ValueError(f"no pretrained agents for task {task!r}; tasks: {', '.join(tasks)}")
    names = {e.agent: e for e in entries if e.task == task}
    if agent not in names:
        raise ValueError(f"no pretrained agent {agent!r} for {task}; agents: {', '.join(sorted(names))}")
    found = names[agent]
    if seed is not None and seed not in found.seeds:
        raise ValueError(f"{task}/{agent} has no seed {seed!r}; seeds: {', '.join(map(str, found.seeds))}")
    return found


def path(task: str, agent: str, seed: int = 0, root: str | Path = MODELS) -> Path:
    """The run folder of a shipped agent (checked against the index: ``ValueError`` naming the allowed values)."""
    entry(task, agent, seed, root)
    return folder(root, task, agent, seed)


def load(task: str, agent: str, seed: int = 0, env: Any = None, device: str = "cpu", root: str | Path = MODELS):
    """The shipped agent, with SB3's ``predict`` on raw env observations (a formation learner: on the stacked
    follower observations): :func:`agents.registry.load_agent` of its ``model.zip`` (which checks its env version:
    another version warns or is refused, saying so), a learned potential's law from its ``shape.json``, a formation
    learner by :func:`agents.formation.followers.load_follower_run`. ``env`` and ``device`` as ``load_agent``'s.

    Raises:
        ValueError: An unknown task, agent or seed (the message names the allowed ones).
    """
    found = entry(task, agent, seed, root)
    run = folder(root, task, agent, seed)
    loader = SPECS[(task, agent)].loader
    if loader == "saved":
        return load_agent(run / found.file, env=env, device=device)
    if loader == "potential":
        shape = json.loads((run / found.file).read_text())
        return shaped_law(task, np.asarray(shape["theta"]), shape["hidden"])
    from agents.formation.followers import load_follower_run  # imports stable-baselines3

    return load_follower_run(run, loader, task.removeprefix("formation-"), scenario=found.training_scenario)


def shipped_name(task: str, protocol_agent: str, training_scenario: str, root: str | Path = MODELS) -> str | None:
    """The name of the shipped agent trained as ``protocol_agent`` (a key of :data:`agents.protocol.compare.AGENTS`)
    on ``training_scenario`` for ``task`` (None: none is shipped)."""
    for found in available(root):
        if (found.task, found.protocol_agent, found.training_scenario) == (task, protocol_agent, training_scenario):
            return found.agent
    return None


def named_policy(name: str) -> NamedPolicy:
    """The ``pbc_eval.policy_names`` entry point of ``pbc-eval --policy pretrained:<task>/<agent>/<seed>``: the
    loaded agent, its task and a display name.

    Raises:
        ValueError: Not ``<task>/<agent>/<seed>``, or an unknown task, agent or seed.
    """
    parts = name.split("/")
    if len(parts) != 3 or not parts[2].isdigit():
        raise ValueError(f"a pretrained agent is pretrained:<task>/<agent>/<seed>, got pretrained:{name}")
    task, agent, seed = parts[0], parts[1], int(parts[2])
    return NamedPolicy(load(task, agent, seed), task, f"{agent}-s{seed}")


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.pretrained``: list the shipped agents, or ``--write-index`` the index."""
    parser = argparse.ArgumentParser(prog="python -m agents.pretrained", description=__doc__.splitlines()[0])
    parser.add_argument("--write-index", action="store_true", help=f"write <root>/{INDEX_NAME}")
    parser.add_argument("--root", type=Path, default=MODELS, help="the models folder (default: this checkout's)")
    args = parser.parse_args(argv)
    if args.write_index:
        print(f"wrote {write_index(args.root)}")
        return
    for found in available(args.root):
        seeds = ",".join(map(str, found.seeds))
        print(f"{found.task}/{found.agent} seeds {seeds} ({found.algorithm}, {found.env_id}): {found.description}")


if __name__ == "__main__":
    main(sys.argv[1:])
