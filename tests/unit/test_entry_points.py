"""The README's two commands, the Makefile and the CI entry point agree.

The README's quick start gives exactly two set-up-to-result commands (the
demo and the whole test suite); CI (``.ci/run``) runs that test command; the
Makefile's fast tier leaves out only the tests marked ``slow``.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    return [line.split("#", 1)[0].strip() for line in block.splitlines() if line.strip()]


def _make_recipe(target: str) -> list[str]:
    lines = (ROOT / "Makefile").read_text(encoding="utf-8").splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"{target}:"))
    recipe = []
    for ln in lines[start + 1:]:
        if not ln.startswith("\t"):
            break
        recipe.append(ln.strip())
    return recipe


def test_readme_gives_the_demo_and_the_whole_suite():
    assert _quick_start_commands() == ["make demo", "make test-all"]


def test_ci_runs_the_readme_test_command():
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
          if ln.strip() and not ln.lstrip().startswith("#")]
    assert ci[-1] == _quick_start_commands()[1]


def test_the_whole_suite_deselects_nothing_and_the_fast_tier_only_slow():
    whole = [c.split("pytest", 1)[1] for c in _make_recipe("test-all") if "pytest" in c]
    fast = [c.split("pytest", 1)[1] for c in _make_recipe("test") if "pytest" in c]
    # the options after "pytest": none that selects tests in the whole suite
    assert len(whole) == 1 and " -m " not in whole[0] and " -k " not in whole[0]
    assert len(fast) == 1 and fast[0].endswith(' -m "not slow"')
    assert fast[0].replace(' -m "not slow"', "") == whole[0]
