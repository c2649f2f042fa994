"""The repository stands alone: every file it cites is in it.

Scans the README, the docs, the benchmarks' README and the package's source
for paths into the repository (``docs/...``, ``tests/...``, ``src/...``,
``benchmarks/...``) and for file names of documents (``*.md``, ``*.tex``,
``*.rst``), and checks that each exists.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: A path into the repository, as the texts write it.
PATH = re.compile(r"(?<![\w/.])((?:docs|tests|src|benchmarks|\.ci)/[\w./-]*[\w])")
#: A document's file name (in the source only the upper-case names of
#: project documents, ``README.md``-like: the code writes files of its own,
#: such as a study's ``table2.md``).
DOCUMENT = re.compile(r"(?<![\w.-])([\w-]+\.(?:md|tex|rst))\b")
SOURCE_DOCUMENT = re.compile(r"(?<![\w.-])([A-Z][A-Z_-]*\.(?:md|tex|rst)|[\w-]+\.tex)\b")


def _texts() -> list[Path]:
    out = [ROOT / "README.md", ROOT / "benchmarks" / "README.md"]
    out += sorted((ROOT / "docs").rglob("*.md")) + sorted((ROOT / "docs").rglob("*.rst"))
    out += sorted((ROOT / "src").rglob("*.py"))
    return [p for p in out if "_build" not in p.parts]


def _exists(ref: str) -> bool:
    if "_build" in ref.split("/"):
        return True   # a build's output, made by the command that names it
    path = ROOT / ref.rstrip(".")
    if path.exists():
        return True
    # a module written without its suffix, or a glob-like family of files
    return path.with_suffix(".py").exists() or any(ROOT.glob(ref.rstrip(".") + "*"))


def _documents() -> set[str]:
    return {p.name for p in ROOT.rglob("*") if p.suffix in (".md", ".tex", ".rst")
            and ".venv" not in p.parts and "_build" not in p.parts}


@pytest.mark.parametrize("text", _texts(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_cited_file_is_in_the_repository(text):
    body = text.read_text(encoding="utf-8")
    missing = sorted({m for m in PATH.findall(body) if not _exists(m)})
    docs = _documents()
    pattern = SOURCE_DOCUMENT if text.suffix == ".py" else DOCUMENT
    missing += sorted({m for m in pattern.findall(body) if m not in docs})
    assert not missing, f"{text.relative_to(ROOT)} cites files not in the repository: {missing}"


def test_the_scan_sees_a_missing_file(tmp_path):
    # the patterns find what a text would cite
    assert PATH.findall("see docs/model.md §10 and tests/validation/test_x.py.") == [
        "docs/model.md", "tests/validation/test_x.py"]
    assert DOCUMENT.findall("follow MODEL.md and the paper.tex") == ["MODEL.md", "paper.tex"]
    assert SOURCE_DOCUMENT.findall('see MODEL.md; writes "table2.md" from x.tex') == [
        "MODEL.md", "x.tex"]
    assert not _exists("docs/no-such-file.md")
    assert "MODEL.md" not in _documents()
