"""The API reference builds without a warning, and the examples in it run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("sphinx")
pytest.importorskip("numpydoc")


@pytest.mark.parametrize("builder", ["html", "doctest"])
def test_api_reference_builds(tmp_path, builder):
    # -W: a warning (a broken docstring, a missing object) fails the build; the doctest
    # builder runs every ``>>>`` example of the documented functions
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b",
                           builder, str(ROOT / "docs" / "api"), str(tmp_path / builder)],
                          capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    if builder == "doctest":
        report = (tmp_path / builder / "output.txt").read_text(encoding="utf-8")
        assert "0 failures in tests" in report
        assert " passed and 0 failed" in report
