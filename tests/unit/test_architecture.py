"""The package's architecture, measured: layers, import cycles and complexity.

The import graph is built from the source with :mod:`ast`, counting every
import statement wherever it stands (module level, inside functions, under
``TYPE_CHECKING``) and the lazy exports of the PEP 562 facades (a module-level
``__getattr__`` that calls ``importlib.import_module``). ``from istlung.x
import y`` is an edge to ``istlung.x.y`` when that is a module, else to
``istlung.x``. The layers (``docs/architecture.md``), lowest first::

    foundation < parameters < recording < model < io < analysis/plotting
               < runner < studies/datasets < report < cli/facade

A module may import its own layer and the layers below it. The lists below
are the current exceptions; each test fails on a new one *and* on a listed one
that no longer exists, so the lists can only shrink: when a refactoring removes
an upward import, a cycle or a complex function, remove it from its list.
"""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src"
PACKAGE = "istlung"

#: Layers, lowest first: each is a tuple of module prefixes (a prefix covers the
#: module and its submodules; the longest matching prefix decides).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("istlung.errors", "istlung._version", "istlung._writers", "istlung._json"),
    ("istlung.parameters",),
    ("istlung.recording",),
    ("istlung.model",),
    ("istlung.io",),
    ("istlung.analysis", "istlung.plotting"),
    ("istlung.runner",),
    ("istlung.studies", "istlung.datasets"),
    ("istlung.report",),
    ("istlung.cli", "istlung"),
)

#: Imports that go up the layers today, (importer, imported) -> reason.
ALLOWED_UPWARD: dict[tuple[str, str], str] = {
    ("istlung.studies.reproduce", "istlung.report.html"):
        "reproduce() writes the HTML report itself",
    ("istlung.studies.reproduce", "istlung.report.comparison"):
        "reproduce() tabulates its comparison with the paper's values (report/comparison.py)",
}

#: Import cycles among modules today: strongly connected components of the
#: import graph with more than one module.
KNOWN_CYCLES: set[frozenset[str]] = set()

#: Import cycles among the top-level units (subpackages and top-level modules,
#: the root package's own ``__init__`` counted as ``istlung``) today.
KNOWN_PACKAGE_CYCLES: set[frozenset[str]] = set()

#: Functions above cyclomatic complexity 20 (radon grade D or worse) today,
#: "path:qualified name" -> complexity when listed (for information; the test
#: fails on a new name, and on a listed one that fell to 20 or below).
MAX_COMPLEXITY = 20
KNOWN_COMPLEX: dict[str, int] = {}

#: Lines of ``studies/*.py`` and ``runner/*.py`` together (as ``wc -l`` counts them): the
#: budget they may not exceed. The target is 2,500; lower this number whenever the two
#: packages shrink. It was raised once, from 5,009 to 5,105, for a new feature (the
#: heterogeneity study's lung fits, whose task, figure and true compartments were put
#: in analysis/ and plotting/ to keep the rise small), and again, from 2,490 to 2,518,
#: for the speed of ``reproduce`` (``runner.meanwhile``: the pig data and the Table 1
#: readings on a worker while the stages are tabulated; a pool that keeps the objects its
#: process froze); refactoring never raises it.
MAX_STUDIES_RUNNER_LINES = 2518

#: Lines of each study module (as ``wc -l`` counts them): the target is
#: :data:`MAX_STUDY_LINES` for every one; the modules above it today are listed with
#: their budget, which may only be lowered (and a module that reaches the target must
#: leave the list).
STUDY_MODULES = ("morris", "regression", "heterogeneity", "compare", "reproduce", "investigation")
MAX_STUDY_LINES = 200
LONG_STUDIES: dict[str, int] = {}

#: Imports left inside functions for start-up time, (path, module) -> the measured cost:
#: the median over 5 fresh interpreters of importing the module on top of what the
#: file's start-up path already loads (``import istlung`` for io/__init__.py,
#: ``import istlung.cli`` for the command line, the module itself otherwise), on a loaded
#: 2-core machine. Each import carries a ``# deferred:`` comment at the head of its block.
DEFERRED_IMPORTS: dict[tuple[str, str], str] = {
    ("_version.py", "numba"): "costs 310 ms at import",
    ("_version.py", "numpy"): "costs 60 ms at import",
    ("_version.py", "scipy"): "costs 70 ms at import",
    ("cli/__init__.py", "istlung.analysis.api"): "costs 1940 ms at import",
    ("cli/__init__.py", "istlung.analysis.batch"): "costs 1660 ms at import",
    ("cli/__init__.py", "istlung.analysis.ist"): "costs 2740 ms at import",
    ("cli/__init__.py", "istlung.analysis.trend"): "costs 2010 ms at import",
    ("cli/__init__.py", "istlung.io.csvfile"): "costs 190 ms at import",
    ("cli/__init__.py", "istlung.io.parquetfile"): "costs 170 ms at import",
    ("cli/__init__.py", "istlung.model"): "costs 380 ms at import",
    ("cli/__init__.py", "istlung.parameters"): "costs 160 ms at import",
    ("cli/__init__.py", "istlung.parameters.sets"): "costs 290 ms at import",
    ("cli/__init__.py", "istlung.report.recording"): "costs 1910 ms at import",
    ("cli/__init__.py", "rich.console"): "costs 30 ms at import",
    ("cli/__init__.py", "rich.markup"): "costs 40 ms at import",
    ("cli/__init__.py", "rich.progress"): "costs 30 ms at import",
    ("cli/__init__.py", "rich.table"): "costs 20 ms at import",
    ("cli/studies.py", "istlung.parameters._checks"): "costs 80 ms at import",
    ("cli/studies.py", "istlung.runner"): "costs 90 ms at import",
    ("cli/studies.py", "istlung.studies.compare"): "costs 2670 ms at import",
    ("cli/studies.py", "istlung.studies.folder"): "costs 300 ms at import",
    ("cli/studies.py", "istlung.studies.heterogeneity"): "costs 2560 ms at import",
    ("cli/studies.py", "istlung.studies.morris"): "costs 3110 ms at import",
    ("cli/studies.py", "istlung.studies.regression"): "costs 3430 ms at import",
    ("cli/studies.py", "istlung.studies.reproduce"): "costs 3750 ms at import",
    ("cli/studies.py", "rich.console"): "costs 30 ms at import",
    ("cli/studies.py", "rich.markup"): "costs 40 ms at import",
    ("cli/studies.py", "rich.table"): "costs 20 ms at import",
    ("fit_cli.py", "istlung.analysis.fit_lung"): "costs 2480 ms at import",
    ("fit_cli.py", "numpy"): "costs 170 ms at import",
    ("fit_cli.py", "rich.console"): "costs 30 ms at import",
    ("fit_cli.py", "rich.table"): "costs 20 ms at import",
    ("io/__init__.py", "istlung.io.csvfile"): "costs 190 ms at import",
    ("io/__init__.py", "istlung.io.edf"): "costs 170 ms at import",
    ("io/__init__.py", "istlung.io.parquetfile"): "costs 150 ms at import",
    ("io/__init__.py", "istlung.io.tables"): "costs 230 ms at import",
    ("io/__init__.py", "istlung.io.wfdbfile"): "costs 200 ms at import",
    ("io/__init__.py", "istlung.recording"): "costs 170 ms at import",
    ("io/__init__.py", "numpy"): "costs 170 ms at import",
    ("io/__init__.py", "pandas"): "costs 380 ms at import",
    ("io/chunkfile.py", "pyarrow"): "costs 130 ms at import",
    ("io/chunkfile.py", "pyarrow.parquet"): "costs 130 ms at import",
    ("io/csvfile.py", "pandas"): "costs 380 ms at import",
    ("io/parquetfile.py", "pyarrow"): "costs 30 ms at import",
    ("io/parquetfile.py", "pyarrow.parquet"): "costs 110 ms at import",
    ("io/tables.py", "pandas"): "costs 380 ms at import",
    ("model/artefacts.py", "scipy.signal"): "costs 810 ms at import",
    ("recording.py", "pandas"): "costs 380 ms at import",
}

#: Function-level imports not moved to module level yet, (path, module) -> count (for
#: information). The list may only shrink: move the imports of a pair to module level
#: (or defer them with a measured cost), then remove the pair here.
NOT_YET_MOVED: dict[tuple[str, str], int] = {}

#: Modules that may be imported inside functions without a listed reason: matplotlib and
#: what imports it at import time (istlung.plotting), and the optional extras (edfio,
#: wfdb: the ``formats`` extra; dask/distributed: only for a cluster).
LOCAL_IMPORT_KINDS = ("matplotlib", "istlung.plotting", "edfio", "wfdb", "dask", "distributed")


def _imported_module(node: ast.Import | ast.ImportFrom, name: str, is_package: bool) -> str:
    """The (absolute) module an import statement names first."""
    if isinstance(node, ast.Import):
        return node.names[0].name
    if not node.level:
        return node.module or ""
    base = name.split(".") if is_package else name.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _local_imports(node, in_function: bool = False):
    """The import statements inside functions under ``node``, outside ``TYPE_CHECKING``."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
            yield from _local_imports(ast.Module(body=child.orelse, type_ignores=[]), in_function)
            continue
        if in_function and isinstance(child, (ast.Import, ast.ImportFrom)):
            yield child
        yield from _local_imports(child, in_function or isinstance(
            child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))


def function_level_imports(src: Path = SRC, package: str = PACKAGE) -> dict[tuple[str, str], int]:
    """``(path, module) -> count`` of the imports inside functions, outside ``TYPE_CHECKING``.

    ``path`` is relative to the package (``cli/__init__.py``) and ``module`` the absolute
    name of the module imported; matplotlib, ``istlung.plotting`` and the optional extras
    (:data:`LOCAL_IMPORT_KINDS`) are left out, as is an import under ``if TYPE_CHECKING:``.
    """
    out: dict[tuple[str, str], int] = {}
    for name, path in module_files(src, package).items():
        rel = path.relative_to(src / package).as_posix()
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in _local_imports(tree):
            mod = _imported_module(node, name, path.name == "__init__.py")
            if not any(mod == k or mod.startswith(k + ".") for k in LOCAL_IMPORT_KINDS):
                out[(rel, mod)] = out.get((rel, mod), 0) + 1
    return out


# --------------------------------------------------------------------------- the graph


def module_files(src: Path, package: str) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file of ``package`` under ``src``."""
    out = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _existing(name: str, modules) -> str | None:
    """``name`` if it is a module, else its nearest enclosing module (None outside)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _lazy_exports(tree: ast.Module, name: str, modules) -> set[str]:
    """Modules named by string constants of a PEP 562 facade (absolute, or relative to it)."""
    getattr_fn = any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__"
                     for n in tree.body)
    dynamic = any(isinstance(n, ast.Attribute) and n.attr == "import_module"
                  for n in ast.walk(tree))
    if not (getattr_fn and dynamic):
        return set()
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            for cand in (node.value, f"{name}.{node.value}"):
                if cand in modules:
                    out.add(cand)
    return out


def imports_of(name: str, path: Path, modules) -> set[str]:
    """The package's modules that module ``name`` (file ``path``) imports."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _existing(alias.name, modules)
                if target:
                    out.add(target)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                target = sub if sub in modules else _existing(source, modules)
                if target:
                    out.add(target)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            target = _existing(node.args[0].value, modules)
            if target:
                out.add(target)
    out |= _lazy_exports(tree, name, modules)
    out.discard(name)
    return out


def import_graph(src: Path = SRC, package: str = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package's modules it imports."""
    modules = module_files(src, package)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> set[frozenset[str]]:
    """Strongly connected components with more than one node (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: set[frozenset[str]] = set()
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.add(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        found.add(frozenset(comp))
    return found


def unit_of(module: str, package: str = PACKAGE) -> str:
    """Top-level unit of a module: ``istlung.x`` for ``istlung.x.y``; the root is itself."""
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else package


def unit_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The import graph between top-level units (edges inside a unit dropped)."""
    out: dict[str, set[str]] = {}
    for a, targets in graph.items():
        ua = unit_of(a)
        out.setdefault(ua, set())
        for b in targets:
            if unit_of(b) != ua:
                out[ua].add(unit_of(b))
    return out


def layer_of(module: str, layers=LAYERS) -> int:
    """Index of the layer of ``module`` (longest matching prefix)."""
    best, depth = None, -1
    for k, prefixes in enumerate(layers):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and p.count(".") > depth:
                best, depth = k, p.count(".")
    if best is None:
        raise AssertionError(f"{module} is in no layer: add it to LAYERS and "
                             "docs/architecture.md")
    return best


def upward_imports(graph: dict[str, set[str]], layers=LAYERS) -> set[tuple[str, str]]:
    """Edges (a, b) where ``b`` sits in a higher layer than ``a``."""
    return {(a, b) for a, targets in graph.items() for b in targets
            if layer_of(b, layers) > layer_of(a, layers)}


def complex_functions(src: Path = SRC, package: str = PACKAGE,
                      limit: int = MAX_COMPLEXITY) -> dict[str, int]:
    """``"path:qualname" -> complexity`` of the functions above ``limit`` (radon)."""
    from radon.complexity import cc_visit

    def walk(blocks, prefix=""):
        for b in blocks:
            if hasattr(b, "methods"):  # a class
                yield from walk(b.methods, f"{prefix}{b.name}.")
                continue
            yield f"{prefix}{b.name}", b.complexity
            yield from walk(b.closures, f"{prefix}{b.name}.")

    out = {}
    for path in sorted((src / package).rglob("*.py")):
        rel = path.relative_to(src / package).as_posix()
        for qual, cc in walk(cc_visit(path.read_text(encoding="utf-8"))):
            if cc > limit:
                out[f"{rel}:{qual}"] = cc
    return out


def _ratchet(found: set, known: set, what: str) -> None:
    new = found - known
    gone = known - found
    lines = []
    if new:
        lines.append(f"new {what} (not allowed; remove them):")
        lines += [f"  {x}" for x in sorted(map(_show, new))]
    if gone:
        lines.append(f"listed {what} that no longer exist (remove them from the list):")
        lines += [f"  {x}" for x in sorted(map(_show, gone))]
    assert not lines, "\n".join(lines)


def _show(x) -> str:
    if isinstance(x, frozenset):
        return " <-> ".join(sorted(x))
    if isinstance(x, tuple):
        return " -> ".join(x)
    return str(x)


# --------------------------------------------------------------------------- the checks


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_every_module_has_a_layer(graph):
    for module in graph:
        layer_of(module)


def test_layers_are_respected_except_the_listed_upward_imports(graph):
    for edge, reason in ALLOWED_UPWARD.items():
        assert reason.strip(), f"{_show(edge)} needs a reason"
    _ratchet(upward_imports(graph), set(ALLOWED_UPWARD), "upward imports")


def test_import_cycles_are_the_known_ones(graph):
    found = cycles(graph)
    print("\nimport cycles among modules:")
    for comp in sorted(map(_show, found)):
        print("  " + comp)
    _ratchet(found, KNOWN_CYCLES, "import cycles")


def test_package_cycles_are_the_known_ones(graph):
    found = cycles(unit_graph(graph))
    print("\nimport cycles among top-level units:")
    for comp in sorted(map(_show, found)):
        print("  " + comp)
    _ratchet(found, KNOWN_PACKAGE_CYCLES, "import cycles between top-level units")


def test_complex_functions_are_the_known_ones():
    pytest.importorskip("radon")
    found = complex_functions()
    print(f"\nfunctions above cyclomatic complexity {MAX_COMPLEXITY}:")
    for name, cc in sorted(found.items(), key=lambda kv: -kv[1]):
        print(f"  {cc:3d}  {name}")
    _ratchet(set(found), set(KNOWN_COMPLEX), f"functions above complexity {MAX_COMPLEXITY}")


def studies_runner_lines(src: Path = SRC, package: str = PACKAGE) -> int:
    """Lines of the modules directly in ``studies/`` and ``runner/`` (newlines, as wc -l)."""
    files = [*sorted((src / package / "studies").glob("*.py")),
             *sorted((src / package / "runner").glob("*.py"))]
    return sum(p.read_bytes().count(b"\n") for p in files)


def test_studies_and_runner_stay_within_their_line_budget():
    n = studies_runner_lines()
    print(f"\nstudies/ + runner/: {n} lines (budget {MAX_STUDIES_RUNNER_LINES}, target 2500)")
    assert n <= MAX_STUDIES_RUNNER_LINES, (
        f"studies/ + runner/ hold {n} lines, above the budget of "
        f"{MAX_STUDIES_RUNNER_LINES}: make them shorter (the target is 2,500)")


def test_each_study_module_stays_within_its_line_budget():
    lines = {m: (SRC / PACKAGE / "studies" / f"{m}.py").read_bytes().count(b"\n")
             for m in STUDY_MODULES}
    print("\nstudy modules:", ", ".join(f"{m} {n}" for m, n in lines.items()))
    over = {m: n for m, n in lines.items() if n > LONG_STUDIES.get(m, MAX_STUDY_LINES)}
    assert not over, f"study modules above their line budget: {over}"
    reached = [m for m in LONG_STUDIES if lines[m] <= MAX_STUDY_LINES]
    assert not reached, f"{reached} reached {MAX_STUDY_LINES} lines: remove from LONG_STUDIES"


def test_function_level_imports_are_the_allowed_ones():
    """Imports sit at module level except the kinds allowed (issue 10).

    Left inside functions: :data:`LOCAL_IMPORT_KINDS`, ``TYPE_CHECKING`` imports, the
    :data:`DEFERRED_IMPORTS` (each with its measured start-up cost, also written as a
    ``# deferred:`` comment above the import) and the :data:`NOT_YET_MOVED` ones.
    """
    for key, reason in DEFERRED_IMPORTS.items():
        assert re.search(r"costs \d+ ms at import", reason), f"{_show(key)}: no measured cost"
    assert not set(DEFERRED_IMPORTS) & set(NOT_YET_MOVED)
    found = function_level_imports()
    print(f"\nfunction-level imports: {sum(found.values())} ({len(found)} file/module pairs)")
    _ratchet(set(found), set(DEFERRED_IMPORTS) | set(NOT_YET_MOVED), "function-level imports")


def _has_deferred_comment(lines: list[str], k: int) -> bool:
    """Whether the block of imports holding line ``k`` is headed by ``# deferred:``."""
    while k >= 0:
        stripped = lines[k].strip()
        if stripped.startswith("# deferred:"):
            return True
        if not stripped.startswith(("import ", "from ", "#")):
            return False
        k -= 1
    return False


def test_deferred_imports_carry_their_comment():
    missing = []
    for (rel, mod) in DEFERRED_IMPORTS:
        lines = (SRC / PACKAGE / rel).read_text(encoding="utf-8").splitlines()
        for k, line in enumerate(lines):
            stripped = line.strip()
            if (line.startswith((" ", "\t")) and stripped.startswith(("import ", "from "))
                    and re.match(rf"(from|import) {re.escape(mod)}(\s|,|$)", stripped)
                    and not _has_deferred_comment(lines, k)):
                missing.append(f"{rel}:{k + 1}: {stripped}")
    assert not missing, "deferred imports without '# deferred: <what> costs N ms at import':\n" \
        + "\n".join(missing)


def test_line_count_reads_newlines_like_wc(tmp_path):
    src = _write_package(tmp_path, {"studies/a.py": "x = 1\ny = 2\n", "runner/b.py": "z\n",
                                    "other/c.py": "ignored\n"})
    assert studies_runner_lines(src, "pkg") == 3


def test_import_linter_contract_holds():
    exe = Path(sys.executable).with_name("lint-imports")
    exe = str(exe) if exe.exists() else shutil.which("lint-imports")
    if exe is None:
        pytest.skip("import-linter is not installed (pip install -e '.[dev]')")
    proc = subprocess.run([exe, "--config", str(ROOT / ".importlinter"), "--no-cache"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env=_env_with_src())
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_import_linter_ignores_are_the_allowed_upward_imports():
    """The contract file and ALLOWED_UPWARD list the same exceptions."""
    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(ROOT / ".importlinter", encoding="utf-8")
    ignores = set()
    for section in cfg.sections():
        raw = cfg[section].get("ignore_imports", "")
        for line in raw.splitlines():
            if "->" in line:
                a, b = (s.strip() for s in line.split("->"))
                ignores.add((a, b))
    assert ignores == set(ALLOWED_UPWARD)


def _env_with_src() -> dict:
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(SRC), env.get("PYTHONPATH", "")]))
    return env


# --------------------------------------------------------------------------- the tools


def _write_package(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / "pkg" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    return tmp_path


def test_graph_sees_function_level_relative_and_submodule_imports(tmp_path):
    src = _write_package(tmp_path, {
        "__init__.py": "",
        "low.py": "def f():\n    from pkg.high import g\n    return g\n",
        "high.py": "from . import low\nfrom pkg.sub import leaf\n",
        "sub/__init__.py": "",
        "sub/leaf.py": "import pkg.sub\n",
    })
    g = import_graph(src, "pkg")
    assert g["pkg.low"] == {"pkg.high"}
    assert g["pkg.high"] == {"pkg.low", "pkg.sub.leaf"}
    assert g["pkg.sub.leaf"] == {"pkg.sub"}
    assert cycles(g) == {frozenset({"pkg.low", "pkg.high"})}
    layers = (("pkg.low",), ("pkg.high", "pkg.sub"), ("pkg",))
    assert upward_imports(g, layers) == {("pkg.low", "pkg.high")}


def test_graph_sees_lazy_facade_exports(tmp_path):
    src = _write_package(tmp_path, {
        "__init__.py": ("import importlib\n_EXPORTS = {'f': 'pkg.a'}\n"
                        "def __getattr__(name):\n"
                        "    return getattr(importlib.import_module(_EXPORTS[name]), name)\n"),
        "a.py": "",
        "b/__init__.py": ("def __getattr__(name):\n    import importlib\n"
                          "    mods = {'x': 'c'}\n"
                          "    return importlib.import_module(f'pkg.b.{mods[name]}')\n"),
        "b/c.py": "",
    })
    g = import_graph(src, "pkg")
    assert g["pkg"] == {"pkg.a"}
    assert g["pkg.b"] == {"pkg.b.c"}


def test_ratchet_fails_on_new_and_on_vanished_items():
    _ratchet({1, 2}, {1, 2}, "things")
    with pytest.raises(AssertionError, match="new things"):
        _ratchet({1, 2, 3}, {1, 2}, "things")
    with pytest.raises(AssertionError, match="remove them from the list"):
        _ratchet({1}, {1, 2}, "things")


def test_complexity_counts_branches(tmp_path):
    pytest.importorskip("radon")
    body = "".join(f"    if x == {k}:\n        return {k}\n" for k in range(21))
    src = _write_package(tmp_path, {"__init__.py": "", "m.py": f"def big(x):\n{body}"
                                    "    return -1\n\ndef small(x):\n    return x\n"})
    assert complex_functions(src, "pkg") == {"m.py:big": 22}


def test_function_level_imports_are_found_and_the_allowed_kinds_left_out(tmp_path):
    src = _write_package(tmp_path, {
        "__init__.py": "",
        "m.py": ("from typing import TYPE_CHECKING\nimport json\n"
                 "def f():\n    import numpy as np\n    from . import n\n"
                 "    import matplotlib.pyplot as plt\n    from dask import delayed\n"
                 "    if TYPE_CHECKING:\n        from pkg.n import x\n"
                 "    return lambda: __import__('os')\n"
                 "class C:\n    def g(self):\n        import numpy\n"),
        "n.py": "",
    })
    assert function_level_imports(src, "pkg") == {("m.py", "numpy"): 2, ("m.py", "pkg"): 1}
