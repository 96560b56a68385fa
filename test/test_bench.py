"""The benchmark scripts (not run in CI: they take minutes) still match the package: every name
they import from uw_manipulator exists."""

import ast
import importlib

import pytest

from conftest import REPO

SCRIPTS = sorted((REPO / "bench").glob("*.py"))


def imported_names(path):
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("uw_manipulator"):
            for alias in node.names:
                yield node.module, alias.name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("uw_manipulator"):
                    yield alias.name, None


def test_there_are_benchmarks():
    assert len(SCRIPTS) >= 5


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_benchmark_imports_exist(script):
    for module, name in imported_names(script):
        mod = importlib.import_module(module)
        if name is not None and not hasattr(mod, name):
            # ``from package import submodule``
            importlib.import_module(f"{module}.{name}")
