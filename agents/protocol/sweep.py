"""The comparison grid on Ray: ``python -m agents.protocol.compare --backend ray [--address ADDRESS] [--num-cpus N]``.

    python -m agents.protocol.compare --backend ray --num-cpus 8             # a local Ray, started and shut down here
    ray job submit --working-dir . -- python -m agents.protocol.compare --backend ray --address auto   # a cluster

The protocol is :mod:`agents.protocol.compare`'s; this module only changes where its pieces run, one CPU each:

* every training run (:func:`agents.protocol.compare.training_command`) is a Ray task running that same ``pbc-train``
  command in a fresh process on a worker, into a temporary folder. The run folder and the log come back to the
  driver and are written where the serial backend writes them (``<runs>/<run name>/``, ``<runs>/<run name>.log``,
  paths in the JSON files and the log rewritten to those), so the nodes need no shared file system;
* every (policy, scenario) test (:class:`agents.protocol.compare.EvalJob`) is a Ray task calling
  :func:`agents.scoring.scenario_scores`; a saved agent goes to the object store once, as its ``model.zip`` bytes.

Results are gathered in submission order and the tables are built by the serial code, so a Ray run gives the
serial run's numbers for the same seeds (``tests/test_sweep.py``: equal bit for bit, timings aside). Ray is the
optional ``[sweep]`` extra, imported only here and only when used. Without ``--address``, a new local Ray runs the
comparison (no dashboard, worker output not forwarded to the driver, session files in Ray's temporary folder,
``$RAY_TMPDIR`` or ``/tmp/ray``, and a per-process authentication token kept in the environment instead of
``~/.ray/auth_token``) and is shut down at the end; with one (``auto``, ``ray://<head>:10001``) the driver joins that
cluster and only disconnects. The cluster's nodes need ``pbc-envs`` importable: installed, or shipped with the job
(``ray job submit --working-dir .``).
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import os
import secrets
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["import_ray", "ray_session", "ray_train", "ray_evaluate"]

#: Ray's own retries of a task whose worker process died (``max_retries``): training and test tasks alike.
TASK_RETRIES = 3
#: Environment variables of Ray's token authentication; a local session sets the token unless one of them is set.
AUTH_VARIABLES = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")
_local_token: list[str] = []  # one token per process: Ray caches the first it reads


def import_ray() -> Any:
    """The ``ray`` module, or a one-line :class:`ModuleNotFoundError` naming the extra that installs it."""
    try:
        import ray
    except ModuleNotFoundError:
        raise ModuleNotFoundError("--backend ray needs Ray: pip install 'pbc-envs[sweep]'") from None
    return ray


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray for the body of the ``with``: joins ``address`` if given, else starts a new local Ray with ``num_cpus``
    CPUs (default: all); shut down (a cluster: disconnected) at the end, even on an error. Inside an already
    initialized Ray (a notebook, a test), uses that one and leaves it running."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    saved = {name: os.environ.get(name) for name in AUTH_VARIABLES}
    if address is None and all(value is None for value in saved.values()):  # Ray turns token mode on itself
        if not _local_token:
            _local_token.append(secrets.token_hex(32))
        os.environ["RAY_AUTH_TOKEN"] = _local_token[0]
    try:
        ray.init(
            address=address or "local",
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
        yield ray
    finally:
        if "wait_for_processes" in inspect.signature(ray.shutdown).parameters:  # newer Ray: until they have exited
            ray.shutdown(wait_for_processes=True)
        else:
            ray.shutdown()
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _train_run(arguments: list[str]) -> tuple[int, bytes, dict[str, bytes], str]:
    """Ray task: ``pbc-train ARGUMENTS`` in a fresh process, ``--out`` a temporary folder; returns the exit status,
    the output, the files written there (relative paths) and the folder's path."""
    import agents

    root = str(Path(agents.__file__).resolve().parents[1])  # the code this worker runs, for the child too
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    with tempfile.TemporaryDirectory(prefix="pbc-sweep-") as out:
        arguments = list(arguments)
        arguments[arguments.index("--out") + 1] = out
        command = [sys.executable, "-m", "agents.training", *arguments]
        process = subprocess.run(command, cwd=out, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        files = {str(p.relative_to(out)): p.read_bytes() for p in sorted(Path(out).rglob("*")) if p.is_file()}
    return process.returncode, process.stdout, files, out


def ray_train(commands: list[list[str]], runs: Path) -> None:
    """Run the ``pbc-train`` commands of :func:`agents.protocol.compare.train_missing` as Ray tasks; write each run
    folder and log under ``runs`` as it finishes (paths as if trained there), report failures like the serial
    backend."""
    from agents.protocol.grid import log_path

    ray = import_ray()
    # A task whose worker dies (a preempted node, an OOM kill) is run again by Ray from scratch, in a fresh
    # temporary folder: the run is deterministic, so the retry gives the serial numbers.
    task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_train_run)
    pending = {task.remote(command[3:]): command for command in commands}  # after "python -m agents.training"
    while pending:
        (done,), _ = ray.wait(list(pending), num_returns=1)
        command = pending.pop(done)
        try:
            returncode, output, files, out = ray.get(done)
        except ray.exceptions.RayError as error:
            print(f"training failed (ray: {type(error).__name__}): {' '.join(command)}", file=sys.stderr)
            continue
        for name, data in files.items():
            if name.endswith(".json"):  # args.json, summary.json: the run's paths
                data = data.replace(out.encode(), str(runs).encode())
            (runs / name).parent.mkdir(parents=True, exist_ok=True)
            (runs / name).write_bytes(data)
        log_path(runs, command).write_bytes(output.replace(out.encode(), str(runs).encode()))
        if returncode != 0:
            print(f"training failed ({returncode}): {' '.join(command)}", file=sys.stderr)


def _evaluate(job: Any, model: bytes | None, args: Any) -> dict[str, float]:
    """Ray task: :func:`agents.scoring.scenario_scores` of one :class:`~agents.protocol.grid.EvalJob`, the saved agent
    (if any) loaded from its ``model.zip`` bytes."""
    from agents.protocol.grid import load_policy
    from agents.scoring import scenario_scores

    policy = job.policy
    if model is not None:
        with tempfile.TemporaryDirectory(prefix="pbc-sweep-") as folder:
            path = Path(folder) / "model.zip"
            path.write_bytes(model)
            policy = load_policy(path, job.guard)
    return scenario_scores(policy, job.task, job.scenario, args.test_starts, args.test_seed, args.episode_seconds)


def ray_evaluate(jobs: list[Any], args: Any) -> list[dict[str, float]]:
    """:func:`agents.scoring.scenario_scores` of every :class:`~agents.protocol.grid.EvalJob`, one Ray task each; the
    scores in the order of ``jobs``."""
    ray = import_ray()
    task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_evaluate)
    models = {job.policy: ray.put(Path(job.policy).read_bytes()) for job in jobs if job.saved}
    shared = ray.put(args)
    return ray.get([task.remote(job, models.get(job.policy), shared) for job in jobs])
