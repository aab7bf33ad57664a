"""The package layout and the one-way dependencies of the design card."""

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gps", "logger", "processing")


@pytest.mark.parametrize("name", PACKAGES)
def test_package_imports_from_this_repository(name):
    # gpsd's Python client also installs a top-level `gps`: ours must be the one imported.
    mod = importlib.import_module(name)
    assert Path(mod.__file__).resolve().parent == ROOT / name


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported_modules(path: Path, known: set[str]):
    """Every module of ours that ``path`` imports, at module level or inside a function
    (relative imports resolved; ``from package import module`` counts as the module)."""
    this = _module_name(path)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:  # a name inside a module: the module
                name = name.rpartition(".")[0]
            if name and name != this:
                yield name


def _imports(path: Path):
    """(module imported, at module level?) for every import in a source file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, id(node) in top
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, id(node) in top


def _sources(pkg):
    return sorted((ROOT / pkg).rglob("*.py"))


def _root(name):
    return name.split(".")[0]


@pytest.mark.parametrize("pkg,forbidden", [("gps", {"logger", "processing"}), ("logger", {"processing"})])
def test_dependencies_run_one_way(pkg, forbidden):
    bad = [(p.relative_to(ROOT), m) for p in _sources(pkg) for m, _ in _imports(p) if _root(m) in forbidden]
    assert bad == []


@pytest.mark.parametrize("library,expected", [("nidaqmx", "logger/nidaq.py"), ("serial", "gps/serial_source.py")])
def test_driver_libraries_imported_in_one_module_lazily(library, expected):
    users = {}
    for pkg in PACKAGES:
        for p in _sources(pkg):
            for m, at_top in _imports(p):
                if _root(m) == library:
                    users.setdefault(str(p.relative_to(ROOT)), []).append(at_top)
    assert list(users) == [expected]
    assert not any(users[expected]), f"{expected} imports {library} at module level"


def test_plotting_and_rerun_only_in_report_replay_and_live_view():
    allowed = {"matplotlib": {"processing/report/html.py", "processing/report/plots.py", "processing/model/plot.py",
                              "processing/lab/analysis.py"},  # lab.py: the lab report page
               "rerun": {"processing/replay/session.py", "processing/replay/live_view.py"}}
    bad = []
    for pkg in PACKAGES:
        for p in _sources(pkg):
            rel = str(p.relative_to(ROOT))
            for m, _ in _imports(p):
                if _root(m) in allowed and rel not in allowed[_root(m)]:
                    bad.append((rel, m))
    assert bad == []


def test_architecture_page_names_only_what_exists():
    # docs/architecture.md: every module, folder and page it names is in the repository.
    import re

    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    named = set(re.findall(r"\b((?:gps|logger|processing|docs|tests)/[A-Za-z0-9_/.-]*)", text))
    assert len(named) > 40
    missing = sorted(n for n in named if not (ROOT / n.rstrip(".,;:")).exists())
    assert missing == []


def test_processing_imports_without_driver_libraries(monkeypatch):
    import subprocess
    import sys

    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('nidaqmx', 'serial'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import processing.analysis.session, processing.cli, logger.reader, logger.recorder, logger.simulate\n"
        "processing.cli.build_parser()\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_no_import_cycle_between_modules():
    # Import cycles (lazy imports inside functions included) between any modules of the three
    # packages: every strongly connected component of the import graph is a single module.
    files = {_module_name(p): p for pkg in PACKAGES for p in _sources(pkg) if "proto" not in p.parts}
    known = set(files)
    graph = {m: set(_imported_modules(p, known)) for m, p in files.items()}
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert cycles == []


def test_processing_folders_one_job_each():
    # The architecture page's table is the folder tree: processing/ holds the shared modules
    # (errors, the one speed, output safety, extras, export) and one folder per job.
    top = sorted(p.name for p in (ROOT / "processing").iterdir() if p.suffix == ".py" or (p.is_dir() and (p / "__init__.py").exists()))
    assert top == ["__init__.py", "analysis", "campaign", "cli", "export.py", "extras.py", "lab", "model", "output.py",
                   "replay", "report", "speed.py"]
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    for folder in ("analysis", "campaign", "cli", "lab", "model", "replay", "report"):
        assert f"processing/{folder}/" in text


def test_cli_adapters_in_one_place():
    # Every `carbody` subcommand of processing is registered from processing/cli/; no library
    # module of processing defines a register() or takes an argparse namespace.
    bad = []
    for p in _sources("processing"):
        rel = p.relative_to(ROOT)
        if rel.parts[1] == "cli":
            continue
        tree = ast.parse(p.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and (node.name == "register" or node.name.startswith("cmd_")):
                bad.append(f"{rel}:{node.name}")
    assert bad == []
