"""The repository's commands (``python -m agents.training …``, ``python experiments/….py …``) run in a child forked
from the test process: a real process, with its own exit status, stdout, stderr and a PID to kill, that skips the
seconds of imports (torch, SB3, SciPy, numba) a fresh interpreter spends before the first line of the command.

The child inherits the parent's imported modules, nothing else of a test: it changes into ``cwd``, reads no stdin,
writes its stdout and stderr into files of its own, starts from a fresh interpreter's warning filters and logging
(not pytest's, which record warnings and log records instead of printing them: a command's "no warning on stderr" is
checked as a user would see it) and runs the command's ``__main__`` as ``python`` would (a script with its folder
first on ``sys.path``, a module through ``runpy``). Where a fresh interpreter is what is under test,
the tests start one: the commands' exit status and one-line refusals (tests/test_cli_args.py), the last resume of
each kill-and-resume proof (tests/test_checkpoint.py), the Ray grids."""

from __future__ import annotations

import importlib
import logging
import multiprocessing
import os
import runpy
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path


def _fresh_interpreter_warnings_and_logging() -> None:
    """Warnings and logging as ``python`` starts them: CPython's default filters, then ``-W``/``PYTHONWARNINGS``
    (which the module's reload applies), the warning printer restored, no log handler of pytest's."""
    warnings.resetwarnings()
    importlib.reload(warnings)
    warnings.filterwarnings("default", category=DeprecationWarning, module="__main__", append=True)
    for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
        warnings.simplefilter("ignore", category=category, append=True)
    logging.root.handlers.clear()
    logging.root.setLevel(logging.WARNING)


def _main(command: list[str], cwd: str, stdout: str, stderr: str) -> None:
    """The child: ``command`` (``[python, "-m", module, *args]`` or ``[python, script, *args]``) as its ``__main__``."""
    os.chdir(cwd)
    for fd, path, mode in ((0, os.devnull, os.O_RDONLY), (1, stdout, os.O_WRONLY), (2, stderr, os.O_WRONLY)):
        os.dup2(os.open(path, mode), fd)
    sys.stdin = open(0, closefd=False)  # noqa: SIM115 (the child's streams live as long as it)
    sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
    sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
    signal.signal(signal.SIGINT, signal.default_int_handler)
    _fresh_interpreter_warnings_and_logging()
    if command[1] == "-m":
        sys.argv = [command[2], *command[3:]]
        runpy.run_module(command[2], run_name="__main__", alter_sys=True)
    else:
        script = str(Path(cwd, command[1]).resolve())
        sys.argv = [script, *command[2:]]
        sys.path.insert(0, str(Path(script).parent))
        runpy.run_path(script, run_name="__main__")


def forks() -> bool:
    """Whether :class:`Forked` forks here: not once torch runs on several threads (a process forked from an OpenMP
    pool crawls: pytest without xdist), where it starts a fresh interpreter instead. ``make test``'s xdist workers run
    one thread each (tests/conftest.py)."""
    torch = sys.modules.get("torch")
    return torch is None or torch.get_num_threads() == 1


class Forked:
    """``command`` started in a forked child (a fresh interpreter where :func:`forks` says no), with the part of
    :class:`subprocess.Popen`'s interface the tests use."""

    def __init__(self, command: list[str], cwd: Path | str) -> None:
        if command[0] != sys.executable or len(command) < 2:
            raise ValueError(f"a forked command starts with this interpreter and a script or -m, got {command}")
        self.folder = tempfile.TemporaryDirectory(prefix="forked-")
        self.stdout_path, self.stderr_path = Path(self.folder.name, "stdout"), Path(self.folder.name, "stderr")
        for path in (self.stdout_path, self.stderr_path):
            path.touch()
        self.process: multiprocessing.process.BaseProcess | subprocess.Popen
        if forks():
            self.process = multiprocessing.get_context("fork").Process(
                target=_main, args=(list(command), str(cwd), str(self.stdout_path), str(self.stderr_path)), daemon=True
            )
            self.process.start()
        else:
            with self.stdout_path.open("w") as out, self.stderr_path.open("w") as err:
                self.process = subprocess.Popen(command, cwd=cwd, stdin=subprocess.DEVNULL, stdout=out, stderr=err)
        assert self.process.pid is not None
        self.pid: int = self.process.pid

    @property
    def returncode(self) -> int | None:
        """The exit status (negative: the signal that ended it), ``None`` while it runs."""
        if isinstance(self.process, subprocess.Popen):
            return self.process.poll()
        return self.process.exitcode

    def poll(self) -> int | None:
        return self.returncode

    def send_signal(self, sig: int) -> None:
        os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
        self.wait()

    def wait(self, timeout: float | None = None) -> int:
        if isinstance(self.process, subprocess.Popen):
            return self.process.wait(timeout)
        self.process.join(timeout)
        if self.process.exitcode is None:
            raise subprocess.TimeoutExpired(str(self.pid), timeout or 0.0)
        return self.process.exitcode

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        """Wait for the end; its stdout and stderr."""
        self.wait(timeout)
        return self.stdout_path.read_text(), self.stderr_path.read_text()


def run(
    command: list[str], cwd: Path | str, check: bool = False, timeout: float | None = None
) -> subprocess.CompletedProcess:
    """As ``subprocess.run(command, cwd=cwd, capture_output=True, text=True, check=check)``, in a forked child."""
    child = Forked(command, cwd)
    try:
        stdout, stderr = child.communicate(timeout)
    finally:
        if child.returncode is None:
            child.kill()
        child.folder.cleanup()
    done = subprocess.CompletedProcess(command, child.returncode, stdout, stderr)
    if check:
        done.check_returncode()
    return done
