"""DESIGN.md's import rules: envs imports nothing of ours; learners only envs; distributed both;
nothing imports the CLI."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {
    "envs": {"envs"},
    "learners": {"learners", "envs"},
    "distributed": {"distributed", "learners", "envs"},
}


def our_imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
        for name in names:
            parts = name.split(".")
            if parts[0] == "afterstate_rl":
                found.add(parts[1] if len(parts) > 1 else "afterstate_rl")
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_import_rules(package):
    for path in (ROOT / package).rglob("*.py"):
        bad = our_imports(path) - ALLOWED[package]
        assert not bad, f"{path.relative_to(ROOT)} imports afterstate_rl.{bad}"


def test_nothing_imports_the_cli():
    for package in ("envs", "learners", "distributed", "benchmarks"):
        for path in (ROOT / package).rglob("*.py"):
            assert "cli" not in our_imports(path) and "afterstate_rl.cli" not in path.read_text(), path
