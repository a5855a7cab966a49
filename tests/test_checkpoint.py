"""Training that loses nothing: overwrite refusal, resume after SIGKILL, corrupt checkpoints, atomic files, and
saved agents that know their env (``agents.training.checkpoint``, ``pbc-train --resume/--overwrite``)."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402
from forked import Forked  # noqa: E402
from forked import run as run_forked  # noqa: E402

from agents.saved import ENV_VERSION, check_env_version, env_record, read_metadata  # noqa: E402
from agents.training import checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def small_run(out: Path, name: str, algo: str = "ppo", timesteps: int = 4096, every: int = 1024) -> list[str]:
    """A seconds-long pbc-train command (16 vector robots; SAC: 4) with a training state every ``every`` steps."""
    common = ["--task", "stabilize", "--mode", "residual", "--scenario", "randomized", "--vector-env"]
    common += ["--timesteps", str(timesteps), "--checkpoint-every", str(every), "--eval-every", str(2 * every)]
    common += ["--eval-episodes", "2", "--eval-seconds", "5", "--keep-best", "--select-on", "no-harm"]
    common += ["--validation-scenarios", "nominal"]
    common += ["--history", "1", "--normalize-observation", "--out", str(out), "--run-name", name, "--no-progress"]
    if algo == "ppo":
        common += ["--algo", "ppo", "--n-envs", "16", "--n-steps", "64", "--batch-size", "256", "--normalize-reward"]
    else:
        common += ["--algo", "sac", "--n-envs", "4", "--learning-starts", "200"]
    return [sys.executable, "-m", "agents.training", *common]


def train_command(arguments: list[str]) -> subprocess.CompletedProcess:
    """``arguments`` run in a process forked from this one (tests/forked.py)."""
    return run_forked(arguments, cwd=ROOT)


def policy_parameters(path: Path) -> dict[str, torch.Tensor]:
    with zipfile.ZipFile(path) as archive:
        return torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=False)


def refused(arguments: list[str], capsys) -> str:
    """``pbc-train``'s stderr for ``arguments`` (those of ``python -m agents.training``), which it must refuse with
    exit status 2: in this process, as the command's ``main`` (that the real process exits 2 with only its one line
    on stderr is tests/test_cli_args.py's)."""
    from agents.training.pbc_train import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as exit:
        main(arguments)
    assert exit.value.code == 2
    return capsys.readouterr().err


def test_an_existing_run_folder_is_refused_with_one_line_and_nothing_written(tmp_path, capsys):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "model.zip").write_bytes(b"an earlier run")
    lines = refused(small_run(tmp_path, "run")[3:], capsys).strip().splitlines()
    assert len(lines) == 1 and str(folder) in lines[0] and "--resume" in lines[0] and "--overwrite" in lines[0]
    assert sorted(p.name for p in folder.iterdir()) == ["model.zip"]
    assert (folder / "model.zip").read_bytes() == b"an earlier run"


def test_resume_and_overwrite_exclude_each_other_and_resume_needs_a_run(tmp_path, capsys):
    assert "exclude each other" in refused(["--resume", str(tmp_path), "--overwrite"], capsys)
    assert "--resume must be a run folder with args.json" in refused(["--resume", str(tmp_path / "none")], capsys)


@pytest.mark.slow
def test_finished_run_resume_says_nothing_to_do_and_overwrite_replaces(tmp_path):
    command = small_run(tmp_path, "run", timesteps=1024, every=512)
    assert train_command(command).returncode == 0
    summary = (tmp_path / "run" / "summary.json").read_text()
    resumed = train_command([sys.executable, "-m", "agents.training", "--resume", str(tmp_path / "run")])
    assert resumed.returncode == 0 and "is finished (summary.json); nothing to do" in resumed.stderr
    assert (tmp_path / "run" / "summary.json").read_text() == summary
    (tmp_path / "run" / "stray.txt").write_text("x")
    assert train_command([*command, "--overwrite"]).returncode == 0
    assert not (tmp_path / "run" / "stray.txt").exists() and (tmp_path / "run" / "summary.json").exists()


def _kill_and_resume(tmp_path: Path, algo: str, timesteps: int, every: int, kill_at: list[int]) -> Path:
    """The run started, SIGKILLed at each of ``kill_at``'s training states and resumed after each kill: in processes
    forked from this one (tests/forked.py), but the last resume in a fresh interpreter, which therefore finishes the
    run from nothing but the files on disk."""
    killed = small_run(tmp_path, "killed", algo, timesteps, every)
    process: Forked | subprocess.Popen = Forked(killed, cwd=ROOT)
    run = tmp_path / "killed"
    resume = [sys.executable, "-m", "agents.training", "--resume", str(run), "--no-progress"]
    for number, step in enumerate(kill_at, start=1):
        deadline = time.monotonic() + 600
        while not checkpoint.state_path(run, step).exists():
            assert process.poll() is None, "the run ended before the kill point"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)
        assert process.wait() == -signal.SIGKILL
        if number < len(kill_at):
            process = Forked(resume, cwd=ROOT)
        else:
            process = subprocess.Popen(resume, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert process.wait() == 0
    return run


@pytest.mark.slow
@pytest.mark.parametrize(
    "algo, timesteps, every, kill_at",
    # a training state every rollout (PPO: 16 robots × 64 steps) or 200 steps (SAC); killed at three of them, the
    # last a rollout (PPO) or two (SAC) before the end
    [("ppo", 4096, 1024, [1024, 2048, 3072]), ("sac", 800, 200, [200, 400, 600])],
    ids=["ppo", "sac"],
)
def test_a_run_killed_three_times_and_resumed_equals_the_uninterrupted_run(tmp_path, algo, timesteps, every, kill_at):
    full = small_run(tmp_path, "full", algo, timesteps, every)
    assert train_command(full).returncode == 0
    run = _kill_and_resume(tmp_path, algo, timesteps, every, kill_at)
    for name in ("final.zip", "model.zip"):
        expected, resumed = policy_parameters(tmp_path / "full" / name), policy_parameters(run / name)
        assert expected.keys() == resumed.keys()
        for key in expected:
            assert torch.equal(expected[key], resumed[key]), (name, key)
    for log in ("evaluations.csv", "monitor.csv"):  # same rows, steps never repeated or missing (wall time aside)
        expected = [row.split(",") for row in (tmp_path / "full" / log).read_text().splitlines()]
        resumed = [row.split(",") for row in (run / log).read_text().splitlines()]
        assert [row[0] for row in resumed] == [row[0] for row in expected]
        skip = 1 if log == "evaluations.csv" else None  # wall_s differs
        assert [row[:skip] + row[2:] if skip else row for row in resumed] == [
            row[:skip] + row[2:] if skip else row for row in expected
        ]
    steps = [int(row.split(",")[0]) for row in (run / "evaluations.csv").read_text().splitlines()[1:]]
    assert steps == sorted(set(steps))
    summary = json.loads((run / "summary.json").read_text())
    assert summary["selected_step"] == json.loads((tmp_path / "full" / "summary.json").read_text())["selected_step"]


@pytest.mark.slow
def test_a_corrupt_newest_checkpoint_falls_back_to_the_previous_one(tmp_path, capsys):
    command = small_run(tmp_path, "run", "ppo", 4096, 1024)
    process = Forked(command, cwd=ROOT)
    run = tmp_path / "run"
    while not checkpoint.state_path(run, 2048).exists():
        assert process.poll() is None
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait()
    newest = checkpoint.state_path(run, 2048)
    newest.write_bytes(newest.read_bytes()[:100])  # a torn file (e.g. a disk that filled up)
    model, progress, path = checkpoint.resume_point(run)
    assert path == checkpoint.state_path(run, 1024) and model.num_timesteps == 1024
    assert f"{newest}: unreadable training state" in capsys.readouterr().err
    checkpoint.state_path(run, 1024).write_bytes(b"not a pickle")
    with pytest.raises(FileNotFoundError, match="no usable training state"):
        checkpoint.resume_point(run)


def test_atomic_writes_leave_the_old_file_or_the_new_one(tmp_path, monkeypatch):
    path = tmp_path / "table.md"
    checkpoint.atomic_write_text(path, "old\n")

    def failing_replace(source, target):
        raise OSError("disk full")

    from pbc_eval import files

    monkeypatch.setattr(files.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.atomic_write_text(path, "new\n")
    assert path.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["table.md"]


def test_csv_logs_are_cut_back_to_the_resume_step(tmp_path):
    path = tmp_path / "evaluations.csv"
    path.write_text("step,wall_s,x\n0,1.0,a\n1024,2.0,b\n2048,3.0,c\n30")  # a torn last line
    assert checkpoint.truncate_csv(path, 1024) == 2
    assert path.read_text().splitlines() == ["step,wall_s,x", "0,1.0,a", "1024,2.0,b"]


def test_tensorboard_events_after_the_resume_step_are_dropped(tmp_path):
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(tmp_path / "run_1")
    for step in (0, 100, 200, 300):
        writer.add_scalar("x", float(step), step)
    writer.close()
    assert checkpoint.truncate_tensorboard(tmp_path, 150) >= 2
    (events,) = (tmp_path / "run_1").glob("events.out.tfevents.*")
    steps = [e.step for e in EventFileLoader(str(events)).Load() if e.summary.value]
    assert steps == [0, 100]


def test_saved_agents_record_their_env_and_refuse_or_warn_on_another_version():
    record = env_record("track")
    assert record["env_id"] == "pbc_envs/DiffDriveTrack-v2" and record["env_version"] == ENV_VERSION == 2
    assert len(record["observation_layout"]) == 20 and record["package_version"]
    same = {"task": "track", **record}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env_version(same, "agent.zip")
    older = {**same, "env_id": "pbc_envs/DiffDriveTrack-v1", "env_version": 1}
    with pytest.warns(UserWarning, match=r"DiffDriveTrack-v1 \(env version 1\).*version 2.*spaces are unchanged"):
        check_env_version(older, "agent.zip")
    changed = {**older, "observation_layout": record["observation_layout"][:14]}
    with pytest.raises(ValueError, match=r"env version 1.*version 2.*observation layouts differ"):
        check_env_version(changed, "agent.zip")


def test_shipped_agents_carry_the_env_record():
    shipped = sorted(
        path
        for task in ("track", "stabilize")
        for agent in ("residual-ppo", "pure-ppo", "pure-sac", "residual-sac", "residual-sac-guarded")
        for path in (ROOT / "models" / task / agent).glob("s*/model.zip")
    )
    # residual-tuned and pure; pure-sac; residual-tuned-sac; residual-tuned-sac-guarded; 5 seeds per agent and task
    assert len(shipped) == 20 + 10 + 10 + 10
    for path in shipped:
        metadata = read_metadata(path)
        assert metadata["env_version"] == ENV_VERSION, path
        assert metadata["env_id"] == env_record(metadata["task"])["env_id"]
        assert np.array_equal(metadata["observation_layout"], env_record(metadata["task"])["observation_layout"])
