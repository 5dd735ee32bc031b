"""The import rules of README's Architecture section, checked module by module with `ast`:

- no import cycle between any two of our modules;
- the floors, from the bottom: envs imports nothing of ours but envs; learners only learners and
  envs; replay (afterstate_rl/replay/) only replay, learners and envs; run (afterstate_rl/run/)
  only run, replay, learners and envs; distributed (the Ray runtime) only those and itself. No
  floor imports one above it, and none imports the commands (cli, sweep, report);
- nothing but `python -m afterstate_rl` (afterstate_rl/__main__.py) imports the CLI: not envs,
  learners, replay, run, distributed, the afterstate_rl package itself, nor benchmarks/;
- benchmarks/ is a package (`python -m benchmarks.<topic>.<script>`) on top of everything: it
  imports only itself, the floors and the sweep and report tools, nothing of ours
  imports it, and it reaches into no private name of ours (no `obj._x`, no `from ... import _x`).

Every import in a file counts, function-level (lazy) imports included: a lazy import hides a
cycle from Python at import time, not from the design.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# pyproject.toml [tool.setuptools.package-dir]: import root -> folder. Subpackages (envs/paint)
# follow their folder, so only the top folders are needed; test_roots_match_pyproject checks it.
ROOTS = {
    "afterstate_rl": "afterstate_rl",
    "afterstate_rl.envs": "envs",
    "afterstate_rl.learners": "learners",
    "afterstate_rl.distributed": "distributed",
}
LAYERS = {  # the folder's modules -> the packages (and their subpackages) they may import
    "afterstate_rl.envs": {"afterstate_rl.envs"},
    "afterstate_rl.learners": {"afterstate_rl.learners", "afterstate_rl.envs"},
    "afterstate_rl.replay": {"afterstate_rl.replay", "afterstate_rl.learners", "afterstate_rl.envs"},
    "afterstate_rl.run": {"afterstate_rl.run", "afterstate_rl.replay", "afterstate_rl.learners", "afterstate_rl.envs"},
    "afterstate_rl.distributed": {"afterstate_rl.distributed", "afterstate_rl.run", "afterstate_rl.replay",
                                  "afterstate_rl.learners", "afterstate_rl.envs"},
}
BENCHMARKS = {"benchmarks": "benchmarks"}  # not installed: run from the repository root
BENCHMARKS_MAY_IMPORT = {"benchmarks", "afterstate_rl.envs", "afterstate_rl.learners", "afterstate_rl.replay",
                         "afterstate_rl.run", "afterstate_rl.distributed", "afterstate_rl.sweep", "afterstate_rl.report"}
PRIVATE_ALLOWED = {"_dynamo"}  # torch._dynamo.disable: torch's, the one way to keep a call eager under torch.compile
CLI = "afterstate_rl.cli"
CLI_IMPORTERS = {"afterstate_rl.__main__"}


@dataclass(frozen=True)
class Edge:
    source: str  # importing module
    target: str  # imported module of ours (a package name means its __init__)
    file: str  # the importing file, relative to the tree's root
    line: int
    statement: str  # the import statement as written

    def __str__(self) -> str:
        return f"{self.file}:{self.line} ({self.source} -> {self.target}): {self.statement}"


@dataclass
class Module:
    name: str
    path: Path
    is_package: bool  # an __init__.py

    @property
    def package(self) -> str:
        """The package relative imports start from."""
        return self.name if self.is_package else self.name.rpartition(".")[0]


def find_modules(root: Path, roots: dict[str, str]) -> dict[str, Module]:
    """Every .py file under each folder of `roots`, by the dotted name it is installed as."""
    modules = {}
    for prefix, folder in roots.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            name = ".".join([prefix, *parts])
            modules[name] = Module(name, path, is_package)
    return modules


def _ours(name: str, modules: dict[str, Module]) -> bool:
    top = {n.split(".")[0] for n in modules}
    return name.split(".")[0] in top


def _known(name: str, modules: dict[str, Module]) -> str:
    """`name` if it is one of our modules, else its longest prefix that is (a.b.Name -> a.b); a
    name under our import root that matches no file is kept as written, so the layer and CLI
    rules still see it."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in modules:
            return ".".join(parts[:end])
    return name


def _absolute(module: Module, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.package.split(".")
    if node.level > 1:
        base = base[: -(node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_ancestor_or_self(package: str, module: Module) -> bool:
    return module.package == package or module.package.startswith(package + ".")


def module_edges(module: Module, modules: dict[str, Module], root: Path) -> list[Edge]:
    """The imports of ours in one file, anywhere in it.

    `from P import x` is an edge to P's __init__ and, where P.x is a submodule, to P.x too. The
    one edge left out: a module importing *only submodules* from its own package (or an
    ancestor), e.g. envs/tasks.py's `from afterstate_rl.envs import paint`. Python imports a
    module's ancestors before the module anyway, and `from P import submodule` loads the
    submodule without reading P's namespace, so that edge is never a cycle of its own: what the
    module really needs is the submodule, which keeps its edge. Importing a *name* from an
    ancestor package (`from afterstate_rl.envs import TASKS` inside envs/) keeps its edge, so a
    package __init__ that imports that module is reported as the cycle it is (the name may not
    be bound yet while the __init__ is still running)."""
    source = module.path.read_text()
    file = str(module.path.relative_to(root))
    edges = []
    for node in ast.walk(ast.parse(source, file)):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [_known(a.name, modules) for a in node.names if _ours(a.name, modules)]
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(module, node)
            if not _ours(base, modules):
                continue
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
            only_submodules = len(subs) == len(node.names)
            if not (only_submodules and base in modules and _is_ancestor_or_self(base, module)):
                targets.append(_known(base, modules))
            targets += subs
        statement = ast.get_source_segment(source, node) if targets else None
        for target in dict.fromkeys(targets):
            edges.append(Edge(module.name, target, file, node.lineno, " ".join(statement.split())))
    return sorted(edges, key=lambda e: (e.line, e.target))


def import_graph(root: Path, roots: dict[str, str]) -> tuple[dict[str, Module], dict[str, list[Edge]]]:
    modules = find_modules(root, roots)
    return modules, {name: module_edges(m, modules, root) for name, m in modules.items()}


def find_cycles(graph: dict[str, list[Edge]]) -> list[list[Edge]]:
    """One cycle (as its edges, in order) per strongly connected component that has one
    (Tarjan's algorithm, then a shortest path back to the component's first module)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(v: str) -> None:  # recursive: our graphs have a few dozen modules
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for e in graph.get(v, []):
            if e.target not in graph:
                continue
            if e.target not in index:
                connect(e.target)
                low[v] = min(low[v], low[e.target])
            elif e.target in on_stack:
                low[v] = min(low[v], index[e.target])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)

    cycles = []
    for component in sorted(components):
        members = set(component)
        start = component[0]
        if len(component) == 1 and not any(e.target == start for e in graph[start]):
            continue
        # breadth-first from start over edges inside the component, back to start
        came: dict[str, Edge] = {}
        frontier, closing = [start], None
        while frontier and closing is None:
            nxt = []
            for v in frontier:
                for e in graph[v]:
                    if e.target == start:
                        closing = e
                        break
                    if e.target in members and e.target not in came:
                        came[e.target] = e
                        nxt.append(e.target)
                if closing is not None:
                    break
            frontier = nxt
        path = [closing]
        while path[0].source != start:
            path.insert(0, came[path[0].source])
        cycles.append(path)
    return cycles


def describe(cycle: list[Edge]) -> str:
    names = " -> ".join([cycle[0].source] + [e.target for e in cycle])
    return f"import cycle {names}:\n" + "\n".join(f"    {e}" for e in cycle)


@pytest.fixture(scope="module")
def repo_graph():
    return import_graph(ROOT, ROOTS)


def test_roots_match_pyproject():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+; the project allows 3.10
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    assert set(ROOTS) <= set(package_dir)
    for name, folder in package_dir.items():
        top = max((p for p in ROOTS if name == p or name.startswith(p + ".")), key=len)
        assert Path(folder) == Path(ROOTS[top], *name[len(top):].split(".")[1:]), (name, folder)


def test_tests_mirror_the_packages():
    """tests/<name>/ holds the tests of the package afterstate_rl.<name>; the front door's (CLI,
    sweep, report, departures) and the repository's (architecture, deploy, benchmarks) sit in tests/."""
    packages = {name.split(".")[1] for name in LAYERS}
    folders = {p.name for p in (ROOT / "tests").iterdir() if p.is_dir() and p.name not in ("data", "__pycache__")}
    assert folders == packages, f"tests/ folders {sorted(folders)}; packages {sorted(packages)}"
    assert all(list((ROOT / "tests" / f).glob("test_*.py")) for f in folders)


def test_the_graph_is_read(repo_graph):
    """Guards the tests below against passing vacuously (a moved folder, a mapping gone wrong)."""
    modules, graph = repo_graph
    assert {"afterstate_rl.cli", "afterstate_rl.envs", "afterstate_rl.envs.paint", "afterstate_rl.learners",
            "afterstate_rl.replay", "afterstate_rl.run", "afterstate_rl.distributed"} <= set(modules)
    assert any(e.target.startswith("afterstate_rl.learners") for e in graph["afterstate_rl.run.local"])
    assert any(e.target == "afterstate_rl.envs.tasks" for e in graph["afterstate_rl.envs"])


def test_no_import_cycles(repo_graph):
    _, graph = repo_graph
    cycles = find_cycles(graph)
    assert not cycles, "\n".join(describe(c) for c in cycles)


def layer_violations(graph: dict[str, list[Edge]], layer: str, allowed: set[str]) -> list[Edge]:
    inside = lambda name, packages: any(name == p or name.startswith(p + ".") for p in packages)  # noqa: E731
    return [e for name, edges in graph.items() if inside(name, {layer}) for e in edges if not inside(e.target, allowed)]


def cli_violations(graph: dict[str, list[Edge]], cli: str = CLI, importers: set[str] = CLI_IMPORTERS) -> list[Edge]:
    return [e for name, edges in graph.items() if name not in importers for e in edges
            if e.target == cli or e.target.startswith(cli + ".")]


@pytest.mark.parametrize("layer", sorted(LAYERS))
def test_layer_rules(layer, repo_graph):
    bad = layer_violations(repo_graph[1], layer, LAYERS[layer])
    assert not bad, f"{layer} may import only {', '.join(sorted(LAYERS[layer]))}:\n" + "\n".join(f"    {e}" for e in bad)


@pytest.fixture(scope="module")
def full_graph():
    """The package's modules and benchmarks/'s, in one graph."""
    return import_graph(ROOT, {**ROOTS, **BENCHMARKS})


def test_nothing_imports_the_cli(full_graph):
    modules, graph = full_graph
    bad = cli_violations(graph)
    for name, module in modules.items():
        if not name.startswith("benchmarks"):
            continue
        # importlib.import_module("afterstate_rl.cli"), ["python", "-m", "afterstate_rl.cli"], ...
        bad += [Edge(name, CLI, str(module.path.relative_to(ROOT)), n.lineno, repr(n.value))
                for n in ast.walk(ast.parse(module.path.read_text())) if isinstance(n, ast.Constant) and isinstance(n.value, str)
                and (n.value == CLI or n.value.startswith(CLI + "."))]
    assert not bad, "only afterstate_rl/__main__.py may import the CLI:\n" + "\n".join(f"    {e}" for e in bad)


def test_benchmarks_are_a_package_on_top(full_graph):
    modules, graph = full_graph
    scripts = [n for n in modules if n.startswith("benchmarks.")]
    assert "benchmarks.harness" in scripts and any(n.count(".") == 2 for n in scripts), "benchmarks/ moved: this test reads nothing"
    assert not [p for p in (ROOT / "benchmarks").rglob("*.py") if not (p.parent / "__init__.py").exists()], "a folder of benchmarks/ without __init__.py"
    bad = layer_violations(graph, "benchmarks", BENCHMARKS_MAY_IMPORT)
    bad += [e for name, edges in graph.items() if not name.startswith("benchmarks") for e in edges if e.target.startswith("benchmarks")]
    assert not bad, "benchmarks may import only " + ", ".join(sorted(BENCHMARKS_MAY_IMPORT)) + ", and nothing imports them:\n" + \
        "\n".join(f"    {e}" for e in bad)
    cycles = find_cycles(graph)
    assert not cycles, "\n".join(describe(c) for c in cycles)


def private_uses(path: Path, root: Path = ROOT) -> list[str]:
    """`x._name` attributes and `from ... import _name` of a file (dunders are not private)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = [node.attr] if isinstance(node, ast.Attribute) else [a.name for a in node.names] if isinstance(node, ast.ImportFrom) else []
        found += [f"{path.relative_to(root)}:{node.lineno}: {n}" for n in names
                  if n.startswith("_") and not (n.startswith("__") and n.endswith("__")) and n not in PRIVATE_ALLOWED]
    return found


def test_benchmarks_use_public_names_only(tmp_path):
    bad = [use for path in sorted((ROOT / "benchmarks").rglob("*.py")) for use in private_uses(path)]
    assert not bad, "benchmarks reach into private names:\n" + "\n".join(f"    {b}" for b in bad)
    probe = tmp_path / "probe.py"  # the check itself sees both forms
    probe.write_text("from m import _hidden\nx = agent._update\ny = torch._dynamo\nz = a.__class__\n")
    assert sorted(u.rsplit(": ", 1)[1] for u in private_uses(probe, tmp_path)) == ["_hidden", "_update"]


# --- the graph builder and cycle finder themselves, on a synthetic tree ------------------------


def write_tree(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)


def edge_set(graph: dict[str, list[Edge]]) -> set[tuple[str, str]]:
    return {(e.source, e.target) for edges in graph.values() for e in edges}


def test_graph_builder_resolves_every_import_form(tmp_path):
    write_tree(tmp_path, {
        "pkg/__init__.py": "from pkg.a import A\nfrom pkg.sub.x import X\n",
        "pkg/a.py": "from pkg import b, sub\nA = 1\n",  # submodules from its own package: no edge to pkg
        "pkg/b.py": "import os\nimport pkg.sub.x\ndef f():\n    from .sub import y\n",  # function-level, relative
        "pkg/d.py": "from pkg import A\nfrom .. import nothing_of_ours\n",  # a name from its package: edge kept
        "pkg/e.py": "from pkg.a import A as B, missing\nimport pkg.sub.x.X\n",  # a name in a module -> the module
        "lib/__init__.py": "",
        "lib/x.py": "from . import X\n",  # folder lib/ installs as pkg.sub (package-dir)
        "lib/y.py": "from ..leaf import L\nimport numpy\n",
        "pkg/leaf.py": "L = 1\n",
    })
    modules, graph = import_graph(tmp_path, {"pkg": "pkg", "pkg.sub": "lib"})
    assert set(modules) == {"pkg", "pkg.a", "pkg.b", "pkg.d", "pkg.e", "pkg.leaf", "pkg.sub", "pkg.sub.x", "pkg.sub.y"}
    assert edge_set(graph) == {
        ("pkg", "pkg.a"), ("pkg", "pkg.sub.x"),
        ("pkg.a", "pkg.b"), ("pkg.a", "pkg.sub"),
        ("pkg.b", "pkg.sub.x"), ("pkg.b", "pkg.sub"), ("pkg.b", "pkg.sub.y"),
        ("pkg.d", "pkg"),
        ("pkg.e", "pkg.a"), ("pkg.e", "pkg.sub.x"),
        ("pkg.sub.x", "pkg.sub"),  # X is a name, not a submodule
        ("pkg.sub.y", "pkg.leaf"),
    }
    (lazy,) = [e for e in graph["pkg.b"] if e.target == "pkg.sub.y"]
    assert (lazy.file, lazy.line, lazy.statement) == (str(Path("pkg/b.py")), 4, "from .sub import y")
    # pkg.sub.x <-> pkg.sub: lib/__init__ does not import x, so no cycle
    assert find_cycles(graph) == []


def test_cycle_finder_reports_each_cycle(tmp_path):
    write_tree(tmp_path, {
        "pkg/__init__.py": "from pkg.c import C\n",
        "pkg/c.py": "from pkg import C2\nC = 1\n",  # a name from the __init__ that imports it: a cycle
        "pkg/m.py": "def f():\n    from pkg.n import g\n",  # lazy import, still a cycle
        "pkg/n.py": "from . import o\n",
        "pkg/o.py": "from .m import f\n",
        "pkg/s.py": "import pkg.s\n",  # a self-import
        "pkg/ok.py": "from pkg import m\n",
    })
    _, graph = import_graph(tmp_path, {"pkg": "pkg"})
    cycles = find_cycles(graph)
    assert [[e.source for e in c] for c in cycles] == [["pkg", "pkg.c"], ["pkg.m", "pkg.n", "pkg.o"], ["pkg.s"]]
    assert all(c[-1].target == c[0].source for c in cycles)
    text = describe(cycles[1])
    assert "import cycle pkg.m -> pkg.n -> pkg.o -> pkg.m" in text
    assert f"{Path('pkg/m.py')}:2 (pkg.m -> pkg.n): from pkg.n import g" in text
    assert f"{Path('pkg/o.py')}:1 (pkg.o -> pkg.m): from .m import f" in text


def test_layer_and_cli_rules_catch_violations(tmp_path):
    write_tree(tmp_path, {
        "top/__init__.py": "", "top/cli.py": "", "top/__main__.py": "from top.cli import main\n",
        "envs/__init__.py": "def f():\n    from top.learners.agent import Agent\n",
        "learners/__init__.py": "", "learners/agent.py": "from top.envs import f\nfrom top import cli\n",
        "distributed/__init__.py": "import top.learners.agent\nimport top.envs\n",
    })
    roots = {"top": "top", "top.envs": "envs", "top.learners": "learners", "top.distributed": "distributed"}
    _, graph = import_graph(tmp_path, roots)
    layers = {k.replace("afterstate_rl", "top"): {a.replace("afterstate_rl", "top") for a in v} for k, v in LAYERS.items()}
    assert [str(e) for e in layer_violations(graph, "top.envs", layers["top.envs"])] == [
        f"{Path('envs/__init__.py')}:2 (top.envs -> top.learners.agent): from top.learners.agent import Agent"]
    assert [(e.source, e.target) for e in layer_violations(graph, "top.learners", layers["top.learners"])] == [
        ("top.learners.agent", "top.cli")]
    assert layer_violations(graph, "top.distributed", layers["top.distributed"]) == []
    # top.__main__ may import the CLI; `from top import cli` is an edge to the submodule top.cli
    assert [(e.source, e.line) for e in cli_violations(graph, "top.cli", {"top.__main__"})] == [("top.learners.agent", 2)]
