"""The comparison grid on Ray (``agents.protocol.sweep``) gives the serial run's numbers, and leaves nothing running."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

from agents.protocol.compare import Args, compare
from agents.protocol.grid import run_name

#: One task, one agent (and its guarded twin), two seeds, one scenario, two test starts of 5 s; 600 env steps per run
#: with a training state every rollout (4 robots × 16 steps), so a run can be killed in its middle and resumed.
TINY = {
    "tasks": ("track",),
    "agents": ("residual-tuned",),
    "seeds": (0, 1),
    "timesteps": 600,
    "eval_every": 0,
    "scenarios": ("combined",),
    "test_starts": 2,
    "episode_seconds": 5.0,
    "jobs": 2,
    "extra": [
        *("--n-envs", "4", "--n-steps", "16", "--batch-size", "32", "--n-epochs", "1", "--eval-episodes", "1"),
        *("--eval-seconds", "5"),
        *("--checkpoint-every", "64"),
    ],
}


def _without_timings(results: dict) -> dict:
    results = json.loads(json.dumps(results, default=float))
    results.pop("training_wall_s")
    for key, entry in results.items():
        if key != "settings":
            for info in entry["training"].values():
                info.pop("train_seconds")
    return results


def _rows(path: Path, drop: str | None = None) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if k != drop} for row in csv.DictReader(f)]


def _processes_naming(text: str) -> list[str]:
    """Command lines of the running processes that mention ``text`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if entry.name.isdigit() and text in command:
            found.append(command)
    return found


#: The Ray tests run one after the other on one xdist worker (make test: --dist loadgroup): each starts a local Ray
#: on both cores, and the worker-killing test kills the first Ray worker of any test running a pbc-train child.
ON_RAY = pytest.mark.xdist_group("ray")


@pytest.fixture
def ray_tmpdir(monkeypatch):
    """A short private RAY_TMPDIR (Ray's socket paths must stay under 108 bytes), removed afterwards."""
    folder = tempfile.mkdtemp(prefix="ray-")
    monkeypatch.setenv("RAY_TMPDIR", folder)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="module")
def serial_grid(tmp_path_factory) -> tuple[dict, Path]:
    """The TINY grid run serially once for the Ray test and the killed grid's: its results and its folder
    (``runs/``, ``out/``)."""
    folder = tmp_path_factory.mktemp("serial")
    return compare_on_one_thread(Args(**TINY, runs=folder / "runs", out=folder / "out")), folder


def compare_on_one_thread(args: Args) -> dict:
    """``compare(args)`` in this process with torch on one thread: the Ray workers' setting (OMP_NUM_THREADS=1);
    the same numbers, 5x faster on 2 cores."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return compare(args)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
@ON_RAY
def test_a_ray_grid_whose_worker_is_killed_gives_the_serial_numbers_and_leaves_nothing_running(
    tmp_path, ray_tmpdir, serial_grid
):
    """Ray retries the task of a worker killed mid-training (``max_retries``: the run again, from scratch, in a
    fresh folder); the grid's numbers, tables and run folders are the serial run's, bit for bit; afterwards no Ray
    process is left and no token written."""
    import signal
    import threading
    import time

    ray = pytest.importorskip("ray")
    token = Path.home() / ".ray" / "auth_token"
    had_token = token.exists()
    serial, serial_folder = serial_grid
    killed: list[int] = []

    def kill_one_worker() -> None:  # the Ray worker that runs the first pbc-train child it sees
        deadline = time.monotonic() + 300
        while not killed and time.monotonic() < deadline:
            for entry in Path("/proc").iterdir():
                if not entry.name.isdigit():
                    continue
                try:
                    command = (entry / "cmdline").read_bytes()
                    parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, ValueError, IndexError):
                    continue
                if b"agents.training" in command and b"pbc-sweep-" in command:
                    os.kill(parent, signal.SIGKILL)
                    killed.append(parent)
                    return
            time.sleep(0.01)

    watcher = threading.Thread(target=kill_one_worker, daemon=True)
    watcher.start()
    runs = tmp_path / "ray" / "runs"
    on_ray = compare(Args(**TINY, runs=runs, out=tmp_path / "ray" / "out", backend="ray", num_cpus=2))
    watcher.join(timeout=5)
    assert killed, "no worker was killed"

    assert _without_timings(on_ray) == _without_timings(serial)  # bit for bit
    row = on_ray["track"]["scenarios"]["combined"]
    assert row["residual-tuned"]["rmse_position"]["n"] == 2 and "residual-tuned+guard" in row
    tables = {  # the rows of comparison.md (its training table has the timings)
        backend: [line for line in (folder / "out" / "comparison.md").open() if "| combined |" in line]
        for backend, folder in (("serial", serial_folder), ("ray", tmp_path / "ray"))
    }
    assert tables["ray"] == tables["serial"] and len(tables["ray"]) == 5
    for seed in TINY["seeds"]:  # the run folders too: same learning curve, episodes, weights; paths as if local
        name = run_name("track", "residual-tuned", seed)
        here, there = serial_folder / "runs" / name, runs / name
        assert _rows(there / "evaluations.csv", drop="wall_s") == _rows(here / "evaluations.csv", drop="wall_s")
        assert (there / "monitor.csv").read_bytes() == (here / "monitor.csv").read_bytes()
        with zipfile.ZipFile(here / "model.zip") as a, zipfile.ZipFile(there / "model.zip") as b:
            assert a.read("policy.pth") == b.read("policy.pth")
        summary = json.loads((there / "summary.json").read_text())
        assert summary["run_dir"] == str(there) and summary["model"] == str(there / "model.zip")
        assert json.loads((there / "args.json").read_text())["out"] == str(runs)
        assert (runs / f"{name}.log").exists()

    assert not ray.is_initialized()
    assert _processes_naming(ray_tmpdir) == []  # raylet, GCS, workers: all gone
    assert token.exists() == had_token  # no authentication token written to the home folder


def test_ray_is_imported_only_when_used():
    code = "import sys, agents.protocol.compare, agents.protocol.sweep; sys.exit('ray' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1]).returncode == 0


def test_ray_is_optional(monkeypatch, capsys):
    """Without Ray, --backend ray is one line naming the extra, exit status 2, before anything is created."""
    import builtins

    from agents.protocol.compare import main

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(SystemExit) as exit:
        main(["--backend", "ray", "--runs", "/nonexistent/runs", "--out", "/nonexistent/out"])
    assert exit.value.code == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "pbc-envs[sweep]" in error


#: TINY one run at a time, so the grid can be killed in the middle of its second run.
RESUMABLE = {**TINY, "jobs": 1}


def _grid_command(runs: Path, out: Path) -> list[str]:
    """``compare(Args(**RESUMABLE, runs=runs, out=out))`` in a fresh interpreter."""
    code = (
        "import torch; torch.set_num_threads(1); "  # the serial grid's setting (same numbers)
        "from pathlib import Path; from agents.protocol.compare import Args, compare; "
        f"compare(Args(**{RESUMABLE!r}, runs=Path({str(runs)!r}), out=Path({str(out)!r})))"
    )
    return [sys.executable, "-c", code]


@pytest.mark.slow
@ON_RAY  # beside the serial grid it compares with
def test_a_grid_killed_mid_way_and_rerun_gives_the_same_tables_without_retraining(tmp_path, serial_grid):
    import signal
    import time

    serial, serial_folder = serial_grid
    root = Path(__file__).resolve().parents[1]
    runs = tmp_path / "killed"
    first, second = (runs / run_name("track", "residual-tuned", seed) for seed in (0, 1))
    process = subprocess.Popen(_grid_command(runs, tmp_path / "killed-out"), cwd=root, start_new_session=True)
    while not list((second / "checkpoints").glob("state_*.pkl")):
        assert process.poll() is None, "the grid ended before the kill point"
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)  # the grid and its pbc-train child
    process.wait()
    assert (first / "summary.json").exists() and not (second / "summary.json").exists()
    finished = (first / "summary.json").stat().st_mtime_ns, (first / "model.zip").read_bytes()
    compare_on_one_thread(Args(**RESUMABLE, runs=runs, out=tmp_path / "killed-out"))  # the rerun, from the files
    assert ((first / "summary.json").stat().st_mtime_ns, (first / "model.zip").read_bytes()) == finished
    assert "resuming" in (runs / f"{second.name}.log").read_text()
    resumed = json.loads((tmp_path / "killed-out" / "comparison.json").read_text())
    assert _without_timings(resumed)["track"] == _without_timings(serial)["track"]
    for seed in RESUMABLE["seeds"]:
        name = run_name("track", "residual-tuned", seed)
        with (
            zipfile.ZipFile(serial_folder / "runs" / name / "model.zip") as a,
            zipfile.ZipFile(runs / name / "model.zip") as b,
        ):
            assert a.read("policy.pth") == b.read("policy.pth")
