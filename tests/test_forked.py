"""tests/forked.py, the forked runner of the repository's commands: a child's exit status, stdout and stderr as a
fresh interpreter's, its warnings printed (not recorded by the test's filters), its traceback on stderr."""

from __future__ import annotations

import signal
import sys
import warnings

import forked
import pytest


@pytest.fixture(params=["forked", "fresh interpreter"])
def route(request, monkeypatch):
    """Both of :class:`forked.Forked`'s routes: the fork, and the fresh interpreter it falls back to."""
    if request.param == "fresh interpreter":
        monkeypatch.setattr(forked, "forks", lambda: False)
    return request.param


def test_a_forked_command_exits_prints_and_warns_as_a_fresh_interpreter(tmp_path, route):
    script = tmp_path / "script.py"
    script.write_text(
        "import sys, warnings\nwarnings.warn('hello', UserWarning)\nprint('out', sys.argv[1:])\nsys.exit(3)\n"
    )
    with warnings.catch_warnings(record=True) as recorded:  # as pytest's own filters do around every test
        done = forked.run([sys.executable, str(script), "a"], cwd=tmp_path)
    assert recorded == []
    assert (done.returncode, done.stdout) == (3, "out ['a']\n") and "UserWarning: hello" in done.stderr
    done = forked.run([sys.executable, "-m", "json.tool", "--help"], cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.startswith("usage: python -m json.tool")
    (tmp_path / "bad.py").write_text("raise ValueError('a traceback')\n")
    done = forked.run([sys.executable, "bad.py"], cwd=tmp_path)
    assert done.returncode == 1 and "ValueError: a traceback" in done.stderr


def test_a_forked_command_can_be_killed(tmp_path, route):
    (tmp_path / "sleeps.py").write_text("import time\ntime.sleep(60)\n")
    child = forked.Forked([sys.executable, "sleeps.py"], cwd=tmp_path)
    assert child.poll() is None
    child.send_signal(signal.SIGKILL)
    assert child.wait(timeout=10) == -signal.SIGKILL
