"""The ``istlung`` command's own process: its objects frozen out of the garbage collector.

Only a process started as the command (:func:`istlung.cli.main`) is touched: the
commands run by ``CliRunner`` in the test process leave its collector alone.
"""

from __future__ import annotations

import gc
import subprocess
import sys

from istlung.cli import _process


def test_the_command_freezes_its_objects_at_exit_and_only_in_its_own_process():
    # the check is registered first, so it runs last, after istlung's exit handlers
    code = """
import atexit, gc, sys
atexit.register(lambda: print("frozen at exit:", gc.get_freeze_count() > 0))
from istlung.cli import main, app
from typer.testing import CliRunner
CliRunner().invoke(app, ["subjects"])
print("after app():", gc.get_freeze_count())
sys.argv = ["istlung", "subjects"]
main()
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert "after app(): 0" in lines  # the command run inside another program: untouched
    assert lines[-1] == "frozen at exit: True"  # run as the command: frozen at its exit


def test_settle_freezes_only_in_the_commands_own_process(monkeypatch):
    calls = []
    monkeypatch.setattr(gc, "freeze", lambda: calls.append("freeze"))
    monkeypatch.setitem(_process._STATE, "own", False)
    _process.settle()
    assert calls == []
    monkeypatch.setitem(_process._STATE, "own", True)
    _process.settle()
    assert calls == ["freeze"]


def test_a_study_command_settles_its_process_before_it_runs(monkeypatch):
    from istlung.cli import studies

    seen = []
    monkeypatch.setattr(_process, "settle", lambda: seen.append("settled"))
    assert studies._run(lambda: seen.append("ran") or 7) == 7
    assert seen == ["settled", "ran"]
