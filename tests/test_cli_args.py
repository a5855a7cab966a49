"""Bad arguments of ``pbc-train`` and ``python -m agents.protocol.compare``: exit status 2, one line on stderr naming
the argument and what it must be, no traceback, nothing created; the help text is plain text under the command's
name."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

TRAIN_BAD = [  # (arguments, the flag the error names, a piece of what it must be)
    (["--timesteps", "-5"], "--timesteps", "> 0 (got -5)"),
    (["--timesteps", "0"], "--timesteps", "> 0"),
    (["--timesteps", "abc"], "--timesteps", "abc"),
    (["--timesteps"], "--timesteps", ""),
    (["--scenario", "nope"], "--scenario", "randomized"),
    (["--task", "nope"], "--task", "stabilize"),
    (["--algo", "a2c"], "--algo", "ppo"),
    (["--n-envs", "0"], "--n-envs", ">= 1"),
    (["--learning-rate", "0"], "--learning-rate", "> 0"),
    (["--learning-rate", "nan"], "--learning-rate", "> 0"),
    (["--gamma", "0"], "--gamma", "(0, 1]"),
    (["--gamma", "1.5"], "--gamma", "(0, 1]"),
    (["--residual-scale", "-0.3"], "--residual-scale", "> 0"),
    (["--residual-penalty", "-1"], "--residual-penalty", ">= 0"),
    (["--reward-scale", "0"], "--reward-scale", "> 0"),
    (["--seed", "-1"], "--seed", "[0, 2**31)"),
    (["--eval-seed", "4294967296"], "--eval-seed", "[0, 2**31)"),
    (["--eval-episodes", "0"], "--eval-episodes", ">= 1"),
    (["--eval-seconds", "0"], "--eval-seconds", "> 0"),
    (["--eval-every", "-1"], "--eval-every", ">= 0"),
    (["--checkpoint-every", "-1"], "--checkpoint-every", ">= 0"),
    (["--batch-size", "0"], "--batch-size", ">= 1"),
    (["--n-epochs", "0"], "--n-epochs", ">= 1"),
    (["--n-steps", "-1"], "--n-steps", ">= 0"),
    (["--history", "-1"], "--history", ">= 0"),
    (["--burn-in", "-1"], "--burn-in", ">= 0"),
    (["--learning-starts", "-1"], "--learning-starts", ">= 0"),
    (["--clip-range", "0"], "--clip-range", "> 0"),
    (["--initial-log-std", "inf"], "--initial-log-std", "finite"),
    (["--net-arch", "64", "0"], "--net-arch", ">= 1"),
    (["--ent-coef", "auto_0"], "--ent-coef", "auto_<initial value > 0>"),
    (["--ent-coef", "lots"], "--ent-coef", "a number >= 0"),
    (["--torch-threads", "0"], "--torch-threads", ">= 1"),
    (["--device", "gpu"], "--device", "cuda:<index>"),
    (["--run-name", "a/b"], "--run-name", "a folder name"),
    (["--mode", "pure", "--passivity-guard"], "--passivity-guard", "--mode residual"),
    (["--reward-offset", "-1"], "--reward-offset", "--vector-env and --mode residual"),
    (["--nominal-share", "0.5"], "--nominal-share", "--vector-env"),
    (["--resume", "/nonexistent-run"], "--resume", "a run folder with args.json"),
    (["--validation-scenarios", "nope"], "--validation-scenarios", "one of"),
    (["--select-on", "no-harm", "--mode", "pure"], "--select-on no-harm", "--mode residual"),
    (["--normalize-observation"], "--normalize-observation", "--vector-env"),
    (["--bogus", "1"], "--bogus", ""),
]

COMPARE_BAD = [
    (["--agents", "nope"], "--agents", "residual-tuned-sac"),
    (["--agents"], "--agents", ""),
    (["--tasks", "fly"], "--tasks", "track, stabilize"),
    (["--seeds", "0", "-1"], "--seeds", "(got -1)"),
    (["--timesteps", "0"], "--timesteps", "> 0"),
    (["--timesteps", "1", "--agents", "residual-tuned-sac"], "--timesteps", ">= 2 for residual-tuned-sac"),
    (["--eval-every", "-1"], "--eval-every", ">= 0"),
    (["--scenarios", "nominal", "nope"], "--scenarios", "randomized"),
    (["--test-starts", "0"], "--test-starts", ">= 1"),
    (["--test-seed", "-3"], "--test-seed", "[0, 2**31)"),
    (["--jobs", "0"], "--jobs", ">= 1"),
    (["--backend", "dask"], "--backend", "ray"),
    (["--num-cpus", "2"], "--num-cpus", "--backend ray"),
    (["--address", "auto"], "--address", "--backend ray"),
    (["--backend", "ray", "--num-cpus", "0"], "--num-cpus", ">= 1"),
    (["--backend", "ray", "--address", "auto", "--num-cpus", "2"], "--num-cpus", "local Ray"),
    (["--readme", "no-such-README.md"], "--readme", "generated:residual begin"),
    (["--extra=--n-envs=0"], "--extra", "--n-envs must be >= 1"),
    (["--extra=--scenario=nope"], "--extra", "--scenario"),
]


def _bad(main, argv, prog: str, folders: list[Path], flag: str, allowed: str, capsys) -> None:
    with pytest.raises(SystemExit) as exit:
        main(argv)
    assert exit.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"{prog}: error: ") and flag in lines[0] and allowed in lines[0], lines[0]
    assert not any(folder.exists() for folder in folders)


@pytest.mark.parametrize(("argv", "flag", "allowed"), TRAIN_BAD, ids=[" ".join(a) for a, _, _ in TRAIN_BAD])
def test_pbc_train_rejects(argv, flag, allowed, tmp_path, capsys):
    from agents.training.pbc_train import main

    out = tmp_path / "runs"
    _bad(main, ["--out", str(out), *argv], "pbc-train", [out], flag, allowed, capsys)


@pytest.mark.parametrize(("argv", "flag", "allowed"), COMPARE_BAD, ids=[" ".join(a) for a, _, _ in COMPARE_BAD])
def test_compare_rejects(argv, flag, allowed, tmp_path, capsys, monkeypatch):
    from agents.protocol.compare import main

    monkeypatch.chdir(tmp_path)  # --readme is relative
    runs, out = tmp_path / "runs", tmp_path / "out"
    argv = ["--runs", str(runs), "--out", str(out), *argv]
    _bad(main, argv, "python -m agents.protocol.compare", [runs, out], flag, allowed, capsys)


def test_pbc_train_rejects_a_file_as_out_folder(tmp_path, capsys):
    from agents.training.pbc_train import main

    (tmp_path / "runs").write_text("")
    _bad(main, ["--out", str(tmp_path / "runs")], "pbc-train", [], "--out", "a folder, not a file", capsys)


@pytest.mark.parametrize(
    ("module", "prog"),
    [("agents.training.pbc_train", "pbc-train"), ("agents.protocol.compare", "python -m agents.protocol.compare")],
)
def test_help_is_plain_text_under_the_command_name(module, prog, capsys):
    import importlib

    with pytest.raises(SystemExit) as exit:
        importlib.import_module(module).main(["--help"])
    assert exit.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: {prog} ")
    assert "``" not in text and ":class:" not in text and ":func:" not in text and ":mod:" not in text
    assert "--timesteps" in text


def test_the_console_command_exits_2_without_a_traceback(tmp_path):
    """The real process: ``python -m agents.training --timesteps -5`` (it used to train a 0-step model)."""
    out = tmp_path / "runs"
    command = [sys.executable, "-m", "agents.training", "--timesteps", "-5", "--out", str(out)]
    process = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert process.returncode == 2
    assert process.stderr == "pbc-train: error: --timesteps must be > 0 (got -5)\n"
    assert not out.exists()


@pytest.mark.parametrize("command", ["pbc-eval", "pbc-train"])
def test_version_is_the_package_version(command):
    import importlib.metadata

    printed = subprocess.run([Path(sys.executable).with_name(command), "--version"], capture_output=True, text=True)
    assert (
        printed.returncode == 0
        and printed.stdout.strip() == f"{command} (pbc-envs {importlib.metadata.version('pbc-envs')})"
    )
