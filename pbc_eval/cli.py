"""``pbc-eval``: evaluate controllers on the robot tasks and write tables, per-episode records and figures.

Examples::

    pbc-eval                                   # every task, the PBC and the classical baselines
    pbc-eval --task track --policy pbc --policy kanayama --episodes 10 --out results/track
    pbc-eval --task stabilize --policy runs/sac/model.zip     # a saved SB3 model (algorithm detected)
    pbc-eval --task track --policy pretrained:track/residual-sac-guarded/0   # a shipped agent (agents.pretrained)
    python -m pbc_eval.cli --task all --video

Writes ``OUT/summary.csv``, ``OUT/summary.md``, ``OUT/episodes.csv``, ``OUT/episodes.json``, ``OUT/figures/*.png``
(and ``OUT/videos/*.gif`` + ``*.mp4`` with ``--video``) and prints the Markdown table. Bad input exits with status 2
and a one-line reason on stderr.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pbc_envs
from pbc_eval import harness
from pbc_eval.files import atomic_write_text
from pbc_eval.models import NamedPolicy, load_named_policy, load_saved_policy, policy_observation_dim

__all__ = ["EvalArgs", "parse_args", "run", "main", "DEFAULT_EPISODES", "markdown_table"]

#: Random initial conditions per task and policy (besides the paper scenario). With 20, ``pbc-eval`` on every
#: task with the PBC and classical baselines takes under a minute on a 2-core machine (docs/evaluation.md).
DEFAULT_EPISODES = 20

DEFAULT_POLICIES = {"stabilize": ("pbc", "pbc-tuned", "polar"), "track": ("pbc", "pbc-tuned", "kanayama")}


class UsageError(ValueError):
    """Bad command-line input; reported as one line and exit status 2."""


@dataclass
class EvalArgs:
    """Arguments of ``pbc-eval`` (see ``pbc-eval --help``)."""

    task: list[str] = field(default_factory=lambda: ["all"])
    policy: list[str] = field(default_factory=list)
    episodes: int = DEFAULT_EPISODES
    seed: int = 0
    out: Path = Path("results/eval")
    video: bool = False
    dt: float | None = None
    seconds: float = 60.0
    condition: str = "nominal"
    position_tolerance: float = 0.05
    heading_tolerance: float = 0.05
    figures: bool = True
    progress: bool = True


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pbc-eval",
        description="Evaluate the PBC, classical baselines and saved SB3 agents on the pbc-envs tasks.",
    )
    parser.add_argument("--version", action="version", version=f"pbc-eval (pbc-envs {pbc_envs.__version__})")
    parser.add_argument(
        "--task",
        action="append",
        help=f"task to run, repeatable: {', '.join(available_tasks())} or all (default: all)",
    )
    parser.add_argument(
        "--policy",
        action="append",
        help="policy, repeatable: pbc, pbc-tuned, pbc-sd, pbc-tuned-sd (sampled-data), kanayama, polar, "
        "pbc-leader-tracking, pbc-leader-pose-tracking (formation followers), or a saved agent PATH / "
        "ALGO:PATH (SB3 or pbc-train zip), or a shipped agent pretrained:TASK/AGENT/SEED "
        "(default: both PBC presets and the classical law of each task)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=DEFAULT_EPISODES,
        help="random initial conditions per task (besides the paper's)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenario set (same seed, same numbers)")
    parser.add_argument("--out", type=Path, default=Path("results/eval"), help="output folder")
    parser.add_argument(
        "--video",
        action="store_true",
        help="also write a GIF and an MP4 of each paper-scenario rollout (MP4 needs imageio-ffmpeg)",
    )
    parser.add_argument("--dt", type=float, default=None, help="control period (s) (default: the env's, 0.05)")
    parser.add_argument("--seconds", type=float, default=60.0, help="episode length in simulated seconds")
    parser.add_argument(
        "--condition",
        default="nominal",
        help="plant/model mismatch from pbc_envs.scenarios: nominal, heavy, damped, noisy, delayed, combined",
    )
    parser.add_argument("--position-tolerance", type=float, default=0.05, help="settling band on position (m)")
    parser.add_argument("--heading-tolerance", type=float, default=0.05, help="settling band on heading (rad)")
    parser.add_argument("--no-figures", dest="figures", action="store_false", help="skip the PNG figures")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    return parser


def available_tasks() -> list[str]:
    """Task names the command accepts: the single-robot tasks and the formation ones."""
    return list(harness.TASKS) + list(_formation_tasks())


def _formation_tasks() -> dict[str, Any]:
    from pbc_eval import formation as formation_eval

    return formation_eval.TASKS


def parse_args(argv: list[str] | None = None) -> EvalArgs:
    """Parse and validate command-line arguments; raises :class:`UsageError` with a one-line reason."""
    namespace = _parser().parse_args(argv)
    args = EvalArgs(
        task=namespace.task or ["all"],
        policy=namespace.policy or [],
        episodes=namespace.episodes,
        seed=namespace.seed,
        out=namespace.out,
        video=namespace.video,
        dt=namespace.dt,
        seconds=namespace.seconds,
        condition=namespace.condition,
        position_tolerance=namespace.position_tolerance,
        heading_tolerance=namespace.heading_tolerance,
        figures=namespace.figures,
        progress=namespace.progress,
    )
    tasks = available_tasks()
    for task in args.task:
        if task != "all" and task not in tasks:
            raise UsageError(f"unknown task {task!r}; choose from {', '.join(tasks)}, all")
    if args.episodes <= 0:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise UsageError(f"--dt must be a number > 0 (s), got {args.dt}")
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise UsageError(f"--seconds must be a number > 0 (s), got {args.seconds}")
    for name in ("position_tolerance", "heading_tolerance"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise UsageError(f"--{name.replace('_', '-')} must be a number > 0, got {value}")
    from pbc_envs.scenarios import scenario_names

    if args.condition not in scenario_names():
        raise UsageError(f"unknown --condition {args.condition!r}; choose from {', '.join(scenario_names())}")
    if args.video:
        import importlib.util

        missing = [name for name in ("imageio", "pygame") if importlib.util.find_spec(name) is None]
        if missing:
            raise UsageError(f"--video needs {' and '.join(missing)}: pip install 'pbc-envs[video]'")
    from pbc_eval.formation import FORMATION_POLICIES

    names = [*harness.BUILTIN_POLICIES, *(name for name in FORMATION_POLICIES if name not in harness.BUILTIN_POLICIES)]
    for policy in args.policy:
        if policy not in names and not _looks_like_path(policy):
            raise UsageError(f"unknown policy {policy!r}; choose from {', '.join(names)} or a model .zip path")
    return args


def _looks_like_path(text: str) -> bool:
    return text.endswith(".zip") or "/" in text or Path(text).exists() or ":" in text


def _selected_tasks(args: EvalArgs) -> list[str]:
    tasks = available_tasks() if "all" in args.task else args.task
    return list(dict.fromkeys(tasks))


# --------------------------------------------------------------------------------------------------------------


@dataclass
class _Job:
    task: str
    name: str
    policy: Any  # built-in name or a loaded model


def _plan(args: EvalArgs, tasks: list[str]) -> tuple[list[_Job], list[str]]:
    """(task, policy) pairs to run, and notes about skipped pairs."""
    import gymnasium as gym

    formation = _formation_tasks()
    jobs, notes = [], []
    models = {}
    from pbc_eval.formation import FORMATION_POLICIES

    named: dict[str, NamedPolicy] = {}
    for spec in args.policy:
        if spec not in harness.BUILTIN_POLICIES and spec not in FORMATION_POLICIES:
            try:
                found = load_named_policy(spec)
                if found is not None:
                    named[spec] = found
                models[spec] = found.policy if found is not None else load_saved_policy(spec)
            except ValueError as error:
                raise UsageError(str(error)) from None
    for spec, found in named.items():  # a named policy runs on the task it was trained for
        if found.task in formation or found.task not in harness.TASKS:
            raise UsageError(f"{spec}: pbc-eval runs the single-robot agents; this one is a {found.task} agent")
        if "all" not in args.task and found.task not in tasks:
            raise UsageError(f"{spec} was trained on {found.task}, not on {', '.join(tasks)}: use --task {found.task}")
    for task in tasks:
        if task in formation:
            chosen = [spec for spec in (args.policy or ["pbc"]) if spec in FORMATION_POLICIES]
            if not chosen:
                notes.append(f"{task}: only the formation PBCs ({', '.join(FORMATION_POLICIES)}) apply; skipped")
            elif args.condition != "nominal":
                notes.append(f"{task}: runs only under the nominal condition; skipped")
            else:
                jobs += [_Job(task, spec, spec) for spec in chosen]
            continue
        requested = args.policy or list(DEFAULT_POLICIES.get(task, ("pbc",)))
        env = gym.make(harness.TASKS[task].env_id) if models else None
        for spec in requested:
            if spec in FORMATION_POLICIES and spec not in harness.BUILTIN_POLICIES:
                notes.append(f"{spec} applies to the formation tasks only; skipped for {task}")
            elif spec in harness.BUILTIN_POLICIES:
                if task in harness.BUILTIN_POLICIES[spec][1]:
                    jobs.append(_Job(task, spec, spec))
                else:
                    notes.append(f"{spec} does not apply to {task} (it is a {_kind(spec)} law); skipped")
            elif spec in named and named[spec].task != task:
                notes.append(f"{spec} was trained on {named[spec].task}; skipped for {task}")
            else:
                model = models[spec]
                expected = policy_observation_dim(model)
                name = named[spec].name if spec in named else Path(spec.split(":")[-1]).stem
                if expected in (None, env.observation_space.shape[0]):
                    jobs.append(_Job(task, name, model))
                else:
                    notes.append(
                        f"{spec}: observation shape ({expected},) does not match {task} "
                        f"{env.observation_space.shape}; skipped"
                    )
        if env is not None:
            env.close()
    if not jobs:
        raise UsageError("no policy applies to the selected tasks: " + "; ".join(notes))
    return jobs, notes


def _kind(policy: str) -> str:
    return {"kanayama": "tracking", "polar": "pose-stabilization"}.get(policy, "")


def _env_kwargs(args: EvalArgs, task: str) -> dict[str, Any]:
    from pbc_envs.scenarios import scenario_kwargs

    kwargs = scenario_kwargs(task, args.condition)
    if args.dt is not None:
        kwargs["dt"] = args.dt
    kwargs["episode_seconds"] = args.seconds  # the env truncates itself there
    return kwargs


def _shared_env_kwargs(args: EvalArgs, task: str) -> dict[str, Any]:
    """:func:`_env_kwargs` plus the task's reference object, so that it is integrated once for all policies."""
    import gymnasium as gym

    kwargs = _env_kwargs(args, task)
    env = gym.make(harness.TASKS[task].env_id, **kwargs)
    reference = getattr(env.unwrapped, "reference", None)
    env.close()
    if reference is not None:
        kwargs["reference"] = reference
    return kwargs


#: The single-robot envs' default control period (s).
ENV_DEFAULT_DT = 0.05


def _episode_steps(args: EvalArgs) -> int:
    return max(1, round(args.seconds / (args.dt or ENV_DEFAULT_DT)))


def run(args: EvalArgs) -> list[dict[str, Any]]:
    """Run the evaluation described by ``args``, write every output file and return the summary rows."""
    tasks = _selected_tasks(args)
    jobs, notes = _plan(args, tasks)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records, trajectories, summary = [], [], []
    formation_results = []
    env_kwargs = {task: _shared_env_kwargs(args, task) for task in tasks if task in harness.TASKS}
    bar = _progress_bar(args, jobs)
    try:
        for job in jobs:
            if job.task in _formation_tasks():
                result = _formation_tasks()[job.task](args, progress=bar.update if bar else None, policy=job.policy)
                formation_results.append(result)
                summary += result.summary
                records += result.records
                continue
            result = harness.evaluate(
                job.policy,
                job.task,
                episodes=args.episodes,
                seed=args.seed,
                policy_name=job.name,
                env_kwargs=env_kwargs[job.task],
                position_tolerance=args.position_tolerance,
                heading_tolerance=args.heading_tolerance,
                progress=bar.update if bar else None,
            )
            records += result.records
            trajectories += result.trajectories
            summary += result.summary
    finally:
        if bar:
            bar.close()
    table = markdown_table(summary, args)
    _write_outputs(out, summary, records, table)
    if args.figures:
        from pbc_eval.figures import write_figures

        write_figures(trajectories, out / "figures")
        for result in formation_results:
            try:
                result.write_figures(out / "figures")
            except ImportError as error:  # the formation figures module is optional
                print(f"note: formation figures skipped ({error})", file=sys.stderr)
    if args.video:
        for job in jobs:
            if job.task in harness.TASKS:
                write_video(job, args, out / "videos" / f"{job.task}_{job.name}.gif")
    print(table)
    return summary


def _progress_bar(args: EvalArgs, jobs: list[_Job]):
    if not args.progress:
        return None
    from tqdm import tqdm

    steps = (args.episodes + 1) * _episode_steps(args)
    return tqdm(total=steps * len(jobs), unit="step", unit_scale=True, desc="pbc-eval", leave=False, file=sys.stderr)


COLUMNS = [
    ("task", "task", None),
    ("policy", "policy", None),
    ("scenarios", "scenarios", None),
    ("episodes", "n", None),
    ("rmse_position", "RMSE pos (m)", 3),
    ("rmse_heading", "RMSE θ (rad)", 3),
    ("final_position_error", "pos err @T (m)", 3),
    ("final_heading_error", "θ err @T (rad)", 3),
    ("settled", "settled", 2),
    ("settling_time", "settling (s)", 3),
    ("control_effort", "∫|u|²dt (N²s)", 3),
    ("saturation_fraction", "saturated", 2),
    ("episode_return", "return", 4),
    ("storage_max_rise", "max Ĥ rise", 2),
    ("storage_rises", "Ĥ rises", 3),
    ("failures", "failures", None),
    ("wall_time_s", "wall (s/ep)", 2),
    ("formation_error_at_T", "formation err @T (m)", 3),
    ("leader_error_at_T", "leader err @T (m)", 3),
]


def _format(value: Any, digits: int | None) -> str:
    if digits is None or not isinstance(value, float):
        return str(value)
    if math.isnan(value):
        return "–"
    return f"{value:.{digits}g}"


def markdown_table(summary: list[dict[str, Any]], args: EvalArgs | None = None) -> str:
    """The summary rows as a Markdown table (one row per task, policy and scenario kind)."""
    columns = [c for c in COLUMNS if any(c[0] in row for row in summary)]
    extra = sorted({key for row in summary for key in row} - {c[0] for c in COLUMNS})
    lines = [
        "| " + " | ".join([c[1] for c in columns] + extra) + " |",
        "|" + "---|" * (len(columns) + len(extra)),
    ]
    for row in summary:
        cells = [_format(row.get(key, math.nan), digits) for key, _, digits in columns]
        cells += [_format(row.get(key, math.nan), 3) for key in extra]
        lines.append("| " + " | ".join(cells) + " |")
    header = ""
    if args is not None:
        header = (
            f"pbc-eval: seed {args.seed}, {args.episodes} random + 1 paper scenario per task, condition "
            f"{args.condition}, dt {args.dt or 'env default'}, settling band {args.position_tolerance} m / "
            f"{args.heading_tolerance} rad, {args.seconds:g} s episodes\n\n"
        )
    return header + "\n".join(lines)


def _write_outputs(out: Path, summary, records, table: str) -> None:
    _write_csv(out / "summary.csv", summary)
    atomic_write_text(out / "summary.md", table + "\n")
    rows = [r.as_dict() if hasattr(r, "as_dict") else dict(r) for r in records]
    for row in rows:
        row["initial_state"] = json.dumps(row.get("initial_state"))
    _write_csv(out / "episodes.csv", rows)
    json_rows = [r.as_dict() if hasattr(r, "as_dict") else dict(r) for r in records]
    atomic_write_text(out / "episodes.json", json.dumps(_json_safe(json_rows), indent=1))


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    fields = list(dict.fromkeys(key for row in rows for key in row))
    handle = io.StringIO(newline="")
    writer = csv.DictWriter(handle, fieldnames=fields)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_text(path, handle.getvalue())


def write_video(job: _Job, args: EvalArgs, path: Path, frame_stride: int = 10) -> list[Path]:
    """GIF and MP4 of the paper-scenario rollout of ``job`` from the env's ``rgb_array`` frames (every
    ``frame_stride``-th), played at twice real time. ``path`` is the GIF; the MP4 goes beside it (same stem) when an
    MP4 writer (imageio-ffmpeg) is installed, else it is skipped with a one-line warning. Returns the files written."""
    import gymnasium as gym
    import imageio.v3 as iio
    import numpy as np

    spec = harness.TASKS[job.task]
    env = gym.make(spec.env_id, render_mode="rgb_array", **_env_kwargs(args, job.task))
    policy = harness.make_policy(job.policy, env, job.task)
    obs, _ = env.reset(seed=args.seed, options={"state": list(spec.paper_state)})
    frames = [env.render()]
    done, step, state = False, 0, None
    while not done:
        action, state = policy.predict(obs, state=state, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        step += 1
        if step % frame_stride == 0 or done:
            frames.append(env.render())
    env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    seconds_per_frame = frame_stride * env.unwrapped.dt
    stack = np.stack(frames)
    iio.imwrite(path, stack, extension=".gif", duration=int(1000 * seconds_per_frame / 2), loop=0)
    written = [path]
    mp4 = _write_mp4(stack, path.with_suffix(".mp4"), fps=2.0 / seconds_per_frame)
    if mp4 is not None:
        written.append(mp4)
    return written


def _write_mp4(frames, path: Path, fps: float) -> Path | None:
    """H.264 MP4 of ``frames`` (N, H, W, 3) via imageio's FFMPEG plugin; None and a one-line warning without it."""
    import imageio.v3 as iio

    try:
        # even frame sizes suffice for yuv420p; macro_block_size=1 keeps the env's 500 x 500 frames unscaled
        iio.imwrite(path, frames, plugin="FFMPEG", fps=fps, macro_block_size=1)
    except (ImportError, OSError, RuntimeError) as error:
        path.unlink(missing_ok=True)
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(
            f"pbc-eval: warning: {path.name} skipped, no MP4 writer ({reason}); pip install imageio-ffmpeg",
            file=sys.stderr,
        )
        return None
    return path


def main(argv: list[str] | None = None) -> int:
    """Console entry point; returns the exit status (0 ok, 2 bad input)."""
    try:
        args = parse_args(argv)
        start = time.perf_counter()
        run(args)
        print(f"\nwrote {args.out}/ in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    except UsageError as error:
        print(f"pbc-eval: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
